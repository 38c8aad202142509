"""LIBERO's official demonstration HDF5 files: reader (:mod:`.reader`), writer (:mod:`.writer`) and content
hashes (:mod:`.hashing`).

LIBERO ships one file per task (``<suite>/<task_name>_demo.hdf5``), written by
``scripts/create_dataset.py`` in the LIBERO repository. The layout is::

    data/                        attrs: env_name, env_args (JSON), problem_info (JSON),
                                        macros_image_convention, bddl_file_name,
                                        bddl_file_content, num_demos, total,
                                        env_info (JSON, optional: not every file has it)
    data/demo_<k>/               attrs: num_samples, model_file (MJCF XML), init_state (D,)
        actions       (T, 7)     float, in [-1, 1]
        states        (T, D)     float, flattened MuJoCo sim state
        robot_states  (T, 9)     float (optional here)
        rewards       (T,)
        dones         (T,)       uint8
        obs/<name>    (T, ...)   e.g. agentview_rgb (T, H, W, 3) uint8, ee_pos, joint_states

This module is pure h5py/numpy on purpose: it must run where LIBERO, robosuite
and MuJoCo are not installed (validation, hashing, CI).

The reader is lazy: opening a file reads only the ``data`` group's attributes
and the list of demo names; each demo is read on request, and image
observations only when asked for. A demo that fails validation, or whose bytes
cannot be read, raises :class:`DemoFormatError` for that demo alone, so callers
can report every bad demo and keep going (:meth:`DemoFile.iter_results`).

The writer produces the same layout, atomically (``<path>.partial`` renamed on
success) and deterministically (same inputs give a byte-identical file).
"""


from vla4d_data.sources.libero_hdf5.format import ACTION_DIM, IMAGE_CONVENTIONS, Demo, DemoFormatError
from vla4d_data.sources.libero_hdf5.hashing import canonical_model_xml, content_hash, demo_content_hash
from vla4d_data.sources.libero_hdf5.reader import DemoFile, open_demo_file
from vla4d_data.sources.libero_hdf5.writer import DemoWriter

__all__ = [
    "ACTION_DIM",
    "IMAGE_CONVENTIONS",
    "Demo",
    "DemoFile",
    "DemoFormatError",
    "DemoWriter",
    "canonical_model_xml",
    "content_hash",
    "demo_content_hash",
    "open_demo_file",
]

"""Content hashes of LIBERO demos: identify data independently of HDF5's byte layout."""

import hashlib
import json
import os
import re
from typing import Any, Protocol

import numpy as np

from vla4d_data.sources.libero_hdf5.format import (
    _HASH_VERSION,
    Demo,
)
from vla4d_data.sources.libero_hdf5.reader import open_demo_file


class _Digest(Protocol):
    def update(self, data: bytes, /) -> None: ...


def _hash_field(digest: _Digest, name: str, payload: bytes) -> None:
    # Length-prefixed fields, so no two different sequences of fields hash alike.
    for part in (name.encode("utf-8"), payload):
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part)


def _hash_array(digest: _Digest, name: str, array: np.ndarray | None) -> None:
    if array is None:
        _hash_field(digest, name, b"<none>")
        return
    # Little-endian, C-ordered bytes plus dtype and shape: equal arrays hash equal
    # whatever their memory layout, and a reshape does not collide.
    array = np.asarray(array)
    canonical = np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("<"))
    _hash_field(digest, name + ".meta", f"{canonical.dtype.str}{canonical.shape}".encode())
    _hash_field(digest, name, canonical.tobytes())


_FILE_ATTR = re.compile(r'file="([^"]*)"')
_ROBOSUITE_ASSETS = "/robosuite/models/assets/"


def canonical_model_xml(model_xml: str) -> str:
    """The MJCF with its asset paths made machine-independent, for hashing.

    A recorded ``model_file`` holds absolute mesh/texture paths of the machine that recorded it (official
    LIBERO files: the authors' robosuite and ``libero/libero/assets`` folders; ours: this install's
    site-packages). Each ``file="..."`` becomes the part below robosuite's ``models/assets`` folder
    (``robosuite/models/assets/...``) or below the last ``assets`` folder (LIBERO's tree: ``assets/...``),
    so the same demo hashes the same wherever it was recorded or installed. Nothing else changes.
    """

    def fix(m: re.Match) -> str:
        path = m.group(1)
        i = path.rfind(_ROBOSUITE_ASSETS)
        if i >= 0:
            return f'file="robosuite/models/assets/{path[i + len(_ROBOSUITE_ASSETS):]}"'
        i = path.rfind("/assets/")
        return f'file="assets/{path[i + len("/assets/"):]}"' if i >= 0 else m.group(0)

    return _FILE_ATTR.sub(fix, model_xml)


def _update_demo_hash(digest: _Digest, demo: Demo) -> None:
    _hash_array(digest, "actions", demo.actions)
    _hash_array(digest, "states", demo.states)
    _hash_array(digest, "init_state", demo.init_state)
    _hash_array(digest, "rewards", demo.rewards)
    _hash_array(digest, "dones", demo.dones)
    _hash_array(digest, "robot_states", demo.robot_states)
    _hash_field(digest, "model_xml", canonical_model_xml(demo.model_xml).encode("utf-8"))
    for name in sorted(demo.obs):
        _hash_array(digest, f"obs/{name}", demo.obs[name])
    if demo.expert_actions is not None:  # only when recorded: LIBERO-format demos keep their hashes
        _hash_array(digest, "expert_actions", demo.expert_actions)


def demo_content_hash(demo: Demo) -> str:
    """SHA-256 over a demo's arrays (bytes, dtype, shape) and model XML (asset paths canonical, see
    :func:`canonical_model_xml`: the hash does not depend on where the file was made or is read).

    The key is not included, so a demo renumbered into another file hashes the
    same. Observations count only if they were loaded into ``demo.obs``.

    Returns:
        Hex digest.
    """
    digest = hashlib.sha256(_HASH_VERSION.encode())
    _update_demo_hash(digest, demo)
    return digest.hexdigest()


def content_hash(
    path: str | os.PathLike[str], *, include_obs: bool = True, expected_state_dim: int | None = None
) -> str:
    """SHA-256 over a demo file's content, independent of its HDF5 byte layout.

    Covers the file-level metadata (problem_info, env_args, env_info, env_name,
    BDDL name and text, image convention) and every demo's key and
    :func:`demo_content_hash`, in natural order. Attributes outside LIBERO's
    schema are not covered. Demos are read one at a time.

    Args:
        path: The demo file.
        include_obs: Also hash observations (reads the image stacks).
        expected_state_dim: As in :func:`open_demo_file`.

    Returns:
        Hex digest.

    Raises:
        DemoFormatError: The file or any demo is malformed.
    """
    digest = hashlib.sha256(_HASH_VERSION.encode())
    with open_demo_file(path, expected_state_dim) as demo_file:
        header: dict[str, Any] = {
            "problem_info": demo_file.problem_info,
            "env_args": demo_file.env_args,
            "env_info": demo_file.env_info,
            "env_name": demo_file.env_name,
            "bddl_file_name": demo_file.bddl_file_name,
            "bddl_content": demo_file.bddl_content,
            "image_convention": demo_file.image_convention,
        }
        _hash_field(digest, "header", json.dumps(header, sort_keys=True).encode("utf-8"))
        for demo in demo_file.iter_demos(load_obs=include_obs):
            _hash_field(digest, "demo", demo.key.encode("utf-8"))
            _update_demo_hash(digest, demo)
    return digest.hexdigest()

"""Writes LIBERO demo files, atomically and deterministically (layout:
:mod:`vla4d_data.sources.libero_hdf5`)."""

import json
import os
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

import h5py
import numpy as np

from vla4d_data.sources.libero_hdf5.format import (
    _LIBVER,
    IMAGE_CONVENTIONS,
    REQUIRED_PROBLEM_INFO_KEYS,
    _check_actions,
    _check_dones,
    _check_expert_actions,
    _check_init_state,
    _check_model_xml,
    _check_obs,
    _check_rewards,
    _check_robot_states,
    _check_states,
    _Where,
)


def _default_last_step_flag(num_steps: int) -> np.ndarray:
    # LIBERO marks only the final step of a (successful) demo: dones[-1] = rewards[-1] = 1.
    flags = np.zeros(num_steps, dtype=np.uint8)
    flags[-1] = 1
    return flags


def _json(value: Mapping[str, Any]) -> str:
    # Sorted keys: equal dicts built in a different order still give identical bytes.
    return json.dumps(value, sort_keys=True)


class DemoWriter:
    """Writes a LIBERO demo file, atomically and deterministically.

    Data goes to ``<path>.partial``; :meth:`close` writes ``num_demos`` and
    ``total`` and renames it to ``path``. On an exception inside the ``with``
    block (or :meth:`abort`) the partial file is deleted, so a file at ``path``
    is always complete. Equal inputs give byte-identical files: no timestamps,
    fixed file-format version, sorted JSON keys and observation order.

    Example::

        with DemoWriter(out, problem_info=pi, bddl_file_name=name, bddl_content=text,
                        env_args=args) as writer:
            writer.add_demo(actions, states, model_xml)
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        problem_info: Mapping[str, Any],
        bddl_file_name: str,
        bddl_content: str,
        env_args: Mapping[str, Any],
        env_info: Mapping[str, Any] | None = None,
        image_convention: str = "opengl",
        compression: Literal["gzip", "lzf"] | None = None,
        overwrite: bool = False,
    ) -> None:
        """Creates ``<path>.partial`` and writes the file-level attributes.

        Args:
            path: Final file path.
            problem_info: Must hold string fields problem_name, domain_name and
                language_instruction.
            bddl_file_name: Stored as ``bddl_file_name``.
            bddl_content: The BDDL text, stored as ``bddl_file_content``.
            env_args: robomimic-style env args; its ``env_name``, if any, is
                also stored as the ``env_name`` attribute, as LIBERO does.
            env_info: Stored as JSON ``env_info`` when given.
            image_convention: ``"opengl"`` or ``"opencv"``.
            compression: HDF5 filter for every dataset; None (LIBERO's choice)
                writes contiguous, uncompressed data.
            overwrite: Replace an existing file at ``path`` on close.

        Raises:
            FileExistsError: ``path`` exists and ``overwrite`` is False.
            ValueError: ``problem_info`` or ``image_convention`` is invalid.
        """
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + ".partial")
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (pass overwrite=True to replace it)")
        missing = [name for name in REQUIRED_PROBLEM_INFO_KEYS if not isinstance(problem_info.get(name), str)]
        if missing:
            raise ValueError(f"problem_info lacks string fields {missing}")
        if image_convention not in IMAGE_CONVENTIONS:
            raise ValueError(f"image_convention must be one of {IMAGE_CONVENTIONS}, got {image_convention!r}")
        self._compression = compression
        self._num_demos = 0
        self._total = 0
        # A stale .partial is what a killed earlier run leaves behind; replacing it is safe.
        self._h5: h5py.File | None = h5py.File(self.partial_path, "w", libver=_LIBVER, track_order=True)
        try:
            self._data = self._h5.create_group("data", track_order=True, track_times=False)
            self._write_file_attrs(
                problem_info, bddl_file_name, bddl_content, env_args, env_info, image_convention
            )
        except BaseException:
            self.abort()
            raise

    def _write_file_attrs(
        self,
        problem_info: Mapping[str, Any],
        bddl_file_name: str,
        bddl_content: str,
        env_args: Mapping[str, Any],
        env_info: Mapping[str, Any] | None,
        image_convention: str,
    ) -> None:
        attrs = self._data.attrs
        if isinstance(env_args.get("env_name"), str):
            attrs["env_name"] = env_args["env_name"]
        attrs["env_args"] = _json(env_args)
        if env_info is not None:
            attrs["env_info"] = _json(env_info)
        attrs["problem_info"] = _json(problem_info)
        attrs["macros_image_convention"] = image_convention
        attrs["bddl_file_name"] = bddl_file_name
        attrs["bddl_file_content"] = bddl_content

    @property
    def num_demos(self) -> int:
        """Demos added so far."""
        return self._num_demos

    def add_demo(
        self,
        actions: np.ndarray,
        states: np.ndarray,
        model_xml: str,
        init_state: np.ndarray | None = None,
        rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
        robot_states: np.ndarray | None = None,
        obs: Mapping[str, np.ndarray] | None = None,
        expert_actions: np.ndarray | None = None,
    ) -> str:
        """Validates and appends one demo as ``data/demo_<n>``.

        Arrays are stored with the dtypes given (LIBERO uses float64 for
        actions and states, uint8 for dones and rewards).

        Args:
            actions: (T, 7) float actions in [-1, 1].
            states: (T, D) flattened MuJoCo states.
            model_xml: MJCF XML, stored as the ``model_file`` attribute.
            init_state: (D,) reset state; defaults to ``states[0]`` as in LIBERO.
            rewards: (T,) rewards; defaults to LIBERO's 0 everywhere but 1 at the end.
            dones: (T,) 0/1 flags; defaults to 1 at the last step only.
            robot_states: Optional (T, k) proprioception.
            obs: Optional observation arrays with first dim T, written to ``obs/``.
            expert_actions: Optional (T, 7) labels where they differ from the executed ``actions`` (noise
                injection), written as ``expert_actions``; ``actions`` stay what was executed, so an
                open-loop replay still reproduces ``states``.

        Returns:
            The new demo's key, e.g. ``"demo_0"``.

        Raises:
            DemoFormatError: An input is malformed (nothing is written then).
            ValueError: The writer is closed.
        """
        if self._h5 is None:
            raise ValueError(f"{self.path}: writer is closed")
        key = f"demo_{self._num_demos}"
        arrays = self._validated(
            _Where(str(self.path), key),
            actions,
            states,
            model_xml,
            init_state,
            rewards,
            dones,
            robot_states,
            obs,
            expert_actions,
        )
        self._write_demo(key, arrays, model_xml)
        self._num_demos += 1
        self._total += arrays["actions"].shape[0]
        return key

    def _validated(
        self,
        where: _Where,
        actions: np.ndarray,
        states: np.ndarray,
        model_xml: str,
        init_state: np.ndarray | None,
        rewards: np.ndarray | None,
        dones: np.ndarray | None,
        robot_states: np.ndarray | None,
        obs: Mapping[str, np.ndarray] | None,
        expert_actions: np.ndarray | None = None,
    ) -> dict[str, Any]:
        # Validate everything before creating any HDF5 object, so a rejected
        # demo leaves no half-written group behind.
        actions = np.ascontiguousarray(actions)
        num_steps = _check_actions(where, actions)
        states = np.ascontiguousarray(states)
        _check_states(where, states, num_steps, None)
        init_state = np.ascontiguousarray(states[0] if init_state is None else init_state)
        _check_init_state(where, init_state, states.shape[1])
        rewards = _default_last_step_flag(num_steps) if rewards is None else np.ascontiguousarray(rewards)
        _check_rewards(where, rewards, num_steps)
        dones = _default_last_step_flag(num_steps) if dones is None else np.ascontiguousarray(dones)
        _check_dones(where, dones, num_steps)
        if robot_states is not None:
            robot_states = np.ascontiguousarray(robot_states)
            _check_robot_states(where, robot_states, num_steps)
        if expert_actions is not None:
            expert_actions = np.ascontiguousarray(expert_actions)
            _check_expert_actions(where, expert_actions, num_steps)
        _check_model_xml(where, model_xml)
        obs_arrays = None
        if obs is not None:
            obs_arrays = {name: np.ascontiguousarray(obs[name]) for name in sorted(obs)}
            for name, array in obs_arrays.items():
                _check_obs(where, name, array.shape, num_steps)
        return {
            "actions": actions,
            "states": states,
            "init_state": init_state,
            "rewards": rewards,
            "dones": dones,
            "robot_states": robot_states,
            "obs": obs_arrays,
            "expert_actions": expert_actions,
        }

    def _create_dataset(self, group: h5py.Group, name: str, array: np.ndarray) -> None:
        group.create_dataset(name, data=array, compression=self._compression, track_times=False)

    def _write_demo(self, key: str, arrays: dict[str, Any], model_xml: str) -> None:
        group = self._data.create_group(key, track_order=True, track_times=False)
        # Same object order as LIBERO's create_dataset.py: obs, then the per-step arrays.
        if arrays["obs"] is not None:
            obs_group = group.create_group("obs", track_order=True, track_times=False)
            for name, array in arrays["obs"].items():
                self._create_dataset(obs_group, name, array)
        self._create_dataset(group, "actions", arrays["actions"])
        if arrays["expert_actions"] is not None:
            self._create_dataset(group, "expert_actions", arrays["expert_actions"])
        self._create_dataset(group, "states", arrays["states"])
        if arrays["robot_states"] is not None:
            self._create_dataset(group, "robot_states", arrays["robot_states"])
        self._create_dataset(group, "rewards", arrays["rewards"])
        self._create_dataset(group, "dones", arrays["dones"])
        group.attrs["num_samples"] = np.int64(arrays["actions"].shape[0])
        group.attrs["model_file"] = model_xml
        group.attrs["init_state"] = arrays["init_state"]

    def close(self) -> None:
        """Writes ``num_demos``/``total``, then moves the file into place. Idempotent."""
        if self._h5 is None:
            return
        try:
            self._data.attrs["num_demos"] = np.int64(self._num_demos)
            self._data.attrs["total"] = np.int64(self._total)
            self._h5.close()
            self._h5 = None
            _fsync_file(self.partial_path)
        except BaseException:
            self.abort()
            raise
        try:
            # Atomic on POSIX: readers see either the old file or the complete new one.
            os.replace(self.partial_path, self.path)
        except BaseException:
            self.partial_path.unlink(missing_ok=True)
            raise

    def abort(self) -> None:
        """Discards everything written: closes and deletes the partial file."""
        if self._h5 is not None:
            try:
                self._h5.close()
            finally:
                self._h5 = None
        self.partial_path.unlink(missing_ok=True)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _fsync_file(path: Path) -> None:
    # Flush to disk before the rename, so a crash cannot leave a complete-looking
    # name pointing at data that never reached the disk.
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)

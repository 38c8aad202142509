"""Reads and validates LIBERO demo files, lazily, one demo at a time (layout:
:mod:`vla4d_data.sources.libero_hdf5`)."""

import json
import logging
import os
from collections.abc import Collection, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import h5py
import numpy as np

from vla4d_data.sources.libero_hdf5.format import (
    _DEMO_KEY,
    _H5_READ_ERRORS,
    IMAGE_CONVENTIONS,
    REQUIRED_DEMO_DATASETS,
    REQUIRED_FILE_ATTRS,
    REQUIRED_PROBLEM_INFO_KEYS,
    Demo,
    DemoFormatError,
    OnError,
    _check_actions,
    _check_dones,
    _check_expert_actions,
    _check_init_state,
    _check_model_xml,
    _check_num_samples,
    _check_obs,
    _check_rewards,
    _check_robot_states,
    _check_states,
    _Where,
)

logger = logging.getLogger(__name__)


def _natural_key(demo_key: str) -> tuple[int, str]:
    match = _DEMO_KEY.fullmatch(demo_key)
    assert match is not None  # callers filter with _DEMO_KEY first
    return int(match.group(1)), demo_key


def _as_str(value: object) -> object:
    """Decodes HDF5 byte strings; files written by older h5py store attrs as bytes."""
    if isinstance(value, (bytes, np.bytes_)):
        return bytes(value).decode("utf-8")
    if isinstance(value, np.str_):
        return str(value)
    return value


def _read_attr(where: _Where, node: h5py.HLObject, name: str) -> object:
    try:
        present = name in node.attrs
        value = node.attrs[name] if present else None
    except _H5_READ_ERRORS as exc:
        raise where.error(name, f"unreadable attribute ({exc})") from exc
    if not present:
        raise where.error(name, "missing required attribute")
    return _as_str(value)


def _read_str_attr(where: _Where, node: h5py.HLObject, name: str) -> str:
    value = _read_attr(where, node, name)
    if not isinstance(value, str):
        raise where.error(name, f"expected a string, got {type(value).__name__}")
    return value


def _read_json_attr(where: _Where, node: h5py.HLObject, name: str) -> dict[str, Any]:
    text = _read_str_attr(where, node, name)
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise where.error(name, f"not valid JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise where.error(name, f"expected a JSON object, got {type(value).__name__}")
    return value


def _read_int_attr(where: _Where, node: h5py.HLObject, name: str) -> int:
    value = _read_attr(where, node, name)
    if isinstance(value, np.ndarray) and value.shape in ((), (1,)):
        value = value.reshape(()).item()
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or int(value) < 0:
        raise where.error(name, f"expected a non-negative integer, got {value!r}")
    return int(value)


def _get_dataset(where: _Where, group: h5py.Group, name: str) -> h5py.Dataset:
    try:
        node = group.get(name)
    except _H5_READ_ERRORS as exc:
        raise where.error(name, f"unreadable ({exc})") from exc
    if node is None:
        raise where.error(name, "missing required dataset")
    if not isinstance(node, h5py.Dataset):
        raise where.error(name, f"expected a dataset, got {type(node).__name__}")
    return node


def _read_dataset(where: _Where, key: str, dataset: h5py.Dataset) -> np.ndarray:
    try:
        return np.asarray(dataset[()])
    except _H5_READ_ERRORS as exc:
        raise where.error(key, f"unreadable data ({exc})") from exc


class DemoFile:
    """A LIBERO demo file opened for lazy, validated reading.

    Opening validates the file-level schema only; demos are read one at a time
    by :meth:`load_demo`, :meth:`iter_demos` or :meth:`iter_results`. Use as a
    context manager, or call :meth:`close`.

    Attributes:
        path: The file's path.
        expected_state_dim: If set, every demo's state dim must equal it.
        problem_info: Parsed ``problem_info`` JSON (problem_name, domain_name,
            language_instruction).
        env_args: Parsed ``env_args`` JSON (robomimic style).
        env_info: Parsed ``env_info`` JSON, or None when the file has none
            (LIBERO's create_dataset.py does not write it).
        env_name: The ``env_name`` attribute, or None when absent.
        bddl_file_name: Path of the task's BDDL file when the data was made.
        bddl_content: The BDDL file's text.
        image_convention: ``"opengl"`` or ``"opencv"``.
        num_demos: The ``num_demos`` attribute (checked against the demo groups).
        total: The ``total`` attribute: sum of num_samples over demos.
        demo_keys: Demo group names in natural order (demo_2 before demo_10).
    """

    def __init__(self, path: str | os.PathLike[str], expected_state_dim: int | None = None) -> None:
        self.path = Path(path)
        self.expected_state_dim = expected_state_dim
        self._where = _Where(str(self.path))
        self._h5 = self._open(self.path)
        try:
            self._read_header()
        except BaseException:
            self._h5.close()
            raise

    def _open(self, path: Path) -> h5py.File:
        # A missing file or a permission problem is not a format problem: let those through.
        if not path.exists():
            raise FileNotFoundError(f"no such demo file: {path}")
        try:
            return h5py.File(path, "r")
        except PermissionError:
            raise
        except OSError as exc:
            raise self._where.error(None, f"cannot open as HDF5, truncated or corrupt? ({exc})") from exc

    def _read_header(self) -> None:
        where = self._where
        try:
            data = self._h5.get("data")
        except _H5_READ_ERRORS as exc:
            raise where.error("data", f"unreadable group ({exc})") from exc
        if not isinstance(data, h5py.Group):
            raise where.error("data", "missing top-level 'data' group")
        self._data = data
        for name in REQUIRED_FILE_ATTRS:
            _read_attr(where, data, name)  # report the first missing one by name
        self.env_args = _read_json_attr(where, data, "env_args")
        self.problem_info = _read_json_attr(where, data, "problem_info")
        for name in REQUIRED_PROBLEM_INFO_KEYS:
            if not isinstance(self.problem_info.get(name), str):
                raise where.error("problem_info", f"missing string field {name!r}")
        self.env_info = _read_json_attr(where, data, "env_info") if "env_info" in data.attrs else None
        self.env_name = _read_str_attr(where, data, "env_name") if "env_name" in data.attrs else None
        self.bddl_file_name = _read_str_attr(where, data, "bddl_file_name")
        self.bddl_content = _read_str_attr(where, data, "bddl_file_content")
        self.image_convention = _read_str_attr(where, data, "macros_image_convention")
        if self.image_convention not in IMAGE_CONVENTIONS:
            raise where.error("macros_image_convention", f"expected one of {IMAGE_CONVENTIONS}")
        self.num_demos = _read_int_attr(where, data, "num_demos")
        self.total = _read_int_attr(where, data, "total")
        self.demo_keys = self._list_demo_keys(data)
        if self.num_demos != len(self.demo_keys):
            # A count mismatch means demos were lost or the file was assembled by hand.
            raise where.error(
                "num_demos", f"is {self.num_demos} but the file has {len(self.demo_keys)} demos"
            )

    def _list_demo_keys(self, data: h5py.Group) -> list[str]:
        try:
            names = list(data.keys())
        except _H5_READ_ERRORS as exc:
            raise self._where.error("data", f"cannot list demos ({exc})") from exc
        # Other children are tolerated (robomimic tools add extras) but are not demos.
        return sorted((name for name in names if _DEMO_KEY.fullmatch(name)), key=_natural_key)

    @property
    def language_instruction(self) -> str:
        """The task's natural-language instruction from ``problem_info``."""
        return self.problem_info["language_instruction"]

    @property
    def closed(self) -> bool:
        """True once :meth:`close` was called."""
        return not self._h5.id.valid

    def __len__(self) -> int:
        return len(self.demo_keys)

    def __contains__(self, key: object) -> bool:
        return key in self.demo_keys

    def __getitem__(self, key: str) -> Demo:
        """Loads one demo without observations; see :meth:`load_demo`."""
        return self.load_demo(key)

    def __repr__(self) -> str:
        return f"DemoFile({str(self.path)!r}, demos={len(self)})"

    def obs_keys(self, key: str) -> list[str]:
        """Lists a demo's observation names without reading any observation data.

        Raises:
            KeyError: ``key`` is not a demo in this file.
            DemoFormatError: The demo's ``obs`` group is unreadable or not a group.
        """
        obs = self._obs_group(_Where(self._where.file, key), self._demo_group(key))
        return [] if obs is None else sorted(obs.keys())

    def load_demo(self, key: str, *, load_obs: bool | Collection[str] = False) -> Demo:
        """Reads and validates one demo; nothing else in the file is touched.

        Args:
            key: Demo group name, e.g. ``"demo_0"``.
            load_obs: False to skip observations (the default: image stacks are
                large), True for all of them, or a collection of names to load
                only those (each must exist).

        Returns:
            The validated demo.

        Raises:
            KeyError: ``key`` is not a demo in this file.
            DemoFormatError: The demo is malformed or its data is unreadable.
        """
        where = _Where(self._where.file, key)
        group = self._demo_group(key)
        try:
            return self._load(where, group, load_obs)
        except DemoFormatError:
            raise
        except _H5_READ_ERRORS as exc:
            # Damage in places the targeted reads do not wrap (e.g. a broken group header).
            raise where.error(None, f"unreadable demo group ({exc})") from exc

    def _demo_group(self, key: str) -> h5py.Group:
        if self.closed:
            raise ValueError(f"{self.path}: file is closed")
        if key not in self.demo_keys:
            raise KeyError(f"{self.path}: no demo {key!r}")
        where = _Where(self._where.file, key)
        try:
            group = self._data.get(key)
        except _H5_READ_ERRORS as exc:
            raise where.error(None, f"unreadable demo group ({exc})") from exc
        if not isinstance(group, h5py.Group):
            raise where.error(None, f"expected a group, got {type(group).__name__}")
        return group

    def _load(self, where: _Where, group: h5py.Group, load_obs: bool | Collection[str]) -> Demo:
        arrays = {name: _get_dataset(where, group, name) for name in REQUIRED_DEMO_DATASETS}
        actions = _read_dataset(where, "actions", arrays["actions"])
        num_steps = _check_actions(where, actions)
        states = _read_dataset(where, "states", arrays["states"])
        _check_states(where, states, num_steps, self.expected_state_dim)
        rewards = _read_dataset(where, "rewards", arrays["rewards"])
        _check_rewards(where, rewards, num_steps)
        dones = _read_dataset(where, "dones", arrays["dones"])
        _check_dones(where, dones, num_steps)
        robot_states = None
        if "robot_states" in group:
            robot_states = _read_dataset(where, "robot_states", _get_dataset(where, group, "robot_states"))
            _check_robot_states(where, robot_states, num_steps)
        expert_actions = None
        if "expert_actions" in group:
            dataset = _get_dataset(where, group, "expert_actions")
            expert_actions = _read_dataset(where, "expert_actions", dataset)
            _check_expert_actions(where, expert_actions, num_steps)
        model_xml = _check_model_xml(where, _read_attr(where, group, "model_file"))
        init_state = np.asarray(_read_attr(where, group, "init_state"))
        _check_init_state(where, init_state, states.shape[1])
        num_samples = _check_num_samples(where, _read_attr(where, group, "num_samples"), num_steps)
        obs = self._load_obs(where, group, load_obs, num_steps)
        return Demo(
            key=where.demo or "",
            actions=actions,
            states=states,
            model_xml=model_xml,
            init_state=init_state,
            num_samples=num_samples,
            rewards=rewards,
            dones=dones,
            robot_states=robot_states,
            obs=obs,
            expert_actions=expert_actions,
        )

    def _obs_group(self, where: _Where, group: h5py.Group) -> h5py.Group | None:
        try:
            obs = group.get("obs")
        except _H5_READ_ERRORS as exc:
            raise where.error("obs", f"unreadable group ({exc})") from exc
        if obs is not None and not isinstance(obs, h5py.Group):
            raise where.error("obs", f"expected a group, got {type(obs).__name__}")
        return obs

    def _load_obs(
        self, where: _Where, group: h5py.Group, load_obs: bool | Collection[str], num_steps: int
    ) -> dict[str, np.ndarray]:
        if load_obs is False:
            return {}
        if isinstance(load_obs, str):
            # A bare name is a Collection[str] of its characters; treat it as one name.
            load_obs = [load_obs]
        obs_group = self._obs_group(where, group)
        available = [] if obs_group is None else sorted(obs_group.keys())
        wanted = available if load_obs is True else sorted(load_obs)
        result: dict[str, np.ndarray] = {}
        for name in wanted:
            if obs_group is None or name not in available:
                raise where.error(f"obs/{name}", "requested observation is missing")
            dataset = _get_dataset(where, obs_group, name)
            _check_obs(where, name, dataset.shape, num_steps)
            result[name] = _read_dataset(where, f"obs/{name}", dataset)
        return result

    def iter_results(
        self, *, load_obs: bool | Collection[str] = False
    ) -> Iterator[tuple[str, Demo | DemoFormatError]]:
        """Yields ``(key, demo_or_error)`` for every demo, in natural order.

        A bad demo yields its :class:`DemoFormatError` instead of raising, so
        one pass reports every problem and still delivers every good demo.
        Only one demo is held in memory at a time.

        Args:
            load_obs: As in :meth:`load_demo`.
        """
        for key in self.demo_keys:
            try:
                yield key, self.load_demo(key, load_obs=load_obs)
            except DemoFormatError as exc:
                yield key, exc

    def iter_demos(
        self, *, load_obs: bool | Collection[str] = False, on_error: OnError = "raise"
    ) -> Iterator[Demo]:
        """Yields each demo in natural order, one at a time.

        Args:
            load_obs: As in :meth:`load_demo`.
            on_error: ``"raise"`` stops at the first bad demo; ``"skip"`` logs a
                warning and continues. Use :meth:`iter_results` to collect errors.

        Raises:
            DemoFormatError: A demo is bad and ``on_error`` is ``"raise"``.
        """
        if on_error not in ("raise", "skip"):
            raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
        for _, result in self.iter_results(load_obs=load_obs):
            if isinstance(result, Demo):
                yield result
            elif on_error == "raise":
                raise result
            else:
                logger.warning("skipping bad demo: %s", result)

    def find_errors(self, *, load_obs: bool | Collection[str] = False) -> list[DemoFormatError]:
        """Reads every demo (one at a time) and returns the errors found, if any."""
        return [
            result
            for _, result in self.iter_results(load_obs=load_obs)
            if isinstance(result, DemoFormatError)
        ]

    def close(self) -> None:
        """Closes the underlying HDF5 file. Idempotent."""
        self._h5.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def open_demo_file(path: str | os.PathLike[str], expected_state_dim: int | None = None) -> DemoFile:
    """Opens a LIBERO demo file and validates its file-level schema.

    Args:
        path: Path to ``<task_name>_demo.hdf5``.
        expected_state_dim: If given, every demo's flattened state must have
            this length (checked when the demo is loaded).

    Returns:
        An open :class:`DemoFile`; use it as a context manager.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        DemoFormatError: The file is not readable HDF5 (``key`` is None), or
            the ``data`` group or a required attribute is missing or invalid.
    """
    return DemoFile(path, expected_state_dim)

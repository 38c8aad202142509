"""Reader and writer for LIBERO's official demonstration HDF5 files.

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

import hashlib
import json
import logging
import os
import re
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Any, Literal, Protocol, Self

import h5py
import numpy as np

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

logger = logging.getLogger(__name__)

ACTION_DIM = 7
"""LIBERO's OSC_POSE action: 6-D end-effector delta plus one gripper command."""

ACTION_TOLERANCE = 1e-6
"""Slack on the [-1, 1] action bound, so float round-off is not reported as an error."""

IMAGE_CONVENTIONS = ("opengl", "opencv")
"""Values of robosuite's ``macros.IMAGE_CONVENTION`` (opengl images are upside down)."""

REQUIRED_FILE_ATTRS = (
    "env_args",
    "problem_info",
    "bddl_file_name",
    "bddl_file_content",
    "macros_image_convention",
    "num_demos",
    "total",
)
REQUIRED_PROBLEM_INFO_KEYS = ("problem_name", "domain_name", "language_instruction")
REQUIRED_DEMO_DATASETS = ("actions", "states", "rewards", "dones")

_DEMO_KEY = re.compile(r"demo_(\d+)")

# h5py surfaces HDF5 failures (bad chunks, filter errors, damaged object headers)
# as any of these; each is turned into a DemoFormatError naming what was being read.
_H5_READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)

# v1.10 file format for both bounds: readable by any HDF5 >= 1.10, and the on-disk
# encoding does not drift when a newer HDF5 changes its defaults (byte determinism).
_LIBVER = ("v110", "v110")

_HASH_VERSION = "vla4d.libero_hdf5.v2"  # v2: model XML asset paths made machine-independent

OnError = Literal["raise", "skip"]


class DemoFormatError(ValueError):
    """A LIBERO demo file, or one demo in it, does not match the expected format.

    Attributes:
        file: Path of the offending file, as a string.
        demo: Demo group name (``"demo_3"``), or None for file-level problems.
        key: Dataset or attribute name (``"actions"``, ``"obs/agentview_rgb"``,
            ``"env_args"``), or None when the problem is not tied to one key
            (e.g. the file cannot be opened at all).
        reason: What is wrong, without the location prefix.
    """

    def __init__(self, file: str | os.PathLike[str], demo: str | None, key: str | None, reason: str) -> None:
        self.file = os.fspath(file)
        self.demo = demo
        self.key = key
        self.reason = reason
        super().__init__(f"{self.file}: {demo or '<file>'}: {_describe_key(key)}: {reason}")

    def __reduce__(self) -> tuple[type, tuple[str, str | None, str | None, str]]:
        # The default reduce would call __init__ with only the message; keep the
        # error picklable so it can cross process-pool boundaries.
        return (type(self), (self.file, self.demo, self.key, self.reason))


def _describe_key(key: str | None) -> str:
    return "<no key>" if key is None else f"key {key!r}"


@dataclass(frozen=True)
class _Where:
    """Location used to build errors: which file and which demo is being checked."""

    file: str
    demo: str | None = None

    def error(self, key: str | None, reason: str) -> DemoFormatError:
        return DemoFormatError(self.file, self.demo, key, reason)


@dataclass(frozen=True, eq=False)
class Demo:
    """One validated demonstration, fully in memory.

    Arrays are read-only views so the frozen dataclass is frozen all the way
    down. ``eq=False`` because element-wise numpy comparison has no single
    truth value; compare with :func:`demo_content_hash` instead.

    Attributes:
        key: Group name in the file, e.g. ``"demo_0"``.
        actions: (T, 7) float actions in [-1, 1].
        states: (T, D) flattened MuJoCo states.
        model_xml: MJCF XML the demo was recorded with.
        init_state: (D,) state to reset the simulator to (LIBERO uses states[0]).
        num_samples: T.
        rewards: (T,) rewards.
        dones: (T,) 0/1 done flags.
        robot_states: (T, k) proprioceptive vector (k = 9 in LIBERO), or None.
        obs: Observation arrays by name; empty unless requested at load time.
    """

    key: str
    actions: np.ndarray
    states: np.ndarray
    model_xml: str
    init_state: np.ndarray
    num_samples: int
    rewards: np.ndarray
    dones: np.ndarray
    robot_states: np.ndarray | None = None
    obs: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("actions", "states", "init_state", "rewards", "dones", "robot_states"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _read_only(value))
        frozen_obs = {name: _read_only(array) for name, array in self.obs.items()}
        object.__setattr__(self, "obs", MappingProxyType(frozen_obs))

    @property
    def state_dim(self) -> int:
        """D, the length of one flattened MuJoCo state."""
        return int(self.states.shape[1])


def _read_only(array: np.ndarray) -> np.ndarray:
    view = np.asarray(array).view()
    view.flags.writeable = False
    return view


# ---------------------------------------------------------------------------
# Validation shared by the reader and the writer, so the writer can never
# produce a file the reader rejects.
# ---------------------------------------------------------------------------


def _check_float(where: _Where, key: str, array: np.ndarray) -> None:
    if not np.issubdtype(array.dtype, np.floating):
        raise where.error(key, f"expected a floating-point array, got dtype {array.dtype}")


def _check_finite(where: _Where, key: str, array: np.ndarray) -> None:
    bad = ~np.isfinite(array)
    if bad.any():
        index = tuple(np.argwhere(bad)[0])
        kind = "NaN" if np.isnan(array[index]) else "inf"
        raise where.error(key, f"contains {kind} at row {index[0]}")


def _check_rows(where: _Where, key: str, array: np.ndarray, ndim: int, num_steps: int) -> None:
    if array.ndim != ndim:
        raise where.error(key, f"expected {ndim}-D array, got shape {array.shape}")
    if array.shape[0] != num_steps:
        raise where.error(key, f"has {array.shape[0]} rows, expected {num_steps} (one per action)")


def _check_actions(where: _Where, actions: np.ndarray) -> int:
    """Validates the (T, 7) action array and returns T."""
    if actions.ndim != 2 or actions.shape[1] != ACTION_DIM:
        raise where.error("actions", f"expected shape (T, {ACTION_DIM}), got {actions.shape}")
    if actions.shape[0] == 0:
        raise where.error("actions", "demo has no steps")
    _check_float(where, "actions", actions)
    _check_finite(where, "actions", actions)
    outside = np.abs(actions) > 1.0 + ACTION_TOLERANCE
    if outside.any():
        row, col = np.argwhere(outside)[0]
        raise where.error(
            "actions", f"value {actions[row, col]!r} at row {row}, column {col} is outside [-1, 1]"
        )
    return int(actions.shape[0])


def _check_states(where: _Where, states: np.ndarray, num_steps: int, expected_state_dim: int | None) -> None:
    _check_rows(where, "states", states, 2, num_steps)
    if expected_state_dim is not None and states.shape[1] != expected_state_dim:
        raise where.error("states", f"state dim {states.shape[1]} != expected {expected_state_dim}")
    _check_float(where, "states", states)
    _check_finite(where, "states", states)


def _check_init_state(where: _Where, init_state: np.ndarray, state_dim: int) -> None:
    if init_state.shape != (state_dim,):
        raise where.error("init_state", f"expected shape ({state_dim},), got {init_state.shape}")
    _check_float(where, "init_state", init_state)
    _check_finite(where, "init_state", init_state)


def _check_rewards(where: _Where, rewards: np.ndarray, num_steps: int) -> None:
    _check_rows(where, "rewards", rewards, 1, num_steps)
    if not (np.issubdtype(rewards.dtype, np.number) or rewards.dtype == np.bool_):
        raise where.error("rewards", f"expected a numeric array, got dtype {rewards.dtype}")
    _check_finite(where, "rewards", rewards.astype(np.float64))


def _check_dones(where: _Where, dones: np.ndarray, num_steps: int) -> None:
    _check_rows(where, "dones", dones, 1, num_steps)
    if not (np.issubdtype(dones.dtype, np.integer) or dones.dtype == np.bool_):
        raise where.error("dones", f"expected an integer or bool array, got dtype {dones.dtype}")
    if not np.isin(dones, (0, 1)).all():
        raise where.error("dones", "values must be 0 or 1")


def _check_robot_states(where: _Where, robot_states: np.ndarray, num_steps: int) -> None:
    _check_rows(where, "robot_states", robot_states, 2, num_steps)
    _check_float(where, "robot_states", robot_states)
    _check_finite(where, "robot_states", robot_states)


def _check_model_xml(where: _Where, model_xml: object) -> str:
    if not isinstance(model_xml, str) or not model_xml.strip():
        raise where.error("model_file", "must be a non-empty XML string")
    return model_xml


def _check_num_samples(where: _Where, num_samples: object, num_steps: int) -> int:
    if not isinstance(num_samples, (int, np.integer)) or isinstance(num_samples, bool):
        raise where.error("num_samples", f"expected an integer, got {num_samples!r}")
    if int(num_samples) != num_steps:
        raise where.error("num_samples", f"is {int(num_samples)} but actions has {num_steps} rows")
    return int(num_samples)


def _check_obs(where: _Where, name: str, shape: tuple[int, ...], num_steps: int) -> None:
    # Checked from dataset metadata before reading, so a mismatched image stack
    # is rejected without pulling it into memory.
    if len(shape) == 0 or shape[0] != num_steps:
        raise where.error(f"obs/{name}", f"first dim of shape {shape} should be {num_steps}")


# ---------------------------------------------------------------------------
# Reader
# ---------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------
# Writer
# ---------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------
# Content hashes: identify data independently of HDF5's byte layout.
# ---------------------------------------------------------------------------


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

"""The demo file format's constants, its error type, :class:`Demo`, and the validation shared by the reader
and the writer (so the writer can never produce a file the reader rejects)."""

import logging
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np

from vla4d_data.schema import ACTION_DIM  # LIBERO's OSC_POSE action: 6-D eef delta + gripper

logger = logging.getLogger(__name__)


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
        values: True when the array is well-formed but holds values a recording should not (NaN, inf, an
            action outside [-1, 1]): a demo to clean away. False for a broken file (wrong shape or dtype,
            unreadable bytes, absurd magnitudes): an error.
    """

    def __init__(
        self,
        file: str | os.PathLike[str],
        demo: str | None,
        key: str | None,
        reason: str,
        values: bool = False,
    ) -> None:
        self.file = os.fspath(file)
        self.demo = demo
        self.key = key
        self.reason = reason
        self.values = values
        super().__init__(f"{self.file}: {demo or '<file>'}: {_describe_key(key)}: {reason}")

    def __reduce__(self) -> tuple[type, tuple[str, str | None, str | None, str, bool]]:
        # The default reduce would call __init__ with only the message; keep the
        # error picklable so it can cross process-pool boundaries.
        return (type(self), (self.file, self.demo, self.key, self.reason, self.values))


def _describe_key(key: str | None) -> str:
    return "<no key>" if key is None else f"key {key!r}"


@dataclass(frozen=True)
class _Where:
    """Location used to build errors: which file and which demo is being checked."""

    file: str
    demo: str | None = None

    def error(self, key: str | None, reason: str, values: bool = False) -> DemoFormatError:
        return DemoFormatError(self.file, self.demo, key, reason, values)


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
        expert_actions: (T, 7) the expert's own commands where they differ from the executed ``actions``
            (vla4d's noise-injected demos, ``vla4d demos generate --action-noise``: the labels a policy
            learns), or None (LIBERO's files: the executed actions are the labels).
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
    expert_actions: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("actions", "states", "init_state", "rewards", "dones", "robot_states", "expert_actions"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _read_only(value))
        frozen_obs = {name: _read_only(array) for name, array in self.obs.items()}
        object.__setattr__(self, "obs", MappingProxyType(frozen_obs))

    @property
    def labels(self) -> np.ndarray:
        """(T, 7) the actions a policy should learn: ``expert_actions`` when recorded, else ``actions``."""
        return self.actions if self.expert_actions is None else self.expert_actions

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
        raise where.error(key, f"contains {kind} at row {index[0]}", values=True)


def _check_rows(where: _Where, key: str, array: np.ndarray, ndim: int, num_steps: int) -> None:
    if array.ndim != ndim:
        raise where.error(key, f"expected {ndim}-D array, got shape {array.shape}")
    if array.shape[0] != num_steps:
        raise where.error(key, f"has {array.shape[0]} rows, expected {num_steps} (one per action)")


def _check_actions(where: _Where, actions: np.ndarray, key: str = "actions") -> int:
    """Validates a (T, 7) action array (``actions`` or ``expert_actions``) and returns T."""
    if actions.ndim != 2 or actions.shape[1] != ACTION_DIM:
        raise where.error(key, f"expected shape (T, {ACTION_DIM}), got {actions.shape}")
    if actions.shape[0] == 0:
        raise where.error(key, "demo has no steps")
    _check_float(where, key, actions)
    _check_finite(where, key, actions)
    outside = np.abs(actions) > 1.0 + ACTION_TOLERANCE
    if outside.any():
        row, col = np.argwhere(outside)[0]
        reason = f"value {actions[row, col]!r} at row {row}, column {col} is outside [-1, 1]"
        raise where.error(key, reason, values=True)
    return int(actions.shape[0])


def _check_expert_actions(where: _Where, expert_actions: np.ndarray, num_steps: int) -> None:
    _check_actions(where, expert_actions, "expert_actions")
    _check_rows(where, "expert_actions", expert_actions, 2, num_steps)


def _check_states(where: _Where, states: np.ndarray, num_steps: int, expected_state_dim: int | None) -> None:
    _check_rows(where, "states", states, 2, num_steps)
    if expected_state_dim is not None and states.shape[1] != expected_state_dim:
        raise where.error("states", f"state dim {states.shape[1]} != expected {expected_state_dim}")
    _check_float(where, "states", states)
    _check_finite(where, "states", states)
    _check_sane(where, "states", states)


# A flattened MuJoCo state holds the time (s), positions (m, rad, unit quaternions) and velocities (m/s,
# rad/s): nothing a simulated tabletop scene reaches comes near this, and a value beyond it would put the
# robot or an object outside any scene (the hostile pass's 1e30 rendered a dataset with joint_pos = 1e30).
STATE_LIMIT = 1e4


def _check_sane(where: _Where, key: str, states: np.ndarray) -> None:
    absurd = np.abs(states) > STATE_LIMIT
    if absurd.any():
        row, col = np.argwhere(absurd)[0]
        raise where.error(key, f"value {states[row, col]:.3g} at row {row}, column {col} is outside any sane "
                               f"range of a simulator state (|x| <= {STATE_LIMIT:g})")


def _check_init_state(where: _Where, init_state: np.ndarray, state_dim: int) -> None:
    if init_state.shape != (state_dim,):
        raise where.error("init_state", f"expected shape ({state_dim},), got {init_state.shape}")
    _check_float(where, "init_state", init_state)
    _check_finite(where, "init_state", init_state)
    _check_sane(where, "init_state", init_state[None])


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



"""Input checks shared by the chunking methods.

Every public method validates its arrays here, so a bad episode fails with a message that names the
array, the row and the column instead of a numba typing error or a silently wrong partition.
"""

from __future__ import annotations

import math

import numpy as np

from vla4d_data.schema import ACTION_DIM  # dx dy dz droll dpitch dyaw gripper

# LIBERO records OSC_POSE delta actions: [dx, dy, dz, droll, dpitch, dyaw, gripper].
GRIPPER_COL = 6


def check_fps(fps: float) -> float:
    """Returns `fps` as a float after checking it is a finite positive sampling frequency in Hz."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)):
        raise TypeError(f"fps must be a number (Hz), got {type(fps).__name__}")
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a finite positive sampling frequency in Hz, got {fps}")
    return fps


def _first_nonfinite(x: np.ndarray) -> tuple[int, ...]:
    bad = np.argwhere(~np.isfinite(x))
    return tuple(int(i) for i in bad[0])


def check_array(x: object, name: str, *, cols: int | None, n_rows: int | None = None) -> np.ndarray:
    """Validates a (T, cols) float array and returns it as C-contiguous float64.

    Args:
        x: Array-like to check.
        name: Name used in error messages (e.g. "eef_pos").
        cols: Required number of columns, or None to accept any positive number.
        n_rows: Required number of rows (the episode length T), or None.

    Returns:
        (T, cols) float64 C-contiguous copy or view of `x`.

    Raises:
        ValueError: Wrong dimensionality, column count, length, empty, or non-finite entries.
    """
    if x is None:
        raise ValueError(f"{name} is required but was None")
    arr = np.asarray(x)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name} must be a numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2:
        want = f"(T, {cols})" if cols is not None else "(T, D)"
        raise ValueError(f"{name} must be 2-D with shape {want}, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty (0 rows): an episode needs at least one step")
    if cols is not None and arr.shape[1] != cols:
        raise ValueError(f"{name} must have {cols} columns, got shape {arr.shape}")
    if cols is None and arr.shape[1] == 0:
        raise ValueError(f"{name} must have at least one column, got shape {arr.shape}")
    if n_rows is not None and arr.shape[0] != n_rows:
        raise ValueError(
            f"{name} has {arr.shape[0]} rows but actions have {n_rows}: pass per-frame arrays of one episode"
        )
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(arr).all():
        row, col = _first_nonfinite(arr)
        raise ValueError(f"{name} has a non-finite value ({arr[row, col]}) at row {row}, column {col}")
    return arr


def check_actions(actions: object) -> np.ndarray:
    """Validates LIBERO actions: (T, 7), finite, non-empty. Returns (T, 7) float64."""
    return check_array(actions, "actions", cols=ACTION_DIM)


def gripper_closed(actions: np.ndarray) -> np.ndarray:
    """Per-step gripper command as a bool: True = close (+1), False = open (-1).

    The sign is what matters: LIBERO records exactly +-1, but a resampled or filtered stream may hold
    intermediate values, and 0 is read as "open" so that a zero-padded step never flips the gripper.

    Args:
        actions: (T, 7) actions.

    Returns:
        (T,) bool.
    """
    return actions[:, GRIPPER_COL] > 0


def gripper_change_indices(actions: np.ndarray) -> np.ndarray:
    """Indices t >= 1 whose gripper command differs from step t-1; every method starts a chunk there.

    Returns:
        (K,) int64, sorted.
    """
    g = gripper_closed(actions)
    return (np.flatnonzero(g[1:] != g[:-1]) + 1).astype(np.int64)

"""Chunk partitions and what is derived from them: per-frame labels and per-chunk actions.

A partition of an episode of T steps is a sorted int64 array `starts` with starts[0] == 0 and every
entry < T; chunk i covers steps [starts[i], starts[i+1]) and the last chunk ends at T. A chunk of n
steps at `fps` Hz lasts n / fps seconds: that is the temporal label dt of VLA-4D.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.chunking.inputs import GRIPPER_COL, check_actions, check_fps, gripper_closed


def validate_partition(starts: object, T: int) -> np.ndarray:
    """Checks that `starts` partitions an episode of T steps into chunks.

    Args:
        starts: Chunk start indices, (n_chunks,) integers.
        T: Episode length in steps.

    Returns:
        (n_chunks,) int64 copy of `starts`.

    Raises:
        ValueError: Naming the first problem (dtype, shape, first entry, order, range).
    """
    if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or T < 1:
        raise ValueError(f"T must be a positive integer episode length, got {T!r}")
    arr = np.asarray(starts)
    if arr.ndim != 1:
        raise ValueError(f"starts must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError("starts is empty: a partition has at least one chunk starting at 0")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"starts must hold integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if arr[0] != 0:
        raise ValueError(f"starts[0] must be 0 (the first chunk begins the episode), got {arr[0]}")
    steps = np.diff(arr)
    if (steps <= 0).any():
        i = int(np.flatnonzero(steps <= 0)[0])
        raise ValueError(
            f"starts must be strictly increasing: starts[{i}]={arr[i]} >= starts[{i + 1}]={arr[i + 1]}"
        )
    if arr[-1] >= T:
        raise ValueError(f"starts[-1]={arr[-1]} must be < T={T} (a chunk needs at least one step)")
    return arr


def chunk_lengths(starts: np.ndarray, T: int) -> np.ndarray:
    """Number of steps in each chunk, (n_chunks,) int64; sums to T."""
    starts = validate_partition(starts, T)
    return np.diff(np.append(starts, T))


@dataclass(frozen=True)
class ChunkLabels:
    """Per-frame chunk labels of one episode (every array has T entries).

    Attributes:
        chunk_index: (T,) int64, index of the chunk that frame t belongs to.
        chunk_start: (T,) bool, True on the first frame of each chunk.
        chunk_dt: (T,) float32, duration of frame t's chunk in seconds (length / fps).
        chunk_time_left: (T,) float32, seconds from frame t to the chunk's end, counting frame t's own
            step: (end - t) / fps, so it equals chunk_dt on a chunk's first frame and 1 / fps on its last.
    """

    chunk_index: np.ndarray
    chunk_start: np.ndarray
    chunk_dt: np.ndarray
    chunk_time_left: np.ndarray


def labels_from_starts(starts: object, T: int, fps: float) -> ChunkLabels:
    """Expands a partition into per-frame labels.

    Args:
        starts: (n_chunks,) chunk start indices (see `validate_partition`).
        T: Episode length in steps.
        fps: Sampling frequency in Hz.

    Returns:
        The per-frame `ChunkLabels`.
    """
    starts = validate_partition(starts, T)
    fps = check_fps(fps)
    lengths = np.diff(np.append(starts, T))  # (n_chunks,)
    chunk_index = np.repeat(np.arange(starts.size, dtype=np.int64), lengths)  # (T,)
    chunk_start = np.zeros(T, dtype=bool)
    chunk_start[starts] = True
    ends = (starts + lengths)[chunk_index]  # (T,) exclusive end of each frame's chunk
    # Divide in float64 and cast once, so labels equal length / fps to float32 rounding.
    chunk_dt = (lengths[chunk_index] / fps).astype(np.float32)
    chunk_time_left = ((ends - np.arange(T)) / fps).astype(np.float32)
    return ChunkLabels(chunk_index, chunk_start, chunk_dt, chunk_time_left)


def chunk_actions(actions: object, starts: object, fps: float) -> np.ndarray:
    """Per-chunk VLA-4D actions A = [dx(3), dtheta(3), grip(1), dt(1)].

    The spatial part is the mean of the recorded delta actions over the chunk: holding that constant
    command for the chunk's n steps sums to the same total as the recorded steps, so it approximately
    reproduces the chunk's motion (exactly, for a controller linear in the command).

    Args:
        actions: (T, 7) recorded actions.
        starts: (n_chunks,) chunk start indices.
        fps: Sampling frequency in Hz.

    Returns:
        (n_chunks, 8) float64: mean dx, mean dtheta, gripper command (+1 close / -1 open), dt seconds.

    Raises:
        ValueError: Invalid inputs, or a chunk whose gripper command changes inside it (every method in
            this package starts a chunk at each gripper change, so this means `starts` came from elsewhere).
    """
    a = check_actions(actions)
    T = a.shape[0]
    starts = validate_partition(starts, T)
    fps = check_fps(fps)
    lengths = np.diff(np.append(starts, T))  # (n_chunks,)
    g = gripper_closed(a)  # (T,)
    chunk_of = np.repeat(np.arange(starts.size), lengths)  # (T,)
    mixed = g != g[starts][chunk_of]
    if mixed.any():
        t = int(np.flatnonzero(mixed)[0])
        c = int(chunk_of[t])
        raise ValueError(
            f"chunk {c} (steps {starts[c]}..{starts[c] + lengths[c] - 1}) changes its gripper command at "
            f"step {t} (actions[:, {GRIPPER_COL}] sign): start a chunk at every gripper change"
        )
    out = np.empty((starts.size, 8), dtype=np.float64)
    out[:, :6] = np.add.reduceat(a[:, :6], starts, axis=0) / lengths[:, None]  # (n_chunks, 6)
    out[:, 6] = np.where(g[starts], 1.0, -1.0)
    out[:, 7] = lengths / fps
    return out

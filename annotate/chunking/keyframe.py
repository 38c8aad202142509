"""PerAct / C2F-ARM / RVT keyframe discovery (`_keypoint_discovery` in the ARM and PerAct code).

A frame is a keyframe when the gripper command changes, at the last frame, or when the arm stops: all
joint velocities within a threshold while the gripper is unchanged over the surrounding frames, with a
cooldown after each stop so a long pause yields one keyframe instead of one per still frame.

Differences from the reference loop. A gripper change at step t makes t - 1 the keyframe (the reference
marks t, the first frame with the new gripper state), so the change frame starts the next chunk and the
gripper is constant per chunk. The reference then pops a keyframe sitting right before the last frame;
with stops excluded at frame T - 2, such a keyframe can only be a gripper change here, which must stay,
so there is no pop. The reference tests stops at frames 0 and 1 by reading frames -2 and -1 (which wrap
to the episode's end); here a stop needs `gripper_before` frames of history instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from annotate.chunking.inputs import check_actions, check_array, gripper_closed


@dataclass(frozen=True)
class KeyframeConfig:
    """Settings of keyframe discovery (PerAct defaults)."""

    # A frame is "stopped" when every |joint velocity| <= this (rad/s); PerAct's stopping_delta is 0.1.
    vel_threshold: float = 0.1
    # Frames after a stop keyframe during which no new stop keyframe is taken (PerAct: 4). In frames, so
    # it lasts longer in seconds at a lower fps, as PerAct's does.
    cooldown: int = 4
    # The gripper command must equal the stop frame's over this many frames before it ...
    gripper_before: int = 2
    # ... and this many frames after it (PerAct checks frames i-2 .. i+1).
    gripper_after: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.vel_threshold) and self.vel_threshold >= 0.0):
            raise ValueError(
                "vel_threshold must be a non-negative joint speed in rad/s (e.g. 0.1), got "
                f"{self.vel_threshold}"
            )
        for name in ("cooldown", "gripper_before", "gripper_after"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} must be a non-negative number of frames, got {v!r}")


@njit(cache=True, nogil=True)
def _keyframe_scan(
    small_vel: np.ndarray,  # (T,) bool, all joint speeds within threshold
    grip: np.ndarray,  # (T,) bool, gripper command closed
    cooldown: int,
    before: int,
    after: int,
) -> np.ndarray:
    T = grip.shape[0]
    keys = np.empty(T, dtype=np.int64)
    n = 0
    buffer = 0
    for i in range(T):
        # Stop test: PerAct never takes a stop at the second-to-last frame (the last is a keyframe anyway).
        stopped = False
        if buffer <= 0 and small_vel[i] and i >= before and i + after < T and i != T - 2:
            stopped = True
            for j in range(i - before, i + after + 1):
                if grip[j] != grip[i]:
                    stopped = False
                    break
        buffer = cooldown if stopped else buffer - 1
        change_next = i + 1 < T and grip[i + 1] != grip[i]
        if change_next or i == T - 1 or (stopped and i != 0):
            keys[n] = i
            n += 1
    return keys[:n].copy()


def keyframes(actions: object, joint_vel: object, config: KeyframeConfig | None = None) -> np.ndarray:
    """Finds PerAct-style keyframes of one episode.

    Args:
        actions: (T, 7) actions; the gripper column's sign is the gripper state.
        joint_vel: (T, J) joint velocities in rad/s (J = 7 on the Panda).
        config: Settings; defaults to `KeyframeConfig()`.

    Returns:
        (n_keyframes,) int64 sorted frame indices, the last one T - 1.
    """
    cfg = KeyframeConfig() if config is None else config
    a = check_actions(actions)
    jv = check_array(joint_vel, "joint_vel", cols=None, n_rows=a.shape[0])
    small_vel = (np.abs(jv) <= cfg.vel_threshold).all(axis=1)  # (T,)
    return _keyframe_scan(
        small_vel, gripper_closed(a), int(cfg.cooldown), int(cfg.gripper_before), int(cfg.gripper_after)
    )


def keyframe_starts(actions: object, joint_vel: object, config: KeyframeConfig | None = None) -> np.ndarray:
    """Chunks an episode at keyframes: chunks start at 0 and right after each keyframe.

    Args:
        actions: (T, 7) actions.
        joint_vel: (T, J) joint velocities in rad/s.
        config: Settings; defaults to `KeyframeConfig()`.

    Returns:
        (n_chunks,) int64 chunk start indices.
    """
    keys = keyframes(actions, joint_vel, config)
    T = int(keys[-1]) + 1
    nxt = keys + 1
    return np.concatenate(([0], nxt[nxt < T])).astype(np.int64)

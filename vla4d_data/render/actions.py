"""Pure functions choosing which control steps become frames and which action each frame carries.

No simulator and no I/O: numpy arrays in, numpy arrays out (unit-tested on literal arrays).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vla4d_data.render.config import NOOP_THRESHOLD

SPATIAL = slice(0, 6)  # OSC_POSE delta: dx dy dz (position) and droll dpitch dyaw (axis-angle)
GRIPPER = 6  # -1 open, +1 close


def noop_mask(actions: np.ndarray, threshold: float = NOOP_THRESHOLD) -> np.ndarray:
    """OpenVLA's no-op rule (their regenerated LIBERO data), as a (T,) bool mask of steps to drop.

    Step t is a no-op if ``||a_t[:6]|| < threshold`` and its gripper command equals that of the previous
    *kept* step; before any step is kept, the spatial test alone decides (OpenVLA's ``prev_action=None``).
    A motionless step that changes the gripper command is kept: it is what closes or opens the hand.
    """
    actions = np.asarray(actions)  # (T, 7)
    small = np.linalg.norm(actions[:, SPATIAL], axis=1) < threshold  # (T,)
    drop = np.zeros(len(actions), dtype=bool)
    last_gripper: float | None = None
    for t in range(len(actions)):
        if small[t] and (last_gripper is None or actions[t, GRIPPER] == last_gripper):
            drop[t] = True
        else:
            last_gripper = float(actions[t, GRIPPER])
    return drop


@dataclass(frozen=True)
class FramePlan:
    """Which source steps become frames and which steps each frame's action spans.

    Attributes:
        steps: (F,) source step index of each frame (its state is rendered).
        windows: F arrays of the kept source steps whose actions are composed into frame j's action: the
            frame's own step and the kept steps up to (not including) the next frame's step.
        num_noops: steps removed by the no-op rule.
    """

    steps: np.ndarray
    windows: tuple[np.ndarray, ...]
    num_noops: int


def plan_frames(actions: np.ndarray, stride: int, drop_noops: bool) -> FramePlan:
    """Keeps the non-no-op steps, then every ``stride``-th of those (stride = 20 Hz / fps).

    No-ops are removed first, at the control rate, so a subsampled frame never lands on a step whose
    action is a no-op; the no-ops removed from inside a window only carry zero motion and the gripper
    command already in force, so composing without them describes the same motion.
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    drop = noop_mask(actions) if drop_noops else np.zeros(len(actions), dtype=bool)
    kept = np.flatnonzero(~drop)  # (K,)
    windows = tuple(kept[i : i + stride] for i in range(0, len(kept), stride))
    steps = np.array([w[0] for w in windows], dtype=np.int64)
    return FramePlan(steps=steps, windows=windows, num_noops=int(drop.sum()))


def compose_actions(actions: np.ndarray, windows: tuple[np.ndarray, ...]) -> tuple[np.ndarray, int]:
    """One action per frame describing the motion commanded over that frame's window of control steps.

    OSC_POSE reads a delta as a target offset from the current pose (0.05 m and 0.5 rad per unit), so the
    commanded displacement over k steps is the *sum* of the k spatial deltas (for rotations this is the
    small-angle approximation of composing k axis-angle increments, exact to first order; per-step
    rotations in LIBERO demos are a few degrees). The sum is clipped to [-1, 1] so that the action stays in
    the controller's range: a clipped component under-states a fast motion, and the number of clipped
    components is returned so the run report can count them. The gripper is a level, not a delta: the
    frame carries the last command of its window, the one in force when the next frame is taken.

    Returns:
        ((F, 7) float32 actions, number of clipped spatial components).
    """
    actions = np.asarray(actions, dtype=np.float64)  # (T, 7)
    out = np.empty((len(windows), actions.shape[1]), dtype=np.float64)
    clipped = 0
    for j, w in enumerate(windows):
        spatial = actions[w, SPATIAL].sum(axis=0)  # (6,)
        clipped += int((np.abs(spatial) > 1.0).sum())
        out[j, SPATIAL] = np.clip(spatial, -1.0, 1.0)
        out[j, GRIPPER] = actions[w[-1], GRIPPER]
    return out.astype(np.float32), clipped


@dataclass(frozen=True)
class SubstepPlan:
    """Frames above the control rate: each is a physics substep inside a control step.

    Attributes:
        steps: (F,) control step each frame falls in (its action is the one in force at the frame).
        substeps: (F,) physics substeps into that step, 0 <= substeps < substeps_per_control; 0 is the state
            before the step's action (the recorded ``states[step]``).
        num_noops: control steps removed by the no-op rule (with all their frames).
    """

    steps: np.ndarray
    substeps: np.ndarray
    num_noops: int


def plan_substep_frames(
    actions: np.ndarray, substeps_per_frame: int, substeps_per_control: int, drop_noops: bool
) -> SubstepPlan:
    """Frames every ``substeps_per_frame`` physics steps over the whole demo, evenly spaced in time.

    Frame k is taken ``k * substeps_per_frame`` physics steps after ``states[0]``, for every k before the
    end of the last control step; it belongs to control step ``g // substeps_per_control`` (g its global
    substep). The frames of a no-op control step (OpenVLA's rule at the control rate) are dropped, so that
    a still hand is removed exactly as at 20 Hz.
    """
    if substeps_per_frame < 1 or substeps_per_control < 1:
        raise ValueError(f"substep counts must be >= 1, got {substeps_per_frame}, {substeps_per_control}")
    actions = np.asarray(actions)
    total = len(actions) * substeps_per_control
    g = np.arange(0, total, substeps_per_frame, dtype=np.int64)  # (F0,) global substep of each frame
    steps, sub = g // substeps_per_control, g % substeps_per_control
    drop = noop_mask(actions) if drop_noops else np.zeros(len(actions), dtype=bool)
    keep = ~drop[steps]
    return SubstepPlan(steps=steps[keep], substeps=sub[keep], num_noops=int(drop.sum()))

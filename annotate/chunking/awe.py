"""AWE waypoint selection (Shi et al. 2023, "Waypoint-Based Imitation Learning for Robotic Manipulation").

Chooses the fewest waypoints such that interpolating the end-effector pose between consecutive
waypoints (linear in position, slerp in rotation) keeps every recorded pose within an error budget.
Error of frame j on the segment from waypoint k to waypoint i: the distance from pos[j] to the segment
pos[k]-pos[i], plus `rot_weight` times the angle between quat[j] and slerp(quat[k], quat[i], u) with
u = (j - k) / (i - k), as in AWE's `geometric_waypoint_trajectory`. Frame 0 anchors the first segment.

Index convention: waypoint w ends a chunk, so chunks start at 0 and at w + 1. Gripper changes force a
waypoint at the last frame before the new command (the change frame then starts a chunk, keeping the
gripper constant per chunk), and the last frame is always a waypoint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from annotate.chunking.inputs import check_actions, check_array, gripper_change_indices


@dataclass(frozen=True)
class AweConfig:
    """Settings of AWE waypoint selection."""

    # Max allowed error per frame (metres, plus rot_weight * radians); AWE uses 0.005 to 0.01.
    budget: float = 0.005
    # Metres per radian of rotation error; AWE adds the angle unweighted (1.0). Only used with eef_quat.
    rot_weight: float = 1.0
    # False: exact dynamic programme (fewest waypoints). True: AWE's greedy variant, which keeps adding
    # the worst-fit frame until every frame is within budget (faster, may use more waypoints).
    greedy: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.budget) and self.budget >= 0.0):
            raise ValueError(f"budget must be a non-negative error in metres (e.g. 0.005), got {self.budget}")
        if not (math.isfinite(self.rot_weight) and self.rot_weight >= 0.0):
            raise ValueError(
                f"rot_weight must be >= 0 metres per radian (0 ignores rotation), got {self.rot_weight}"
            )


@njit(cache=True, nogil=True)
def _frame_error(
    pos: np.ndarray,  # (T, 3)
    quat: np.ndarray,  # (T, 4) unit, or (0, 4) for position only
    rot_weight: float,
    k: int,
    i: int,
    j: int,
) -> float:
    # Distance from pos[j] to the segment pos[k] -> pos[i].
    dx = pos[i, 0] - pos[k, 0]
    dy = pos[i, 1] - pos[k, 1]
    dz = pos[i, 2] - pos[k, 2]
    px = pos[j, 0] - pos[k, 0]
    py = pos[j, 1] - pos[k, 1]
    pz = pos[j, 2] - pos[k, 2]
    L2 = dx * dx + dy * dy + dz * dz
    u = 0.0
    if L2 > 0.0:
        u = min(1.0, max(0.0, (px * dx + py * dy + pz * dz) / L2))
    ex = px - u * dx
    ey = py - u * dy
    ez = pz - u * dz
    err = math.sqrt(ex * ex + ey * ey + ez * ez)
    if quat.shape[0] == 0 or rot_weight == 0.0:
        return err
    # Angle between quat[j] and the time-proportional slerp of quat[k] -> quat[i].
    s = (j - k) / (i - k)
    d = 0.0
    for c in range(4):
        d += quat[k, c] * quat[i, c]
    sign = 1.0
    if d < 0.0:  # q and -q are the same rotation: interpolate along the short arc
        sign = -1.0
        d = -d
    if d > 0.9995:  # nearly equal: lerp is exact to ~1e-7 and avoids dividing by sin(~0)
        w0 = 1.0 - s
        w1 = s * sign
    else:
        theta = math.acos(d)
        sin_t = math.sin(theta)
        w0 = math.sin((1.0 - s) * theta) / sin_t
        w1 = sign * math.sin(s * theta) / sin_t
    n2 = 0.0
    dot = 0.0
    for c in range(4):
        q = w0 * quat[k, c] + w1 * quat[i, c]
        n2 += q * q
        dot += q * quat[j, c]
    cosang = min(1.0, abs(dot) / math.sqrt(n2))
    return err + rot_weight * 2.0 * math.acos(cosang)


@njit(cache=True, nogil=True)
def _segment_violation(pos, quat, rot_weight, budget, k, i, hint) -> int:
    # Returns a frame of (k, i) over budget, or -1 if the segment fits. Frames likely to fail go first:
    # `hint` (the frame that broke the segment from k to an earlier end, which usually still breaks it),
    # then the middle; a bad segment then rarely costs a full scan.
    if k < hint < i and _frame_error(pos, quat, rot_weight, k, i, hint) > budget:
        return hint
    mid = (k + i) // 2
    if mid > k and _frame_error(pos, quat, rot_weight, k, i, mid) > budget:
        return mid
    for j in range(k + 1, i):
        if j != mid and j != hint and _frame_error(pos, quat, rot_weight, k, i, j) > budget:
            return j
    return -1


@njit(cache=True, nogil=True)
def _dp_piece(pos, quat, rot_weight, budget, a, b, out, n_out) -> int:
    # Fewest waypoints on frames (a, b] with b forced; cost[i] = waypoints needed to reach i from a.
    n = b - a + 1
    cost = np.zeros(n, dtype=np.int64)
    prev = np.zeros(n, dtype=np.int64)
    hint = np.full(n, -1, dtype=np.int64)  # per start k: last frame that broke a segment from k
    for i in range(1, n):
        best = cost[i - 1] + 1  # the segment (i-1, i) has no interior frames, so it always fits
        arg = i - 1
        for k in range(i - 1):
            # Only pay for the feasibility check when this k could improve on the best so far.
            if cost[k] + 1 < best:
                bad = _segment_violation(pos, quat, rot_weight, budget, a + k, a + i, a + hint[k])
                if bad < 0:
                    best = cost[k] + 1
                    arg = k
                else:
                    hint[k] = bad - a
        cost[i] = best
        prev[i] = arg
    # Backtrack from b, then write the waypoints in increasing order.
    m = cost[n - 1]
    i = n - 1
    for r in range(m - 1, -1, -1):
        out[n_out + r] = a + i
        i = prev[i]
    return n_out + m


@njit(cache=True, nogil=True)
def _greedy_piece(pos, quat, rot_weight, budget, a, b, out, n_out) -> int:
    # Splitting every over-budget segment at its worst frame picks the same frames as adding the global
    # worst frame one at a time (segments do not interact), so a stack replaces the global search.
    stack = np.empty((b - a + 1, 2), dtype=np.int64)
    stack[0, 0] = a
    stack[0, 1] = b
    top = 1
    start = n_out
    while top > 0:
        top -= 1
        k = stack[top, 0]
        i = stack[top, 1]
        worst = -1.0
        arg = -1
        for j in range(k + 1, i):
            e = _frame_error(pos, quat, rot_weight, k, i, j)
            if e > worst:
                worst = e
                arg = j
        if arg >= 0 and worst > budget:
            stack[top, 0] = k
            stack[top, 1] = arg
            stack[top + 1, 0] = arg
            stack[top + 1, 1] = i
            top += 2
        else:
            out[n_out] = i
            n_out += 1
    out[start:n_out] = np.sort(out[start:n_out])
    return n_out


@njit(cache=True, nogil=True)
def _awe_waypoints(pos, quat, rot_weight, budget, forced, greedy) -> np.ndarray:
    out = np.empty(pos.shape[0], dtype=np.int64)
    n_out = 0
    a = 0
    for f in forced:  # sorted and unique
        if f == 0:  # forced waypoint at frame 0 (gripper change at step 1): a one-step first chunk
            out[0] = 0
            n_out = 1
            continue
        if greedy:
            n_out = _greedy_piece(pos, quat, rot_weight, budget, a, f, out, n_out)
        else:
            n_out = _dp_piece(pos, quat, rot_weight, budget, a, f, out, n_out)
        a = f
    return out[:n_out].copy()


def awe_waypoints(
    eef_pos: object,
    actions: object,
    eef_quat: object | None = None,
    config: AweConfig | None = None,
) -> np.ndarray:
    """Selects AWE waypoints of one episode.

    Args:
        eef_pos: (T, 3) absolute end-effector positions in metres.
        actions: (T, 7) actions; only the gripper column is used (its sign changes force waypoints).
        eef_quat: Optional (T, 4) end-effector orientations (x, y, z, w); adds the rotation error.
        config: Settings; defaults to `AweConfig()`.

    Returns:
        (n_waypoints,) int64 sorted frame indices, the last one T - 1.
    """
    cfg = AweConfig() if config is None else config
    a = check_actions(actions)
    T = a.shape[0]
    pos = check_array(eef_pos, "eef_pos", cols=3, n_rows=T)
    if eef_quat is None:
        quat = np.zeros((0, 4), dtype=np.float64)
    else:
        quat = check_array(eef_quat, "eef_quat", cols=4, n_rows=T)
        norms = np.linalg.norm(quat, axis=1)
        if (norms < 1e-6).any():
            raise ValueError(f"eef_quat has a zero quaternion at row {int(np.argmax(norms < 1e-6))}")
        quat = quat / norms[:, None]
    forced = np.unique(np.append(gripper_change_indices(a) - 1, T - 1)).astype(np.int64)
    return _awe_waypoints(pos, quat, float(cfg.rot_weight), float(cfg.budget), forced, bool(cfg.greedy))


def awe_starts(
    eef_pos: object,
    actions: object,
    eef_quat: object | None = None,
    config: AweConfig | None = None,
) -> np.ndarray:
    """Chunks an episode at AWE waypoints: chunks start at 0 and right after each waypoint.

    Args:
        eef_pos: (T, 3) absolute end-effector positions in metres.
        actions: (T, 7) actions (gripper column forces waypoints).
        eef_quat: Optional (T, 4) orientations (x, y, z, w).
        config: Settings; defaults to `AweConfig()`.

    Returns:
        (n_chunks,) int64 chunk start indices.
    """
    wp = awe_waypoints(eef_pos, actions, eef_quat, config)
    T = int(wp[-1]) + 1
    nxt = wp + 1
    return np.concatenate(([0], nxt[nxt < T])).astype(np.int64)

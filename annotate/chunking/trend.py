"""Consistent-trend merging: the VLA-4D chunking ("runs of steps with a consistent motion trend").

One left-to-right scan over the delta actions. A step joins the current chunk when it moves the same
way the chunk has been moving so far (direction and speed relative to the chunk's running mean), keeps
the gripper command, and the chunk is not yet at its maximum length. Near-zero steps form "still"
chunks of their own, so a pause neither splinters into one-step chunks nor gets averaged into motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from annotate.chunking.inputs import check_actions, check_fps


@dataclass(frozen=True)
class TrendConfig:
    """Thresholds of the consistent-trend merge. Action norms are in LIBERO action units ([-1, 1]).

    The defaults are chosen on benchmarks/results/chunk_executability.md: 40 scripted-expert episodes, 10 per
    suite, each chunk's mean action held open loop for its dt from states[0]. With these defaults all 40
    still succeed (4.0 mm mean / 12.2 mm mean-of-max path error, 5.2 frames per chunk); awe 82%, keyframe 8%.
    """

    # Max angle (degrees) between a step's translation (actions[:, :3]) and the chunk's mean translation.
    # 15 and 40 both lose 2 of the 40 episodes (95%): 25 is the only one measured at 100%.
    angle_deg: float = 25.0
    # Same for rotation (actions[:, 3:6]); only checked when both rotations are above `rot_eps`. Insensitive
    # on the 40 episodes (15 and 60: same success and error, 5.15 / 5.25 frames per chunk).
    rot_angle_deg: float = 30.0
    # Allowed band for step speed / chunk mean speed (translation norms, each floored at `trans_eps`).
    # Tighter bands cut the path error (0.67-1.5: 2.5 mm, 0.8-1.25: 1.3 mm) but split more: 3.8 and 2.7
    # frames per chunk, and 0.67-1.5 lost 3 of 40 episodes (92%); this band keeps 100% at 5.2 frames.
    speed_ratio: tuple[float, float] = (0.5, 2.0)
    # Apply the same band to rotation norms (floored at `rot_eps`), so a rotation that starts or stops
    # mid-translation ends the chunk instead of being averaged over it. Off: 98% success, 16.4 mm mean-of-max.
    check_rot_speed: bool = True
    # Translation norm below which a step has no translation direction (and may be still). Both norms at 0.02:
    # 95% success; at 0.1: 100%, 4.2 mm mean error, 5.6 frames per chunk (this default: 4.0 mm, 5.2).
    trans_eps: float = 0.05
    # Rotation norm below which a step has no rotation direction (and may be still).
    rot_eps: float = 0.05
    # Longest chunk in seconds, converted to steps at the episode's fps (0.5 s = 10 steps at 20 Hz). 2.0 s:
    # 95% success, 7.2 mm mean error at 7.1 frames per chunk (40 episodes); 1.0 s on an earlier 17-episode
    # run: same success as 0.5 s, 5.6 vs 3.5 mm mean error, 6.5 vs 5.1 frames per chunk.
    max_duration_s: float | None = 0.5
    # Longest chunk in steps; when set it overrides `max_duration_s` and does not scale with fps.
    max_len: int | None = None

    def __post_init__(self) -> None:
        for name in ("angle_deg", "rot_angle_deg"):
            v = getattr(self, name)
            if not 0.0 <= v <= 180.0:
                raise ValueError(f"{name} must be in [0, 180] degrees, got {v}")
        if len(self.speed_ratio) != 2:
            raise ValueError(f"speed_ratio must be a (low, high) pair, got {self.speed_ratio!r}")
        lo, hi = self.speed_ratio
        if not (0.0 < lo <= 1.0 <= hi and math.isfinite(hi)):
            raise ValueError(
                "speed_ratio must satisfy 0 < low <= 1 <= high < inf (e.g. (0.5, 2.0)), got "
                f"{self.speed_ratio}"
            )
        for name in ("trans_eps", "rot_eps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be a positive action norm (e.g. 0.05), got {v}")
        if self.max_len is None and self.max_duration_s is None:
            raise ValueError("set max_duration_s (seconds) or max_len (steps) to bound the chunk length")
        if self.max_len is not None and (isinstance(self.max_len, bool) or self.max_len < 1):
            raise ValueError(f"max_len must be a positive number of steps, got {self.max_len}")
        if self.max_duration_s is not None and not (
            math.isfinite(self.max_duration_s) and self.max_duration_s > 0
        ):
            raise ValueError(f"max_duration_s must be positive seconds (e.g. 1.0), got {self.max_duration_s}")

    def max_steps(self, fps: float) -> int:
        """Maximum chunk length in steps at `fps` Hz (at least 1)."""
        if self.max_len is not None:
            return int(self.max_len)
        return max(1, round(self.max_duration_s * check_fps(fps)))


@njit(cache=True, nogil=True)
def _trend_scan(
    a: np.ndarray,  # (T, 7) float64
    cos_t: float,
    cos_r: float,
    lo: float,
    hi: float,
    check_rot_speed: bool,
    eps_t: float,
    eps_r: float,
    max_len: int,
) -> np.ndarray:
    T = a.shape[0]
    starts = np.empty(T, dtype=np.int64)
    n_starts = 0
    # Running sums of the current chunk: translation/rotation vectors (mean direction) and norms (mean speed).
    stx = sty = stz = 0.0
    srx = sry = srz = 0.0
    sst = ssr = 0.0
    length = 0
    c_grip = False
    c_still = False
    for t in range(T):
        vx, vy, vz = a[t, 0], a[t, 1], a[t, 2]
        wx, wy, wz = a[t, 3], a[t, 4], a[t, 5]
        st = math.sqrt(vx * vx + vy * vy + vz * vz)
        sr = math.sqrt(wx * wx + wy * wy + wz * wz)
        grip = a[t, 6] > 0.0
        still = st < eps_t and sr < eps_r
        join = t > 0 and grip == c_grip and still == c_still and length < max_len
        if join and not still:
            inv_n = 1.0 / length
            # Speed band; norms floored at eps so a negligible component compares as "about zero".
            ratio = max(st, eps_t) / max(sst * inv_n, eps_t)
            if ratio < lo or ratio > hi:
                join = False
            if join and check_rot_speed:
                ratio = max(sr, eps_r) / max(ssr * inv_n, eps_r)
                if ratio < lo or ratio > hi:
                    join = False
            # Direction, only where both the step and the chunk's mean vector have one.
            if join and st >= eps_t:
                m = math.sqrt(stx * stx + sty * sty + stz * stz)
                if m * inv_n >= eps_t and (vx * stx + vy * sty + vz * stz) < cos_t * st * m:
                    join = False
            if join and sr >= eps_r:
                m = math.sqrt(srx * srx + sry * sry + srz * srz)
                if m * inv_n >= eps_r and (wx * srx + wy * sry + wz * srz) < cos_r * sr * m:
                    join = False
        if join:
            length += 1
        else:
            starts[n_starts] = t
            n_starts += 1
            stx = sty = stz = 0.0
            srx = sry = srz = 0.0
            sst = ssr = 0.0
            length = 1
            c_grip = grip
            c_still = still
        stx += vx
        sty += vy
        stz += vz
        srx += wx
        sry += wy
        srz += wz
        sst += st
        ssr += sr
    return starts[:n_starts].copy()


def trend_starts(actions: object, fps: float = 20.0, config: TrendConfig | None = None) -> np.ndarray:
    """Chunks an episode by merging consecutive steps with a consistent motion trend.

    A step t joins the current chunk iff all of these hold (otherwise it starts a new chunk):
    the gripper command sign equals the chunk's; both are still or both moving (still = translation
    norm < trans_eps and rotation norm < rot_eps); the chunk has fewer than `max_steps(fps)` steps;
    and, for moving steps, the translation speed (and rotation speed, if `check_rot_speed`) is within
    `speed_ratio` of the chunk's mean, and the translation (rotation) direction is within `angle_deg`
    (`rot_angle_deg`) of the chunk's mean vector when both have a non-negligible norm.

    Args:
        actions: (T, 7) delta actions [dx, dy, dz, droll, dpitch, dyaw, gripper].
        fps: Sampling frequency in Hz; only used to turn `max_duration_s` into steps.
        config: Thresholds; defaults to `TrendConfig()`.

    Returns:
        (n_chunks,) int64 chunk start indices.
    """
    cfg = TrendConfig() if config is None else config
    a = check_actions(actions)
    fps = check_fps(fps)
    lo, hi = cfg.speed_ratio
    return _trend_scan(
        a,
        math.cos(math.radians(cfg.angle_deg)),
        math.cos(math.radians(cfg.rot_angle_deg)),
        float(lo),
        float(hi),
        bool(cfg.check_rot_speed),
        float(cfg.trans_eps),
        float(cfg.rot_eps),
        cfg.max_steps(fps),
    )

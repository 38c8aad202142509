"""Throughput of the chunking methods on a synthetic LIBERO-like action stream.

The target is >= 1M steps/s for `trend` (the default method), called per episode through the public
API, input checks included, as a pipeline would. AWE and keyframes are timed for reference (AWE is
O(T^2) per episode, so it runs on a subset).

Run: .venv/bin/python benchmarks/annotate_trend.py [--steps 2000000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from annotate import AweConfig, awe_starts, keyframe_starts, trend_starts
from vla4d_data.schema import CONTROL_FREQ_HZ

TARGET_STEPS_PER_S = 1_000_000
FPS = float(CONTROL_FREQ_HZ)


def synthetic_stream(n_steps: int, seed: int) -> dict[str, np.ndarray]:
    """Piecewise-smooth motion with noise, still runs and gripper flips, cut into ~150-step episodes.

    Returns:
        actions (N, 7), eef_pos (N, 3), eef_quat (N, 4), joint_vel (N, 7), and bounds (E, 2) with each
        episode's [start, end) in the stream.
    """
    rng = np.random.default_rng(seed)
    # Segments of 3..40 steps, one motion primitive each.
    n_seg = n_steps // 10 + 16
    seg_len = rng.integers(3, 41, n_seg)
    seg_len = seg_len[: np.searchsorted(np.cumsum(seg_len), n_steps) + 1]
    n_seg = seg_len.size
    kind = rng.choice(3, n_seg, p=[0.2, 0.6, 0.2])  # 0 still, 1 translate, 2 translate + rotate
    d0 = rng.normal(size=(n_seg, 3))
    d1 = d0 + rng.normal(scale=0.3, size=(n_seg, 3))  # direction drifts smoothly within a segment
    speed = rng.uniform(0.2, 0.9, n_seg) * (kind > 0)
    rot = rng.normal(scale=0.3, size=(n_seg, 3)) * (kind == 2)[:, None]
    grip = np.where(np.cumsum(rng.random(n_seg) < 0.15) % 2 == 1, 1.0, -1.0)  # ~one flip per 7 segments

    seg = np.repeat(np.arange(n_seg), seg_len)[:n_steps]  # (N,) segment of each step
    first = np.cumsum(seg_len) - seg_len
    u = ((np.arange(seg.size) - first[seg]) / seg_len[seg])[:, None]  # (N, 1) phase within segment
    direction = (1 - u) * d0[seg] + u * d1[seg]
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    bell = np.sin(np.pi * (0.15 + 0.7 * u))  # speed ramps up and down inside a segment
    moving = (kind[seg] > 0)[:, None]
    actions = np.empty((seg.size, 7))
    actions[:, :3] = speed[seg, None] * bell * direction + rng.normal(scale=0.03, size=(seg.size, 3)) * moving
    actions[:, :3] += rng.normal(scale=0.005, size=(seg.size, 3))
    actions[:, 3:6] = rot[seg] + rng.normal(scale=0.01, size=(seg.size, 3))
    actions[:, :6] = np.clip(actions[:, :6], -1.0, 1.0)
    actions[:, 6] = grip[seg]

    # Proprioception consistent with the actions (OSC scales a unit action to ~1 cm per step).
    eef_pos = np.cumsum(actions[:, :3] * 0.01, axis=0)
    half = 0.5 * np.cumsum(actions[:, 3:6] * 0.02, axis=0)  # rotation vector / 2
    angle = np.linalg.norm(half, axis=1, keepdims=True)
    eef_quat = np.concatenate([np.sinc(angle / np.pi) * half, np.cos(angle)], axis=1)  # (N, 4) x, y, z, w
    joint_vel = np.abs(actions[:, [0, 1, 2, 3, 4, 5, 0]]) * 1.5 + np.abs(
        rng.normal(scale=0.02, size=(seg.size, 7))
    )

    ep_len = rng.integers(120, 181, seg.size // 120 + 2)
    ends = np.minimum(np.cumsum(ep_len), seg.size)
    ends = np.unique(ends)
    bounds = np.stack([np.r_[0, ends[:-1]], ends], axis=1)
    return {
        "actions": actions,
        "eef_pos": eef_pos,
        "eef_quat": eef_quat,
        "joint_vel": joint_vel,
        "bounds": bounds,
    }


def time_method(fn: Callable[[int, int], np.ndarray], bounds: np.ndarray, repeats: int) -> tuple[float, int]:
    """Median seconds to run `fn(start, end)` over all episodes, and the total number of chunks."""
    times = []
    n_chunks = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        n_chunks = sum(fn(int(s), int(e)).size for s, e in bounds)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), n_chunks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2_000_000, help="total steps in the stream")
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats; the median is reported")
    parser.add_argument("--awe-episodes", type=int, default=300, help="episodes for the O(T^2) AWE rows")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    t0 = time.perf_counter()
    data = synthetic_stream(args.steps, args.seed)
    a, pos, quat, jv, bounds = (data[k] for k in ("actions", "eef_pos", "eef_quat", "joint_vel", "bounds"))
    print(
        f"stream: {a.shape[0]:,} steps, {len(bounds):,} episodes (mean {a.shape[0] / len(bounds):.0f} "
        "steps), "
        f"generated in {time.perf_counter() - t0:.1f} s"
    )

    # Warm up: compile (or load from numba's cache) every kernel before timing.
    t0 = time.perf_counter()
    s, e = bounds[0]
    trend_starts(a[s:e], FPS)
    awe_starts(pos[s:e], a[s:e], quat[s:e])
    awe_starts(pos[s:e], a[s:e], quat[s:e], AweConfig(greedy=True))
    keyframe_starts(a[s:e], jv[s:e])
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - t0:.1f} s")

    sub = bounds[: args.awe_episodes]
    greedy = AweConfig(greedy=True)
    rows = [
        ("trend", bounds, args.repeats, lambda s, e: trend_starts(a[s:e], FPS)),
        (
            "trend, whole stream in one call",
            np.array([[0, a.shape[0]]]),
            args.repeats,
            lambda s, e: trend_starts(a[s:e], FPS),
        ),
        ("keyframe", bounds, args.repeats, lambda s, e: keyframe_starts(a[s:e], jv[s:e])),
        (
            "awe greedy (pos + quat)",
            sub,
            args.repeats,
            lambda s, e: awe_starts(pos[s:e], a[s:e], quat[s:e], greedy),
        ),
        ("awe dp (pos + quat)", sub, 1, lambda s, e: awe_starts(pos[s:e], a[s:e], quat[s:e])),
        ("awe dp (pos only)", sub, 1, lambda s, e: awe_starts(pos[s:e], a[s:e])),
    ]
    print()
    print(
        f"{'method':34s} {'steps':>10s} {'reps':>4s} {'median s':>9s} {'steps/s':>12s} {'x 1M/s':>7s} "
        f"{'mean dt s':>9s}"
    )
    for name, bnds, reps, fn in rows:
        n = int((bnds[:, 1] - bnds[:, 0]).sum())
        sec, n_chunks = time_method(fn, bnds, reps)
        rate = n / sec
        print(
            f"{name:34s} {n:>10,d} {reps:>4d} {sec:>9.3f} {rate:>12,.0f} {rate / TARGET_STEPS_PER_S:>7.2f} "
            f"{n / n_chunks / FPS:>9.3f}"
        )


if __name__ == "__main__":
    main()

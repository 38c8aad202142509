"""Wall time of a build's render phase for two orders of handing shards to W workers: plan order (what
``vla4d build`` does) against longest first (longest-processing-time list scheduling).

No rendering: the shards' measured wall times (``wall_s`` in their ``SHARD_COMPLETE.json`` markers, a finished
build's work folder) are scheduled the way the local engine hands them out (each free worker takes the next
shard), and the makespan of both orders is printed with the lower bound max(total / W, longest shard). The
key of "longest" is what a build would know before rendering, the shards' recorded control steps (their
``source_steps``, read from the plan of the same demos), not the measured times. Measured on the 60 shards of
12 tasks (``benchmarks/results/shard_order.json``): at most 1.023x (a suite, 4 workers), 1.002x for two tasks
on 2 workers, 0.998x for one task: shards of 10 demos are too close in cost for the order to matter, so the
build keeps plan order. Units are the builds a user runs: one task (5 shards of 10 demos), two tasks, a
suite, all.

    .venv/bin/python benchmarks/shard_order.py --input data/demos --work-dir data/vla4d_libero.work \
        --json benchmarks/results/shard_order.json
"""

from __future__ import annotations

import argparse
import heapq
import json
import statistics
from pathlib import Path

from vla4d_data.build import plan as build_plan


def makespan(durations: list[float], workers: int) -> float:
    """List scheduling in the given order: each shard goes to the worker that becomes free first."""
    free = [0.0] * min(workers, len(durations))
    for d in durations:
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--input", type=Path, default=Path("data/demos"), help="the demos the shards were built from"
    )
    ap.add_argument("--work-dir", type=Path, default=Path("data/vla4d_libero.work"))
    ap.add_argument("--demos-per-task", type=int, default=50)
    ap.add_argument("--shard-size", type=int, default=10)
    ap.add_argument("--workers", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--json", type=Path, default=None, help="write the result here")
    args = ap.parse_args()
    from vla4d_data import sim

    built = {p.name.rsplit("-", 3)[0] for p in (args.work_dir / "shards").glob("*-*-*-*")}
    cfg = build_plan.BuildConfig(
        input=args.input,
        work_dir=args.work_dir,
        demos_per_task=args.demos_per_task,
        shard_size=args.shard_size,
        progress=False,
        suites=tuple(s for s in sim.SUITES if s in built),
    )  # only suites with shards
    plan = build_plan.plan(cfg, allow_missing=True)
    timed = []  # (shard, wall_s) for the finished shards whose fingerprint matches the plan's
    for s in plan.shards:
        marker = build_plan.complete_marker(cfg.work, s)
        if marker is not None:
            timed.append((s, float(marker["wall_s"])))
    if not timed:
        raise SystemExit(f"no finished shard of {args.input}'s plan in {cfg.work}")
    by_task: dict[tuple[str, int], list] = {}
    for s, w in timed:
        by_task.setdefault((s.suite, s.task_index), []).append((s, w))
    tasks = [
        t for t, v in by_task.items() if len(v) * args.shard_size >= args.demos_per_task
    ]  # whole tasks only
    units: dict[str, list[list]] = {
        "one task": [by_task[t] for t in tasks],
        "two tasks": [by_task[a] + by_task[b] for a, b in zip(tasks[::2], tasks[1::2])],
    }
    suites = sorted({t[0] for t in tasks})
    units["a suite"] = [[x for t in tasks if t[0] == su for x in by_task[t]] for su in suites]
    units["a suite"] = [u for u in units["a suite"] if len(u) >= 30]  # at least 6 whole tasks
    units["all finished"] = [[x for t in tasks for x in by_task[t]]]
    result: dict = {"shards_timed": len(timed), "tasks": [f"{s}/{i}" for s, i in tasks], "units": {}}
    print(f"{len(timed)} finished shards of {len(tasks)} whole tasks in {cfg.work}")
    print(f"{'unit':<14}{'W':>3}{'builds':>8}{'plan order':>12}{'longest first':>15}{'bound':>9}{'ratio':>8}")
    for name, groups in units.items():
        if not groups:
            continue
        for w in args.workers:
            rows = []
            for g in groups:
                plan_order = [d for _, d in g]
                lpt = [d for _, d in sorted(g, key=lambda x: -x[0].source_steps)]
                bound = max(sum(plan_order) / w, max(plan_order))
                rows.append((makespan(plan_order, w), makespan(lpt, w), bound))
            po, lp, lb = (statistics.median(r[i] for r in rows) for i in range(3))
            ratio = statistics.median(r[0] / r[1] for r in rows)
            result["units"][f"{name}, {w} workers"] = {
                "builds": len(rows),
                "plan_order_s": round(po, 1),
                "longest_first_s": round(lp, 1),
                "lower_bound_s": round(lb, 1),
                "median_ratio": round(ratio, 3),
                "per_build": [[round(x, 1) for x in r] for r in rows],
            }
            print(
                f"{name:<14}{w:>3}{len(rows):>8}{po / 60:>10.1f} m{lp / 60:>13.1f} m{lb / 60:>7.1f} "
                f"m{ratio:>7.3f}x"
            )
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()

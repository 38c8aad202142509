"""Success rate of the scripted expert (vla4d_data.sources.expert) per task, physics only, single process.

    .venv/bin/python benchmarks/expert_success.py --suites libero_spatial libero_object --seeds 20 \
        --out benchmarks/results/expert_success.json

Writes a JSON report (per task: attempts, successes, rate, mean/max demo length, failure reasons, spread of
the goal objects' initial xy) and prints a table. Seeds are our own (first-seed .. first-seed + seeds - 1),
never the benchmark init states.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vla4d_data import sim
from vla4d_data.sources.expert import rollout


def goal_objects(env) -> list[str]:
    objs = env.object_bodies()
    out = []
    for pred in env.goal():
        for a in pred[1:2]:
            if a in objs and a not in out:
                out.append(a)
    return out


def run_task(task: sim.TaskSpec, seeds: list[int], max_steps: int | None) -> dict:
    env = sim.LiberoSim(task, sim.SimConfig(render=False))
    try:
        lengths, successes, failures = [], 0, collections.Counter()
        init_xy: dict[str, list] = collections.defaultdict(list)
        t0 = time.time()
        per_seed = []
        for s in seeds:
            r = rollout(env, s, max_steps=max_steps)
            lengths.append(len(r))
            successes += int(r.success)
            if not r.success:
                failures[r.info.get("failure", "unknown")] += 1
            for name in goal_objects(env):
                init_xy[name].append(r.init_layout_info["object_positions"][name][:2])
            per_seed.append({"seed": s, "success": r.success, "length": len(r),
                             "stop": r.info.get("stop_reason")})
        spread = {
            k: {
                "std_xy": np.std(np.asarray(v), axis=0).round(4).tolist(),
                "range_xy": np.ptp(np.asarray(v), axis=0).round(4).tolist(),
            }
            for k, v in init_xy.items()
        }
        return {
            "suite": task.suite,
            "index": task.index,
            "task": task.name,
            "attempts": len(seeds),
            "successes": successes,
            "success_rate": successes / len(seeds),
            "mean_length": float(np.mean(lengths)),
            "max_length": int(np.max(lengths)),
            "failures": dict(failures),
            "init_spread": spread,
            "seconds": round(time.time() - t0, 1),
            "per_seed": per_seed,
        }
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suites", nargs="+", default=list(sim.SUITES))
    ap.add_argument("--tasks", nargs="*", type=int, default=None, help="task indices (default: all 10)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/expert_success.json"))
    args = ap.parse_args(argv)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rows = []
    for suite in args.suites:
        for task in sim.list_tasks([suite]):
            if args.tasks is not None and task.index not in args.tasks:
                continue
            row = run_task(task, seeds, args.max_steps)
            rows.append(row)
            print(
                f"{suite:15s} {task.index:2d} {row['successes']:3d}/{row['attempts']:<3d} "
                f"{100 * row['success_rate']:5.1f}%  len mean {row['mean_length']:6.1f} max "
                f"{row['max_length']:4d}"
                f"  {row['seconds']:6.1f}s  {row['failures'] or ''}",
                flush=True,
            )
            args.out.parent.mkdir(parents=True, exist_ok=True)
            report = {
                "command": " ".join([Path(sys.executable).name, *sys.argv]),
                "seeds": seeds,
                "max_steps": args.max_steps,
                "versions": sim.versions(),
                "tasks": rows,
            }
            args.out.write_text(json.dumps(report, indent=1))
    print("\nsuite           task  succ/att   rate   mean   max  name")
    for r in rows:
        print(
            f"{r['suite']:15s} {r['index']:4d}  {r['successes']:3d}/{r['attempts']:<3d} "
            f"{100 * r['success_rate']:6.1f}% {r['mean_length']:6.1f} {r['max_length']:5d}  {r['task'][:60]}"
        )
    by_suite = collections.defaultdict(list)
    for r in rows:
        by_suite[r["suite"]].append(r)
    for s, rs in by_suite.items():
        att = sum(r["attempts"] for r in rs)
        suc = sum(r["successes"] for r in rs)
        mean = sum(r["mean_length"] * r["attempts"] for r in rs) / att
        print(
            f"{s}: {suc}/{att} ({100 * suc / att:.1f}%), mean length {mean:.1f}, "
            f"max length {max(r['max_length'] for r in rs)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

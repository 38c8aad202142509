"""How widely an object's start position spreads on LIBERO's benchmark init states against vla4d's own
layouts (the demos' sampler, ``--layout-seed``), and whether the benchmark episodes a policy failed started
outside the range of our layouts.

For each task: the object's xy after each episode start (``vla4d_model.evaluate.start_episode``, as the
evaluation starts it) on benchmark init states 0..N-1 and on M own layouts; their standard deviations; and,
with ``--episodes``, the success rate of the benchmark episodes whose object lies outside the own layouts'
range (beyond 1.73 standard deviations in x or y, the half-width of a uniform) against those inside.

    .venv/bin/python benchmarks/layout_spread.py --tasks 4 6 9 --object plate_1 \\
        --episodes benchmarks/results/policy/libero_spatial/episodes.jsonl --json data/layout_spread.json

``--resets N`` adds N plain ``env.reset(seed)`` layouts, LIBERO's own placement sampler before vla4d's
perturbation replaces its draw (``--bench 0`` leaves the test's init states out). ``--layout-scale 1.75``
measures the widened layouts (``make baseline-data BASE_LAYOUT_SCALE=1.75``) instead. ``--json`` is rewritten
after every task; ``"complete": true`` once the last one is in.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vla4d_data import sim
from vla4d_model.evaluate import start_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--tasks", type=int, nargs="+", default=[4, 6, 9])
    ap.add_argument("--object", default="plate_1", help="the object body's name in vla4d's object map")
    ap.add_argument("--bench", type=int, default=50, help="benchmark init states per task")
    ap.add_argument("--own", type=int, default=20, help="own layouts per task")
    ap.add_argument("--layout-seed", type=int, default=1)
    ap.add_argument("--layout-scale", type=float, default=1.0,
                    help="own layouts in BDDL regions widened this much (demos generate --layout-scale)")
    ap.add_argument("--resets", type=int, default=0,
                    help="also N plain env.reset(seed) layouts (LIBERO's own placement sampler, seeds "
                         "5000+k, no perturbation): the spread LIBERO itself samples, test states aside")
    ap.add_argument("--episodes", type=Path, default=None, help="an evaluation's episodes.jsonl (successes)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    success = {}
    if args.episodes is not None:
        for line in args.episodes.read_text().splitlines():
            if line.strip():
                e = json.loads(line)
                success[(e["task"], e["init_state"])] = bool(e["success"])
    out = {"suite": args.suite, "object": args.object, "layout_seed": args.layout_seed,
           "layout_scale": args.layout_scale, "own": args.own, "bench": args.bench, "resets": args.resets,
           "complete": False, "tasks": {}}
    for i, t in enumerate(args.tasks):
        cfg = sim.SimConfig(cameras=("agentview",), height=32, width=32)
        env = sim.LiberoSim(sim.get_task(args.suite, t), cfg)
        try:
            body = env.object_bodies()[args.object]
            own = []
            for k in range(args.own):
                start_episode(env, k, layout_seed=args.layout_seed, layout_scale=args.layout_scale)
                own.append(env.body_pose(body)[0][:2].copy())
            resets = []
            for k in range(args.resets):
                env.reset(seed=5000 + k)
                resets.append(env.body_pose(body)[0][:2].copy())
            bench = []
            for k in range(args.bench):
                start_episode(env, k)
                bench.append(env.body_pose(body)[0][:2].copy())
        finally:
            env.close()
        own_a, bench_a = np.array(own), np.array(bench)
        mu, sd = own_a.mean(0), own_a.std(0)
        row = {"own_std_mm": (sd * 1000).round(1).tolist(), "own_mean": mu.round(4).tolist()}
        if args.bench:
            row.update({"bench_std_mm": (bench_a.std(0) * 1000).round(1).tolist(),
                        "bench_mean": bench_a.mean(0).round(4).tolist()})
        if resets:
            row.update({"reset_std_mm": (np.std(resets, axis=0) * 1000).round(1).tolist(),
                        "reset_mean": np.mean(resets, axis=0).round(4).tolist()})
        if success and args.bench:
            ok = np.array([success[(t, k)] for k in range(args.bench)])
            outside = np.abs((bench_a - mu) / sd).max(1) > 1.73
            row.update({"outside_own_range": int(outside.sum()),
                        "success_outside": round(float(ok[outside].mean()), 3) if outside.any() else None,
                        "success_inside": round(float(ok[~outside].mean()), 3) if (~outside).any() else None})
        out["tasks"][t] = row
        print(f"task {t}: {json.dumps(row)}", flush=True)
        out["complete"] = i == len(args.tasks) - 1
        if args.json:  # after every task: a killed run keeps the tasks it finished ("complete": false)
            tmp = args.json.with_name(args.json.name + ".partial")
            tmp.write_text(json.dumps(out, indent=1) + "\n")
            tmp.replace(args.json)


if __name__ == "__main__":
    main()

"""Cross-check of vla4d's evaluation harness against LeRobot's own (``lerobot-eval --env.type=libero``) on one
LeRobot checkpoint: observations step by step, then success per episode (``vla4d_model.crosscheck``).

    .venv/bin/python benchmarks/harness_crosscheck.py data/lerobot_act/checkpoints/last/pretrained_model \\
        --suite libero_spatial --task 0 --episodes 5 --trace-steps 60 \\
        --out benchmarks/results/harness_crosscheck
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vla4d_model.crosscheck import outcomes, trace


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=5, help="benchmark init states 0..N-1")
    ap.add_argument("--trace-steps", type=int, default=60, help="steps compared per init state (part 1)")
    ap.add_argument("--max-steps", type=int, default=None, help="part 2's step limit (default: vla4d's)")
    ap.add_argument("--no-outcomes", action="store_true", help="part 1 only")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    from vla4d_data import sim
    from vla4d_model.lerobot_policy import LeRobotPolicy

    args.out.mkdir(parents=True, exist_ok=True)
    result = {"checkpoint": str(args.checkpoint), "suite": args.suite, "task": args.task}
    result["trace"] = trace(args.checkpoint, args.suite, args.task, args.episodes, args.trace_steps)
    if not args.no_outcomes:
        limit = args.max_steps or sim.get_task(args.suite, args.task).step_limit
        size = tuple(LeRobotPolicy(args.checkpoint).provenance["observation_size"])
        result["outcomes"] = outcomes(
            args.checkpoint, args.suite, args.task, args.episodes, limit, args.out, size
        )
    (args.out / "crosscheck.json").write_text(json.dumps(result, indent=1) + "\n")
    s = result["trace"]["summary"]
    lines = [
        f"# Harness cross-check: {args.checkpoint} on {args.suite} task {args.task}",
        "",
        (
            f"Part 1: {result['trace']['steps_compared']} steps over {args.episodes} init states, the same "
            "commands in both environments (vla4d's trajectory)."
        ),
        "",
        "| difference (vla4d's observation vs LeRobot's) | median | max |",
        "|---|---|---|",
        *(f"| {k} | {v['median']} | {v['max']} |" for k, v in s.items() if isinstance(v, dict)),
        "",
        f"Success flags equal at every step: {s['success_flags_equal']}",
        "",
    ]
    if "outcomes" in result:
        o = result["outcomes"]
        lines += [
            (
                f"Part 2: both harnesses, init states 0-{args.episodes - 1}, step limit {o['step_limit']}: "
                f"success agrees on {o['agree']}/{o['episodes']} episodes."
            ),
            "",
            "| init state | vla4d success | vla4d steps | lerobot-eval success |",
            "|---|---|---|---|",
            *(
                f"| {r['init_state']} | {r['vla4d_success']} | {r['vla4d_steps']} | {r['lerobot_success']} |"
                for r in o["rows"]
            ),
        ]
    (args.out / "crosscheck.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Where the scripted expert sets an object down: for every demo of a demos folder, the horizontal distance
between the placed object's centre and its target's at the demo's last state (body positions, as LIBERO's
``On`` predicate reads them: ``check_ontop`` wants under 3 cm). A policy imitates those placements, so the
expert's own offset is margin a policy no longer has.

    .venv/bin/python benchmarks/expert_placement.py data/demos_w1.75 --suite libero_spatial \\
        --object akita_black_bowl_1 --target plate_1 --json benchmarks/results/expert_placement_w175.json

Per task: the demos' count, median, 90th percentile and maximum distance (cm). ``--json`` is rewritten after
every task; ``"complete": true`` once the last one is in.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vla4d_data import sim
from vla4d_data.sources.libero_hdf5 import DemoFile


def _norm(text: str) -> str:
    return text.lower().strip().rstrip(".")


def demo_file_for(folder: Path, task: sim.TaskSpec) -> Path:
    """The folder's ``*_demo.hdf5`` whose language instruction is the task's."""
    for path in sorted(folder.glob("*_demo.hdf5")):
        f = DemoFile(path)
        try:
            if _norm(f.language_instruction) == _norm(task.language):
                return path
        finally:
            f.close()
    raise FileNotFoundError(f"{folder}: no demo file for task '{task.language}'")


def final_offsets(path: Path, task: sim.TaskSpec, obj: str, target: str) -> list[float]:
    """Object-to-target horizontal distance (m) at the last state of every demo in ``path``."""
    env = sim.LiberoSim(task, sim.SimConfig(cameras=("agentview",), height=64, width=64))
    f = DemoFile(path)
    try:
        bodies = {**env.fixture_bodies(), **env.object_bodies()}
        for name in (obj, target):
            if name not in bodies:
                raise KeyError(f"{path}: task '{task.language}' has no object or fixture '{name}'")
        out = []
        for i, demo in enumerate(f.iter_demos()):
            last = np.asarray(demo.states[-1])
            if i == 0:
                env.reset_from_xml(demo.model_xml, last)  # the demos of one file share their model
            else:
                env.set_state(last)
            xy = env.body_pose(bodies[obj])[0][:2] - env.body_pose(bodies[target])[0][:2]
            out.append(float(np.linalg.norm(xy)))
        return out
    finally:
        f.close()
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("demos", type=Path, help="demos folder (vla4d demos generate --out)")
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--tasks", type=int, nargs="*", help="task indices (default: all of the suite)")
    ap.add_argument("--object", default="akita_black_bowl_1")
    ap.add_argument("--target", default="plate_1")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    tasks = args.tasks if args.tasks else range(len(sim.list_tasks([args.suite])))
    result: dict = {"demos": str(args.demos), "suite": args.suite, "object": args.object,
                    "target": args.target, "tasks": {}, "complete": False}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
    for t in tasks:
        task = sim.get_task(args.suite, t)
        d = np.asarray(final_offsets(demo_file_for(args.demos / args.suite, task), task, args.object,
                                     args.target)) * 100
        row = {"demos": int(d.size), "median_cm": round(float(np.median(d)), 2),
               "p90_cm": round(float(np.percentile(d, 90)), 2), "max_cm": round(float(d.max()), 2)}
        result["tasks"][str(t)] = row
        print(f"task {t}: {row}", flush=True)
        if args.json:
            args.json.write_text(json.dumps(result, indent=1))
    result["complete"] = True
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

"""Which rendered frames the visual-object-state rule (``sim.VISUAL_STATE_RULE``) changes, from the demos.

Before the rule, a states replay rendered every frame with the site visibility of the model as loaded from
the demo's XML (set_state never touched ``model.site_rgba``); an actions replay rendered every frame with the
visibility left after the whole replay (robosuite's step updates it; frames were rendered afterwards). With
the rule, each frame shows the visibility of its own state. This script restores every recorded state of
every demo (physics only, no rendering) and counts, per task, the recorded steps whose visibility differs
from the old one in each replay mode: a task with 0 in a mode renders the same bytes as before in that mode,
so its manifest entry stands; any other must be re-rendered.

    .venv/bin/python benchmarks/visual_states_audit.py data/demos \
        --json benchmarks/results/visual_states_audit.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from vla4d_data import sim
from vla4d_data.sources.libero_hdf5 import open_demo_file


def _task_of(path: Path) -> sim.TaskSpec:
    with open_demo_file(path) as f:
        language = f.language_instruction
    suite = path.parent.name
    for task in sim.list_tasks([suite]):
        if task.language == language:
            return task
    raise ValueError(f"{path}: no task of {suite} has the instruction {language!r}")


def audit_file(path: Path) -> dict:
    task = _task_of(path)
    out = {
        "suite": task.suite,
        "task_index": task.index,
        "task": task.name,
        "demos": 0,
        "frames": 0,
        "visual_sites": 0,
        "changed_states_replay": 0,
        "changed_actions_replay": 0,
        "demos_changed": 0,
    }
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env, open_demo_file(path) as f:
        for key in f.demo_keys:
            demo = f.load_demo(key)
            env.reset_from_xml(demo.model_xml)  # no state: the model's visibility as loaded (the old frames)
            loaded = env.model.site_rgba[:, 3].copy()
            alphas = []
            for st in demo.states:
                env.set_state(st)  # the rule: visibility from this state
                alphas.append(env.model.site_rgba[:, 3] > 0)
            alphas = np.array(alphas)
            old_states = np.broadcast_to(loaded > 0, alphas.shape)
            old_actions = np.broadcast_to(alphas[-1], alphas.shape)  # the end state's, on every frame
            changed_s = int(np.any(alphas != old_states, axis=1).sum())
            changed_a = int(np.any(alphas != old_actions, axis=1).sum())
            out["demos"] += 1
            out["frames"] += len(alphas)
            out["changed_states_replay"] += changed_s
            out["changed_actions_replay"] += changed_a
            out["demos_changed"] += int(changed_s > 0 or changed_a > 0)
        out["visual_sites"] = len(getattr(env._env.env, "visualization_sites_list", []))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos", type=Path, help="demo folder (make demos output: <suite>/<task>_demo.hdf5)")
    ap.add_argument("--json", type=Path, help="write the per-task counts here")
    ap.add_argument("--suite", action="append", help="audit only these suites (repeatable; default all)")
    args = ap.parse_args()
    files = sorted(
        p for p in args.demos.glob("*/*_demo.hdf5") if not args.suite or p.parent.name in args.suite
    )
    if not files:
        which = f" of {', '.join(args.suite)}" if args.suite else ""
        raise SystemExit(f"{args.demos}: no <suite>/*_demo.hdf5 files{which}")
    rows = [audit_file(p) for p in tqdm(files, desc="audit", unit="task")]
    rows.sort(key=lambda r: (r["suite"], r["task_index"]))
    table = Table(title="frames whose burner/site visibility the rule changes (recorded steps)")
    for col in ("suite", "task", "demos", "steps", "visual sites", "states replay", "actions replay"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r["suite"],
            str(r["task_index"]),
            str(r["demos"]),
            str(r["frames"]),
            str(r["visual_sites"]),
            str(r["changed_states_replay"]),
            str(r["changed_actions_replay"]),
        )
    Console().print(table)
    unchanged = [r for r in rows if not r["changed_states_replay"] and not r["changed_actions_replay"]]
    print(f"{len(unchanged)}/{len(rows)} tasks render the same frames as before in both replay modes")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(
            json.dumps({"command": "benchmarks/visual_states_audit.py", "tasks": rows}, indent=1) + "\n"
        )


if __name__ == "__main__":
    main()

"""Why did an episode fail? Runs one closed-loop episode of a policy and records every policy call (control
step, gripper position, the predicted command and dt) and, at the end, where each object of the task's goal
stands: for an ``on`` goal, the horizontal offset of the object from its target. A top-down plot shows the
gripper's path, its open/close commands and the goal objects (start and end).

    .venv/bin/python benchmarks/trace_episode.py data/sel6k/noprop --task 4 --init 0 --layout-seed 1 \\
        --out benchmarks/results/policy/select_libero_spatial_6k/traces

The episode is the evaluation's own (``vla4d_model.evaluate.Runner``: same reset seed, settling, step limit
and one torch thread), so the trace is of the episode ``vla4d-model eval`` logged.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

from vla4d_model.evaluate import Runner


def goal_objects(env) -> list[str]:
    names = set(env.object_bodies()) | set(env.fixture_bodies())
    return sorted({a for g in env.goal() for a in g[1:] if a in names})


def object_positions(env) -> dict[str, list[float]]:
    bodies = {**env.fixture_bodies(), **env.object_bodies()}
    return {n: np.round(env.body_pose(bodies[n])[0], 4).tolist() for n in goal_objects(env)}


def trace(checkpoint: Path, suite: str, task: int, init: int, layout_seed: int | None) -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the evaluation's workers run
    runner = Runner(checkpoint, suite, None, 20, layout_seed=layout_seed)
    calls: list[dict] = []
    act, start = runner.policy.act, {}

    def traced_act(state, language):
        cmds, dt = act(state, language)
        env = runner.env
        if not calls:
            start.update(object_positions(env))
        calls.append({
            "eef": np.round(env.proprio().eef_pos, 4).tolist(),
            "command": np.round(cmds[0], 3).tolist(),
            "dt": round(float(dt), 3),
        })
        return cmds, dt

    runner.policy.act = traced_act
    try:
        ep = runner.run(task, init)
        env = runner.env
        end = object_positions(env)
        offsets = {
            f"{g[1]} on {g[2]}": np.round(np.subtract(end[g[1]], end[g[2]])[:2], 4).tolist()
            for g in env.goal()
            if g[0] == "on" and g[1] in end and g[2] in end
        }
        goal = env.goal()
        language = runner.task.language
    finally:
        runner.close()
        torch.set_num_threads(threads)
    return {
        "checkpoint": str(checkpoint),
        "suite": suite,
        "task": task,
        "language": language,
        "init_state": init,
        "layout_seed": layout_seed,
        "success": ep.success,
        "steps": ep.steps,
        "goal": goal,
        "objects_start": start,
        "objects_end": end,
        "end_offset_xy_m": offsets,
        "calls": calls,
    }


def plot_trace(t: dict, path: Path) -> None:
    eef = np.array([c["eef"] for c in t["calls"]])
    grip = np.array([c["command"][6] for c in t["calls"]])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax.plot(eef[:, 1], eef[:, 0], "-", color="0.6", lw=1)
    ax.scatter(eef[:, 1], eef[:, 0], c=np.where(grip > 0, "tab:red", "tab:green"), s=10,
               label="policy call (red: close, green: open)")
    for name, p in t["objects_start"].items():
        ax.plot(p[1], p[0], "o", mfc="none", ms=10, label=f"{name} (start)")
    for name, p in t["objects_end"].items():
        ax.plot(p[1], p[0], "x", ms=10, label=f"{name} (end)")
    ax.set_xlabel("world y (m)")
    ax.set_ylabel("world x (m)")
    ax.invert_xaxis()
    ax.set_aspect("equal", "datalim")
    ax.legend(fontsize=6, loc="best")
    ax.set_title("top-down: gripper path and goal objects", fontsize=9)
    bx.plot(eef[:, 2], label="gripper z (m)")
    bx2 = bx.twinx()
    bx2.plot([c["dt"] for c in t["calls"]], color="tab:orange", lw=0.8, label="dt (s)")
    bx.set_xlabel("policy call")
    bx.set_ylabel("z (m)")
    bx2.set_ylabel("dt (s)")
    bx.set_title("height and predicted dt", fontsize=9)
    fig.suptitle(f"{t['suite']} task {t['task']} init {t['init_state']}"
                 f"{'' if t['layout_seed'] is None else ' (layout seed ' + str(t['layout_seed']) + ')'}: "
                 f"{'success' if t['success'] else 'failure'} after {t['steps']} steps", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, required=True)
    ap.add_argument("--init", type=int, required=True, help="episode index (a benchmark init state, or a "
                    "layout with --layout-seed)")
    ap.add_argument("--layout-seed", type=int, default=None, help="held-out layouts of our own (as eval's)")
    ap.add_argument("--out", type=Path, required=True, help="folder for task<T>_init<I>.{json,png}")
    a = ap.parse_args()
    t = trace(a.checkpoint, a.suite, a.task, a.init, a.layout_seed)
    a.out.mkdir(parents=True, exist_ok=True)
    stem = a.out / f"task{a.task}_init{a.init}"
    stem.with_suffix(".json").write_text(json.dumps(t, indent=1) + "\n")
    plot_trace(t, stem.with_suffix(".png"))
    print(json.dumps({k: t[k] for k in ("task", "init_state", "success", "steps", "end_offset_xy_m")}))


if __name__ == "__main__":
    main()

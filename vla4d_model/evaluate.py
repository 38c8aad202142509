"""Closed-loop evaluation of a policy in the real LIBERO environments: success rate and completion time.

LIBERO's protocol (``../shared/docs/METHODS.md``): per task, episodes start from the benchmark's fixed init
states; ~10 no-op steps let the objects settle; then the policy runs up to the suite's step limit (spatial 220,
object 280, goal 300, libero_10 520 control steps at 20 Hz) and an episode succeeds when ``check_success()``
holds after any step. Completion time (CT) is the simulated time from the policy's first step to success.

The policy is asked for an action, holds its command for the predicted duration dt (rounded to control
steps, at least one, at most ``max_hold`` steps; one step when the model has no dt), checking success after
every step, then observes again. Rendering happens only when the policy observes (every step for a model
with frame history), at the training dataset's resolution.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_data import sim
from vla4d_model.policy import Policy

FPS = 20.0  # LIBERO's control rate
SETTLE_STEPS = 10
NOOP = np.array([0, 0, 0, 0, 0, 0, -1.0])


@dataclass(frozen=True)
class EvalConfig:
    checkpoint: Path
    suite: str = "libero_spatial"
    tasks: tuple[int, ...] = ()  # task indices; empty = all 10 of the suite
    episodes: int = 10  # per task: benchmark init states 0..episodes-1 (LIBERO has 50 per task)
    max_steps: int | None = None  # override the suite's step limit (e.g. for a quick check)
    max_hold: int = 20  # most control steps one action is held
    out: Path | None = None  # write results.json and results.md here
    progress: bool = True


@dataclass
class Episode:
    task: int
    init_state: int
    success: bool
    steps: int  # control steps the policy ran (to success, or the limit)
    completion_time_s: float | None  # simulated seconds to success
    queries: int  # policy calls
    wall_s: float


def run_episode(env: sim.LiberoSim, policy: Policy, task: sim.TaskSpec, init: int, limit: int,
                max_hold: int) -> Episode:
    t0 = time.perf_counter()
    env.reset()
    env.set_init_state(init)
    env.forward()
    for _ in range(SETTLE_STEPS):
        env.step(NOOP)
    policy.reset()
    every_step = policy.cfg.history > 1
    steps = queries = 0
    success = False
    observed_at = -1
    while steps < limit and not success:
        if observed_at != steps:
            policy.observe(env.render(), steps / FPS)
            observed_at = steps
        cmd, dt = policy.act(env.proprio().state().astype(np.float32), task.language)
        queries += 1
        hold = int(np.clip(round(dt * FPS), 1, max_hold)) if policy.cfg.use_dt else 1
        for _ in range(min(hold, limit - steps)):
            env.step(cmd)
            steps += 1
            if env.check_success():
                success = True
                break
            if every_step and steps < limit:
                policy.observe(env.render(), steps / FPS)
                observed_at = steps
    return Episode(task.index, init, success, steps, round(steps / FPS, 3) if success else None, queries,
                   round(time.perf_counter() - t0, 2))


def summarize(episodes: list[Episode]) -> dict[str, Any]:
    def block(eps: list[Episode]) -> dict[str, Any]:
        ct = [e.completion_time_s for e in eps if e.success]
        return {"episodes": len(eps), "success_rate": round(100.0 * sum(e.success for e in eps) / len(eps), 2),
                "completion_time_s": round(float(np.mean(ct)), 3) if ct else None,
                "queries_per_episode": round(float(np.mean([e.queries for e in eps])), 2)}

    tasks = sorted({e.task for e in episodes})
    per_task = {str(t): block([e for e in episodes if e.task == t]) for t in tasks}
    overall = block(episodes)
    overall["success_rate_mean_over_tasks"] = round(float(np.mean([b["success_rate"] for b in per_task.values()])), 2)
    return {"overall": overall, "tasks": per_task}


def evaluate(cfg: EvalConfig) -> dict[str, Any]:
    """Runs the closed-loop evaluation; returns (and with ``out`` writes) the per-episode results and summary."""
    from tqdm import tqdm

    policy = Policy.load(cfg.checkpoint)
    size = policy.provenance.get("observation_size", [128, 128])
    tasks = [sim.get_task(cfg.suite, t) for t in (cfg.tasks or range(10))]
    episodes: list[Episode] = []
    bar = tqdm(total=len(tasks) * cfg.episodes, desc=f"eval {cfg.suite}", disable=not cfg.progress)
    for task in tasks:
        limit = cfg.max_steps or task.step_limit
        with sim.LiberoSim(task, sim.SimConfig(cameras=policy.cfg.cameras, height=size[0], width=size[1])) as env:
            for i in range(cfg.episodes):
                episodes.append(run_episode(env, policy, task, i, limit, cfg.max_hold))
                ok = sum(e.success for e in episodes)
                bar.set_postfix(success=f"{ok}/{len(episodes)}")
                bar.update(1)
    bar.close()
    result = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
              "summary": summarize(episodes), "episodes": [asdict(e) for e in episodes]}
    if cfg.out is not None:
        cfg.out.mkdir(parents=True, exist_ok=True)
        (cfg.out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
        (cfg.out / "results.md").write_text(format_markdown(result))
    return result


def format_markdown(result: dict[str, Any]) -> str:
    s = result["summary"]
    lines = [f"# Closed-loop evaluation: {result['config']['checkpoint']} on {result['config']['suite']}", "",
             "| task | episodes | success rate (%) | completion time (s) | policy calls / episode |", "|---|---|---|---|---|"]
    for t, b in s["tasks"].items():
        lines.append(f"| {t} | {b['episodes']} | {b['success_rate']} | {b['completion_time_s']} | "
                     f"{b['queries_per_episode']} |")
    o = s["overall"]
    lines.append(f"| all | {o['episodes']} | {o['success_rate']} | {o['completion_time_s']} | {o['queries_per_episode']} |")
    return "\n".join(lines) + "\n"

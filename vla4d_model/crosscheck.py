"""Cross-check of the two evaluation harnesses on one LeRobot checkpoint: vla4d's (``vla4d-model eval``) and
LeRobot's own (``lerobot-eval --env.type=libero``, run offline through ``vla4d lerobot-eval``).

:func:`trace`, observations: from each benchmark init state, both environments run the same commands (those
the checkpoint chooses on vla4d's observations: vla4d's trajectory), and at every step what each harness gives
the policy is compared: the 8-D state and both camera images after LeRobot's own processing
(``preprocess_observation``, then the LIBERO env processor) against what ``vla4d_model.lerobot_policy`` builds
from vla4d's frames; and the command the checkpoint chooses on LeRobot's observations (a second copy of the
policy, its own action queue) against the one it chose on vla4d's. :func:`outcomes`: both harnesses evaluate
the same init states with the same step limit; success per episode side by side.

Known differences, which :func:`trace` measures: robosuite's observation dict is sampled one physics substep
before a control step ends, while vla4d reads the state and renders after a forward of the reached state (as
its training frames were rendered); LeRobot's default step limit for libero_spatial is 280 (vla4d's and
OpenVLA's 220): :func:`outcomes` passes one limit to both. Run by ``benchmarks/harness_crosscheck.py``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np


def _lerobot_env(suite: str, task: int, size: tuple[int, int], limit: int) -> tuple[Any, Any]:
    """LeRobot's own LIBERO vector env (one env) and its env processor, as lerobot-eval builds them."""
    from lerobot.envs.configs import LiberoEnv
    from lerobot.envs.factory import make_env

    h, w = size
    cfg = LiberoEnv(
        task=suite, task_ids=[task], observation_height=h, observation_width=w, episode_length=limit
    )
    env = make_env(cfg, n_envs=1)[suite][task]
    pre, _post = cfg.get_env_processors()
    return env, pre


def trace(checkpoint: Path, suite: str, task_index: int, episodes: int, steps: int) -> dict[str, Any]:
    """Per init state 0..episodes-1 and step (at most ``steps``), the observation and command differences
    (see module doc); the summary has their medians and maxima."""
    import torch
    from lerobot.envs.utils import preprocess_observation

    from vla4d_data import sim
    from vla4d_data.interop.libero_layout import lerobot_state
    from vla4d_model.evaluate import EVAL_SEED, start_episode
    from vla4d_model.lerobot_policy import CheckpointError, LeRobotPolicy

    ours_pol, theirs_pol = LeRobotPolicy(checkpoint), LeRobotPolicy(checkpoint)
    if ours_pol.layout != "lerobot-libero":
        raise CheckpointError(f"{checkpoint}: trained on the {ours_pol.layout} layout; lerobot-eval feeds "
                              "LeRobot's LIBERO layout (vla4d export --layout lerobot-libero)")
    size = tuple(ours_pol.provenance["observation_size"])
    task = sim.get_task(suite, task_index)
    env = sim.LiberoSim(task, sim.SimConfig(cameras=ours_pol.cfg.cameras, height=size[0], width=size[1]))
    vec, env_pre = _lerobot_env(suite, task_index, size, steps + 1)
    rows: list[dict[str, Any]] = []
    try:
        for init in range(episodes):
            start_episode(env, init)  # vla4d's episode start
            # the k-th reset of LeRobot's env restores init state k; lerobot-eval seeds it EVAL_SEED + k
            raw, _ = vec.reset(seed=[EVAL_SEED + init])
            ours_pol.reset()
            theirs_pol.reset()
            for step in range(steps):
                ours_pol.observe(env.render(), step / 20.0)
                state = env.proprio().state().astype(np.float32)
                obs = preprocess_observation(raw)
                obs["task"] = [task.language]
                obs = env_pre(obs)
                d = np.abs(lerobot_state(state[None])[0] - obs["observation.state"][0].numpy())
                row: dict[str, Any] = {
                    "init_state": init,
                    "step": step,
                    "state_pos_mm": round(float(d[:3].max()) * 1000, 3),
                    "state_rot_mrad": round(float(d[3:6].max()) * 1000, 3),
                    "state_fingers_mm": round(float(d[6:].max()) * 1000, 3),
                }
                for key in ours_pol.cams:
                    a = (ours_pol.images[key][0] * 255).round()
                    b = (obs[key][0] * 255).round()
                    row[f"{key.rsplit('.', 1)[-1]}_mean_abs_level"] = round(float((a - b).abs().mean()), 3)
                cmd, _ = ours_pol.act(state, task.language)
                with torch.inference_mode():
                    theirs = theirs_pol.post(theirs_pol.policy.select_action(theirs_pol.pre(obs)))
                theirs_cmd = np.clip(np.asarray(theirs, np.float64).reshape(-1), -1.0, 1.0)
                row["command_l2"] = round(float(np.linalg.norm(cmd[0] - theirs_cmd)), 5)
                env.step(cmd[0])
                ours_done = env.check_success()
                env.forward()
                raw, _, _, _, info = vec.step(cmd[:1].astype(np.float32))
                theirs_done = bool(np.asarray(info["is_success"]).reshape(-1)[0])
                row["success_equal"] = ours_done == theirs_done
                rows.append(row)
                if ours_done or theirs_done:
                    break
    finally:
        env.close()
        vec.close()
    keys = [k for k in rows[0] if k not in ("init_state", "step", "success_equal")]
    summary: dict[str, Any] = {
        k: {"median": statistics.median(r[k] for r in rows), "max": max(r[k] for r in rows)} for k in keys
    }
    summary["success_flags_equal"] = all(r["success_equal"] for r in rows)
    return {"steps_compared": len(rows), "summary": summary, "rows": rows}


def outcomes(
    checkpoint: Path, suite: str, task: int, episodes: int, limit: int, out: Path, size: tuple[int, int]
) -> dict[str, Any]:
    """Both harnesses on init states 0..episodes-1 of one task with step limit ``limit``: success per
    episode (vla4d's evaluation into ``out/vla4d_eval``, lerobot-eval's into ``out/lerobot_eval``)."""
    venv = Path(sys.executable).parent
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    ours_dir, theirs_dir = out / "vla4d_eval", out / "lerobot_eval"
    ours_cmd = [str(venv / "vla4d-model"), "eval", str(checkpoint), "--suite", suite, "--task", str(task),
                "--episodes", str(episodes), "--max-steps", str(limit), "--out", str(ours_dir)]
    theirs_cmd = [str(venv / "vla4d"), "lerobot-eval", f"--policy.path={checkpoint}", "--env.type=libero",
                  f"--env.task={suite}", f"--env.task_ids=[{task}]", f"--env.observation_height={size[0]}",
                  f"--env.observation_width={size[1]}", f"--env.episode_length={limit}",
                  f"--eval.n_episodes={episodes}", "--eval.batch_size=1", "--policy.device=cpu",
                  f"--output_dir={theirs_dir}"]
    subprocess.run(ours_cmd, check=True, env=env)
    subprocess.run(theirs_cmd, check=True, env=env)
    lines = (ours_dir / "episodes.jsonl").read_text().splitlines()
    ours = {e["init_state"]: e for e in map(json.loads, lines)}
    info = json.loads((theirs_dir / "eval_info.json").read_text())
    (metrics,) = [p["metrics"] for p in info["per_task"] if int(p["task_id"]) == task]
    theirs = dict(enumerate(map(bool, metrics["successes"])))  # episode k: init state k (one env)
    rows = [
        {"init_state": i, "vla4d_success": ours[i]["success"], "vla4d_steps": ours[i]["steps"],
         "lerobot_success": theirs.get(i)}
        for i in range(episodes)
    ]
    return {
        "episodes": episodes,
        "step_limit": limit,
        "agree": sum(r["vla4d_success"] == r["lerobot_success"] for r in rows),
        "rows": rows,
        "commands": [" ".join(ours_cmd), " ".join(theirs_cmd)],
    }

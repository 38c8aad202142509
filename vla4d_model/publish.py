"""``vla4d-model publish``: a trained and evaluated policy as others get it: the checkpoint with a model
card in one folder, its evaluation with the training log and the exact commands in another, both small enough
to commit (``models/<name>/``, ``benchmarks/results/policy/<name>/``).

Nothing is published that could be mistaken for something else: the evaluation must be of exactly this
checkpoint (its ``eval_run.json`` hash) and complete (every task it names with the same number of episodes,
``results.json`` written at its end); the card says whether it is LIBERO's standard protocol (all 50 init
states of every task of the suite) or a smaller run. The train command is rebuilt from the checkpoint's
recorded configuration (``vla4d_model.cli.train_command``): it reproduces the training key, not a memory.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vla4d_model.evaluate import EPISODES_FILE, RUN_FILE, checkpoint_sha256
from vla4d_model.policy import POLICY_FILE, WEIGHTS_FILE

STANDARD_EPISODES = 50  # LIBERO's benchmark init states per task
SUITE_TASKS = 10
_MAX_VIDEO_BYTES = 8_000_000  # videos are copied while their total stays under this


class PublishError(ValueError):
    """The policy or evaluation cannot be published as it is; names the file and what is wrong."""


def _check_eval(policy_dir: Path, eval_dir: Path) -> dict[str, Any]:
    run_file, results_file = eval_dir / RUN_FILE, eval_dir / "results.json"
    for f in (run_file, results_file, eval_dir / EPISODES_FILE):
        if not f.is_file():
            raise PublishError(f"{f}: missing (is {eval_dir} a finished vla4d-model eval --out folder?)")
    run = json.loads(run_file.read_text())
    if run.get("checkpoint_sha256") != checkpoint_sha256(policy_dir):
        raise PublishError(f"{run_file}: evaluates another checkpoint than {policy_dir} (checkpoint_sha256)")
    result = json.loads(results_file.read_text())
    episodes = result["episodes"]
    logged = {(e["task"], e["init_state"]) for e in map(json.loads, (eval_dir / EPISODES_FILE).open())}
    if {(e["task"], e["init_state"]) for e in episodes} - logged:
        raise PublishError(f"{results_file}: episodes missing from {EPISODES_FILE}")
    per_task: dict[int, int] = {}
    for e in episodes:
        per_task[e["task"]] = per_task.get(e["task"], 0) + 1
    if len(set(per_task.values())) != 1:
        raise PublishError(f"{results_file}: tasks with unequal episode counts {per_task} (a partial run?)")
    n = next(iter(per_task.values()))
    starts = run.get("starts", "benchmark init states")
    result["protocol"] = {
        "tasks": sorted(per_task),
        "episodes_per_task": n,
        "starts": starts,
        "standard": (n, len(per_task), starts) == (STANDARD_EPISODES, SUITE_TASKS, "benchmark init states"),
    }
    return result


def publish(
    policy_dir: Path,
    eval_dir: Path,
    model_out: Path,
    results_out: Path,
    name: str,
    train_command: Callable[[dict[str, Any], str, str], list[str]],
) -> dict[str, Any]:
    """Copies the checkpoint (+ model card) to ``model_out`` and the evaluation, training log and commands to
    ``results_out``; returns what it wrote and the headline numbers. ``train_command(provenance, dataset,
    out)`` gives the argv that trains the checkpoint again."""
    policy_dir, eval_dir, model_out, results_out = map(Path, (policy_dir, eval_dir, model_out, results_out))
    for f in (POLICY_FILE, WEIGHTS_FILE, "train_log.json"):
        if not (policy_dir / f).is_file():
            raise PublishError(f"{policy_dir / f}: missing (not a finished vla4d-model train --out folder?)")
    result = _check_eval(policy_dir, eval_dir)
    policy = json.loads((policy_dir / POLICY_FILE).read_text())
    prov = policy.get("provenance", {})
    log = json.loads((policy_dir / "train_log.json").read_text())
    suite = result["config"]["suite"]
    proto = result["protocol"]
    dataset = dataset_path(prov, suite)
    try:
        train_cmd = shlex.join(train_command(prov, dataset, f"data/policy_{name}"))
    except ValueError as err:  # trained through the Python API with a setting the command lacks
        train_cmd = f"# not expressible as a vla4d-model train command ({err}); policy.json's provenance " \
            "holds its TrainConfig and ModelConfig"
    eval_argv = ["vla4d-model", "eval", str(model_out), "--suite", suite, "--episodes",
                 str(proto["episodes_per_task"]), "--workers", "0", "--out", f"data/eval_{name}"]
    if len(proto["tasks"]) != SUITE_TASKS:
        for t in proto["tasks"]:
            eval_argv += ["--task", str(t)]
    cfg = result["config"]
    if cfg.get("max_steps") is not None:
        eval_argv += ["--max-steps", str(cfg["max_steps"])]
    if cfg.get("max_hold", 20) != 20:
        eval_argv += ["--max-hold", str(cfg["max_hold"])]
    if cfg.get("layout_seed") is not None:
        eval_argv += ["--layout-seed", str(cfg["layout_seed"])]
    if cfg.get("layout_scale", 1.0) != 1.0:
        eval_argv += ["--layout-scale", f"{cfg['layout_scale']:g}"]
    train_hours = log["summary"]["wall_s"] / 3600 * (prov.get("train_config", {}).get("threads") or 1)
    eval_hours = sum(e["wall_s"] for e in result["episodes"]) / 3600
    overall = result["summary"]["overall"]
    facts = {
        "name": name,
        "suite": suite,
        "protocol": proto,
        "success_rate": overall["success_rate"],
        "success_rate_ci95": overall["success_rate_ci95"],
        "completion_time_s": overall["completion_time_s"],
        "parameters": log["summary"].get("parameters"),
        "train_cpu_hours": round(train_hours, 2),
        "eval_cpu_hours": round(eval_hours, 2),
        "data_command": data_command(dataset, suite),
        "train_command": train_cmd,
        "eval_command": shlex.join(eval_argv),
        "dataset_fingerprint": prov.get("dataset_fingerprint"),
        "checkpoint_sha256": checkpoint_sha256(policy_dir),
    }
    model_out.mkdir(parents=True, exist_ok=True)
    for f in (POLICY_FILE, WEIGHTS_FILE):
        shutil.copyfile(policy_dir / f, model_out / f)
    (model_out / "README.md").write_text(model_card(facts, result, prov))
    results_out.mkdir(parents=True, exist_ok=True)
    for f in ("results.json", "results.md", "results.png", EPISODES_FILE, RUN_FILE):
        if (eval_dir / f).is_file():
            shutil.copyfile(eval_dir / f, results_out / f)
    for f in ("train_log.json", "loss.png"):
        if (policy_dir / f).is_file():
            shutil.copyfile(policy_dir / f, results_out / f)
    videos = sorted((eval_dir / "videos").glob("*.mp4")) if (eval_dir / "videos").is_dir() else []
    total, kept = 0, []
    for v in videos:
        total += v.stat().st_size
        if total > _MAX_VIDEO_BYTES:
            break
        (results_out / "videos").mkdir(exist_ok=True)
        shutil.copyfile(v, results_out / "videos" / v.name)
        kept.append(v.name)
    facts["videos"] = kept
    (results_out / "commands.md").write_text(commands_md(facts))
    (results_out / "published.json").write_text(json.dumps(facts, indent=1) + "\n")
    return facts


def dataset_path(prov: dict[str, Any], suite: str) -> str:
    """The dataset the checkpoint was trained on, as a path under ``data/`` (the recorded one; an absolute
    path keeps its folder name), for the rebuilt train command."""
    recorded = prov.get("dataset") or (prov.get("train_config") or {}).get("dataset")
    if not recorded:
        return f"data/vla4d_{suite}_chunked"
    path = Path(recorded)
    return f"data/{path.name}" if path.is_absolute() else path.as_posix()


def data_command(dataset: str, suite: str) -> str:
    """The make command that builds ``dataset`` (the Makefile's names): `make baseline-data` for the
    model's own 64 px render (BASE_DEMOS when not 50, BASE_LAYOUT_SCALE when not 1, BASE_ACTION_NOISE when
    not 0, BASE_PLACE_DROP when not 0.01), otherwise a comment saying where it comes from."""
    m = re.fullmatch(
        rf"data/vla4d_{re.escape(suite)}_64nr(?:_d(\d+))?(?:_w([0-9.]+))?(?:_n([0-9.]+))?(?:_p(-?[0-9.]+))?"
        r"_chunked",
        dataset,
    )
    if m:
        return (
            f"make baseline-data SUITE={suite}"
            + (f" BASE_DEMOS={m[1]}" if m[1] else "")
            + (f" BASE_LAYOUT_SCALE={m[2]}" if m[2] else "")
            + (f" BASE_ACTION_NOISE={m[3]}" if m[3] else "")
            + (f" BASE_PLACE_DROP={m[4]}" if m[4] else "")
        )
    return f"# {dataset}: `make render`'s {suite} frames, chunked with `annotate chunk`"


def commands_md(facts: dict[str, Any]) -> str:
    p = facts["protocol"]
    if p["standard"]:
        scope = "LIBERO's standard protocol (all 50 benchmark init states of each of the 10 tasks)"
    else:
        n, tasks = p["episodes_per_task"], p["tasks"]
        scope = f"{n} init states per task, tasks {tasks}: NOT the standard protocol"
    lines = [
        f"# {facts['name']}: the exact commands",
        "",
        (
            f"Evaluation: {scope}. The train command is rebuilt from the checkpoint's recorded configuration "
            "(`vla4d-model publish`); the first command builds its dataset (render, then `annotate chunk`; "
            f"deterministic), fingerprint {facts['dataset_fingerprint']}."
        ),
        "",
        "```bash",
        facts.get("data_command", ""),
        facts["train_command"],
        facts["eval_command"],
        "```",
        "",
        (
            f"Training: {facts['train_cpu_hours']} CPU-hours; evaluation: {facts['eval_cpu_hours']} "
            "CPU-hours (the sum of the episodes' wall seconds, one thread each)."
        ),
        "",
    ]
    return "\n".join(lines)


def model_card(facts: dict[str, Any], result: dict[str, Any], prov: dict[str, Any]) -> str:
    p = facts["protocol"]
    lo, hi = facts["success_rate_ci95"]
    scope = "LIBERO's standard protocol" if p["standard"] else "not the standard protocol (a smaller run)"
    rows = []
    for t, b in result["summary"]["tasks"].items():
        ci = "-".join(str(x) for x in b["success_rate_ci95"])
        rows.append(f"| {t} | {b['episodes']} | {b['success_rate']} | {ci} | {b['completion_time_s']} |")
    versions = ", ".join(f"{k} {v}" for k, v in sorted(prov.get("versions", {}).items()))
    lines = [
        "---",
        "library_name: vla4d",
        "tags: [robotics, vision-language-action, libero, mujoco]",
        "---",
        "",
        f"# {facts['name']}",
        "",
        (
            f"The compact VLA-4D of vla4d ({facts['parameters']:,} parameters), trained from scratch on a "
            f"CPU on vla4d's re-rendered {facts['suite']} data (scripted-expert demos from seeded layouts; "
            "the benchmark's init states never enter training or model selection)."
        ),
        "",
        (
            f"**{facts['success_rate']}%** success (95% interval {lo}-{hi}%) over {len(result['episodes'])} "
            f"closed-loop episodes, {scope}; completion time {facts['completion_time_s']} s (simulated time "
            "to success, mean over the successes)."
        ),
        "",
        "| task | episodes | success rate (%) | 95% interval (%) | completion time (s) |",
        "|---|---|---|---|---|",
        *rows,
        "",
        "Evaluate it (the same episodes, the same results):",
        "",
        "```bash",
        facts["eval_command"],
        "```",
        "",
        "Train it again (the first command builds its dataset):",
        "",
        "```bash",
        facts["data_command"],
        facts["train_command"],
        "```",
        "",
        (
            f"Training {facts['train_cpu_hours']} CPU-hours, evaluation {facts['eval_cpu_hours']} CPU-hours. "
            f"Data fingerprint {facts['dataset_fingerprint']}; checkpoint sha256 "
            f"{facts['checkpoint_sha256']}; {versions}."
        ),
        "",
    ]
    return "\n".join(lines)

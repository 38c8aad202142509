"""The paper's ablation grid as one resumable run: every row trains (or finds its policy already trained),
evaluates (or resumes its episode log), and the tables are built from the committed evaluations with
:func:`vla4d_model.compare.compare` (paired McNemar tests, completion-time intervals).

A grid is a JSON file (``benchmarks/grids/*.json``)::

    {"suite": "libero_spatial", "dataset": "data/vla4d_libero_spatial_64nr_chunked",
     "train": {"steps": 7500, "batch_size": 32, ...},          # TrainConfig fields shared by every row
     "eval": {"episodes": 50, "workers": 0},                   # EvalConfig fields shared by every row
     "rows": {"full": {}, "no4d": {"model": {"fusion": "none"}},
              "spatial_only": {"model": {"temporal": false}, "eval": {"episodes": 20}}, ...},
     "tables": {"4D cues": ["full", "no4d", "spatial_only", "temporal_only"], ...}}

A row's ``model`` overrides :class:`ModelConfig` fields, its ``train`` / ``eval`` the shared settings (a
second seed: ``{"train": {"seed": 1}}``). Rows write ``<out>/<row>/`` (the policy) and ``<out>/<row>/eval/``
(with a store: ``<store>/<row>/eval/``); a row that is complete costs nothing on a rerun, so a killed grid is
started again with the same command. Each
table's first row is its reference. ``row.json`` records each row's measured cost (training wall seconds and
the sum of its episodes' wall seconds), which ``--plan`` uses to say what is left.

A grid outlives its machine through its **store** (``"store": "benchmarks/results/policy/grid_<suite>"``): a
committed folder that receives each finished row (``policy.json``, ``train_log.json``, ``row.json`` with the
checkpoint's hash and the data's fingerprint, ``eval/`` with the episode log, ``eval_run.json`` and results;
the weights of the rows in ``"store_weights"``, the main rows). A row found complete in the store is restored
into ``<out>`` and costs nothing, without the dataset at hand; a stored row trained with other options than
the grid file's, or evaluated under another protocol, is refused with the keys that differ. A row's episodes
are logged into the store as they finish, so a session's part of a long evaluation, committed, resumes on the
next machine: from the stored weights (main rows) without the dataset, or after retraining by the same command
(same ``<out>``), which gives the same bytes and so the checkpoint hash the episode log is keyed by.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_model.compare import compare, format_markdown
from vla4d_model.config import ModelConfig, differing_keys
from vla4d_model.evaluate import (
    EPISODES_FILE,
    RUN_FILE,
    EvalConfig,
    checkpoint_sha256,
    evaluate,
    logged_episodes,
    run_key,
)
from vla4d_model.policy import POLICY_FILE, WEIGHTS_FILE
from vla4d_model.train import TrainConfig, comparable, train, trajectory_key

ROW_FILE = "row.json"
TRAIN_LOG = "train_log.json"
STORED_EVAL = (EPISODES_FILE, RUN_FILE, "results.json", "results.md")


class GridError(ValueError):
    """A grid file that cannot run (unknown field, a table naming no row); names the file and the key."""


def load(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    spec = json.loads(path.read_text())
    for key in ("suite", "dataset", "rows", "tables"):
        if key not in spec:
            raise GridError(f"{path}: missing key {key!r}")
    train_fields = {f.name for f in fields(TrainConfig)} - {"dataset", "out", "model"}
    eval_fields = {f.name for f in fields(EvalConfig)} - {"checkpoint", "suite", "out"}
    model_fields = {f.name for f in fields(ModelConfig)}
    for scope, known in (("train", train_fields), ("eval", eval_fields)):
        bad = sorted(set(spec.get(scope, {})) - known)
        if bad:
            raise GridError(f"{path}: {scope}: unknown field(s) {', '.join(bad)}")
    for name, row in spec["rows"].items():
        for scope, known in (("model", model_fields), ("train", train_fields), ("eval", eval_fields)):
            bad = sorted(set(row.get(scope, {})) - known)
            if bad:
                raise GridError(f"{path}: rows.{name}.{scope}: unknown field(s) {', '.join(bad)}")
    for table, names in spec["tables"].items():
        missing = [n for n in names if n not in spec["rows"]]
        if missing or len(names) < 2:
            raise GridError(f"{path}: tables.{table}: needs two or more rows of 'rows'; unknown {missing}")
    unknown_weights = sorted(set(spec.get("store_weights", [])) - set(spec["rows"]))
    if unknown_weights:
        raise GridError(f"{path}: store_weights: no row(s) {', '.join(unknown_weights)}")
    spec["_path"] = str(path)
    return spec


def row_configs(spec: dict[str, Any], name: str, out: Path) -> tuple[TrainConfig, EvalConfig]:
    row = spec["rows"][name]
    folder = out / name
    train_cfg = TrainConfig(
        dataset=Path(spec["dataset"]),
        out=folder,
        model=ModelConfig(**row.get("model", {})),
        **{**spec.get("train", {}), **row.get("train", {})},
    )
    eval_cfg = EvalConfig(
        checkpoint=folder,
        suite=spec["suite"],
        out=folder / "eval",
        **{**spec.get("eval", {}), **row.get("eval", {})},
    )
    return train_cfg, eval_cfg


def store_of(spec: dict[str, Any]) -> Path | None:
    return Path(spec["store"]) if spec.get("store") else None


def _wanted_episodes(cfg: EvalConfig) -> set[tuple[int, int]]:
    return {(t, i) for t in (cfg.tasks or range(10)) for i in range(cfg.episodes)}


def _stored_row(spec: dict[str, Any], name: str, train_cfg: TrainConfig, eval_cfg: EvalConfig) -> str | None:
    """Whether the store holds row ``name``: None (not there), ``"complete"`` (its episodes cover the row's
    evaluation) or ``"partial"``; raises GridError for a stored row of other training options or another
    evaluation protocol."""
    store = store_of(spec)
    folder = store / name if store else None
    needed = [POLICY_FILE, TRAIN_LOG, ROW_FILE, *(f"eval/{f}" for f in STORED_EVAL)]
    if folder is None or not all((folder / f).is_file() for f in needed):
        return None
    record = json.loads((folder / ROW_FILE).read_text())
    _check_training(spec, name, folder, train_cfg)
    sha = record.get("checkpoint_sha256")
    if (folder / WEIGHTS_FILE).is_file() and checkpoint_sha256(folder) != sha:
        raise GridError(f"{folder}: {ROW_FILE}'s checkpoint_sha256 is not its policy's; delete {folder}")
    ran = json.loads((folder / "eval" / RUN_FILE).read_text())
    diff = differing_keys(run_key(eval_cfg, sha256=sha), ran)
    if diff:
        raise GridError(f"{folder}/eval: stored row {name!r} was evaluated otherwise than "
                        f"{spec['_path']} asks ({', '.join(diff)} differ); delete {folder} to rerun it")
    have = {(e.task, e.init_state) for e in logged_episodes(folder / "eval" / EPISODES_FILE)}
    return "complete" if _wanted_episodes(eval_cfg) <= have else "partial"


def _check_training(spec: dict[str, Any], name: str, folder: Path, train_cfg: TrainConfig) -> None:
    """Refuses a stored policy trained with other options than the grid file gives the row."""
    saved = json.loads((folder / POLICY_FILE).read_text()).get("provenance", {}).get("train_key") or {}
    saved = comparable({k: v for k, v in saved.items() if k != "cache"})
    diff = differing_keys(comparable(trajectory_key(train_cfg)), saved)
    if diff:
        raise GridError(f"{folder}: stored row {name!r} was trained with other options than "
                        f"{spec['_path']} gives it ({', '.join(diff)} differ); delete {folder} to rerun it")


def _stored_policy(spec: dict[str, Any], name: str, folder: Path, train_cfg: TrainConfig) -> dict | None:
    """The stored row's trained policy (weights included) into ``folder`` when it is there and is the row's:
    its training summary (an evaluation then needs no training and no dataset); None otherwise."""
    store = store_of(spec)
    src = store / name if store else None
    if src is None or not all((src / f).is_file() for f in (POLICY_FILE, WEIGHTS_FILE, TRAIN_LOG)):
        return None
    _check_training(spec, name, src, train_cfg)
    if not (folder / POLICY_FILE).is_file():
        _copy_files(src, folder, [POLICY_FILE, WEIGHTS_FILE, TRAIN_LOG])
    elif checkpoint_sha256(folder) != checkpoint_sha256(src):
        return None  # another policy here: train() refuses or accepts it
    return {**json.loads((folder / TRAIN_LOG).read_text())["summary"], "already_trained": True}


def _copy_files(src: Path, dst: Path, names: tuple[str, ...] | list[str]) -> None:
    for f in names:
        if (src / f).is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src / f, dst / f)


def _restore(spec: dict[str, Any], name: str, folder: Path) -> None:
    """The stored row into ``folder`` (a policy already there is left as it is: train and eval check it)."""
    src = store_of(spec) / name
    if not (folder / POLICY_FILE).is_file():
        _copy_files(src, folder, [POLICY_FILE, WEIGHTS_FILE, TRAIN_LOG])
    if not (folder / "eval" / RUN_FILE).is_file():
        _copy_files(src / "eval", folder / "eval", STORED_EVAL)
    _copy_files(src, folder, [ROW_FILE])


def _stored_weights(spec: dict[str, Any], name: str) -> list[str]:
    """The weights file when row ``name`` is a main row (``store_weights``), else nothing."""
    return [WEIGHTS_FILE] if name in spec.get("store_weights", []) else []


def _store_policy(spec: dict[str, Any], name: str, folder: Path) -> None:
    """A trained row's policy into the store (its weights too when it is a main row), before its evaluation
    starts there."""
    dst = store_of(spec) / name
    dst.mkdir(parents=True, exist_ok=True)
    _copy_files(folder, dst, [POLICY_FILE, TRAIN_LOG, *_stored_weights(spec, name)])


def adopt(spec: dict[str, Any], name: str, policy: str | Path, eval_dir: str | Path) -> dict[str, Any]:
    """Stores a row trained and evaluated outside the grid (e.g. the published model and its 500 episodes as
    the ``full`` row), after checking that it is the row: the same training options and evaluation protocol,
    its episodes those of this checkpoint. ``train_log.json`` is read beside the policy, else beside the
    evaluation (where ``vla4d-model publish`` puts it). Returns the row record."""
    policy, eval_dir = Path(policy), Path(eval_dir)
    if store_of(spec) is None:
        raise GridError(f"{spec['_path']}: no store to adopt row {name!r} into")
    if name not in spec["rows"]:
        raise GridError(f"{spec['_path']}: no row {name!r}")
    sha = checkpoint_sha256(policy)
    ran = json.loads((eval_dir / RUN_FILE).read_text())
    if ran.get("checkpoint_sha256") != sha:
        raise GridError(f"{eval_dir / RUN_FILE}: episodes of another checkpoint than {policy}")
    log_dir = policy if (policy / TRAIN_LOG).is_file() else eval_dir
    log = json.loads((log_dir / TRAIN_LOG).read_text())
    episodes = logged_episodes(eval_dir / EPISODES_FILE)
    prov = json.loads((policy / POLICY_FILE).read_text()).get("provenance", {})
    overall = json.loads((eval_dir / "results.json").read_text())["summary"]["overall"]
    record = {
        "row": name,
        "train_wall_s": log["summary"].get("wall_s"),
        "eval_wall_s": round(sum(e.wall_s for e in episodes), 1),
        "episodes": len(episodes),
        "success_rate": overall["success_rate"],
        "checkpoint_sha256": sha,
        "dataset_fingerprint": prov.get("dataset_fingerprint"),
        "adopted_from": {"policy": str(policy), "eval": str(eval_dir)},
    }
    dst = store_of(spec) / name
    staging = dst.with_name(f".{name}.adopting")
    shutil.rmtree(staging, ignore_errors=True)
    _copy_files(policy, staging, [POLICY_FILE, *_stored_weights(spec, name)])
    _copy_files(log_dir, staging, [TRAIN_LOG])
    _copy_files(eval_dir, staging / "eval", STORED_EVAL)
    (staging / ROW_FILE).write_text(json.dumps(record, indent=1) + "\n")
    train_cfg, eval_cfg = row_configs(spec, name, Path("."))
    try:
        state = _stored_row({**spec, "store": str(staging.parent)}, staging.name, train_cfg, eval_cfg)
    except GridError:
        shutil.rmtree(staging)
        raise
    if state != "complete":
        shutil.rmtree(staging)
        raise GridError(f"{eval_dir}: its episodes do not cover row {name!r}'s evaluation")
    shutil.rmtree(dst, ignore_errors=True)
    staging.rename(dst)
    return record


def run(spec: dict[str, Any], out: str | Path, rows: list[str] | None = None) -> dict[str, Any]:
    """Trains and evaluates every row (or ``rows``), skipping what is done here or in the store; returns
    {row: its row.json}."""
    out = Path(out)
    done = {}
    for name in rows or list(spec["rows"]):
        if name not in spec["rows"]:
            raise GridError(f"{spec['_path']}: no row {name!r}")
        train_cfg, eval_cfg = row_configs(spec, name, out)
        store = store_of(spec)
        if store is not None:  # episodes are logged into the store as they finish: a committed part resumes
            eval_cfg = replace(eval_cfg, out=store / name / "eval")
        if _stored_row(spec, name, train_cfg, eval_cfg) == "complete":
            _restore(spec, name, out / name)
            done[name] = json.loads((out / name / ROW_FILE).read_text())
            continue
        summary = _stored_policy(spec, name, out / name, train_cfg) or train(train_cfg)
        if store is not None:
            here, there = out / name / "eval", eval_cfg.out
            if (here / EPISODES_FILE).is_file() and not (there / EPISODES_FILE).is_file():
                _copy_files(here, there, STORED_EVAL)  # e.g. `make ablation`'s evaluation: resumed, not rerun
            (store / name / ROW_FILE).unlink(missing_ok=True)  # not complete until the record is written
            _store_policy(spec, name, out / name)
        result = evaluate(eval_cfg)
        record = {
            "row": name,
            "train_wall_s": summary.get("wall_s"),
            "eval_wall_s": round(sum(e["wall_s"] for e in result["episodes"]), 1),
            "episodes": len(result["episodes"]),
            "success_rate": result["summary"]["overall"]["success_rate"],
        }
        old = out / name / ROW_FILE
        if summary.get("already_trained") and old.is_file():  # keep the cost measured when it trained
            record["train_wall_s"] = json.loads(old.read_text()).get("train_wall_s")
        policy = json.loads((out / name / POLICY_FILE).read_text())
        record["checkpoint_sha256"] = checkpoint_sha256(out / name)
        record["dataset_fingerprint"] = policy.get("provenance", {}).get("dataset_fingerprint")
        old.write_text(json.dumps(record, indent=1) + "\n")
        if store is not None:
            (store / name / ROW_FILE).write_text(json.dumps(record, indent=1) + "\n")  # last: complete
        done[name] = record
    return done


def _eval_dir(spec: dict[str, Any], out: Path, name: str) -> Path | None:
    """Row ``name``'s finished evaluation: in ``out``, else in the store; None when neither has one."""
    store = store_of(spec)
    for folder in (out / name / "eval", *([store / name / "eval"] if store else [])):
        if (folder / "results.json").is_file():
            return folder
    return None


def tables(spec: dict[str, Any], out: str | Path, dest: str | Path) -> Path:
    """``tables.{md,json}`` in ``dest`` from the rows' evaluations in ``out`` (rows not evaluated yet are
    listed as missing)."""
    out, dest = Path(out), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"suite": spec["suite"], "grid": spec["_path"], "tables": {}}
    lines = [f"# Ablation tables, {spec['suite']} (grid {spec['_path']})", ""]
    for table, names in spec["tables"].items():
        evals = {n: _eval_dir(spec, out, n) for n in names}
        have = [n for n in names if evals[n] is not None]
        lines += [f"## {table}", ""]
        if len(have) < 2 or have[0] != names[0]:
            lines += [f"not evaluated yet: {', '.join(n for n in names if n not in have)}", ""]
            result["tables"][table] = {"missing": [n for n in names if n not in have]}
            continue
        cmp = compare([evals[n] for n in have])
        for r, n in zip(cmp["runs"], have, strict=True):
            r["row"] = n
        result["tables"][table] = cmp
        lines += format_markdown(cmp).splitlines()[1:] + [""]
        missing = [n for n in names if n not in have]
        if missing:
            lines += [f"not evaluated yet: {', '.join(missing)}", ""]
    (dest / "tables.md").write_text("\n".join(lines) + "\n")
    (dest / "tables.json").write_text(json.dumps(result, indent=1) + "\n")
    return dest


def plan(spec: dict[str, Any], out: str | Path) -> list[dict[str, Any]]:
    """Per row: done or not, its measured cost where it ran (``row.json``), and for the rest an estimate in
    CPU-hours from the rows measured so far: training (wall seconds x its threads) scales with steps x batch
    size, evaluation (the episodes' summed wall seconds, one thread each) with the episodes (tasks x episodes
    per task); a final ``total`` row sums what is left. Rows in the store count as done. No measured row: no
    estimate (``None``)."""
    out = Path(out)
    rows, per_sample, per_episode = [], [], []
    for name in spec["rows"]:
        rec = out / name / ROW_FILE
        if not rec.is_file() and store_of(spec) is not None:
            rec = store_of(spec) / name / ROW_FILE
        train_cfg, eval_cfg = row_configs(spec, name, out)
        samples = train_cfg.steps * train_cfg.batch_size
        episodes = len(eval_cfg.tasks or range(10)) * eval_cfg.episodes
        row = {"row": name, "train_samples": samples, "episodes": episodes}
        if rec.is_file():
            row.update(json.loads(rec.read_text()))
            row["done"] = True
            if row.get("train_wall_s"):  # CPU seconds: wall x the training's torch threads
                per_sample.append(row["train_wall_s"] * (train_cfg.threads or 1) / samples)
            if row.get("eval_wall_s") and row.get("episodes"):
                per_episode.append(row["eval_wall_s"] / row["episodes"])
        else:
            row["done"] = False
        rows.append(row)
    s_cost = float(np.median(per_sample)) if per_sample else None
    e_cost = float(np.median(per_episode)) if per_episode else None
    left = 0.0
    for row in rows:
        if row["done"]:
            continue
        t = None if s_cost is None else s_cost * row["train_samples"] / 3600
        e = None if e_cost is None else e_cost * row["episodes"] / 3600
        row["estimate_train_cpu_h"] = None if t is None else round(t, 2)
        row["estimate_eval_cpu_h"] = None if e is None else round(e, 2)
        left = None if left is None or t is None or e is None else left + t + e
    rows.append({"row": "total", "left_cpu_h": None if left is None else round(left, 1)})
    return rows

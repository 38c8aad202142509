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
second seed: ``{"train": {"seed": 1}}``). Rows write ``<out>/<row>/`` (the policy) and ``<out>/<row>/eval/``;
a row that is complete costs nothing on a rerun, so a killed grid is started again with the same command. Each
table's first row is its reference. ``row.json`` records each row's measured cost (training wall seconds and
the sum of its episodes' wall seconds), which ``--plan`` uses to say what is left.
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_model.compare import compare, format_markdown
from vla4d_model.config import ModelConfig
from vla4d_model.evaluate import EvalConfig, evaluate
from vla4d_model.train import TrainConfig, train

ROW_FILE = "row.json"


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


def run(spec: dict[str, Any], out: str | Path, rows: list[str] | None = None) -> dict[str, Any]:
    """Trains and evaluates every row (or ``rows``), skipping what is done; returns {row: its row.json}."""
    out = Path(out)
    done = {}
    for name in rows or list(spec["rows"]):
        if name not in spec["rows"]:
            raise GridError(f"{spec['_path']}: no row {name!r}")
        train_cfg, eval_cfg = row_configs(spec, name, out)
        summary = train(train_cfg)
        result = evaluate(eval_cfg)
        record = {
            "row": name,
            "train_wall_s": summary["wall_s"] if not summary.get("already_trained") else None,
            "eval_wall_s": round(sum(e["wall_s"] for e in result["episodes"]), 1),
            "episodes": len(result["episodes"]),
            "success_rate": result["summary"]["overall"]["success_rate"],
        }
        old = out / name / ROW_FILE
        if record["train_wall_s"] is None and old.is_file():  # keep the cost measured when it trained
            record["train_wall_s"] = json.loads(old.read_text()).get("train_wall_s")
        old.write_text(json.dumps(record, indent=1) + "\n")
        done[name] = record
    return done


def tables(spec: dict[str, Any], out: str | Path, dest: str | Path) -> Path:
    """``tables.{md,json}`` in ``dest`` from the rows' evaluations in ``out`` (rows not evaluated yet are
    listed as missing)."""
    out, dest = Path(out), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"suite": spec["suite"], "grid": spec["_path"], "tables": {}}
    lines = [f"# Ablation tables, {spec['suite']} (grid {spec['_path']})", ""]
    for table, names in spec["tables"].items():
        have = [n for n in names if (out / n / "eval" / "results.json").is_file()]
        lines += [f"## {table}", ""]
        if len(have) < 2 or have[0] != names[0]:
            lines += [f"not evaluated yet: {', '.join(n for n in names if n not in have)}", ""]
            result["tables"][table] = {"missing": [n for n in names if n not in have]}
            continue
        cmp = compare([out / n / "eval" for n in have])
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
    CPU-hours from the rows measured so far: training scales with steps x batch size, evaluation with the
    episodes (tasks x episodes per task); a final ``total`` row sums what is left. No measured row: no
    estimate (``None``)."""
    out = Path(out)
    rows, per_sample, per_episode = [], [], []
    for name in spec["rows"]:
        rec = out / name / ROW_FILE
        train_cfg, eval_cfg = row_configs(spec, name, out)
        samples = train_cfg.steps * train_cfg.batch_size
        episodes = len(eval_cfg.tasks or range(10)) * eval_cfg.episodes
        row = {"row": name, "train_samples": samples, "episodes": episodes}
        if rec.is_file():
            row.update(json.loads(rec.read_text()))
            row["done"] = True
            if row.get("train_wall_s"):
                per_sample.append(row["train_wall_s"] / samples)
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

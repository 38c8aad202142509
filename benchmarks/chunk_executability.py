"""Executability of each chunking method on LIBERO-format demos (the evidence behind the chunk defaults).

For every demo: chunk the kept (non-no-op) steps, execute each chunk's constant mean command open loop
from states[0], and score task success and end-effector path error against the recorded path; the
"recorded" (all actions as recorded) and "kept" (no-ops removed, unchunked) baselines separate chunking
error from replay drift. See `annotate.executability` for the exact protocol.

Run (one simulator process, physics only):
    .venv/bin/python benchmarks/chunk_executability.py --demos data/demos --per-suite 10 [--sweep]
Prints a table per suite and method and writes JSON + a Markdown table next to `--out`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from annotate import AweConfig, KeyframeConfig, TrendConfig
from annotate.executability import BASELINES, ExecConfig, Variant, measure_demo
from vla4d_data import sim
from vla4d_data.render.renderer import task_for
from vla4d_data.sources.libero_hdf5 import open_demo_file


def default_variants(methods: list[str]) -> list[Variant]:
    """Each named method with its defaults, labelled by the method name."""
    cfg = {"trend": TrendConfig(), "awe": AweConfig(), "keyframe": KeyframeConfig()}
    return [Variant(m, m, cfg[m]) for m in methods]


def sweep_variants() -> list[Variant]:
    """One factor at a time around the defaults: trend angle and max duration, AWE budget."""
    t = TrendConfig()
    out = [Variant(f"trend[angle={a:g}]", "trend", replace(t, angle_deg=a)) for a in (15.0, 40.0)]
    out += [Variant(f"trend[max={d:g}s]", "trend", replace(t, max_duration_s=d)) for d in (1.0, 2.0)]
    out += [Variant("awe[budget=0.01]", "awe", replace(AweConfig(), budget=0.01))]
    return out


def speed_sweep_variants() -> list[Variant]:
    """Trend's speed band: a tighter band splits acceleration ramps that the default band merges."""
    t = TrendConfig()
    out = [
        Variant(f"trend[speed={lo:g}-{hi:g}]", "trend", replace(t, speed_ratio=(lo, hi)))
        for lo, hi in ((0.67, 1.5), (0.8, 1.25))
    ]
    out += [
        Variant(
            "trend[speed=0.67-1.5,max=1s]", "trend", replace(t, speed_ratio=(0.67, 1.5), max_duration_s=1.0)
        )
    ]
    return out


def rest_sweep_variants() -> list[Variant]:
    """The remaining trend thresholds: rotation angle, the still-step norms, the rotation speed check."""
    t = TrendConfig()
    out = [Variant(f"trend[rot_angle={a:g}]", "trend", replace(t, rot_angle_deg=a)) for a in (15.0, 60.0)]
    out += [Variant(f"trend[eps={e:g}]", "trend", replace(t, trans_eps=e, rot_eps=e)) for e in (0.02, 0.1)]
    out += [Variant("trend[no_rot_speed]", "trend", replace(t, check_rot_speed=False))]
    return out


def pick_demos(root: Path, suite: str, per_suite: int) -> list[tuple[Path, str]]:
    """Up to `per_suite` (file, demo key) pairs, round-robin over the suite's task files (task order)."""
    files = sorted((root / suite).glob("*_demo.hdf5"))
    keys = {f: list(open_demo_file(f).demo_keys) for f in files}
    picked: list[tuple[Path, str]] = []
    r = 0
    while len(picked) < per_suite and any(len(k) > r for k in keys.values()):
        picked += [(f, keys[f][r]) for f in files if len(keys[f]) > r]
        r += 1
    return picked[:per_suite]


def summarise(rows: list[dict]) -> dict:
    """Means over episodes of one (suite, label): success %, path errors, chunk statistics."""

    def mean(k: str) -> float:
        return float(np.mean([r[k] for r in rows]))

    return {
        "episodes": len(rows),
        "success_pct": 100.0 * mean("success"),
        "success_in_plan_pct": 100.0 * mean("success_in_plan"),
        "path_err_mean_mm": mean("path_err_mean_mm"),
        "path_err_max_mm": mean("path_err_max_mm"),  # mean over episodes of each episode's max
        "path_err_worst_mm": float(max(r["path_err_max_mm"] for r in rows)),
        "final_err_mm": mean("final_err_mm"),
        "chunks": mean("n_chunks"),
        "frames_per_chunk": mean("frames_per_chunk"),
        "mean_dt_s": mean("mean_dt"),
    }


COLUMNS = [
    ("method", "{}"),
    ("episodes", "{}"),
    ("success_pct", "{:.0f}"),
    ("success_in_plan_pct", "{:.0f}"),
    ("path_err_mean_mm", "{:.1f}"),
    ("path_err_max_mm", "{:.1f}"),
    ("path_err_worst_mm", "{:.1f}"),
    ("chunks", "{:.1f}"),
    ("frames_per_chunk", "{:.2f}"),
    ("mean_dt_s", "{:.3f}"),
]
HEADERS = [
    "method",
    "eps",
    "succ %",
    "succ in plan %",
    "err mean mm",
    "err max mm",
    "worst mm",
    "chunks",
    "frames/chunk",
    "dt s",
]


def table_rows(summary: dict[str, dict]) -> list[list[str]]:
    return [
        [fmt.format(label if key == "method" else s[key]) for key, fmt in COLUMNS]
        for label, s in summary.items()
    ]


def print_table(suite: str, summary: dict[str, dict]) -> None:
    rows = [HEADERS] + table_rows(summary)
    w = [max(len(r[i]) for r in rows) for i in range(len(HEADERS))]
    print(f"\n{suite}")
    for r in rows:
        print("  ".join(c.rjust(w[i]) if i else c.ljust(w[i]) for i, c in enumerate(r)))


def markdown(result: dict) -> str:
    lines = ["# Chunk executability", "", f"Command: `{result['command']}`", "", result["protocol"], ""]
    for suite, summary in result["summary"].items():
        lines += [f"## {suite}", "", "| " + " | ".join(HEADERS) + " |", "|" + "---|" * len(HEADERS)]
        lines += ["| " + " | ".join(r) + " |" for r in table_rows(summary)]
        lines.append("")
    if result["failures"]:
        lines += ["## Demos that could not be measured", ""]
        lines += [f"- {f['suite']} {f['file']} {f['demo']}: {f['error']}" for f in result["failures"]]
    return "\n".join(lines) + "\n"


PROTOCOL = (
    "Per demo: recorded eef path from set_state on every recorded state; OpenVLA no-op rule drops steps; "
    "each method chunks the K kept steps at 20 Hz; from states[0] (demo's own model, restored with "
    "reset_from_xml as recorded: the `recorded` baseline is exact) each chunk's mean spatial action + "
    "gripper command is held for its step count, "
    "open loop. Baselines: `recorded` = all T recorded actions, `kept` = the K kept actions unchunked. "
    "Path error = ||executed - recorded|| eef position before each executed step vs the matching recorded "
    "step (kept[i]; t for `recorded`), mm; `err max` is the mean over episodes of each episode's max, "
    "`worst` the max over episodes. `succ %` = check_success at any step of the plan or of up to "
    "`hold_steps` extra steps holding the pose with the last gripper command (LIBERO evaluation stops at the "
    "first success; the removed no-ops gave the recording that settling time); `succ in plan %` counts only "
    "the plan's own steps."
)


def run(args: argparse.Namespace, on_suite=None) -> dict:
    variants = default_variants(args.methods) + (sweep_variants() if args.sweep else [])
    variants += speed_sweep_variants() if args.sweep_speed else []
    variants += rest_sweep_variants() if args.sweep_rest else []
    cfg = ExecConfig(hold_steps=args.hold_steps)
    per_suite: dict[str, dict[str, list[dict]]] = {}
    episodes: list[dict] = []
    failures: list[dict] = []
    t0 = time.time()
    for suite in args.suite:
        picked = pick_demos(args.demos, suite, args.per_suite)
        if not picked:
            print(f"{suite}: no demos under {args.demos / suite}, skipped")
            continue
        by_label: dict[str, list[dict]] = defaultdict(list)
        envs: dict[Path, sim.LiberoSim] = {}
        for f, key in picked:
            df = open_demo_file(f)
            task = task_for(df)
            if f not in envs:
                for e in envs.values():  # one env alive at a time: demos are grouped by file
                    e.close()
                envs = {f: sim.LiberoSim(task, sim.SimConfig(render=False))}
            demo = df[key]
            ts = time.time()
            try:
                results = measure_demo(
                    envs[f],
                    demo.actions,
                    demo.states,
                    demo.model_xml,
                    variants,
                    cfg,
                    baselines=() if args.no_baselines else BASELINES,
                )
            except (ValueError, sim.SimError) as exc:  # recorded in the report; the run exits non-zero
                failures.append({"suite": suite, "file": f.name, "demo": key, "error": str(exc)})
                print(f"  {suite} {task.index} {key}: FAILED {exc}")
                continue
            for ex in results:
                row = {"suite": suite, "task": task.name, "task_index": task.index, "demo": key, **asdict(ex)}
                by_label[ex.label].append(row)
                episodes.append(row)
            brief = " ".join(
                f"{ex.label}:{'S' if ex.success else 'F'}/{ex.path_err_mean_mm:.0f}mm" for ex in results
            )
            print(
                f"  {suite} t{task.index} {key} T={demo.num_samples} ({time.time() - ts:.0f}s) {brief}",
                flush=True,
            )
        for e in envs.values():
            e.close()
        per_suite[suite] = {label: summarise(rows) for label, rows in by_label.items()}
        print_table(suite, per_suite[suite])
        if on_suite is not None:  # partial results survive an interrupted run
            on_suite(_result(args, cfg, variants, per_suite, failures, episodes, t0))
    overall_rows: dict[str, list[dict]] = defaultdict(list)
    for r in episodes:
        overall_rows[r["label"]].append(r)
    if len(per_suite) > 1:
        per_suite["all"] = {label: summarise(rows) for label, rows in overall_rows.items()}
        print_table("all", per_suite["all"])
    return _result(args, cfg, variants, per_suite, failures, episodes, t0)


def _result(args, cfg, variants, per_suite, failures, episodes, t0) -> dict:
    return {
        "command": " ".join(["benchmarks/chunk_executability.py"] + args.argv),
        "protocol": PROTOCOL,
        "config": {
            "exec": asdict(cfg),
            "baselines": [] if args.no_baselines else list(BASELINES),
            "variants": [
                {"label": v.label, "method": v.method, "config": asdict(v.config)} for v in variants
            ],
        },
        "versions": sim.versions(),
        "seconds": round(time.time() - t0, 1),
        "summary": dict(per_suite),
        "failures": list(failures),
        "episodes": list(episodes),
    }


def write(result: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(result))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", type=Path, required=True, help="folder with <suite>/<task>_demo.hdf5")
    p.add_argument("--suite", nargs="+", default=list(sim.SUITES), choices=sim.SUITES)
    p.add_argument("--per-suite", type=int, default=10, help="demos per suite (round-robin over tasks)")
    p.add_argument(
        "--methods", nargs="+", default=["trend", "awe", "keyframe"], choices=["trend", "awe", "keyframe"]
    )
    p.add_argument(
        "--sweep", action="store_true", help="add trend angle/max-duration and AWE budget variants"
    )
    p.add_argument("--sweep-speed", action="store_true", help="add trend speed-band variants")
    p.add_argument(
        "--sweep-rest",
        action="store_true",
        help="add trend rotation-angle, still-norm and rotation-speed variants",
    )
    p.add_argument("--no-baselines", action="store_true", help="skip the recorded / kept baselines")
    p.add_argument("--hold-steps", type=int, default=ExecConfig().hold_steps)
    p.add_argument("--out", type=Path, default=Path("benchmarks/results/chunk_executability.json"))
    args = p.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    result = run(args, on_suite=lambda r: write(r, args.out))
    write(result, args.out)
    print(f"\nwrote {args.out} and {args.out.with_suffix('.md')} ({result['seconds']:.0f} s)")
    return 1 if result["failures"] else 0


if __name__ == "__main__":
    raise SystemExit(main())

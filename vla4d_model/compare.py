"""Side-by-side comparison of closed-loop evaluations (``vla4d-model eval --out`` folders): an ablation table.

The runs must have played the same episodes (suite, tasks, benchmark init states, step limit): LIBERO's init
states are fixed, so each episode of one run has a twin in the other, and two runs are compared on those pairs
with an exact McNemar test (the episodes only one of the two solved: under "no difference" each is equally
likely to be either's, so the count is Binomial(n, 1/2)). With 50 episodes per run, two success rates 20
points apart can still be chance; the test says how likely, the per-run 95% intervals say how wide each
estimate is.

Each run is labelled by how its policy's config differs from the other runs' (e.g. ``fusion=none``), or by its
folder when the configs are the same or its checkpoint is gone.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_model.config import ModelConfig, differing_keys
from vla4d_model.evaluate import RUN_FILE, Episode, summarize


class CompareError(ValueError):
    """The evaluations cannot be compared (missing results, different episodes); names the folder."""


def load_run(folder: str | Path) -> dict[str, Any]:
    """One evaluation folder: its results.json, with the episodes as ``Episode`` and the policy config if
    found."""
    folder = Path(folder)
    path = folder / "results.json"
    if not path.is_file():
        raise CompareError(f"{path}: not found (is {folder} a finished `vla4d-model eval --out` folder?)")
    result = json.loads(path.read_text())
    try:
        episodes = [Episode(**e) for e in result["episodes"]]
        suite = result["config"]["suite"]
    except (KeyError, TypeError) as err:
        raise CompareError(f"{path}: not an evaluation result ({err})") from err
    run_key = json.loads((folder / RUN_FILE).read_text()) if (folder / RUN_FILE).is_file() else {}
    policy = Path(result["config"].get("checkpoint", "")) / "policy.json"
    # as the policy runs: fields a policy.json predates take their recorded (LEGACY) or default values
    config = None
    if policy.is_file():
        config = ModelConfig.from_dict(json.loads(policy.read_text())["config"]).to_dict()
    return {
        "folder": folder,
        "suite": suite,
        "episodes": episodes,
        "max_steps": run_key.get("max_steps"),
        "config": config,
    }


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant pairs (episodes solved by only one of two runs)."""
    from scipy.stats import binomtest

    n = only_a + only_b
    return 1.0 if n == 0 else float(binomtest(only_a, n, 0.5).pvalue)


def labels(runs: list[dict[str, Any]]) -> list[str]:
    """Per run: the config keys whose values differ between the runs (``fusion=none``), else its folder
    name."""
    configs = [r["config"] for r in runs]
    if all(c is not None for c in configs):
        keys = differing_keys(*configs)
        if keys:
            out = [", ".join(f"{k}={c.get(k)}" for k in keys) for c in configs]
            if len(set(out)) == len(out):
                return out
    return [str(r["folder"]) for r in runs]


def compare(folders: list[str | Path]) -> dict[str, Any]:
    """Compares evaluations of the same episodes; returns per run its label and summary, and the paired tests
    of every later run against the first.

    Raises:
        CompareError: fewer than two runs, a folder without results, or runs of different episodes.
    """
    if len(folders) < 2:
        raise CompareError("compare needs at least two evaluation folders")
    runs = [load_run(f) for f in folders]
    first = runs[0]
    keys0 = [(e.task, e.init_state) for e in first["episodes"]]
    for r in runs[1:]:
        for what in ("suite", "max_steps"):
            if r[what] != first[what]:
                raise CompareError(
                    f"{r['folder']}: {what} {r[what]!r}, but {first['folder']} has {first[what]!r}"
                )
        keys = [(e.task, e.init_state) for e in r["episodes"]]
        if sorted(keys) != sorted(keys0):
            missing, extra = sorted(set(keys0) - set(keys)), sorted(set(keys) - set(keys0))
            raise CompareError(
                f"{r['folder']}: other episodes than {first['folder']} (missing (task, init) "
                f"{missing[:5]}, extra {extra[:5]})"
            )
    names = labels(runs)
    out: dict[str, Any] = {
        "suite": first["suite"],
        "episodes": len(keys0),
        "runs": [
            {"label": n, "folder": str(r["folder"]), "summary": summarize(r["episodes"])}
            for n, r in zip(names, runs, strict=True)
        ],
        "paired": [],
    }
    won0 = {(e.task, e.init_state): e.success for e in first["episodes"]}
    for n, r in zip(names[1:], runs[1:], strict=True):
        won = {(e.task, e.init_state): e.success for e in r["episodes"]}
        only_first = sum(won0[k] and not won[k] for k in keys0)
        only_this = sum(won[k] and not won0[k] for k in keys0)
        out["paired"].append(
            {
                "run": n,
                "against": names[0],
                "both": sum(won0[k] and won[k] for k in keys0),
                "neither": sum(not won0[k] and not won[k] for k in keys0),
                f"only {names[0]}": only_first,
                f"only {n}": only_this,
                "mcnemar_p": round(mcnemar_exact(only_first, only_this), 4),
            }
        )
    return out


def format_markdown(result: dict[str, Any]) -> str:
    runs = result["runs"]
    tasks = list(runs[0]["summary"]["tasks"])
    lines = [
        f"# {result['suite']}: {len(runs)} evaluations of the same {result['episodes']} episodes",
        "",
        "| run | success rate (%) | 95% interval (%) | completion time (s) | policy calls / episode |",
        "|---|---|---|---|---|",
    ]
    for r in runs:
        o = r["summary"]["overall"]
        lo, hi = o["success_rate_ci95"]
        lines.append(
            f"| {r['label']} | {o['success_rate']} | {lo}-{hi} | {o['completion_time_s']} | "
            f"{o['queries_per_episode']} |"
        )
    lines += [
        "",
        "Success rate (%) per task:",
        "",
        "| task | " + " | ".join(r["label"] for r in runs) + " |",
        "|---|" + "---|" * len(runs),
    ]
    for t in tasks:
        lines.append(
            f"| {t} | " + " | ".join(str(r["summary"]["tasks"][t]["success_rate"]) for r in runs) + " |"
        )
    if result["paired"]:
        lines += ["", "Paired by episode (same task and init state), exact McNemar test:", ""]
        for p in result["paired"]:
            a, b = p["against"], p["run"]
            lines.append(
                f"- {b} vs {a}: both solved {p['both']}, neither {p['neither']}, only {a} "
                f"{p[f'only {a}']}, only {b} {p[f'only {b}']}; p = {p['mcnemar_p']}"
            )
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: Path) -> Path:
    """Per-task success rates of the runs side by side, with their 95% intervals, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = result["runs"]
    tasks = [*runs[0]["summary"]["tasks"], "all"]
    x = np.arange(len(tasks))
    w = 0.8 / len(runs)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.9 * len(tasks) + 2), 3.4), constrained_layout=True)
    for i, r in enumerate(runs):
        blocks = [r["summary"]["tasks"][t] for t in tasks[:-1]] + [r["summary"]["overall"]]
        sr = np.array([b["success_rate"] for b in blocks])
        ci = np.array([b["success_rate_ci95"] for b in blocks])
        pos = x - 0.4 + w * (i + 0.5)
        ax.bar(pos, sr, w, label=r["label"])
        ax.errorbar(
            pos, sr, yerr=np.stack([sr - ci[:, 0], ci[:, 1] - sr]), fmt="none", ecolor="k", capsize=2, lw=0.8
        )
    ax.set_xticks(x, tasks), ax.set_ylim(0, 100), ax.set_xlabel("task"), ax.set_ylabel("success rate (%)")
    ax.set_title(f"{result['suite']}: {result['episodes']} episodes per run")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write(result: dict[str, Any], out: str | Path) -> Path:
    """compare.{json,md,png} into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "compare.md").write_text(format_markdown(result))
    plot(result, out / "compare.png")
    return out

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
from vla4d_model.evaluate import RUN_FILE, Episode
from vla4d_model.results import summarize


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
        "starts": run_key.get("starts", "benchmark init states"),  # before the key had it: the benchmark's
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
        for what in ("suite", "max_steps", "starts"):
            if r[what] != first[what]:
                raise CompareError(
                    f"{r['folder']}: {what} {r[what]!r}, but {first['folder']} has {first[what]!r}"
                )
        if not set(keys0) & {(e.task, e.init_state) for e in r["episodes"]}:
            raise CompareError(
                f"{r['folder']}: no episode (task, init state) in common with {first['folder']}"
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
    ep0 = {(e.task, e.init_state): e for e in first["episodes"]}
    for n, r in zip(names[1:], runs[1:], strict=True):
        ep = {(e.task, e.init_state): e for e in r["episodes"]}
        shared = [k for k in keys0 if k in ep]  # the first run's order
        won0 = {k: ep0[k].success for k in shared}
        won = {k: ep[k].success for k in shared}
        only_first = sum(won0[k] and not won[k] for k in shared)
        only_this = sum(won[k] and not won0[k] for k in shared)
        both = [k for k in shared if won0[k] and won[k]]
        out["paired"].append(
            {
                "run": n,
                "against": names[0],
                "paired_episodes": len(shared),
                "both": len(both),
                "neither": sum(not won0[k] and not won[k] for k in shared),
                f"only {names[0]}": only_first,
                f"only {n}": only_this,
                # three significant figures: a small p reads as 2.43e-06, not 0.0
                "mcnemar_p": float(f"{mcnemar_exact(only_first, only_this):.3g}"),
                # completion time of this run minus the first's, on the episodes both solved
                "completion_time_diff_s": bootstrap_mean_diff(
                    [ep[k].completion_time_s - ep0[k].completion_time_s for k in both]
                ),
            }
        )
    return out


def bootstrap_mean_diff(diffs: list[float], resamples: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """Mean of paired differences with a percentile-bootstrap 95% interval (seeded: the same bytes every run);
    ``None`` values where there is no pair."""
    d = np.asarray(diffs, dtype=np.float64)
    if d.size == 0:
        return {"n": 0, "mean": None, "ci95": None}
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, (resamples, d.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return {
        "n": int(d.size),
        "mean": round(float(d.mean()), 3),
        "ci95": [round(float(lo), 3), round(float(hi), 3)],
    }


def format_markdown(result: dict[str, Any]) -> str:
    runs = result["runs"]
    tasks = list(runs[0]["summary"]["tasks"])
    lines = [
        f"# {result['suite']}: {len(runs)} evaluations, paired on the episodes they share",
        "",
        "| run | episodes | success rate (%) | 95% interval (%) | completion time (s) | policy calls / ep. |",
        "|---|---|---|---|---|---|",
    ]
    for r in runs:
        o = r["summary"]["overall"]
        lo, hi = o["success_rate_ci95"]
        lines.append(
            f"| {r['label']} | {o['episodes']} | {o['success_rate']} | {lo}-{hi} | "
            f"{o['completion_time_s']} | {o['queries_per_episode']} |"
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
        lines += [
            "",
            "Paired by episode (same task and init state): exact McNemar test; completion-time difference on",
            "the episodes both solved, mean with a bootstrap 95% interval:",
            "",
        ]
        for p in result["paired"]:
            a, b = p["against"], p["run"]
            ct = p["completion_time_diff_s"]
            ct_text = (
                "no episode solved by both"
                if not ct["n"]
                else (
                    f"completion time {ct['mean']:+.3f} s ({ct['ci95'][0]:+.3f} to {ct['ci95'][1]:+.3f})"
                    f" over {ct['n']}"
                )
            )
            lines.append(
                f"- {b} vs {a} ({p['paired_episodes']} paired episodes): both solved {p['both']}, neither "
                f"{p['neither']}, only {a} {p[f'only {a}']}, only {b} {p[f'only {b}']}; "
                f"p = {p['mcnemar_p']}; {ct_text}"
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

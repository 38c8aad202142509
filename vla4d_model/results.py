"""A closed-loop evaluation's summary and how it is shown: success rate with its exact 95% interval and
completion time, per task and overall (``summarize``), as a markdown table and as a PNG of bars."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vla4d_model.placements import AT_TARGET_M, FAILURE_STAGES, LIFTED_M, failure_stage


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial confidence interval (percent) for k successes in n episodes."""
    from scipy.stats import beta

    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return round(100 * lo, 1), round(100 * hi, 1)


def summarize(episodes: list[Any]) -> dict[str, Any]:
    """Per task and overall, from episodes with ``task``, ``success``, ``completion_time_s`` and ``queries``
    (``vla4d_model.evaluate.Episode``)."""

    def block(eps: list[Any]) -> dict[str, Any]:
        ct = [e.completion_time_s for e in eps if e.success]
        k = sum(e.success for e in eps)
        out = {
            "episodes": len(eps),
            "success_rate": round(100.0 * k / len(eps), 2),
            "success_rate_ci95": list(clopper_pearson(k, len(eps))),
            "completion_time_s": round(float(np.mean(ct)), 3) if ct else None,
            "queries_per_episode": round(float(np.mean([e.queries for e in eps])), 2),
        }
        stages = [failure_stage(getattr(e, "placements", None)) for e in eps if not e.success]
        if any(s is not None for s in stages):  # episodes that recorded how far they got
            out["failures"] = {name: stages.count(name) for name in FAILURE_STAGES}
        return out

    tasks = sorted({e.task for e in episodes})
    per_task = {str(t): block([e for e in episodes if e.task == t]) for t in tasks}
    overall = block(episodes)
    overall["success_rate_mean_over_tasks"] = round(
        float(np.mean([b["success_rate"] for b in per_task.values()])), 2
    )
    return {"overall": overall, "tasks": per_task}


def format_markdown(result: dict[str, Any]) -> str:
    s = result["summary"]
    lines = [
        f"# Closed-loop evaluation: {result['config']['checkpoint']} on {result['config']['suite']}",
        "",
        (
            "| task | episodes | success rate (%) | 95% interval (%) | completion time (s) | policy calls / "
            "episode |"
        ),
        "|---|---|---|---|---|---|",
    ]
    rows = [*s["tasks"].items(), ("all", s["overall"])]
    for t, b in rows:
        lo, hi = b["success_rate_ci95"]
        lines.append(
            f"| {t} | {b['episodes']} | {b['success_rate']} | {lo}-{hi} | {b['completion_time_s']} | "
            f"{b['queries_per_episode']} |"
        )
    if "failures" in s["overall"]:
        lines += [
            "",
            (
                "Failures by how far they got (the goal's first placement, read from the simulator):"
                f" not lifted (the object rose < {LIFTED_M * 100:g} cm), lifted (ended away from the target),"
                f" at target (its centre ended within {AT_TARGET_M * 100:g} cm of the target's, horizontally)"
            ),
            "",
            "| task | failures | not lifted | lifted | at target |",
            "|---|---|---|---|---|",
        ]
        for t, b in rows:
            f = b.get("failures")
            if f is not None:
                n = sum(f.values())
                lines.append(f"| {t} | {n} | {f['not_lifted']} | {f['lifted']} | {f['at_target']} |")
    return "\n".join(lines) + "\n"


def plot(result: dict[str, Any], path: Path) -> Path:
    """Per-task success rate (with its 95% interval) and completion time, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = result["summary"]["tasks"]
    names = list(tasks)
    x = np.arange(len(names))
    sr = np.array([tasks[t]["success_rate"] for t in names])
    ci = np.array([tasks[t]["success_rate_ci95"] for t in names]).reshape(-1, 2)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(max(6.0, 1.0 * len(names) + 3), 3.2), constrained_layout=True)
    a1.bar(x, sr, color="tab:blue")
    a1.errorbar(x, sr, yerr=np.stack([sr - ci[:, 0], ci[:, 1] - sr]), fmt="none", ecolor="k", capsize=3, lw=1)
    a1.set_xticks(x, names), a1.set_ylim(0, 100), a1.set_xlabel("task"), a1.set_ylabel("success rate (%)")
    o = result["summary"]["overall"]
    a1.set_title(f"{result['config']['suite']}: {o['success_rate']}% of {o['episodes']} episodes")
    ct = [tasks[t]["completion_time_s"] for t in names]
    a2.bar(x, [c or 0 for c in ct], color="tab:green")
    a2.set_xticks(x, names), a2.set_xlabel("task"), a2.set_ylabel("completion time of successes (s)")
    a2.set_title(f"mean {o['completion_time_s']} s" if o["completion_time_s"] is not None else "no successes")
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

"""Statistics of a chunk annotation: compression, dt distribution, and how far a constant action is off.

Pure functions on arrays (`chunk_stats`) plus the rich table and histogram used by `annotate stats`.

The deviation of a chunk is measured on the 6 spatial action dims: for every frame t of chunk c and
dim d, |a[t, d] - mean_c[d]|, where mean_c is the chunk's constant action (`chunk_actions`). "dev_mean"
is the mean over all those (frame, dim) entries, "dev_max" their maximum. The gripper is excluded: it is
constant within a chunk by construction.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from annotate.chunking.labels import chunk_actions, chunk_lengths

PERCENTILES = (10, 25, 50, 75, 90)


@dataclass(frozen=True)
class EpisodeChunks:
    """What `chunk_stats` needs of one episode."""

    task: str
    actions: np.ndarray  # (T, 7)
    starts: np.ndarray  # (n_chunks,)


def _episode_parts(ep: EpisodeChunks, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Chunk lengths (n_chunks,) and absolute deviations (T, 6) of one episode."""
    T = ep.actions.shape[0]
    lengths = chunk_lengths(ep.starts, T)
    means = chunk_actions(ep.actions, ep.starts, fps)[:, :6]  # (n_chunks, 6)
    dev = np.abs(ep.actions[:, :6] - np.repeat(means, lengths, axis=0))  # (T, 6)
    return lengths, dev


def _summary(lengths: list[np.ndarray], devs: list[np.ndarray], fps: float) -> dict:
    n = np.concatenate(lengths)
    dev = np.concatenate(devs)
    dt = n / fps
    pct = np.percentile(dt, PERCENTILES)
    values, counts = np.unique(n, return_counts=True)
    return {
        "episodes": len(lengths),
        "frames": int(n.sum()),
        "chunks": int(n.size),
        "frames_per_chunk": float(n.sum() / n.size),
        "dt_mean": float(dt.mean()),
        "dt_min": float(dt.min()),
        "dt_max": float(dt.max()),
        **{f"dt_p{p}": float(v) for p, v in zip(PERCENTILES, pct, strict=True)},
        "dev_mean": float(dev.mean()),
        "dev_max": float(dev.max()),
        "length_counts": {int(v): int(c) for v, c in zip(values, counts, strict=True)},
    }


def chunk_stats(episodes: Iterable[EpisodeChunks], fps: float) -> dict:
    """Compression, dt distribution and constant-action deviation, overall and per task.

    Args:
        episodes: The episodes with their chunk starts.
        fps: Sampling frequency in Hz.

    Returns:
        {"fps", "overall": summary, "per_task": {task: summary}} where a summary has episodes, frames,
        chunks, frames_per_chunk, dt_mean/min/max, dt_p10/p25/p50/p75/p90 (over chunks, seconds),
        dev_mean/dev_max (see module doc) and length_counts (chunk length in frames -> count).
    """
    by_task: dict[str, tuple[list, list]] = {}
    all_n, all_dev = [], []
    for ep in episodes:
        n, dev = _episode_parts(ep, fps)
        ls, ds = by_task.setdefault(ep.task, ([], []))
        ls.append(n)
        ds.append(dev)
        all_n.append(n)
        all_dev.append(dev)
    if not all_n:
        raise ValueError("no episodes to summarise")
    return {
        "fps": float(fps),
        "overall": _summary(all_n, all_dev, fps),
        "per_task": {t: _summary(ls, ds, fps) for t, (ls, ds) in sorted(by_task.items())},
    }


def _number_cells(s: dict) -> tuple[list[str], list[str]]:
    compression = [str(s["episodes"]), str(s["frames"]), str(s["chunks"]), f"{s['frames_per_chunk']:.2f}",
                   f"{s['dev_mean']:.4f}", f"{s['dev_max']:.4f}"]  # fmt: skip
    dt = [f"{s[k]:.3f}" for k in ("dt_mean", "dt_min", "dt_p10", "dt_p50", "dt_p90", "dt_max")]
    return compression, dt


def stats_table(stats: dict):
    """Rich tables of `chunk_stats` output (compression + deviation, dt), one row per task and "all".

    Two tables of 7 columns rather than one of 13, so both stay readable in an 80-column terminal.
    """
    from rich import box
    from rich.console import Group
    from rich.table import Table

    heads = (
        ("eps", "frames", "chunks", "frames/chunk", "dev mean", "dev max"),
        ("dt mean", "dt min", "dt p10", "dt median", "dt p90", "dt max"),
    )
    titles = (
        "chunks and constant-action deviation |a - chunk mean|",
        f"chunk dt, seconds ({stats['fps']:g} Hz)",
    )
    tables = []
    for part, (cols, title) in enumerate(zip(heads, titles, strict=True)):
        table = Table(title=title, box=box.SIMPLE_HEAD)
        table.add_column("task", overflow="fold", min_width=16)
        for col in cols:
            table.add_column(col, justify="right", no_wrap=True)
        for task, s in stats["per_task"].items():
            table.add_row(task, *_number_cells(s)[part])
        table.add_row("all", *_number_cells(stats["overall"])[part], style="bold")
        tables.append(table)
    return Group(*tables)


def plot_dt_histogram(stats: dict, path: Path) -> Path:
    """Bar chart of chunk durations (one bar per chunk length) to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = stats["overall"]["length_counts"]
    fps = stats["fps"]
    lengths = np.array(sorted(int(k) for k in counts))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(lengths / fps, [counts[k] for k in lengths], width=0.8 / fps)
    ax.set_xlabel("chunk dt (s)")
    ax.set_ylabel("chunks")
    o = stats["overall"]
    ax.set_title(
        f"{o['chunks']} chunks, {o['frames_per_chunk']:.2f} frames/chunk, median dt {o['dt_p50']:.3f} s"
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

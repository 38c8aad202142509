"""Human review of chunk annotations: a PNG and an editable chunk file per episode, and reading edits back.

The chunk file `episode_<N>_chunks.csv` has one row per chunk with columns chunk, start, end, length,
dt, gripper. `start` and `end` are frame indices with `end` exclusive, so each row's end is the next
row's start and the last end is the episode length. Only start and end are read back: to merge two
chunks delete one row and widen the other, to split a chunk add a row, to move a boundary edit both the
end of one row and the start of the next; the other columns are recomputed.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from annotate.chunking.inputs import gripper_closed
from annotate.chunking.labels import chunk_actions, chunk_lengths
from vla4d_data.schema import ACTION_NAMES

CHUNK_FILE_PATTERN = "episode_{index}_chunks.csv"
_CHUNK_FILE_RE = re.compile(r"^episode_(\d+)_chunks\.csv$")
PLOT_FILE_PATTERN = "episode_{index}.png"
EDIT_COLUMNS = ("start", "end")


def write_chunk_file(path: Path, episode: int, starts: np.ndarray, actions: np.ndarray, fps: float) -> Path:
    """Writes the editable chunk file of one episode (see module doc)."""
    T = actions.shape[0]
    lengths = chunk_lengths(starts, T)
    acts = chunk_actions(actions, starts, fps)
    df = pd.DataFrame(
        {
            "chunk": np.arange(starts.size),
            "start": starts,
            "end": starts + lengths,
            "length": lengths,
            "dt": np.round(acts[:, 7], 6),
            "gripper": acts[:, 6].astype(int),
        }
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# episode {episode}: {T} frames at {fps:g} Hz. Rows are chunks [start, end), end exclusive "
        "(= next row's start, last end = episode length); only start and end are read back.\n"
    )
    path.write_text(header + df.to_csv(index=False))
    return path


def episode_of_chunk_file(path: Path) -> int:
    """Episode index from a chunk file name `episode_<N>_chunks.csv`."""
    m = _CHUNK_FILE_RE.match(Path(path).name)
    if m is None:
        raise ValueError(f"{path}: chunk files must be named like {CHUNK_FILE_PATTERN.format(index=3)}")
    return int(m.group(1))


def find_chunk_files(paths: list[Path]) -> dict[int, Path]:
    """Episode -> chunk file, from files and folders (a folder contributes its episode_*_chunks.csv)."""
    found: dict[int, Path] = {}
    for p in map(Path, paths):
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if _CHUNK_FILE_RE.match(f.name))
            if not files:
                raise FileNotFoundError(f"{p} holds no {CHUNK_FILE_PATTERN.format(index='<N>')} files")
        elif p.is_file():
            files = [p]
        else:
            raise FileNotFoundError(f"edit file {p} not found")
        for f in files:
            ep = episode_of_chunk_file(f)
            if ep in found and found[ep].resolve() != f.resolve():
                raise ValueError(f"episode {ep} has two edit files: {found[ep]} and {f}")
            found[ep] = f
    return found


def read_chunk_file(path: Path) -> np.ndarray:
    """(n_rows, 2) int64 [start, end) rows of an edited chunk file, in file order."""
    df = pd.read_csv(path, comment="#", skipinitialspace=True)
    missing = [c for c in EDIT_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(missing)} (need {', '.join(EDIT_COLUMNS)})")
    vals = df[list(EDIT_COLUMNS)]
    if len(vals) == 0:
        raise ValueError(f"{path}: no chunk rows")
    num = vals.apply(pd.to_numeric, errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(num) | (num != np.round(num))
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{path}: row {r} has {EDIT_COLUMNS[c]}={vals.iat[r, c]!r}, expected a frame index")
    return num.astype(np.int64)


def partition_from_rows(rows: np.ndarray, actions: np.ndarray, episode: int) -> np.ndarray:
    """Checks edited [start, end) rows and returns the chunk starts.

    The rows (sorted by start) must tile frames 0..T-1 exactly, and no chunk may span a gripper change
    (a chunk action holds one gripper command).

    Raises:
        ValueError: Naming the episode and the chunk (its index after sorting by start, and its frames).
    """
    T = actions.shape[0]
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    for k, (s, e) in enumerate(rows):
        if e <= s:
            raise ValueError(
                f"episode {episode}: chunk {k} [{s}, {e}) is empty or reversed: end must be > start"
            )
    if rows[0, 0] != 0:
        raise ValueError(f"episode {episode}: chunk 0 starts at frame {rows[0, 0]}, must start at frame 0")
    for k in range(rows.shape[0] - 1):
        e, s_next = rows[k, 1], rows[k + 1, 0]
        if e < s_next:
            raise ValueError(
                f"episode {episode}: gap between chunk {k} (ends at {e}) and chunk {k + 1} (starts at "
                f"{s_next}): "
                f"frames {e}..{s_next - 1} belong to no chunk"
            )
        if e > s_next:
            raise ValueError(
                f"episode {episode}: chunk {k} [{rows[k, 0]}, {e}) overlaps chunk {k + 1} "
                f"(starts at {s_next}): a chunk's end must equal the next chunk's start"
            )
    if rows[-1, 1] != T:
        raise ValueError(
            f"episode {episode}: last chunk {rows.shape[0] - 1} ends at {rows[-1, 1]}, "
            f"but the episode has {T} frames (its end must be {T})"
        )
    g = gripper_closed(actions)
    for k, (s, e) in enumerate(rows):
        change = np.flatnonzero(g[s + 1 : e] != g[s : e - 1])
        if change.size:
            t = int(s + 1 + change[0])
            raise ValueError(
                f"episode {episode}: chunk {k} [{s}, {e}) spans a gripper change at frame {t}; a chunk holds "
                f"one gripper command, so split it there (start a chunk at frame {t})"
            )
    return rows[:, 0].astype(np.int64)


def plot_episode(
    path: Path,
    episode: int,
    actions: np.ndarray,
    eef_pos: np.ndarray,
    starts: np.ndarray,
    fps: float,
    task: str = "",
) -> Path:
    """PNG of one episode: per-axis actions with chunk boundaries and dts, the gripper, the 3D eef path.

    Args:
        path: PNG to write.
        episode: Episode index (for the title).
        actions: (T, 7) recorded actions.
        eef_pos: (T, 3) end-effector positions, metres.
        starts: (n_chunks,) chunk starts.
        fps: Sampling frequency in Hz.
        task: Task string for the title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = actions.shape[0]
    lengths = chunk_lengths(starts, T)
    acts = chunk_actions(actions, starts, fps)  # (n_chunks, 8)
    edges = np.arange(T + 1) / fps  # (T + 1,) step boundaries in seconds
    const = np.repeat(acts[:, :7], lengths, axis=0)  # (T, 7) the chunk's constant action per frame
    chunk_of = np.repeat(np.arange(starts.size), lengths)  # (T,)
    colours = plt.get_cmap("tab10")(chunk_of % 10)

    fig = plt.figure(figsize=(15, 9))
    grid = fig.add_gridspec(3, 2, width_ratios=(2.2, 1))
    groups = [("translation", range(3)), ("rotation", range(3, 6)), ("gripper", range(6, 7))]
    axes = []
    for row, (name, dims) in enumerate(groups):
        ax = fig.add_subplot(grid[row, 0], sharex=axes[0] if axes else None)
        axes.append(ax)
        for d in dims:
            # stairs: an action is held for its whole step [t, t + 1/fps)
            line = ax.stairs(actions[:, d], edges, lw=1.0, label=ACTION_NAMES[d], baseline=None)
            ax.stairs(
                const[:, d], edges, lw=1.6, ls="--", color=line.get_edgecolor(), alpha=0.7, baseline=None
            )
        for s in starts[1:]:
            ax.axvline(s / fps, color="0.5", lw=0.6)
        ax.set_ylabel(name)
        ax.legend(loc="upper right", fontsize=7, ncols=len(dims))
    top = axes[0]
    for s, n, dt in zip(starts, lengths, acts[:, 7], strict=True):
        top.text((s + n / 2) / fps, 1.01, f"{dt:.2f}", transform=top.get_xaxis_transform(), ha="center",
                 va="bottom", fontsize=6, rotation=90)  # fmt: skip
    axes[-1].set_xlabel("time (s); dashed: chunk constant action; labels: chunk dt (s)")
    ax3 = fig.add_subplot(grid[:, 1], projection="3d")
    ax3.plot(*eef_pos.T, color="0.8", lw=0.8)
    ax3.scatter(*eef_pos.T, c=colours, s=8)
    ax3.scatter(*eef_pos[starts].T, c="k", marker="x", s=20, label="chunk start")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    span = np.ptp(eef_pos, axis=0)  # (3,) equal scale on all axes, flat axes kept visible
    ax3.set_box_aspect(np.maximum(span, 0.1 * max(span.max(), 1e-6)))
    ax3.legend(loc="upper left", fontsize=7)
    fig.suptitle(
        f"episode {episode}: {T} frames, {starts.size} chunks ({T / starts.size:.2f} frames/chunk) {task}",
        fontsize=10,
    )
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path

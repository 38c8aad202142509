"""The `annotate` stages as plain functions of frozen configs: chunk, review, apply, stats.

`annotate.cli` builds these configs from the command line; tests call the `run_*` functions directly.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from annotate.chunking.methods import DEFAULT_METHOD, METHODS, ChunkConfig, compute_starts
from annotate.dataset import (
    LoadedDataset,
    check_is_dataset,
    check_output,
    load_dataset,
    read_annotation,
    write_annotated,
)
from annotate.review import (
    CHUNK_FILE_PATTERN,
    PLOT_FILE_PATTERN,
    find_chunk_files,
    partition_from_rows,
    plot_episode,
    read_chunk_file,
    write_chunk_file,
)
from annotate.stats import EpisodeChunks, chunk_stats, plot_dt_histogram
from vla4d_data import schema as keys
from vla4d_data.render.lerobot_io import dataset_fingerprint
from vla4d_data.schema import ACTION, OBS_JOINT_POS, OBS_STATE


def _progress(items, description: str, enabled: bool):
    if not enabled:
        return items
    from rich.progress import track

    return track(items, description=description, transient=True)


@dataclass(frozen=True)
class Summary:
    """What a chunk/apply run wrote."""

    out: Path
    episodes: int
    frames: int
    chunks: int
    edited_episodes: tuple[int, ...] = ()

    @property
    def frames_per_chunk(self) -> float:
        return self.frames / self.chunks

    def line(self) -> str:
        edited = f", {len(self.edited_episodes)} edited by hand" if self.edited_episodes else ""
        return (
            f"{self.episodes} episodes, {self.frames} frames -> {self.chunks} chunks "
            f"({self.frames_per_chunk:.2f} frames per chunk){edited}; wrote {self.out}"
        )


def _summary(loaded: LoadedDataset, out: Path, partitions: dict[int, np.ndarray], edited=()) -> Summary:
    frames = sum(ep.num_frames for ep in loaded.episodes)
    chunks = sum(int(p.size) for p in partitions.values())
    return Summary(Path(out).resolve(), len(loaded.episodes), frames, chunks, tuple(edited))


def _annotation(loaded: LoadedDataset, method: str, params: dict, partitions: dict[int, np.ndarray]) -> dict:
    return {
        keys.ANN_VERSION: keys.ANNOTATION_VERSION,
        keys.ANN_METHOD: method,
        keys.ANN_PARAMS: params,
        keys.ANN_FPS: loaded.fps,
        keys.ANN_NUM_EPISODES: len(loaded.episodes),
        keys.ANN_NUM_FRAMES: sum(ep.num_frames for ep in loaded.episodes),
        keys.ANN_NUM_SAMPLES: sum(int(p.size) for p in partitions.values()),
        keys.ANN_INPUT: {"path": str(loaded.root), "data_hash": dataset_fingerprint(loaded.root)},
        keys.ANN_EDITED: False,
        keys.ANN_EDITED_EPISODES: [],
        keys.ANN_PREVIOUS: read_annotation(loaded.root),
    }


# ---------------------------------------------------------------------------------------------- chunk


# What each method reads from the dataset (recorded in annotation.json).
METHOD_INPUTS = {
    "trend": {"actions": ACTION},
    "awe": {"actions": ACTION, "eef_pos": f"{OBS_STATE}[0:3]", "eef_quat": f"{OBS_STATE}[3:7] (x y z w)"},
    "keyframe": {
        "actions": ACTION,
        "joint_vel": (
            f"numpy.gradient of {OBS_JOINT_POS} over time (central differences, one-sided at the ends)"
        ),
    },
}


@dataclass(frozen=True)
class ChunkRunConfig:
    """`annotate chunk`: label every episode of a dataset with chunks and write an annotated copy."""

    dataset: Path  # input LeRobot dataset root (only read)
    out: Path  # output dataset root; must not exist unless `overwrite`
    method: str = DEFAULT_METHOD  # "trend" (VLA-4D), "awe" or "keyframe"
    method_config: ChunkConfig | None = None  # the method's config; None = its defaults
    overwrite: bool = False  # replace an existing `out`
    progress: bool = True  # show a progress bar

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose one of {', '.join(METHODS)}")
        want = METHODS[self.method]
        if self.method_config is None:
            object.__setattr__(self, "method_config", want())
        elif not isinstance(self.method_config, want):
            raise TypeError(
                f"method {self.method!r} takes a {want.__name__}, got {type(self.method_config).__name__}"
            )


def run_chunk(cfg: ChunkRunConfig) -> Summary:
    """Chunks every episode of `cfg.dataset` with `cfg.method` and writes the annotated copy to `cfg.out`."""
    check_output(cfg.out, check_is_dataset(cfg.dataset), cfg.overwrite)
    loaded = load_dataset(cfg.dataset, need_state=cfg.method == "awe", need_joints=cfg.method == "keyframe")
    partitions = {}
    for ep in _progress(loaded.episodes, f"chunking ({cfg.method})", cfg.progress):
        try:
            partitions[ep.index] = compute_starts(
                cfg.method,
                ep.actions,
                loaded.fps,
                eef_pos=ep.eef_pos,
                eef_quat=ep.eef_quat,
                joint_vel=ep.joint_vel(loaded.fps),
                config=cfg.method_config,
            )
        except ValueError as e:
            raise ValueError(f"dataset {loaded.root}: episode {ep.index}: {e}") from e
    params = dataclasses.asdict(cfg.method_config)
    ann = _annotation(loaded, cfg.method, params, partitions)
    ann[keys.ANN_INPUTS] = METHOD_INPUTS[cfg.method]
    write_annotated(loaded, cfg.out, partitions, ann, overwrite=cfg.overwrite)
    return _summary(loaded, cfg.out, partitions)


# --------------------------------------------------------------------------------------------- review


@dataclass(frozen=True)
class ReviewConfig:
    """`annotate review`: a PNG and an editable chunk file per episode of an annotated dataset."""

    dataset: Path  # annotated dataset root
    out: Path  # folder for episode_<N>.png and episode_<N>_chunks.csv (created)
    episodes: tuple[int, ...] = ()  # episodes to review; empty = all
    plots: bool = True  # write the PNGs (False: chunk files only)


def run_review(cfg: ReviewConfig) -> list[Path]:
    """Writes the review files; returns their paths."""
    loaded = load_dataset(cfg.dataset, need_state=cfg.plots, need_labels=True)
    by_index = {ep.index: ep for ep in loaded.episodes}
    unknown = [e for e in cfg.episodes if e not in by_index]
    if unknown:
        raise ValueError(f"dataset {loaded.root} has no episode(s) {unknown}; it has 0..{len(by_index) - 1}")
    out = Path(cfg.out)
    written = []
    for idx in cfg.episodes or sorted(by_index):
        ep = by_index[idx]
        csv = out / CHUNK_FILE_PATTERN.format(index=idx)
        written.append(write_chunk_file(csv, idx, ep.starts, ep.actions, loaded.fps))
        if cfg.plots:
            png = out / PLOT_FILE_PATTERN.format(index=idx)
            written.append(plot_episode(png, idx, ep.actions, ep.eef_pos, ep.starts, loaded.fps, ep.task))
    return written


# ---------------------------------------------------------------------------------------------- apply


@dataclass(frozen=True)
class ApplyConfig:
    """`annotate apply`: a person's edited chunk files -> a new annotated dataset."""

    dataset: Path  # annotated dataset root (only read)
    edits: tuple[Path, ...]  # edited episode_<N>_chunks.csv files, or folders holding them
    out: Path  # output dataset root; must not exist unless `overwrite`
    overwrite: bool = False  # replace an existing `out`

    def __post_init__(self) -> None:
        if not self.edits:
            raise ValueError("give at least one edited chunk file (or a folder of them)")


def run_apply(cfg: ApplyConfig) -> Summary:
    """Validates the edits against the dataset and writes the relabelled copy; nothing is written on error."""
    check_output(cfg.out, check_is_dataset(cfg.dataset), cfg.overwrite)
    files = find_chunk_files(list(cfg.edits))
    loaded = load_dataset(cfg.dataset, need_labels=True)
    by_index = {ep.index: ep for ep in loaded.episodes}
    partitions = {ep.index: ep.starts for ep in loaded.episodes}
    edited = []
    for idx, path in sorted(files.items()):
        if idx not in by_index:
            raise ValueError(f"{path}: dataset {loaded.root} has no episode {idx}")
        try:
            starts = partition_from_rows(read_chunk_file(path), by_index[idx].actions, idx)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from e
        if not np.array_equal(starts, partitions[idx]):
            partitions[idx] = starts
            edited.append(idx)
    prev = read_annotation(loaded.root) or {}
    ann = _annotation(loaded, prev.get(keys.ANN_METHOD, "unknown"), prev.get(keys.ANN_PARAMS, {}), partitions)
    ann[keys.ANN_EDITED] = True
    ann[keys.ANN_EDITED_EPISODES] = sorted(set(edited) | set(prev.get(keys.ANN_EDITED_EPISODES, [])))
    ann[keys.ANN_EDIT_FILES] = [str(Path(files[i]).resolve()) for i in sorted(files)]
    write_annotated(loaded, cfg.out, partitions, ann, overwrite=cfg.overwrite)
    return _summary(loaded, cfg.out, partitions, edited)


# ---------------------------------------------------------------------------------------------- stats


@dataclass(frozen=True)
class StatsConfig:
    """`annotate stats`: compression, dt distribution and constant-action deviation of an annotation."""

    dataset: Path  # annotated dataset root
    json_path: Path | None = None  # also write the numbers as JSON here
    histogram: Path | None = None  # also write a dt histogram PNG here


def run_stats(cfg: StatsConfig) -> dict:
    """Computes `annotate.stats.chunk_stats` of the dataset's labels; returns the dict (and writes files)."""
    loaded = load_dataset(cfg.dataset, need_labels=True)
    stats = chunk_stats((EpisodeChunks(ep.task, ep.actions, ep.starts) for ep in loaded.episodes), loaded.fps)
    stats["dataset"] = str(loaded.root)
    ann = read_annotation(loaded.root) or {}
    stats["method"] = ann.get(keys.ANN_METHOD)
    stats["edited_by_hand"] = ann.get(keys.ANN_EDITED)
    if cfg.json_path is not None:
        p = Path(cfg.json_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(stats, indent=2) + "\n")
    if cfg.histogram is not None:
        plot_dt_histogram(stats, cfg.histogram)
    return stats

"""LeRobot I/O of `annotate`: per-episode arrays in, an annotated copy of the dataset out.

The input dataset is only read. The output is a copy (videos byte for byte, never re-encoded) whose data
parquet files carry the label columns, written with pyarrow into a staging folder that is renamed into place
once complete, so a failed run never leaves a half-written dataset under the output name.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from annotate.chunking.inputs import ACTION_DIM
from annotate.chunking.labels import chunk_actions, labels_from_starts, validate_partition
from vla4d_data.render.lerobot_io import within
from vla4d_data.schema import (
    ACTION,
    ANNOTATION_FILE,
    CHUNK_DT,
    CHUNK_FEATURES,
    CHUNK_INDEX,
    CHUNK_KEYS,
    CHUNK_START,
    CHUNK_TIME_LEFT,
    CHUNKS_FILE,
    OBS_JOINT_POS,
    OBS_STATE,
    STATE_DIM,
)

INFO_FILE = "meta/info.json"
DATA_DIR = "data"


@dataclass(frozen=True)
class Episode:
    """Per-frame arrays of one episode, in frame order (T frames).

    Attributes:
        index: LeRobot episode_index.
        task: The episode's task string (its first task).
        frame_ids: (T,) int64 LeRobot global frame `index` of each frame.
        actions: (T, 7) float64 recorded actions.
        state: (T, 9) float64 observation.state (eef pos 3, eef quat xyzw 4, gripper qpos 2), or None.
        joint_pos: (T, 7) float64 arm joint angles, or None.
        starts: (n_chunks,) int64 chunk starts read from the `chunk.start` labels, or None when the
            dataset is not annotated (or the labels were not requested).
    """

    index: int
    task: str
    frame_ids: np.ndarray
    actions: np.ndarray
    state: np.ndarray | None
    joint_pos: np.ndarray | None
    starts: np.ndarray | None

    @property
    def num_frames(self) -> int:
        return int(self.actions.shape[0])

    @property
    def eef_pos(self) -> np.ndarray | None:
        return None if self.state is None else self.state[:, 0:3]

    @property
    def eef_quat(self) -> np.ndarray | None:
        return None if self.state is None else self.state[:, 3:7]

    def joint_vel(self, fps: float) -> np.ndarray | None:
        """(T, 7) joint velocities in rad/s: central finite differences of joint_pos (one-sided at the
        ends)."""
        if self.joint_pos is None:
            return None
        if self.num_frames < 2:
            return np.zeros_like(self.joint_pos)
        return np.gradient(self.joint_pos, 1.0 / fps, axis=0)


@dataclass(frozen=True)
class LoadedDataset:
    """A LeRobot dataset opened for annotation: its handle, fps and episodes."""

    root: Path
    dataset: object  # lerobot LeRobotDataset (typed loosely to keep lerobot imports lazy)
    fps: float
    episodes: list[Episode]


def check_is_dataset(root: Path) -> Path:
    """Returns the resolved root after checking it holds a LeRobot dataset (so LeRobot never tries the
    Hub)."""
    root = Path(root).expanduser().resolve()
    if not (root / INFO_FILE).is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset: {INFO_FILE} not found")
    return root


def open_dataset(root: Path):
    """Opens a local LeRobot dataset read-only. Returns a `LeRobotDataset`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = check_is_dataset(root)
    return LeRobotDataset(repo_id=f"local/{root.name}", root=root)


def _check_feature(ds, root: Path, key: str, dim: int, what: str) -> None:
    feats = ds.meta.features
    if key not in feats:
        raise KeyError(
            f"dataset {root} has no {key!r} feature ({what}); its features: {', '.join(sorted(feats))}"
        )
    shape = tuple(feats[key]["shape"])
    if shape != (dim,):
        raise ValueError(f"dataset {root}: feature {key!r} has shape {shape}, expected ({dim},) ({what})")


def _check_finite(x: np.ndarray, root: Path, ep: int, key: str) -> None:
    if not np.isfinite(x).all():
        t, c = (int(i) for i in np.argwhere(~np.isfinite(x))[0])
        raise ValueError(
            f"dataset {root}: episode {ep}, frame {t}: {key!r}[{c}] is {x[t, c]} (non-finite); "
            "fix or drop the episode before annotating"
        )


def load_dataset(
    root: Path, *, need_state: bool = False, need_joints: bool = False, need_labels: bool = False
) -> LoadedDataset:
    """Opens a dataset and reads the per-episode arrays `annotate` needs.

    Args:
        root: Local dataset root.
        need_state: Read observation.state (awe chunking, review plots).
        need_joints: Read observation.joint_pos (keyframe chunking).
        need_labels: Read the chunk labels (the dataset must be annotated).

    Raises:
        FileNotFoundError: `root` is not a LeRobot dataset.
        KeyError, ValueError: A required feature is missing or has the wrong shape, non-finite values
            (naming dataset, episode, frame and key), or inconsistent labels.
    """
    ds = open_dataset(root)
    root = Path(ds.root).resolve()
    _check_feature(ds, root, ACTION, ACTION_DIM, "the recorded 7-D OSC_POSE actions")
    cols = [ACTION, "episode_index", "frame_index", "index", "task_index"]
    if need_state:
        _check_feature(ds, root, OBS_STATE, STATE_DIM, "eef pos 3 + quat xyzw 4 + gripper qpos 2")
        cols.append(OBS_STATE)
    if need_joints:
        _check_feature(ds, root, OBS_JOINT_POS, 7, "the 7 arm joint angles")
        cols.append(OBS_JOINT_POS)
    if need_labels:
        missing = [k for k in CHUNK_KEYS if k not in ds.meta.features]
        if missing:
            raise KeyError(
                f"dataset {root} is not annotated (no {', '.join(missing)}): run `annotate chunk` on it first"
            )
        cols.append(CHUNK_START)
    table = ds.hf_dataset.select_columns(cols).with_format("numpy")[:]
    tasks = {int(i): str(t) for t, i in zip(ds.meta.tasks.index, ds.meta.tasks["task_index"], strict=True)}
    ep_col = np.asarray(table["episode_index"], dtype=np.int64)
    order = np.lexsort((np.asarray(table["frame_index"]), ep_col))  # rows by (episode, frame)
    ep_sorted = ep_col[order]
    bounds = np.flatnonzero(np.diff(ep_sorted)) + 1
    episodes = []
    for rows in np.split(order, bounds):
        ep = int(ep_col[rows[0]])
        frames = np.asarray(table["frame_index"])[rows]
        if not np.array_equal(frames, np.arange(rows.size)):
            raise ValueError(f"dataset {root}: episode {ep} frame_index is not 0..{rows.size - 1}")
        actions = np.asarray(table[ACTION], dtype=np.float64)[rows]
        _check_finite(actions, root, ep, ACTION)
        state = joints = starts = None
        if need_state:
            state = np.asarray(table[OBS_STATE], dtype=np.float64)[rows]
            _check_finite(state, root, ep, OBS_STATE)
        if need_joints:
            joints = np.asarray(table[OBS_JOINT_POS], dtype=np.float64)[rows]
            _check_finite(joints, root, ep, OBS_JOINT_POS)
        if need_labels:
            flags = np.asarray(table[CHUNK_START]).astype(bool).reshape(-1)[rows]
            starts = np.flatnonzero(flags).astype(np.int64)
            try:
                validate_partition(starts, rows.size)
            except ValueError as e:
                raise ValueError(
                    f"dataset {root}: episode {ep}: {CHUNK_START!r} labels are invalid: {e}"
                ) from e
        task = tasks.get(int(np.asarray(table["task_index"])[rows[0]]), "")
        ids = np.asarray(table["index"], dtype=np.int64)[rows]
        episodes.append(Episode(ep, task, ids, actions, state, joints, starts))
    return LoadedDataset(root, ds, float(ds.meta.fps), episodes)


def chunk_table(episodes: list[Episode], partitions: dict[int, np.ndarray], fps: float) -> pd.DataFrame:
    """One row per chunk (the chunk-level samples): see `vla4d_data.schema.CHUNK_COLUMNS`."""
    rows = []
    for ep in episodes:
        starts = partitions[ep.index]
        lengths = np.diff(np.append(starts, ep.num_frames))
        acts = chunk_actions(ep.actions, starts, fps)  # (n_chunks, 8)
        for c, (s, n) in enumerate(zip(starts, lengths, strict=True)):
            rows.append(
                {
                    "episode_index": ep.index,
                    "chunk_index": c,
                    "start": int(s),
                    "index": int(ep.frame_ids[s]),
                    "length": int(n),
                    "dt": float(acts[c, 7]),
                    "action": acts[c].tolist(),
                }
            )
    return pd.DataFrame(
        rows, columns=["episode_index", "chunk_index", "start", "index", "length", "dt", "action"]
    )


def read_chunk_table(root: Path) -> pd.DataFrame:
    """Reads meta/vla4d/chunks.parquet of an annotated dataset."""
    return pd.read_parquet(Path(root) / CHUNKS_FILE)


def read_annotation(root: Path) -> dict | None:
    """annotation.json of a dataset, or None when it has none."""
    p = Path(root) / ANNOTATION_FILE
    return json.loads(p.read_text()) if p.is_file() else None


def _label_columns(loaded: LoadedDataset, partitions: dict[int, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-frame labels in the row order of the data files (data/*/*.parquet sorted, rows as stored).

    The labels are computed per episode and placed by each row's global `index`.
    """
    ids, cols = [], {k: [] for k in CHUNK_KEYS}
    for ep in loaded.episodes:
        lab = labels_from_starts(partitions[ep.index], ep.num_frames, loaded.fps)
        ids.append(ep.frame_ids)
        cols[CHUNK_INDEX].append(lab.chunk_index)
        cols[CHUNK_START].append(lab.chunk_start)
        cols[CHUNK_DT].append(lab.chunk_dt)
        cols[CHUNK_TIME_LEFT].append(lab.chunk_time_left)
    by_id = np.concatenate(ids)
    sort = np.argsort(by_id)
    files = sorted((loaded.root / DATA_DIR).glob("*/*.parquet"))
    file_ids = np.concatenate([pq.read_table(f, columns=["index"])["index"].to_numpy() for f in files])
    pos = sort[np.searchsorted(by_id, file_ids, sorter=sort)]
    if not np.array_equal(by_id[pos], file_ids):
        raise ValueError(f"dataset {loaded.root}: data files hold frames that were not read")
    return {k: np.concatenate(v)[pos] for k, v in cols.items()}


def _verify_labels(root: Path, labels: dict[str, np.ndarray]) -> None:
    """Re-reads the written label columns: a guard on the positional pairing of labels and rows."""
    files = sorted((root / DATA_DIR).glob("*/*.parquet"))
    got = np.concatenate([pq.read_table(f, columns=[CHUNK_INDEX])[CHUNK_INDEX].to_numpy() for f in files])
    if not np.array_equal(got, labels[CHUNK_INDEX]):
        raise RuntimeError(f"written {CHUNK_INDEX} labels in {root} differ from the computed ones")


def _label_stats(labels: dict[str, np.ndarray]) -> dict[str, dict]:
    from lerobot.datasets.compute_stats import get_feature_stats

    return {
        k: get_feature_stats(v.astype(np.float64).reshape(-1, 1), axis=0, keepdims=False)
        for k, v in labels.items()
    }


def check_output(out: Path, src: Path, overwrite: bool) -> Path:
    """Checks the output folder: it must not exist (unless `overwrite`) and must not contain or be the
    input."""
    out = Path(out).expanduser().resolve()
    src = Path(src).resolve()
    if within(out, src) or within(src, out):
        raise ValueError(f"output {out} must be outside the input dataset {src} (and not contain it)")
    if out.exists() and not overwrite:
        raise FileExistsError(f"output folder {out} exists; pass --overwrite to replace it")
    if out.exists() and not _replaceable(out):
        raise FileExistsError(
            f"output {out} holds something `annotate chunk` did not write (no {ANNOTATION_FILE} beside "
            f"meta/info.json); refusing to delete it even with --overwrite: choose another --out"
        )
    return out


def _replaceable(out: Path) -> bool:
    """Whether --overwrite may delete ``out``: an empty folder, or a dataset annotate wrote."""
    if out.is_dir() and not any(out.iterdir()):
        return True
    return (out / "meta" / "info.json").is_file() and (out / ANNOTATION_FILE).is_file()


def write_annotated(
    loaded: LoadedDataset,
    out: Path,
    partitions: dict[int, np.ndarray],
    annotation: dict,
    *,
    overwrite: bool = False,
) -> pd.DataFrame:
    """Writes a new dataset: the input plus the chunk labels, the chunk table and annotation.json.

    Existing chunk labels of the input are replaced. Everything else is copied byte for byte (videos,
    episode and task metadata, the meta/vla4d/ sidecars), except the data parquet files, which get the
    label columns, and info.json / stats.json, which get the label features.

    Args:
        loaded: The input, from `load_dataset`.
        out: Output root (must not exist unless `overwrite`).
        partitions: episode_index -> chunk starts, for every episode.
        annotation: Contents of annotation.json.
        overwrite: Replace an existing output folder.

    Returns:
        The chunk table that was written.
    """
    out = check_output(out, loaded.root, overwrite)
    missing = [ep.index for ep in loaded.episodes if ep.index not in partitions]
    if missing:
        raise ValueError(f"no chunk partition for episodes {missing}")
    labels = _label_columns(loaded, partitions)
    table = chunk_table(loaded.episodes, partitions, loaded.fps)
    stage = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        if stage.exists():
            shutil.rmtree(stage)
        _copy_with_labels(loaded.root, stage, labels)
        (stage / CHUNKS_FILE).parent.mkdir(parents=True, exist_ok=True)
        action_type = pa.list_(pa.float64(), 8)
        arrow = pa.Table.from_pandas(table, preserve_index=False)
        arrow = arrow.set_column(
            arrow.schema.get_field_index("action"), "action", arrow["action"].cast(action_type)
        )
        pq.write_table(arrow, stage / CHUNKS_FILE)
        _verify_labels(stage, labels)
        (stage / ANNOTATION_FILE).write_text(json.dumps(annotation, indent=2, sort_keys=True) + "\n")
        if out.exists():
            shutil.rmtree(out)
        stage.rename(out)
    finally:
        if stage.exists():
            shutil.rmtree(stage)
    return table


def _copy_with_labels(src: Path, dst: Path, labels: dict[str, np.ndarray]) -> None:
    """Copies the dataset at `src` to `dst` with the label columns set in every data file.

    The data files are rewritten with pyarrow in one pass (old label columns dropped, new ones appended in
    the row order `_label_columns` computed, every column cast to the types of the features in info.json,
    as LeRobot writes them); lerobot's `dataset_tools.modify_features` does the same through
    `datasets.Dataset.from_dict`, which encodes every value in Python (~35 s for a full-size dataset
    against ~2 s here, benchmarks/annotate_dataset.py).
    """
    from lerobot.datasets.feature_utils import get_hf_features_from_features
    from lerobot.datasets.io_utils import load_stats, write_stats

    shutil.copytree(src, dst, ignore=lambda d, names: [DATA_DIR] if Path(d) == src else [])
    info = json.loads((src / INFO_FILE).read_text())
    features = {k: v for k, v in info["features"].items() if k not in CHUNK_KEYS}
    features.update({k: dict(v) for k, v in CHUNK_FEATURES.items()})
    info["features"] = features  # shapes as tuples here (as LeRobot's load_info gives them), lists in JSON
    schema = get_hf_features_from_features(
        {k: {**v, "shape": tuple(v["shape"])} for k, v in features.items()}
    ).arrow_schema
    offset = 0
    for f in sorted((src / DATA_DIR).glob("*/*.parquet")):
        t = pq.read_table(f)
        t = t.drop_columns([k for k in CHUNK_KEYS if k in t.column_names])
        n = t.num_rows
        for k in CHUNK_KEYS:
            t = t.append_column(k, pa.array(labels[k][offset : offset + n]))
        offset += n
        target = dst / f.relative_to(src)
        target.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(t.select(schema.names).cast(schema), target, compression="snappy")
    if offset != len(labels[CHUNK_INDEX]):
        raise ValueError(f"dataset {src}: data files hold {offset} frames, labels {len(labels[CHUNK_INDEX])}")
    (dst / INFO_FILE).write_text(json.dumps(info, indent=4) + "\n")
    # The input's stats for the kept keys stay valid; the labels get their own (replacing stale ones).
    stats = {k: v for k, v in (load_stats(dst) or {}).items() if k not in CHUNK_KEYS}
    stats.update(_label_stats(labels))
    write_stats(stats, dst)

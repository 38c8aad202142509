"""``vla4d validate``: check a vla4d LeRobot dataset before sharing or training on it.

Every check adds readable :class:`Problem` entries (file, episode, key, what is wrong) instead of stopping
at the first one, so one run lists everything. Checks:

* schema: the keys of ``constants.py`` with their dtypes and shapes, depth stored as LeRobot depth maps in
  metres;
* every data parquet file readable (a truncated file is reported, the others are still checked);
* per frame: timestamps at the declared fps, actions finite and in [-1, 1], unit quaternions, intrinsics
  consistent with the image size, extrinsics rigid (orthonormal rotation, det +1, last row 0 0 0 1);
* per episode: the frame count of every video (demuxed packets in the episode's time range) equals the
  episode length; sampled frames decode, RGB is not blank and depth lies in range (0.01-10 m, not saturated);
* ``annotate chunk`` labels when present: chunks partition each episode, dt = length / fps, time left counts
  down;
* counts against a manifest (``--manifest``: JSON ``{"tasks": {task: {"episodes": n, "frames": m}}}``), and
  the
  content hashes of the tasks the dataset holds where the manifest has them (``vla4d build`` manifests, e.g.
  ``manifests/dataset.json``: rows and video packets, computed from the dataset alone); ``--held-tasks-only``
  checks a subset (one suite, a few tasks) without listing every other task of the manifest as missing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vla4d_data import schema as C
from vla4d_data.build.manifest import content_hashes, read_manifest
from vla4d_data.build.merge import COMPLETE_FILE
from vla4d_data.inspect.consistency import (
    Seen,
    check_cameras_against_models,
    check_chunk_table,
    collect,
    stack_rows,
)
from vla4d_data.inspect.preview import view_agreement
from vla4d_data.inspect.videos import check_videos
from vla4d_data.schema import CHUNK_DT, CHUNK_INDEX, CHUNK_START, CHUNK_TIME_LEFT
from vla4d_data.sim import backproject

DEPTH_RANGE_M = (0.01, 10.0)  # LeRobot's default depth quantisation range; LIBERO scenes lie in ~0.03-4 m


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset."""

    where: str  # file (relative to the dataset root) or "meta"
    episode: int | None
    key: str | None
    message: str

    def __str__(self) -> str:
        ep = f"episode {self.episode}: " if self.episode is not None else ""
        key = f"key '{self.key}': " if self.key else ""
        return f"{self.where}: {ep}{key}{self.message}"


@dataclass(frozen=True)
class ValidateConfig:
    """What ``vla4d validate`` checks."""

    dataset: Path  # root of a local LeRobot dataset
    manifest: Path | None = None  # optional counts to compare against
    held_tasks_only: bool = False
    sample_frames: int = 3  # frames read per episode through LeRobot (first, ..., last) for content checks
    # decode every frame of every video once, front to back: catches a damaged stretch anywhere, at less cost
    # than the 3 sampled reads (11 s against 25 s for libero_spatial task 0's 5,610 frames x 4 videos)
    decode_all: bool = True
    max_problems_per_check: int = 20  # keep the report readable when one error repeats on every frame

    def __post_init__(self) -> None:
        if self.sample_frames < 0:
            raise ValueError(f"sample_frames must be >= 0, got {self.sample_frames}")
        if self.held_tasks_only and self.manifest is None:
            raise ValueError(
                "held_tasks_only (--held-tasks-only) compares against a manifest: give --manifest"
            )


class _Report:
    def __init__(self, limit: int) -> None:
        self.problems: list[Problem] = []
        self._counts: dict[tuple[str, str | None, str], int] = {}
        self.limit = limit

    def add(self, where: str, episode: int | None, key: str | None, message: str, check: str = "") -> None:
        tag = (where, key, check or message)
        self._counts[tag] = self._counts.get(tag, 0) + 1
        if self._counts[tag] <= self.limit:
            self.problems.append(Problem(where, episode, key, message))
        elif self._counts[tag] == self.limit + 1:
            self.problems.append(
                Problem(where, None, key, f"(more of the same '{check}' problem not listed)")
            )


def _check_schema(info: dict, rep: _Report) -> None:
    feats = info.get("features", {})
    expected = {
        C.ACTION: ("float32", [C.ACTION_DIM]),
        C.OBS_STATE: ("float32", [C.STATE_DIM]),
        C.OBS_JOINT_POS: ("float32", [len(C.JOINT_NAMES)]),
    }
    cams = C.camera_names(feats)
    if not cams:
        rep.add("meta/info.json", None, C.OBS_IMAGES, "no camera image features")
    for cam in cams:
        expected[C.intrinsics_key(cam)] = ("float32", [C.INTRINSICS_DIM])
        expected[C.extrinsics_key(cam)] = ("float32", [C.EXTRINSICS_DIM])
        dk = C.depth_key(cam)
        if dk not in feats:
            rep.add("meta/info.json", None, dk, f"camera '{cam}' has RGB but no depth feature")
            continue
        dinfo = feats[dk].get("info") or {}
        if feats[dk].get("dtype") != "video" or not dinfo.get("is_depth_map"):
            rep.add("meta/info.json", None, dk, "depth must be a LeRobot depth-map video (info.is_depth_map)")
        if dinfo.get("depth_unit", "m") != "m":
            rep.add(
                "meta/info.json", None, dk, f"depth stored in '{dinfo.get('depth_unit')}', expected metres"
            )
    for key, (dtype, shape) in expected.items():
        f = feats.get(key)
        if f is None:
            rep.add("meta/info.json", None, key, "missing feature")
        elif f.get("dtype") != dtype or list(f.get("shape", [])) != shape:
            rep.add(
                "meta/info.json", None, key, f"is {f.get('dtype')} {f.get('shape')}, expected {dtype} {shape}"
            )
    if not info.get("fps") or info["fps"] <= 0:
        rep.add("meta/info.json", None, "fps", f"invalid fps {info.get('fps')}")


def _check_frames(df, rel: str, info: dict, rep: _Report) -> None:
    feats, fps = info["features"], info["fps"]
    ep = df["episode_index"].to_numpy()
    ts = df["timestamp"].to_numpy(dtype=np.float64)
    bad = np.flatnonzero(np.abs(ts - df["frame_index"].to_numpy() / fps) > 1e-4)
    for i in bad:
        rep.add(
            rel,
            int(ep[i]),
            "timestamp",
            f"frame {int(df['frame_index'].iloc[i])}: timestamp {ts[i]:.4f} "
            f"s is not frame_index / fps ({fps} Hz)",
            "timestamp",
        )
    if C.ACTION in df:
        a = stack_rows(df[C.ACTION])
        for i in np.flatnonzero(~np.isfinite(a).all(1) | (np.abs(a) > 1 + 1e-6).any(1)):
            rep.add(
                rel,
                int(ep[i]),
                C.ACTION,
                f"row {i}: not finite or outside [-1, 1]: {a[i].round(3)}",
                "action",
            )
    if C.OBS_STATE in df:
        q = stack_rows(df[C.OBS_STATE])[:, 3:7]
        for i in np.flatnonzero(np.abs(np.linalg.norm(q, axis=1) - 1) > 1e-3):
            rep.add(
                rel,
                int(ep[i]),
                C.OBS_STATE,
                f"row {i}: eef quaternion norm {np.linalg.norm(q[i]):.4f}",
                "quat",
            )
    for cam in C.camera_names(feats):
        h, w = feats[C.image_key(cam)]["shape"][:2]
        if C.intrinsics_key(cam) in df:
            K = stack_rows(df[C.intrinsics_key(cam)]).reshape(-1, 3, 3)
            ok = (np.abs(K[:, 0, 2] - w / 2) < 1e-3) & (np.abs(K[:, 1, 2] - h / 2) < 1e-3) & (K[:, 0, 0] > 0)
            ok &= np.abs(K[:, 0, 0] - K[:, 1, 1]) < 1e-3
            ok &= np.all(np.abs(K[:, 2] - [0, 0, 1]) < 1e-9, axis=1) & (np.abs(K[:, 0, 1]) < 1e-9)
            for i in np.flatnonzero(~ok):
                rep.add(
                    rel,
                    int(ep[i]),
                    C.intrinsics_key(cam),
                    f"row {i}: K inconsistent with a {w}x{h} image: {K[i].round(2).tolist()}",
                    "K",
                )
        if C.extrinsics_key(cam) in df:
            T = stack_rows(df[C.extrinsics_key(cam)]).reshape(-1, 4, 4)
            R = T[:, :3, :3]
            err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
            ok = (err < 1e-4) & (np.abs(np.linalg.det(R) - 1) < 1e-4)
            ok &= np.all(np.abs(T[:, 3] - [0, 0, 0, 1]) < 1e-6, axis=1)
            for i in np.flatnonzero(~ok):
                rep.add(
                    rel,
                    int(ep[i]),
                    C.extrinsics_key(cam),
                    f"row {i}: not a rigid camera-to-world pose (|RR^T - I| = {err[i]:.2e})",
                    "T",
                )


def _check_chunks(df, rel: str, fps: float, rep: _Report) -> None:
    if CHUNK_DT not in df:
        return
    for ep, g in df.groupby("episode_index", sort=True):
        g = g.sort_values("frame_index")
        start = g[CHUNK_START].to_numpy().astype(bool)
        idx = g[CHUNK_INDEX].to_numpy()
        dt = g[CHUNK_DT].to_numpy(dtype=np.float64)
        left = g[CHUNK_TIME_LEFT].to_numpy(dtype=np.float64)
        if not start[0] or np.any(np.diff(idx) != start[1:].astype(int)) or idx[0] != 0:
            rep.add(
                rel, int(ep), CHUNK_INDEX, "chunks do not partition the episode (index/start flags disagree)"
            )
            continue
        lengths = np.bincount(idx)
        want_dt = lengths[idx] / fps
        pos = np.arange(len(idx)) - np.flatnonzero(start)[idx]
        want_left = (lengths[idx] - pos) / fps
        for name, got, want in ((CHUNK_DT, dt, want_dt), (CHUNK_TIME_LEFT, left, want_left)):
            bad = np.flatnonzero(np.abs(got - want) > 1e-4)
            if len(bad):
                i = bad[0]
                rep.add(
                    rel,
                    int(ep),
                    name,
                    f"frame {i} (chunk {idx[i]}): {got[i]:.4f} s, but the chunk's length / "
                    f"fps gives {want[i]:.4f} s ({len(bad)} frames wrong)",
                )


def _check_decoded(root: Path, info: dict, cfg: ValidateConfig, broken: set[int], rep: _Report) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(repo_id=f"local/{root.name}", root=root, depth_output_unit="m")
    eps = ds.meta.episodes
    cams = C.camera_names(info["features"])
    for row in eps:
        ep = int(row["episode_index"])
        if ep in broken:
            continue
        gaps: list[float] = []
        lo, hi = int(row["dataset_from_index"]), int(row["dataset_to_index"])
        for i in np.unique(np.linspace(lo, hi - 1, cfg.sample_frames).round().astype(int)):
            try:
                item = ds[int(i)]
            except Exception as err:  # noqa: BLE001 - a frame that does not decode is the finding
                rep.add(
                    "videos",
                    ep,
                    None,
                    f"frame {i - lo} does not decode: {type(err).__name__}: {err}",
                    "decode",
                )
                continue
            for cam in cams:
                rgb = item[C.image_key(cam)].numpy()
                if rgb.std() < 1e-3:
                    rep.add("videos", ep, C.image_key(cam), f"frame {i - lo} is blank", "blank")
                dk = C.depth_key(cam)
                if dk in item:
                    d = item[dk].numpy()
                    sat = float(((d <= DEPTH_RANGE_M[0] + 1e-3) | (d >= DEPTH_RANGE_M[1] - 1e-2)).mean())
                    med = float(np.median(d))
                    if sat > 0.5 or not 0.02 < med < 5.0:
                        rep.add(
                            "videos",
                            ep,
                            dk,
                            f"frame {i - lo}: depth median {med:.3f} m, {sat:.0%} at the "
                            f"range limits: not metric depth in metres?",
                            "depth range",
                        )
            gap = _view_gap(item, cams)
            if gap is not None:
                gaps.append(gap)
        if gaps and float(np.median(gaps)) > VIEW_GAP_LIMIT_M:
            rep.add("videos", ep, None, f"the views' depth disagree in the world frame: median gap "
                    f"{1000 * float(np.median(gaps)):.0f} mm over {len(gaps)} frames (a few mm when the "
                    f"camera matrices are right): a camera pose or intrinsics is off", "view gap")


# The median distance between the views' back-projected depth (vla4d preview's "gap"): 4.2 mm typical, 6.6 mm
# at the 90th percentile of frames with the stored matrices (benchmarks/view_gap.py); centimetres when a pose
# is off. Checked as the median over an episode's sampled frames, so a frame that one view sees alone does not
# count as a fault.
VIEW_GAP_LIMIT_M = 0.02


def _view_gap(item: dict, cams: list[str]) -> float | None:
    """The largest of the views' median gaps to the first view in one decoded frame, or None (fewer than two
    views with depth and matrices)."""
    points = {}
    for cam in cams:
        keys = (C.depth_key(cam), C.intrinsics_key(cam), C.extrinsics_key(cam))
        if all(k in item for k in keys):
            K = item[keys[1]].numpy().astype(np.float64).reshape(3, 3)
            T = item[keys[2]].numpy().astype(np.float64).reshape(4, 4)
            points[cam] = (backproject(item[keys[0]].numpy()[0].astype(np.float64), K, T), None)
    gaps = view_agreement(points) if len(points) > 1 else {}
    return max(gaps.values()) if gaps else None


def _check_manifest(path: Path, root: Path, eps_df, rep: _Report, held_only: bool = False) -> None:
    """Per-task counts (and content hashes) against a manifest. A task of the dataset that the manifest lacks
    is a
    problem; a task of the manifest that the dataset lacks is one too, unless ``held_only`` (checking a
    subset)."""

    try:
        want = read_manifest(path).get("tasks", {})
    except (FileNotFoundError, ValueError) as err:  # the message names the file
        rep.add(str(path), None, None, str(err).removeprefix(f"{path}: "))
        return
    got: dict[str, dict[str, int]] = {}
    for _, row in eps_df.iterrows():
        for t in row["tasks"]:
            g = got.setdefault(str(t), {"episodes": 0, "frames": 0})
            g["episodes"] += 1
            g["frames"] += int(row["length"])
    for task in sorted(set(got) - set(want)):
        rep.add(
            str(path),
            None,
            None,
            f"task '{task}': {got[task]['episodes']} episodes in the dataset, not in the manifest",
        )
    for task, counts in want.items():
        if held_only and task not in got:
            continue
        have = got.get(task, {"episodes": 0, "frames": 0})
        for k in ("episodes", "frames"):
            if counts.get(k) is not None and counts[k] != have[k]:  # null: not measured (see the manifest)
                rep.add(str(path), None, None, f"task '{task}': {have[k]} {k}, manifest says {counts[k]}")
    hashed = [t for t, e in want.items() if e.get("content_hash") and t in got]
    if hashed:
        _check_content_hashes(path, root, {t: want[t]["content_hash"] for t in hashed}, rep)


def held_tasks_note(cfg: ValidateConfig) -> str:
    """With ``held_tasks_only``, how much of the manifest was compared (for the CLI's verdict), else ''."""
    import pyarrow.parquet as pq

    if not cfg.held_tasks_only:  # (held_tasks_only implies a manifest: ValidateConfig checks it)
        return ""
    held = set(pq.read_table(cfg.dataset / "meta" / "tasks.parquet").to_pandas().index)
    want = read_manifest(cfg.manifest).get("tasks", {})
    return f" ({len(held & set(want))} of the manifest's {len(want)} tasks compared; the others not held)"


def _check_content_hashes(path: Path, root: Path, want: dict[str, str], rep: _Report) -> None:
    """The manifest's content hashes (``vla4d build`` manifests) of the tasks the dataset holds."""

    if not (root / C.REPORT_FILE).is_file():
        rep.add(C.REPORT_FILE, None, None, f"missing: cannot compare content hashes with {path}")
        return
    try:
        have = content_hashes(root)
    except Exception as err:  # noqa: BLE001 - an unreadable file is the finding; the other checks name it
        rep.add(str(path), None, None, f"content hashes not computable ({type(err).__name__}: {err})")
        return
    for task, h in want.items():
        if have.get(task) != h:
            rep.add(
                str(path),
                None,
                None,
                f"task '{task}': content differs from the manifest's content_hash (rows "
                "or video packets; a dataset rendered from demos generated on another platform differs too)",
            )


def _check_complete(root: Path, rep: _Report) -> None:
    """A ``vla4d build`` output (its run record lists shards) is complete only with its COMPLETE marker."""

    run_file = root / C.RUN_FILE
    if root.name.endswith(".partial"):
        rep.add(str(root), None, None, "a .partial folder: an unfinished run's output, not a dataset")
    try:
        built = run_file.exists() and "shards" in json.loads(run_file.read_text())
    except json.JSONDecodeError:
        rep.add(C.RUN_FILE, None, None, "unreadable JSON")
        return
    if built and not (root / COMPLETE_FILE).is_file():
        rep.add(
            COMPLETE_FILE, None, None, "missing: this vla4d build output was not finished (rerun the build)"
        )


def run(cfg: ValidateConfig) -> list[Problem]:
    """Checks the dataset; returns every problem found (empty list: valid)."""
    import pyarrow.parquet as pq

    root = Path(cfg.dataset)
    rep = _Report(cfg.max_problems_per_check)
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        return [Problem(str(root), None, None, "not a LeRobot dataset: meta/info.json is missing")]
    try:
        info = json.loads(info_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        return [Problem("meta/info.json", None, None, f"not readable JSON ({type(err).__name__}: {err})")]
    _check_complete(root, rep)
    _check_schema(info, rep)
    try:
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(repo_id=f"local/{root.name}", root=root)
    except Exception as err:  # noqa: BLE001 - unreadable metadata ends the check, reported
        rep.add("meta", None, None, f"LeRobot cannot read the metadata: {type(err).__name__}: {err}")
        return rep.problems
    if meta.episodes is None:  # what an unfinished or failed write leaves: info.json without episodes
        rep.add("meta/episodes", None, None, "no episode metadata: the dataset was never finalised (an "
                "unfinished or failed write); render it again")
        return rep.problems
    eps_df = meta.episodes.to_pandas()
    broken: set[int] = set()
    seen = Seen()
    frames = 0
    for path in sorted((root / "data").glob("*/*.parquet")):
        rel = str(path.relative_to(root))
        try:
            df = pq.read_table(path).to_pandas()
        except Exception as err:  # noqa: BLE001 - a truncated/corrupt parquet is the finding
            rep.add(rel, None, None, f"parquet file cannot be read ({type(err).__name__}: {err})")
            in_file = eps_df[
                (eps_df["data/chunk_index"] == int(path.parent.name.split("-")[1]))
                & (eps_df["data/file_index"] == int(path.stem.split("-")[1]))
            ]
            broken |= {int(e) for e in in_file["episode_index"]}
            continue
        frames += len(df)
        _check_frames(df, rel, info, rep)
        _check_chunks(df, rel, info["fps"], rep)
        collect(df, info, seen)
        lengths = df.groupby("episode_index").size()
        for ep, n in lengths.items():
            want = eps_df.loc[eps_df["episode_index"] == ep, "length"]
            if len(want) and int(want.iloc[0]) != int(n):
                rep.add(
                    rel,
                    int(ep),
                    None,
                    f"{n} frames in the data file, episode metadata says {int(want.iloc[0])}",
                )
    if not broken and frames != info.get("total_frames"):
        rep.add("meta/info.json", None, "total_frames", f"says {info.get('total_frames')}, data has {frames}")
    check_chunk_table(root, info["fps"], seen, rep)
    check_cameras_against_models(root, info, seen, rep)
    check_videos(root, meta, rep, cfg.decode_all)
    files_broken = any(
        p.message == "video file is missing" or "cannot be read" in p.message for p in rep.problems
    )
    if cfg.sample_frames and files_broken:
        # LeRobotDataset would try to download missing files from the hub: never go online from validate.
        rep.add("videos", None, None, "frames not decoded: fix the missing/unreadable files above first")
    elif cfg.sample_frames:
        _check_decoded(root, info, cfg, broken, rep)
    if cfg.manifest is not None:
        _check_manifest(cfg.manifest, root, eps_df, rep, cfg.held_tasks_only)
    return rep.problems

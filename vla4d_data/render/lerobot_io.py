"""Writing rendered episodes into a LeRobot v3.0 dataset, with vla4d's per-episode provenance sidecars, and
reading whole episodes back.

The dataset is built in ``<output>.partial`` and renamed to ``<output>`` once ``finalize()`` has written the
parquet footers, so a folder at ``<output>`` is always a complete dataset.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import logging
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vla4d_data import schema as C
from vla4d_data.render.config import RenderConfig
from vla4d_data.render.episode import RenderedEpisode

if TYPE_CHECKING:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset


logger = logging.getLogger(__name__)

# x265 options of the depth videos. LeRobot's default, "lossless=1", leaves x265's open GOPs: keyframes are
# CRA pictures, and the 8-bit picture order count runs on across them and wraps every 256 frames. LeRobot
# reads a frame by seeking to the keyframe before it and decoding forward; from that seek PyAV's HEVC decoder
# drops the first frame of an episode that follows one of 256k + 3 frames (259, 515, ...), and LeRobotDataset
# raises FrameTimestampError on it (7 of the 2,000 episodes of the first full build). Closed GOPs make every
# keyframe an IDR picture, which resets the count, so every seek starts a clean decode. Still lossless; 3.8%
# larger in a synthetic test (tests/test_depth_seek.py reproduces the loss with LeRobot's default and checks
# this fix).
DEPTH_X265_PARAMS = "lossless=1:open-gop=0"
# Fewest frames of an episode with depth: LeRobot's concatenation of depth episodes fails ("Invalid argument"
# from the muxer) after one of 1 or 2 frames, or loses the next episode's first frame (measured, with these
# options and with LeRobot's defaults); from 3 frames every frame reads back with these options (with
# LeRobot's defaults the frame after a 3-frame episode is lost too: tests/test_depth_seek.py). The renderer
# drops shorter episodes.
MIN_DEPTH_FRAMES = 3


class OutputExistsError(FileExistsError):
    """The output folder already holds something that is not ours to replace."""


def features(cfg: RenderConfig) -> dict[str, dict[str, Any]]:
    """The LeRobot feature spec of a render config (shapes as tuples: LeRobot compares them to arrays')."""
    h, w = cfg.height, cfg.width
    feats: dict[str, dict[str, Any]] = {}
    for cam in cfg.cameras:
        feats[C.image_key(cam)] = {
            "dtype": "video",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
        if cfg.depth:
            feats[C.depth_key(cam)] = {
                "dtype": "video",
                "shape": (h, w, 1),
                "names": ["height", "width", "channels"],
                "info": {"is_depth_map": True},  # LeRobot 0.6 native depth: 12-bit log-quantised HEVC
            }
        feats[C.intrinsics_key(cam)] = {"dtype": "float32", "shape": (C.INTRINSICS_DIM,), "names": None}
        feats[C.extrinsics_key(cam)] = {"dtype": "float32", "shape": (C.EXTRINSICS_DIM,), "names": None}
    feats[C.OBS_STATE] = {"dtype": "float32", "shape": (C.STATE_DIM,), "names": list(C.STATE_NAMES)}
    feats[C.OBS_JOINT_POS] = {
        "dtype": "float32",
        "shape": (len(C.JOINT_NAMES),),
        "names": list(C.JOINT_NAMES),
    }
    feats[C.OBS_SIM_TIME] = {"dtype": "float64", "shape": (1,), "names": None}
    feats[C.ACTION] = {"dtype": "float32", "shape": (C.ACTION_DIM,), "names": list(C.ACTION_NAMES)}
    return feats


def partial_path(output: Path) -> Path:
    return output.with_name(output.name + ".partial")


def within(path: Path, folder: Path) -> bool:
    """Whether ``path`` is ``folder`` or lies inside it (symlinks resolved)."""
    path, folder = path.expanduser().resolve(), folder.expanduser().resolve()
    return path == folder or folder in path.parents


def prepare_output(cfg: RenderConfig) -> Path:
    """Checks that ``cfg.output`` may be written and clears what may be cleared; returns the build folder.

    Raises:
        OutputExistsError: the output holds a dataset (and ``overwrite`` is off, or vla4d did not write it),
            or is a non-empty folder / a file.
    """
    out = cfg.output
    inside = [p for p in cfg.inputs if within(Path(p), out)]
    if inside:
        raise OutputExistsError(
            f"output {out} holds the input {inside[0]}; choose an --output outside the inputs (nothing was "
            "deleted)"
        )
    if out.is_file():
        raise OutputExistsError(f"output {out} is a file; pass a folder path that does not exist yet")
    if out.is_dir() and any(out.iterdir()):
        if not (out / "meta" / "info.json").is_file():
            raise OutputExistsError(
                f"output folder {out} is not empty and holds no dataset; choose a new --output"
            )
        if not cfg.overwrite:
            raise OutputExistsError(
                f"output folder {out} already holds a LeRobot dataset; choose another --output or pass "
                "--overwrite"
            )
        if not (out / C.RUN_FILE).is_file():
            raise OutputExistsError(
                f"output folder {out} holds a LeRobot dataset that vla4d did not write ({C.RUN_FILE} is "
                "missing);"
                " refusing to delete it even with --overwrite"
            )
        logger.warning("overwriting the dataset in %s", out)
        shutil.rmtree(out)
    elif out.is_dir():
        out.rmdir()  # LeRobotDataset.create insists on creating the root itself
    build = partial_path(out)
    if build.exists():
        logger.warning("removing %s left by an interrupted run", build)
        shutil.rmtree(build)
    build.parent.mkdir(parents=True, exist_ok=True)
    return build


def create_dataset(cfg: RenderConfig, root: Path, encoder_threads: int | None = None) -> LeRobotDataset:
    """An empty LeRobot dataset at ``root`` for ``cfg``'s features.

    ``encoder_threads`` is LeRobot's per-encoder thread count (``None``: the codec decides). Pin it for
    byte-identical videos across machines: x265 writes its ``frame-threads`` (which depends on the core count
    when not set) into an SEI message of the depth videos; the coded frames themselves, and SVT-AV1's RGB
    videos, were measured identical for every thread count.
    Depth is encoded with :data:`DEPTH_X265_PARAMS` (recorded by LeRobot in ``info.json`` under the depth
    features' ``video.extra_options``).
    """
    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset.create(
        repo_id=cfg.repo_id,
        fps=cfg.fps,
        features=features(cfg),
        root=root,
        robot_type=C.ROBOT_TYPE,
        use_videos=True,
        depth_encoder=DepthEncoderConfig(extra_options={"x265-params": DEPTH_X265_PARAMS}),
        encoder_threads=encoder_threads,
    )


def frame_dicts(ep: RenderedEpisode, cfg: RenderConfig, task: str):
    """Yields LeRobot ``add_frame`` dicts for each frame of a rendered episode."""
    for j in range(ep.num_frames):
        frame: dict[str, Any] = {C.TASK: task}
        for cam in cfg.cameras:
            v = ep.views[cam]
            frame[C.image_key(cam)] = v.rgb[j]  # (H, W, 3) uint8
            if cfg.depth:
                frame[C.depth_key(cam)] = v.depth[j][..., None]  # (H, W, 1) float32 metres
            frame[C.intrinsics_key(cam)] = v.K[j].reshape(C.INTRINSICS_DIM).astype(np.float32)
            frame[C.extrinsics_key(cam)] = v.T_world_cam[j].reshape(C.EXTRINSICS_DIM).astype(np.float32)
        frame[C.OBS_STATE] = ep.state[j].astype(np.float32)
        frame[C.OBS_JOINT_POS] = ep.joint_pos[j].astype(np.float32)
        frame[C.OBS_SIM_TIME] = np.array([ep.sim_time[j]], dtype=np.float64)
        frame[C.ACTION] = ep.action[j].astype(np.float32)
        yield frame


def write_episode(
    ds: LeRobotDataset, ep: RenderedEpisode, cfg: RenderConfig, task: str, provenance: dict[str, Any]
) -> int:
    """Adds one episode and its sidecar (provenance, states[0], gzipped model_xml); returns its index."""
    index = ds.meta.total_episodes
    for frame in frame_dicts(ep, cfg, task):
        ds.add_frame(frame)
    ds.save_episode(parallel_encoding=cfg.parallel_encoding)
    write_sidecar(Path(ds.root), index, provenance, ep.init_state, ep.model_xml)
    return index


def write_sidecar(
    root: Path, index: int, provenance: dict[str, Any], init_state: np.ndarray, model_xml: str
) -> None:
    meta = root / C.EPISODE_META_FILE.format(index=index)
    meta.parent.mkdir(parents=True, exist_ok=True)
    model_rel = C.EPISODE_MODEL_FILE.format(index=index)
    # mtime=0: the same model gives the same bytes (content-addressable, diff-friendly).
    (root / model_rel).write_bytes(gzip.compress(model_xml.encode("utf-8"), mtime=0))
    record = dict(provenance)
    # Python's float repr round-trips float64 exactly, so the state restores bit for bit.
    record[C.EP_INIT_STATE] = [float(x) for x in np.asarray(init_state, dtype=np.float64)]
    record[C.EP_MODEL_FILE] = model_rel
    meta.write_text(json.dumps(record, indent=1) + "\n")


def read_sidecar(root: str | Path, index: int) -> tuple[dict[str, Any], np.ndarray, str]:
    """Provenance record, states[0] (D,) float64 and model_xml of episode ``index`` of a vla4d dataset."""
    root = Path(root)
    record = json.loads((root / C.EPISODE_META_FILE.format(index=index)).read_text())
    xml = gzip.decompress((root / record[C.EP_MODEL_FILE]).read_bytes()).decode("utf-8")
    return record, np.asarray(record[C.EP_INIT_STATE], dtype=np.float64), xml


def write_json(root: Path, rel: str, payload: dict[str, Any]) -> Path:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=str) + "\n")
    tmp.replace(path)
    return path


def dataset_fingerprint(root: str | Path) -> str:
    """The one fingerprint of a dataset's content: sha256 over ``meta/info.json``, the data parquet files and
    the
    videos (relative path + bytes, sorted), so that re-rendered frames change it as much as changed labels do.
    Used as the training cache's key and as the input record of ``annotate chunk``."""
    root = Path(root)
    h = hashlib.sha256()
    files = [
        root / "meta" / "info.json",
        *sorted((root / "data").rglob("*.parquet")),
        *sorted((root / "videos").rglob("*.mp4")),
    ]
    for path in files:
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        with path.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return "sha256:" + h.hexdigest()


class EpisodeReadError(ValueError):
    """An episode of a dataset cannot be read as a whole (its rows are not where its metadata says)."""


def read_episode(ds: LeRobotDataset, episode: int) -> dict[str, Any]:
    """Every frame of episode ``episode`` of an open ``LeRobotDataset`` (all episodes selected): per key, what
    ``ds[i]`` gives for each of its frames, stacked along a first dimension of frames (tensors), and ``task``
    (the instruction, a string). The same values as frame-by-frame reads (tested), but each video is decoded
    in one forward pass over the episode instead of one seek back to a keyframe per frame: 6.8x faster on this
    CPU (``benchmarks/decode.py``).

    This is the one place vla4d reaches into LeRobot's reader (``DatasetReader._query_videos``, lerobot 0.6.1,
    pinned), so that the videos are decoded and depth converted exactly as ``LeRobotDataset.__getitem__``
    does.

    Raises:
        EpisodeReadError: the dataset's rows for the episode are not the ones its metadata names.
    """
    import torch

    meta = ds.meta.episodes[episode]
    lo, hi = int(meta["dataset_from_index"]), int(meta["dataset_to_index"])
    if len(ds.hf_dataset) != ds.meta.total_frames:
        raise EpisodeReadError(f"{ds.root}: read_episode needs a dataset opened with all its episodes")
    rows = ds.hf_dataset[lo:hi]
    out: dict[str, Any] = {k: torch.stack(v) for k, v in rows.items()}
    n = hi - lo
    if (
        n < 1
        or out["index"].tolist() != list(range(lo, hi))
        or set(out["episode_index"].tolist()) != {episode}
    ):
        raise EpisodeReadError(
            f"{ds.root}: episode {episode}: rows {lo}-{hi} of its data files are not its frames "
            f"(key episode_index / index)"
        )
    timestamps = [float(t) for t in out[C.TIMESTAMP]]
    videos = ds._ensure_reader()._query_videos({k: timestamps for k in ds.meta.video_keys}, episode)
    for k, v in videos.items():
        out[k] = v.reshape(n, *v.shape[-3:])  # the reader squeezes a one-frame episode's frame axis
    out[C.TASK] = ds.meta.tasks.iloc[int(out["task_index"][0])].name
    return out

"""Training samples from a chunked vla4d dataset (``annotate chunk`` output), through LeRobot's reader.

Decoding four videos per frame is far slower than a training step on a CPU, so the frames are decoded once,
an episode at a time through ``lerobot.datasets.LeRobotDataset``'s reader
(``vla4d_data.render.lerobot_io.read_episode``:
the values ``LeRobotDataset[i]`` gives, depth in metres, each video decoded in one pass per episode) and kept
in a feature cache: per frame the resized images, the per-patch world points (:mod:`vla4d_model.features`),
proprioception, time and the action targets. The cache is a folder of ``.npy`` arrays (memory-mapped at
training time) written as ``<cache>.partial`` and renamed when complete; its ``meta.json`` records the
dataset's fingerprint and the preprocessing, and a cache that does not match the dataset or the model's inputs
is rebuilt rather than used. A build that is killed resumes: after the first episode that ends
``PROGRESS_EVERY`` frames or more past the last checkpoint, the arrays are flushed and
``<cache>.partial/progress.json`` records how
many
episodes (and frames) are written, and the next build of the same dataset and preprocessing continues from
there.

Targets per frame (VLA-4D's A = [dx, dtheta, grip, dt]): the spatial part and gripper are its chunk's command
(``annotate.chunking.labels.chunk_actions``: the mean recorded delta over the chunk, the chunk's gripper
command), which held for the chunk's duration reproduces the chunk's motion; dt is the time left in the chunk
(``chunk.time_left``, the default) or the chunk's whole duration (``chunk.dt``, ``ModelConfig.dt_label``).
With ``ModelConfig.action_horizon`` H > 1 the spatial part and gripper are instead the frame's and the next
H - 1 frames' recorded commands (an action chunk; steps past the episode's end are masked out of the loss).
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from annotate.chunking.labels import chunk_actions
from vla4d_data import procs
from vla4d_data import schema as C
from vla4d_data import schema as K
from vla4d_data.render.lerobot_io import dataset_fingerprint, read_episode, write_json
from vla4d_model.config import ModelConfig
from vla4d_model.features import proprio_features, view_inputs

CACHE_VERSION = 3  # 2: the dataset fingerprint covers the videos; 3: per-frame actions kept (action chunks)
PROGRESS_EVERY = 1000  # frames between two resumable points of a cache build
ARRAYS = (
    "images", "points", "state", "timestamp", "episode", "task", "action", "command", "time_left", "chunk_dt"
)


class DatasetError(ValueError):
    """The dataset cannot be used for training (missing keys, no chunk labels, ...); names the file and
    key."""


def _cache_key(root: Path, cfg: ModelConfig) -> dict[str, Any]:
    return {
        "version": CACHE_VERSION,
        "dataset": dataset_fingerprint(root),
        "cameras": list(cfg.cameras),
        "image_size": cfg.image_size,
        "grid": cfg.point_grid,  # the points' grid (the images do not depend on the patch)
        "point_pool": cfg.point_pool,
    }


def _check_features(root: Path, info: dict, cfg: ModelConfig) -> None:
    feats = info.get("features", {})
    need = [C.OBS_STATE, C.ACTION, K.CHUNK_START, K.CHUNK_DT, K.CHUNK_TIME_LEFT]
    for cam in cfg.cameras:
        need += [C.image_key(cam), C.depth_key(cam), C.intrinsics_key(cam), C.extrinsics_key(cam)]
    missing = [k for k in need if k not in feats]
    if missing:
        hint = (
            " (no chunk labels: run `annotate chunk` on it first)"
            if any(k.startswith("chunk.") for k in missing)
            else ""
        )
        raise DatasetError(f"{root / 'meta' / 'info.json'}: missing feature(s) {', '.join(missing)}{hint}")


class EpisodeFeatures(torch.utils.data.Dataset):
    """The cache's per-frame arrays of whole episodes of a LeRobot dataset, one item per episode (decoded with
    ``lerobot_io.read_episode``); opens the dataset lazily, so that it can be sent to spawned loader
    workers."""

    def __init__(self, root: Path, cfg: ModelConfig, episodes: list[int]) -> None:
        self.root, self.cfg, self.episodes = root, cfg, episodes
        self.ds = None

    def __len__(self) -> int:
        return len(self.episodes)

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "ds": None}

    def __getitem__(self, i: int) -> dict[str, Any]:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        if self.ds is None:
            self.ds = LeRobotDataset("vla4d/train", root=self.root, depth_output_unit="m", return_uint8=True)
        fr = read_episode(self.ds, self.episodes[i])
        cams, s, g2 = self.cfg.cameras, self.cfg.image_size, self.cfg.point_grid**2
        n = fr[C.TIMESTAMP].shape[0]
        images, points = (
            np.zeros((n, len(cams), 3, s, s), np.uint8),
            np.zeros((n, len(cams), g2, 3), np.float32),
        )
        for c, cam in enumerate(cams):
            rgb = fr[C.image_key(cam)]
            rgb = rgb if rgb.dtype == torch.uint8 else (rgb * 255).round().clamp(0, 255).to(torch.uint8)
            rgb = rgb.permute(0, 2, 3, 1).numpy()
            depth = fr[C.depth_key(cam)].float()[:, 0].numpy()
            intr, extr = fr[C.intrinsics_key(cam)].numpy(), fr[C.extrinsics_key(cam)].numpy()
            for t in range(n):
                images[t, c], points[t, c] = view_inputs(
                    rgb[t], depth[t], intr[t], extr[t], s, self.cfg.point_grid, self.cfg.point_pool
                )
        return {
            "images": images,
            "points": points,
            "state": fr[C.OBS_STATE].numpy(),
            "timestamp": fr[C.TIMESTAMP].numpy(),
            "episode": fr["episode_index"].numpy(),
            "task": fr["task_index"].numpy(),
            "action": fr[C.ACTION].numpy(),
            "start": fr[K.CHUNK_START].numpy(),
            "time_left": fr[K.CHUNK_TIME_LEFT].numpy(),
            "chunk_dt": fr[K.CHUNK_DT].numpy(),
            "text": fr[C.TASK],
        }


def _as_is(item: Any) -> Any:  # the loader's collate: keep the numpy arrays (module-level: spawn pickles it)
    return item


def default_cache(dataset: Path, cfg: ModelConfig) -> Path:
    """Where a dataset's feature cache for ``cfg``'s preprocessing lives unless told: beside the dataset,
    ``<dataset>.cache-<size>px``, suffixed with whatever else of the cache key differs from the defaults (the
    patch grid, the point pooling, the cameras), so that runs of different preprocessing (grid rows side by
    side, a ``--patch 8`` run beside a default one) never rebuild each other's cache."""
    base = ModelConfig()
    name = f"{dataset.name}.cache-{cfg.image_size}px"
    if cfg.point_grid != base.point_grid:
        name += f"-grid{cfg.point_grid}"
    if cfg.point_pool != base.point_pool:
        name += f"-{cfg.point_pool}"
    if tuple(cfg.cameras) != tuple(base.cameras):
        name += "-" + "+".join(cfg.cameras)
    return dataset.with_name(name)


def build_cache(
    root: str | Path, cache: str | Path, cfg: ModelConfig, workers: int = 0, progress: bool = True
) -> Path:
    """Decodes every frame of the dataset at ``root`` once into the feature cache at ``cache`` (see module
    doc), an episode at a time, in ``workers`` spawned processes (0: in this one; the same arrays either way).

    Returns the cache folder; a complete cache of the same dataset and preprocessing is reused as it is. One
    process builds a given cache at a time (``<cache>.lock``); another one asking for it meanwhile waits and
    then reuses it.

    Raises:
        DatasetError: the dataset lacks a key the model needs (file and key named).
    """
    root, cache = Path(root), Path(cache)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetError(f"{info_path}: not found (is {root} a LeRobot dataset?)")
    info = json.loads(info_path.read_text())
    _check_features(root, info, cfg)
    key = _cache_key(root, cfg)
    if _complete(cache, key):
        return cache
    _refuse_other_preprocessing(cache, key)
    cache.parent.mkdir(parents=True, exist_ok=True)
    # One builder per cache: two trainings started together (`make -j2`, grid rows side by side) would
    # write the same .partial arrays. The second waits for the first, then reuses its cache.
    lock = cache.with_name(cache.name + ".lock")
    with procs.file_lock(lock, f"feature cache {cache}", wait=True) as waited:
        if waited and _complete(cache, key):
            return cache
        return _build(root, cache, cfg, info, key, workers, progress)


def _refuse_other_preprocessing(cache: Path, key: dict[str, Any]) -> None:
    """A complete cache of this dataset made with other preprocessing (another grid, pooling, cameras, size)
    belongs to other runs, which may be reading it: rebuilding it in place would swap their inputs under them
    and start a rebuild race. Only a cache of an older dataset or cache version is rebuilt in place."""
    meta = cache / "meta.json"
    if not meta.is_file():
        return
    old = json.loads(meta.read_text()).get("key") or {}
    if old.get("dataset") != key["dataset"] or old.get("version") != key["version"]:
        return
    diff = [f"{k} {old.get(k)!r} (needed: {v!r})" for k, v in key.items() if old.get(k) != v]
    raise DatasetError(
        f"{meta}: this feature cache was made with other preprocessing ({', '.join(diff)}); give another "
        "cache folder (the default, <dataset>.cache-<size>px[-grid<G>...], is one per preprocessing) or "
        "delete it"
    )


def _complete(cache: Path, key: dict[str, Any]) -> bool:
    return (cache / "meta.json").is_file() and json.loads((cache / "meta.json").read_text()).get("key") == key


def _build(
    root: Path, cache: Path, cfg: ModelConfig, info: dict, key: dict[str, Any], workers: int, progress: bool
) -> Path:
    """The build itself, under the cache's lock (see :func:`build_cache`)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from tqdm import tqdm

    partial = cache.with_name(cache.name + ".partial")
    lr_meta = LeRobotDatasetMetadata("vla4d/train", root=root)
    n, n_eps, v, s, g2 = (
        lr_meta.total_frames,
        lr_meta.total_episodes,
        len(cfg.cameras),
        cfg.image_size,
        cfg.point_grid**2,
    )
    first = [int(lr_meta.episodes[e]["dataset_from_index"]) for e in range(n_eps)] + [
        n
    ]  # per episode, and the end
    shapes = {
        "images": ((n, v, 3, s, s), np.uint8),
        "points": ((n, v, g2, 3), np.float32),
        "state": ((n, C.STATE_DIM), np.float32),
        "timestamp": ((n,), np.float32),
        "episode": ((n,), np.int64),
        "task": ((n,), np.int64),
        "action": ((n, 7), np.float32),
        "start": ((n,), bool),
        "time_left": ((n,), np.float32),
        "chunk_dt": ((n,), np.float32),
    }
    progress_file = partial / "progress.json"
    done_eps, tasks = 0, {}
    if progress_file.is_file():
        record = json.loads(progress_file.read_text())
        if record.get("key") == key and record.get("frames") == n and "episodes_done" in record:
            done_eps, tasks = int(record["episodes_done"]), {int(k): t for k, t in record["tasks"].items()}
    if done_eps == 0:
        if partial.exists():
            shutil.rmtree(partial)
        partial.mkdir(parents=True)
    arr = {
        name: np.lib.format.open_memmap(
            partial / f"{name}.npy", "w+" if done_eps == 0 else "r+", dtype, shape
        )
        for name, (shape, dtype) in shapes.items()
    }

    def checkpoint(episodes: int) -> None:
        for a in arr.values():
            a.flush()
        write_json(
            partial,
            progress_file.name,
            {"key": key, "frames": n, "done": first[episodes], "episodes_done": episodes, "tasks": tasks},
        )

    done = first[done_eps]
    todo = EpisodeFeatures(root, cfg, list(range(done_eps, n_eps)))
    # spawn, not fork: this process already runs threads (torch, video decoders), and a forked child can
    # deadlock
    loader = torch.utils.data.DataLoader(
        todo,
        batch_size=None,
        shuffle=False,
        num_workers=workers,
        collate_fn=_as_is,
        multiprocessing_context="spawn" if workers else None,
    )
    bar = tqdm(
        total=n,
        initial=done,
        unit="frame",
        disable=not progress,
        desc=f"cache {root.name}" + (f" (resumed at {done})" if done else ""),
    )
    last = done
    for e, item in enumerate(loader, start=done_eps):
        lo = first[e]  # read_episode checked that its rows from there are the episode's frames
        hi = lo + item["timestamp"].shape[0]
        for name in shapes:
            arr[name][lo:hi] = item[name]
        tasks[int(item["task"][0])] = item["text"]
        bar.update(hi - lo)
        if hi - last >= PROGRESS_EVERY and e + 1 < n_eps:
            checkpoint(e + 1)
            last = hi
    bar.close()
    small = {
        name: np.array(arr[name])
        for name in ("state", "timestamp", "episode", "task", "action", "start", "time_left", "chunk_dt")
    }
    command = np.zeros((n, 7), np.float32)
    fps = float(info["fps"])
    for ep in np.unique(small["episode"]):
        rows = np.flatnonzero(small["episode"] == ep)
        starts = np.flatnonzero(small["start"][rows])
        try:
            per_chunk = chunk_actions(small["action"][rows], starts, fps)
        except ValueError as err:
            raise DatasetError(f"{root}: episode {int(ep)}, key {K.CHUNK_START}: {err}") from err
        chunk_of = np.searchsorted(starts, np.arange(rows.size), side="right") - 1
        command[rows] = per_chunk[chunk_of, :7]
    np.save(partial / "command.npy", command)
    for a in arr.values():
        a.flush()
    n_episodes = int(np.unique(small["episode"]).size)
    arr.clear()  # closes the memory maps
    (partial / "start.npy").unlink()  # only needed to build the commands
    progress_file.unlink(missing_ok=True)
    meta = {
        "key": key,
        "dataset": str(root),
        "frames": n,
        "fps": fps,
        "episodes": n_episodes,
        "tasks": [tasks[k] for k in sorted(tasks)],
        "task_indices": sorted(tasks),
    }
    (partial / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")  # last: marks the cache complete
    if cache.exists():
        shutil.rmtree(cache)
    partial.rename(cache)
    return cache


# -- language ----------------------------------------------------------------------------------------


def words_of(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


@dataclass(frozen=True)
class Vocab:
    """Word ids of the training instructions (0 = padding, 1 = unknown word)."""

    words: tuple[str, ...]

    @classmethod
    def build(cls, texts: list[str]) -> Vocab:
        return cls(tuple(sorted({w for t in texts for w in words_of(t)})))

    def __len__(self) -> int:
        return len(self.words) + 2

    def encode(self, text: str, length: int) -> np.ndarray:
        index = {w: i + 2 for i, w in enumerate(self.words)}
        ids = [index.get(w, 1) for w in words_of(text)][:length]
        return np.array(ids + [0] * (length - len(ids)), dtype=np.int64)


# -- targets -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Normalizer:
    """Maps targets [cmd(6), grip, dt] to the model's scale and back: spatial per-dim mean/std, dt /
    dt_scale."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    dt_scale: float
    state_mean: tuple[float, ...] | None = None  # proprioception statistics (ModelConfig.proprio_norm)
    state_std: tuple[float, ...] | None = None

    @classmethod
    def fit(cls, command: np.ndarray, dt: np.ndarray, state: np.ndarray | None = None) -> Normalizer:
        """Fitted on the training frames (never on held-out ones); with ``state``, proprioception too."""
        spatial = command[:, :6].astype(np.float64)
        stats = {}
        if state is not None:
            st = proprio_features(state).astype(np.float64)
            stats = {"state_mean": tuple(st.mean(0).round(8).tolist()),
                     "state_std": tuple(np.maximum(st.std(0), 1e-3).round(8).tolist())}
        return cls(
            tuple(spatial.mean(0).round(8).tolist()),
            tuple(np.maximum(spatial.std(0), 1e-3).round(8).tolist()),
            float(np.round(max(float(dt.mean()), 1e-3), 8)),
            **stats,
        )

    def encode_state(self, state: np.ndarray) -> np.ndarray:
        """(..., 9) proprioception as the network sees it: standardised when fitted with states, else raw."""
        if self.state_mean is None:
            return np.array(state, np.float32)  # a copy: the cache is memory-mapped read-only
        z = (proprio_features(state) - np.array(self.state_mean)) / np.array(self.state_std)
        return z.astype(np.float32)

    def encode_commands(self, command: np.ndarray) -> np.ndarray:
        """(..., 7) commands -> (..., 7) normalised: spatial standardised, gripper as it is (+-1)."""
        out = np.array(command, np.float32, copy=True)
        out[..., :6] = (command[..., :6] - np.array(self.mean)) / np.array(self.std)
        return out

    def encode(self, command: np.ndarray, dt: np.ndarray) -> np.ndarray:
        """(B, 7) commands, or (B, H, 7) command sequences, and (B,) dt -> (B, 7 H + 1) targets."""
        seq = command if command.ndim == 3 else command[:, None]
        flat = self.encode_commands(seq).reshape(seq.shape[0], -1)
        return np.concatenate([flat, (dt / self.dt_scale)[:, None]], axis=1).astype(np.float32)

    def decode(self, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, 7 H + 1) model outputs -> (commands (B, H, 7) in the action convention, dt (B,) seconds)."""
        b, h = pred.shape[0], (pred.shape[1] - 1) // 7
        seq = np.asarray(pred[:, :-1], np.float64).reshape(b, h, 7)
        cmd = np.zeros((b, h, 7), np.float64)
        cmd[..., :6] = seq[..., :6] * np.array(self.std) + np.array(self.mean)
        cmd[..., 6] = np.where(seq[..., 6] >= 0, 1.0, -1.0)
        return np.clip(cmd, -1.0, 1.0), np.asarray(pred[:, -1], np.float64) * self.dt_scale

    def to_dict(self) -> dict[str, Any]:
        out = {"mean": list(self.mean), "std": list(self.std), "dt_scale": self.dt_scale}
        if self.state_mean is not None:
            out |= {"state_mean": list(self.state_mean), "state_std": list(self.state_std)}
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Normalizer:
        st = {k: tuple(d[k]) for k in ("state_mean", "state_std") if d.get(k) is not None}
        return cls(tuple(d["mean"]), tuple(d["std"]), float(d["dt_scale"]), **st)


class Samples(torch.utils.data.Dataset):
    """Training samples from a feature cache: one per frame (or per frame of ``episodes``).

    Item: ``images`` (F, V, 3, S, S) uint8, ``points`` (F, V, G, 3), ``times`` (F,), ``state`` (9,),
    ``words`` (L,), ``target`` (8,) normalised. History frames before the episode's first are its first frame.
    """

    def __init__(
        self,
        cache: str | Path,
        cfg: ModelConfig,
        vocab: Vocab,
        norm: Normalizer,
        episodes: list[int] | None = None,
    ) -> None:
        cache = Path(cache)
        self.cfg, self.vocab, self.norm = cfg, vocab, norm
        self.meta = json.loads((cache / "meta.json").read_text())
        self.a = {name: np.load(cache / f"{name}.npy", mmap_mode="r") for name in ARRAYS}
        ep = np.asarray(self.a["episode"])
        self.rows = np.arange(ep.size) if episodes is None else np.flatnonzero(np.isin(ep, episodes))
        bounds = np.concatenate([[0], np.flatnonzero(np.diff(ep)) + 1])  # first row of each episode
        episode_of = np.searchsorted(bounds, np.arange(ep.size), side="right") - 1  # per row: its episode's
        self.first = bounds[episode_of]  # first row
        self.dt = np.asarray(self.a["time_left" if cfg.dt_label == "time_left" else "chunk_dt"])
        if cfg.action_horizon == 1:
            self.targets = norm.encode(np.asarray(self.a["command"]), self.dt)
        else:  # per frame: its and the next H - 1 frames' commands, normalised once here
            self.commands = norm.encode_commands(np.asarray(self.a["action"]))
            last = np.concatenate([bounds[1:] - 1, [ep.size - 1]])  # last row of each episode
            self.last = last[episode_of]
        self.states = norm.encode_state(np.asarray(self.a["state"]))
        tasks = dict(zip(self.meta["task_indices"], self.meta["tasks"], strict=True))
        self.words = {t: vocab.encode(text, cfg.max_words) for t, text in tasks.items()}

    def __len__(self) -> int:
        return self.rows.size

    def history_rows(self, row: int) -> np.ndarray:
        f, stride = self.cfg.history, self.cfg.history_stride
        return np.maximum(row - stride * np.arange(f - 1, -1, -1), self.first[row])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        row = int(self.rows[i])
        h = self.history_rows(row)
        return {
            "images": torch.from_numpy(np.ascontiguousarray(self.a["images"][h])),
            "points": torch.from_numpy(np.ascontiguousarray(self.a["points"][h])),
            "times": torch.from_numpy(np.array(self.a["timestamp"][h])),
            "state": torch.from_numpy(self.states[row]),
            "words": torch.from_numpy(self.words[int(self.a["task"][row])]),
            **self.target(row),
        }

    def target(self, row: int) -> dict[str, torch.Tensor]:
        """``target`` (7 H + 1,) normalised and ``mask`` (H,): which of the H steps lie in the episode."""
        h = self.cfg.action_horizon
        if h == 1:
            return {"target": torch.from_numpy(self.targets[row]), "mask": torch.ones(1)}
        steps = row + np.arange(h)
        mask = steps <= self.last[row]
        seq = self.commands[np.minimum(steps, self.last[row])].reshape(-1)
        dt = np.float32(self.dt[row] / self.norm.dt_scale)
        return {
            "target": torch.from_numpy(np.concatenate([seq, [dt]]).astype(np.float32)),
            "mask": torch.from_numpy(mask.astype(np.float32)),
        }


def training_stats(
    cache: str | Path, cfg: ModelConfig, episodes: list[int] | None = None
) -> tuple[Vocab, Normalizer]:
    """The vocabulary and the normaliser of a cache, fitted on the frames of ``episodes`` (the training
    episodes: held-out ones never shape the statistics; None: all frames)."""
    cache = Path(cache)
    meta = json.loads((cache / "meta.json").read_text())
    rows = slice(None) if episodes is None else np.isin(np.load(cache / "episode.npy"), episodes)
    dt = np.load(cache / ("time_left.npy" if cfg.dt_label == "time_left" else "chunk_dt.npy"))[rows]
    state = np.load(cache / "state.npy")[rows] if cfg.proprio_norm else None
    commands = np.load(cache / ("command.npy" if cfg.action_horizon == 1 else "action.npy"))[rows]
    return Vocab.build(meta["tasks"]), Normalizer.fit(commands, dt, state)

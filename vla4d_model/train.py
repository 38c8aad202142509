"""Training the compact VLA-4D on a chunked vla4d dataset (stage 2 of the paper: the action loss on LIBERO).

``train(TrainConfig(...))`` builds (or reuses) the feature cache, fits the vocabulary and target normaliser,
and runs AdamW with a cosine schedule on the L1 action loss, with a progress bar, a loss curve
(``loss.png``), a JSON log and a final summary. The same dataset, config and seed give the same weights
(seeded initialisation and sampling, deterministic CPU kernels, single-process data loading).
Episodes can be held out for validation (``val_episodes``), evaluated every ``val_every`` steps.

Long runs resume: every ``save_every`` steps the whole training state (weights, optimiser, step, log, RNG) is
written to ``<out>/train_state.pt`` (atomically), and a run started again with the same config continues from
it, ending with the same bytes as an uninterrupted run (tested). A state of another config is refused; the
file is removed when training completes. A run into a folder that already holds the policy of the same config
and data returns its summary without training again (another config retrains and replaces it).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vla4d_data import schema as C
from vla4d_data.provenance import package_versions
from vla4d_data.render.lerobot_io import dataset_fingerprint, read_sidecar
from vla4d_model.config import ACTION_CONVENTION, ModelConfig, differing_keys
from vla4d_model.data import Samples, build_cache, default_cache, training_stats
from vla4d_model.model import action_loss, count_parameters
from vla4d_model.policy import POLICY_FILE, WEIGHTS_FILE, Policy


@dataclass(frozen=True)
class TrainConfig:
    dataset: Path  # a chunked vla4d dataset (annotate chunk output)
    out: Path  # checkpoint folder (model.safetensors, policy.json, train_log.json, loss.png)
    model: ModelConfig = field(default_factory=ModelConfig)
    cache: Path | None = None  # feature cache; default <dataset>.cache-<image_size>px
    steps: int = 2000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup: int = 100
    seed: int = 0
    val_episodes: int = 0  # N episodes are held out for validation
    val_pick: str = "last"  # which: "last" (the last N) or "spread" (evenly spaced: every task of a suite)
    val_every: int = 200
    threads: int | None = None  # torch CPU threads (None: torch's default)
    cache_workers: int = 0  # DataLoader processes decoding the dataset into the feature cache (0: this one)
    save_every: int = 500  # steps between resumable training states (0: none)
    augment_shift: int = 4  # random image shifts of up to this many pixels (DrQ-style; 0: none)
    progress: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))
        object.__setattr__(self, "out", Path(self.out))
        if self.cache is not None:
            object.__setattr__(self, "cache", Path(self.cache))
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError(f"steps and batch_size must be >= 1, got {self.steps}, {self.batch_size}")
        if self.val_pick not in ("last", "spread"):
            raise ValueError(f"val_pick must be 'last' or 'spread', got {self.val_pick!r}")
        if self.augment_shift < 0:
            raise ValueError(f"augment_shift must be >= 0 pixels, got {self.augment_shift}")
        if self.save_every < 0:
            raise ValueError(f"save_every must be >= 0, got {self.save_every}")

    @property
    def cache_dir(self) -> Path:
        if self.cache is not None:
            return self.cache
        return default_cache(self.dataset, self.model)


def render_reflection(dataset: Path) -> bool:
    """Whether the dataset's frames were rendered with mirror reflections (its episode 0's recorded render
    config; LIBERO's look, on, where a dataset records none)."""
    try:
        record, _, _ = read_sidecar(dataset, 0)
    except FileNotFoundError:
        return True
    return bool(record.get(C.EP_RENDER_CONFIG, {}).get("reflection", True))


def pick_validation(episodes: list[int], n: int, how: str) -> list[int]:
    """The held-out episodes: the last ``n``, or ``n`` evenly spaced ones (episode k*len/n + len/2n)."""
    if n == 0:
        return []
    if how == "last":
        return episodes[len(episodes) - n :]
    return [episodes[int((k + 0.5) * len(episodes) / n)] for k in range(n)]


def _step_generator(seed: int, step: int) -> torch.Generator:
    """A generator of its own per step, so that a resumed run draws what an uninterrupted one drew."""
    return torch.Generator().manual_seed(seed * 1_000_003 + step)


def random_shift(images: torch.Tensor, pad: int, gen: torch.Generator) -> torch.Tensor:
    """(B, F, V, 3, S, S) uint8 images, each sample's view shifted by up to ``pad`` pixels in x and y (edge
    pixels repeated), the same shift for all of its history frames (DrQ's augmentation: Kostrikov et al.)."""
    b, f, v, c, h, w = images.shape
    padded = torch.nn.functional.pad(images.reshape(b, f * v * c, h, w).float(), (pad,) * 4, mode="replicate")
    padded = padded.reshape(b, f, v, c, h + 2 * pad, w + 2 * pad)
    offsets = torch.randint(0, 2 * pad + 1, (b, v, 2), generator=gen)
    out = torch.empty_like(images)
    for i in range(b):
        for j in range(v):
            y, x = int(offsets[i, j, 0]), int(offsets[i, j, 1])
            out[i, :, j] = padded[i, :, j, :, y : y + h, x : x + w].to(images.dtype)
    return out


def _lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    frac = (step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1)
    # a Python float: the optimiser state then loads with weights_only
    return float(cfg.lr * 0.5 * (1 + np.cos(np.pi * min(frac, 1.0))))


def _evaluate(policy: Policy, data: Samples, batch_size: int) -> dict[str, float]:
    loader = torch.utils.data.DataLoader(data, batch_size=batch_size, shuffle=False)
    sums: dict[str, float] = {}
    n = 0
    policy.model.eval()
    with torch.no_grad():
        for b in loader:
            pred = policy.model(b["images"], b["points"], b["times"], b["state"], b["words"])
            for k, v in action_loss(pred, b["target"], policy.cfg.use_dt, b["mask"]).items():
                sums[k] = sums.get(k, 0.0) + float(v) * len(b["target"])
            n += len(b["target"])
    policy.model.train()
    return {k: round(v / n, 5) for k, v in sums.items()}


STATE_FILE = "train_state.pt"


def trajectory_key(cfg: TrainConfig) -> dict[str, Any]:
    """The options the training trajectory depends on (model, steps, batch, seed, ...), without the data:
    the training key less its feature cache's key, comparable without the dataset at hand."""
    return {
        k: (str(v) if isinstance(v, Path) else v)
        for k, v in asdict(cfg).items()
        if k not in ("out", "cache", "threads", "cache_workers", "save_every", "progress", "dataset")
    }


def _state_key(cfg: TrainConfig, cache: Path) -> dict[str, Any]:
    """What the training trajectory depends on: a saved state resumes only a run with the same key."""
    return {**trajectory_key(cfg), "cache": json.loads((cache / "meta.json").read_text())["key"]}


def comparable(key: Any) -> Any:
    """A training key as JSON has it (tuples are lists), its model config completed with the defaults of
    fields added since it was written (``ModelConfig.from_dict``), so that a run saved before a new switch
    (whose default is the old behaviour) still resumes, and is still recognised as trained."""
    if not isinstance(key, dict):
        return key
    k = json.loads(json.dumps(key))
    if isinstance(k.get("model"), dict):
        k["model"] = ModelConfig.from_dict(k["model"]).to_dict()
    return k


def _load_state(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    if not path.exists():
        return None
    try:  # weights_only: tensors, numbers, strings and containers only, so a crafted file cannot run code
        state = torch.load(path, weights_only=True)
    except Exception as err:  # UnpicklingError for foreign objects, and whatever a damaged file raises
        raise ValueError(f"{path}: not a training state written by vla4d-model train (refused to load it: "
                         f"{type(err).__name__}: {str(err).splitlines()[0][:200]}); delete it to start "
                         f"over") from err
    if not isinstance(state, dict):
        raise TypeError(f"{path}: not a training state written by vla4d-model train; delete it to start over")
    if comparable(state.get("key")) != comparable(key):
        old = comparable(state.get("key", {}))
        diff = differing_keys(comparable(key), old)
        raise ValueError(
            f"{path}: the saved state of another training run ({', '.join(diff)} differ); delete it "
            f"to start over, or train into another --out"
        )
    return state


def _refuse_another_policy(out: Path, key: dict[str, Any]) -> None:
    """A folder holding another run's policy is never replaced (as ``vla4d-model eval`` refuses another
    evaluation's folder)."""
    policy = out / POLICY_FILE
    if not policy.is_file():
        return
    try:
        saved = json.loads(policy.read_text()).get("provenance", {}).get("train_key")
    except (json.JSONDecodeError, AttributeError):
        saved = None
    diff = differing_keys(comparable(key), comparable(saved)) if isinstance(saved, dict) else ["train_key"]
    if diff:
        raise ValueError(f"{out}: holds the policy of another training run ({policy}: {', '.join(diff)} "
                         f"differ); give another --out or delete that folder")


def _finished(out: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The summary of a complete policy in ``out`` trained with exactly this key (then there is nothing to
    do)."""

    if not all((out / f).is_file() for f in (POLICY_FILE, WEIGHTS_FILE, "train_log.json")):
        return None
    saved = json.loads((out / POLICY_FILE).read_text()).get("provenance", {}).get("train_key")
    if comparable(saved) != comparable(key):
        return None
    return {**json.loads((out / "train_log.json").read_text())["summary"], "already_trained": True}


def _plain(obj: Any) -> Any:
    """Numpy scalars as Python numbers, recursively: what ``torch.load(weights_only=True)`` accepts."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_plain(v) for v in obj)
    return obj.item() if isinstance(obj, np.generic) else obj


def _save_state(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save({k: v if k in ("model", "opt", "torch_rng") else _plain(v) for k, v in state.items()}, tmp)
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def plot_losses(log: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    steps = [r["step"] for r in log["train"]]
    ax.plot(steps, [r["total"] for r in log["train"]], label="train (L1, sum of parts)")
    if log["val"]:
        ax.plot(
            [r["step"] for r in log["val"]], [r["total"] for r in log["val"]], "o-", label="held-out episodes"
        )
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(f"VLA-4D on {log['dataset_name']}")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def train(cfg: TrainConfig) -> dict[str, Any]:
    """Trains a policy and saves it in ``cfg.out``; returns the summary (also in ``train_log.json``)."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    cache = build_cache(
        cfg.dataset, cfg.cache_dir, cfg.model, workers=cfg.cache_workers, progress=cfg.progress
    )
    state_path, key = cfg.out / STATE_FILE, _state_key(cfg, cache)
    _refuse_another_policy(cfg.out, key)
    finished = _finished(cfg.out, key)
    if finished is not None:  # before building samples, model and the sampling order: nothing to train
        return finished
    episodes = sorted(set(np.load(cache / "episode.npy").tolist()))
    if cfg.val_episodes >= len(episodes):
        raise ValueError(
            f"val_episodes={cfg.val_episodes} leaves no training episode (the dataset has {len(episodes)})"
        )
    val_eps = pick_validation(episodes, cfg.val_episodes, cfg.val_pick)
    held = set(val_eps)
    train_eps = [e for e in episodes if e not in held]
    vocab, norm = training_stats(cache, cfg.model, train_eps)
    data = Samples(cache, cfg.model, vocab, norm, train_eps)
    val = Samples(cache, cfg.model, vocab, norm, val_eps) if val_eps else None
    # here: building the cache (or not, when reused) draws from torch's global RNG
    torch.manual_seed(cfg.seed)
    policy = Policy(cfg.model, vocab, norm)
    model = policy.model
    model.train()
    decay = [p for n, p in model.named_parameters() if p.ndim >= 2 and "pos" not in n]
    other = [p for n, p in model.named_parameters() if not (p.ndim >= 2 and "pos" not in n)]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": other, "weight_decay": 0.0}],
        lr=cfg.lr,
    )
    gen = torch.Generator().manual_seed(cfg.seed)
    order = list(
        torch.utils.data.RandomSampler(
            data, replacement=True, num_samples=cfg.steps * cfg.batch_size, generator=gen
        )
    )
    log: dict[str, Any] = {"dataset_name": cfg.dataset.name, "train": [], "val": []}
    window: list[dict[str, float]] = []
    start, wall_before = 0, 0.0
    saved = _load_state(state_path, key)
    if saved is not None:
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["opt"])
        torch.set_rng_state(saved["torch_rng"])
        start, log, window, wall_before = saved["step"], saved["log"], saved["window"], saved["wall_s"]
    bar = tqdm(
        total=cfg.steps,
        initial=start,
        desc="train" + (f" (resumed at step {start})" if start else ""),
        disable=not cfg.progress,
    )
    for step in range(start, cfg.steps):
        b = torch.utils.data.default_collate(
            [data[i] for i in order[step * cfg.batch_size : (step + 1) * cfg.batch_size]]
        )
        for g in opt.param_groups:
            g["lr"] = _lr_at(step, cfg)
        if cfg.augment_shift:
            b["images"] = random_shift(b["images"], cfg.augment_shift, _step_generator(cfg.seed, step))
        pred = model(b["images"], b["points"], b["times"], b["state"], b["words"])
        losses = action_loss(pred, b["target"], cfg.model.use_dt, b["mask"])
        opt.zero_grad(set_to_none=True)
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        window.append({k: float(v.detach()) for k, v in losses.items()})
        if (step + 1) % 10 == 0 or step + 1 == cfg.steps:
            mean = {k: round(float(np.mean([w[k] for w in window])), 5) for k in window[0]}
            log["train"].append({"step": step + 1, **mean})
            window = []
            bar.set_postfix(loss=f"{mean['total']:.4f}")
        if val is not None and ((step + 1) % cfg.val_every == 0 or step + 1 == cfg.steps):
            log["val"].append({"step": step + 1, **_evaluate(policy, val, cfg.batch_size)})
        bar.update(1)
        if cfg.save_every and (step + 1) % cfg.save_every == 0 and step + 1 < cfg.steps:
            cfg.out.mkdir(parents=True, exist_ok=True)
            _save_state(
                state_path,
                {
                    "key": key,
                    "step": step + 1,
                    "model": model.state_dict(),
                    "opt": opt.state_dict(),
                    "torch_rng": torch.get_rng_state(),
                    "log": log,
                    "window": window,
                    "wall_s": wall_before + time.perf_counter() - t0,
                },
            )
    bar.close()
    wall = wall_before + time.perf_counter() - t0
    meta = json.loads((cache / "meta.json").read_text())
    summary = {
        "steps": cfg.steps,
        "batch_size": cfg.batch_size,
        "parameters": count_parameters(model),
        "train_frames": len(data),
        "val_frames": len(val) if val is not None else 0,
        "episodes": {"train": len(train_eps), "val": len(val_eps)},
        "tasks": len(meta["tasks"]),
        "first_loss": log["train"][0]["total"],
        "final_loss": log["train"][-1]["total"],
        "final_val": log["val"][-1] if log["val"] else None,
        "wall_s": round(wall, 1),
        "samples_per_s": round(cfg.steps * cfg.batch_size / wall, 1),
        "resumed_at_step": start,
    }
    info = json.loads((cfg.dataset / "meta" / "info.json").read_text())

    policy.provenance = {
        "dataset": str(cfg.dataset),
        "dataset_fingerprint": dataset_fingerprint(cfg.dataset),
        # the resolution the cameras were rendered at: closed-loop evaluation renders at the same
        "observation_size": list(info["features"][C.image_key(cfg.model.cameras[0])]["shape"][:2]),
        # the renderer's settings beyond the size (mirror reflections): evaluation renders with the same
        "render_reflection": render_reflection(cfg.dataset),
        # what a command means: evaluation executes it at this rate and refuses a policy of another one
        "dataset_fps": float(info["fps"]),
        "action_convention": ACTION_CONVENTION,
        "train_config": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items() if k != "model"
        },
        "versions": {**package_versions(), "torch": torch.__version__},
        "summary": {
            k: v for k, v in summary.items() if k not in ("wall_s", "samples_per_s", "resumed_at_step")
        },
        "train_key": key,
    }
    policy.save(cfg.out)
    (cfg.out / "train_log.json").write_text(json.dumps({"summary": summary, **log}, indent=1) + "\n")
    plot_losses(log, cfg.out / "loss.png")
    state_path.unlink(missing_ok=True)  # complete: the policy is the result
    return summary

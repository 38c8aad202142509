"""``vla4d-model reliance``: which inputs a trained policy's actions depend on, measured on its own data.

Permutation importance: a seeded sample of the dataset's frames is run through the network as it is, then
once per input with that input shuffled across the sample (each frame gets another frame's images, 3D points,
frame times, proprioception or instruction; everything else kept). How much the predicted action moves
(mean absolute change of the normalised dx and dtheta, the loss's units; the share of gripper commands that
flip sign; the change of dt) says how much the policy uses that input to fit its data. It is read beside the
model's own error on the same frames: an input whose shuffling moves the actions by much less than that error
is one the policy barely looks at.

This is the measurement that found the libero_spatial models of 2026-12-17 blind: shuffling the images moved
their actions by ~0.002-0.008 (error 0.065), shuffling the proprioception by ~0.9; they replayed each task's
mean trajectory from the robot's pose, the clock and the instruction, whatever the scene held.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vla4d_model.config import ModelConfig
from vla4d_model.data import Samples, build_cache, default_cache
from vla4d_model.policy import Policy

INPUTS = ("images", "points", "times", "state", "words")
LABELS = {
    "images": "RGB images",
    "points": "3D points (depth + camera)",
    "times": "frame times",
    "state": "proprioception",
    "words": "instruction",
}


def fed_inputs(cfg: ModelConfig) -> dict[str, bool]:
    """Which inputs the network of ``cfg`` reads at all (the others cannot matter)."""
    return {
        "images": True,
        "points": cfg.uses_4d and cfg.spatial,
        "times": cfg.uses_4d and cfg.temporal,
        "state": cfg.proprio,
        "words": True,
    }


def _split(pred: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(B, 7 H + 1) -> spatial (B, H, 6), grip (B, H), dt (B,)."""
    b = pred.shape[0]
    steps = pred[:, :-1].reshape(b, -1, 7)
    return steps[..., :6], steps[..., 6], pred[:, -1]


def permutation_reliance(
    forward: Callable[..., torch.Tensor], batch: dict[str, torch.Tensor], seed: int = 0
) -> dict[str, Any]:
    """The measurement on one batch (``images, points, times, state, words, target``): ``forward`` maps the
    five inputs (keywords) to (B, 7 H + 1) normalised predictions."""
    inputs = {k: batch[k] for k in INPUTS}
    with torch.no_grad():
        base = forward(**inputs).numpy()
    b_spatial, b_grip, b_dt = _split(base)
    t_spatial, t_grip, t_dt = _split(batch["target"].numpy())
    perm = torch.from_numpy(np.random.default_rng(seed).permutation(base.shape[0]))
    out: dict[str, Any] = {
        "samples": int(base.shape[0]),
        "error": {
            "spatial": round(float(np.abs(b_spatial - t_spatial).mean()), 4),
            "grip_sign_wrong": round(float(np.mean(np.sign(b_grip) != np.sign(t_grip))), 4),
            "dt": round(float(np.abs(b_dt - t_dt).mean()), 4),
        },
        "shuffled": {},
    }
    for name in INPUTS:
        with torch.no_grad():
            pred = forward(**{**inputs, name: inputs[name][perm]}).numpy()
        spatial, grip, dt = _split(pred)
        out["shuffled"][name] = {
            "spatial_change": round(float(np.abs(spatial - b_spatial).mean()), 4),
            "grip_flips": round(float(np.mean(np.sign(grip) != np.sign(b_grip))), 4),
            "dt_change": round(float(np.abs(dt - b_dt).mean()), 4),
        }
    return out


def input_reliance(
    checkpoint: str | Path,
    dataset: str | Path,
    samples: int = 512,
    seed: int = 0,
    cache: str | Path | None = None,
) -> dict[str, Any]:
    """:func:`permutation_reliance` of a vla4d checkpoint on ``samples`` frames of ``dataset`` (a chunked
    vla4d dataset; its feature cache for the policy's preprocessing is built or reused, by default
    ``<dataset>.cache-<image_size>px`` as training uses)."""
    checkpoint, dataset = Path(checkpoint), Path(dataset)
    policy = Policy.load(checkpoint)
    cfg = policy.cfg
    cache = Path(cache) if cache else default_cache(dataset, cfg)
    data = Samples(build_cache(dataset, cache, cfg, progress=False), cfg, policy.vocab, policy.norm)
    rows = np.sort(np.random.default_rng(seed).choice(len(data), min(samples, len(data)), replace=False))
    batch = torch.utils.data.default_collate([data[int(i)] for i in rows])
    policy.model.eval()
    result = permutation_reliance(policy.model, batch, seed)
    result.update(checkpoint=str(checkpoint), dataset=str(dataset), seed=seed, fed=fed_inputs(cfg))
    return result


def format_markdown(result: dict[str, Any]) -> str:
    e = result["error"]
    intro = (
        f"{result['samples']} frames of {result['dataset']} (seed {result['seed']}). The model's own error "
        f"on them: {e['spatial']} (mean |normalised dx, dtheta - label|), gripper sign wrong on "
        f"{100 * e['grip_sign_wrong']:.1f}%, dt {e['dt']}."
    )
    header = (
        "| input shuffled across frames | fed to the network | action change (dx, dtheta) | "
        "change / own error | gripper flips | dt change |"
    )
    lines = [f"# Input reliance: {result['checkpoint']}", "", intro, "", header, "|---|---|---|---|---|---|"]
    for name in INPUTS:
        s = result["shuffled"][name]
        ratio = s["spatial_change"] / e["spatial"] if e["spatial"] else float("nan")
        lines.append(
            f"| {LABELS[name]} | {'yes' if result['fed'][name] else 'no'} | {s['spatial_change']} | "
            f"{ratio:.2f} | {100 * s['grip_flips']:.1f}% | {s['dt_change']} |"
        )
    return "\n".join(lines) + "\n"


def write(result: dict[str, Any], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "reliance.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "reliance.md").write_text(format_markdown(result))

"""A trained VLA-4D as a policy: the network with its config, vocabulary and target normaliser, saved as a
checkpoint folder (``model.safetensors`` + ``policy.json``), and the step from live observations to an action.

``policy.json`` records everything needed to rebuild and use the weights, and where they came from (the
training dataset's fingerprint, the training config, versions, the final losses).
"""

from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vla4d_model.config import ModelConfig
from vla4d_model.data import Normalizer, Vocab
from vla4d_model.features import view_inputs
from vla4d_model.model import VLA4D

WEIGHTS_FILE = "model.safetensors"
POLICY_FILE = "policy.json"


class Policy:
    """The network plus what turns observations into its inputs and its outputs into [command, dt]."""

    def __init__(self, cfg: ModelConfig, vocab: Vocab, norm: Normalizer, model: VLA4D | None = None,
                 provenance: dict[str, Any] | None = None) -> None:
        self.cfg, self.vocab, self.norm = cfg, vocab, norm
        self.model = model if model is not None else VLA4D(cfg, len(vocab))
        self.provenance = provenance or {}
        self._frames: deque = deque(maxlen=(cfg.history - 1) * cfg.history_stride + 1)

    # -- checkpoint -------------------------------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        from safetensors.torch import save_file

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        state = {k: v.detach().contiguous() for k, v in self.model.state_dict().items()}
        save_file(state, str(folder / WEIGHTS_FILE))
        record = {
            "config": self.cfg.to_dict(),
            "vocab": list(self.vocab.words),
            "normalizer": self.norm.to_dict(),
            "provenance": self.provenance,
        }
        (folder / POLICY_FILE).write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        return folder

    @classmethod
    def load(cls, folder: str | Path) -> Policy:
        from safetensors.torch import load_file

        folder = Path(folder)
        if not (folder / POLICY_FILE).is_file() or not (folder / WEIGHTS_FILE).is_file():
            raise FileNotFoundError(
                f"{folder} is not a vla4d policy checkpoint ({POLICY_FILE} and {WEIGHTS_FILE})"
            )
        record = json.loads((folder / POLICY_FILE).read_text())
        cfg = ModelConfig.from_dict(record["config"])
        policy = cls(
            cfg,
            Vocab(tuple(record["vocab"])),
            Normalizer.from_dict(record["normalizer"]),
            provenance=record.get("provenance", {}),
        )
        policy.model.load_state_dict(load_file(str(folder / WEIGHTS_FILE)))
        policy.model.eval()
        return policy

    # -- acting -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forgets the frame history (call at each episode start)."""
        self._frames.clear()

    def observe(self, frames: dict[str, Any], time_s: float) -> None:
        """Adds one observation: ``frames`` maps camera -> object with rgb, depth, K, T_world_cam
        (sim.CameraFrame)."""
        imgs, pts = [], []
        for cam in self.cfg.cameras:
            f = frames[cam]
            img, p = view_inputs(
                f.rgb, f.depth, f.K, f.T_world_cam, self.cfg.image_size, self.cfg.point_grid,
                self.cfg.point_pool,
            )
            imgs.append(img)
            pts.append(p)
        self._frames.append((np.stack(imgs), np.stack(pts), float(time_s)))

    @torch.no_grad()
    def act(self, state: np.ndarray, instruction: str) -> tuple[np.ndarray, float]:
        """The commands (H, 7) to execute in order (H = ``action_horizon``; the last one is held when dt
        outlasts them) and for how long (seconds), from the observations so far."""
        if not self._frames:
            raise RuntimeError("Policy.act before any observe()")
        frames = list(self._frames)
        picks = [
            max(len(frames) - 1 - k * self.cfg.history_stride, 0) for k in range(self.cfg.history - 1, -1, -1)
        ]
        images = torch.from_numpy(np.stack([frames[i][0] for i in picks]))[None]
        points = torch.from_numpy(np.stack([frames[i][1] for i in picks]))[None]
        times = torch.tensor([[frames[i][2] for i in picks]], dtype=torch.float32)
        words = torch.from_numpy(self.vocab.encode(instruction, self.cfg.max_words))[None]
        st = torch.from_numpy(self.norm.encode_state(state))[None]
        self.model.eval()
        pred = self.model(images, points, times, st, words).numpy()
        cmds, dt = self.norm.decode(pred)
        return cmds[0], float(dt[0])

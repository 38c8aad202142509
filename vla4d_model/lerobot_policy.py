"""A LeRobot policy checkpoint (a ``pretrained_model/`` folder of ``lerobot-train``) behind the interface
``vla4d_model.evaluate`` runs, so that any LeRobot policy is evaluated on the same benchmark init states and
protocol as the compact VLA-4D, and ``vla4d-model compare`` pairs their episodes.

Observations are made as LeRobot's own evaluation makes them for the checkpoint's layout:

* LeRobot's LIBERO layout (``observation.images.image`` / ``image2``, 8-D state; ``vla4d export --layout
  lerobot-libero``, the HuggingFaceVLA/libero dataset): robosuite's arrays rotated 180 degrees (vla4d's
  upright frame mirrored in width), state = eef position, axis-angle (LeRobot's conversion), fingers: what
  ``lerobot-eval --env.type=libero`` feeds it after ``LiberoProcessorStep``;
* vla4d's layout (``observation.images.agentview`` / ``wrist``, 9-D state; a vla4d dataset as written): the
  upright frames and the 9-D state, as the dataset holds them.

Images enter as float in [0, 1], channels first; then the checkpoint's own pre- and postprocessors
(normalisation) run, and ``select_action`` gives one command per control step (ACT and diffusion keep their
own queues of predicted actions). A checkpoint whose inputs fit neither layout is refused naming the feature.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from vla4d_data import schema as C
from vla4d_data.interop.libero_layout import CAMERAS as LIBERO_NAMES
from vla4d_data.interop.libero_layout import lerobot_state

CONFIG_FILE = "config.json"
LAYOUTS = {
    "lerobot-libero": ({C.image_key(n): cam for cam, n in LIBERO_NAMES.items()}, 8),
    "vla4d": ({C.image_key(cam): cam for cam in LIBERO_NAMES}, C.STATE_DIM),
}


class CheckpointError(ValueError):
    """A LeRobot checkpoint this evaluation cannot feed; names the file and the feature."""


def is_lerobot_checkpoint(folder: str | Path) -> bool:
    folder = Path(folder)
    return (folder / CONFIG_FILE).is_file() and not (folder / "policy.json").is_file()


def layout_of(folder: Path, input_features: dict[str, Any]) -> tuple[str, dict[str, str], tuple[int, int]]:
    """(layout name, {image key: vla4d camera}, (H, W)) of a checkpoint's inputs; refuses any other."""
    where = folder / CONFIG_FILE
    visual = {k: v for k, v in input_features.items() if v.get("type") == "VISUAL"}
    state = input_features.get(C.OBS_STATE)
    for name, (cams, state_dim) in LAYOUTS.items():
        if set(visual) <= set(cams) and visual:
            if state is None or list(state.get("shape", [])) != [state_dim]:
                got = None if state is None else state.get("shape")
                raise CheckpointError(
                    f"{where}: input feature {C.OBS_STATE} has shape {got}; the {name} layout of its cameras "
                    f"({', '.join(sorted(visual))}) has a {state_dim}-D state"
                )
            other = sorted(k for k in input_features if k not in visual and k != C.OBS_STATE)
            if other:
                raise CheckpointError(f"{where}: input feature(s) {', '.join(other)} are not provided by the "
                                      "LIBERO environment (cameras and observation.state only)")
            shapes = {tuple(v["shape"][1:]) for v in visual.values()}
            if len(shapes) != 1:
                raise CheckpointError(f"{where}: its cameras differ in size ({sorted(shapes)})")
            return name, {k: cams[k] for k in sorted(visual)}, shapes.pop()
    raise CheckpointError(
        f"{where}: camera input feature(s) {', '.join(sorted(visual)) or '(none)'} match neither LeRobot's "
        f"LIBERO names ({', '.join(LAYOUTS['lerobot-libero'][0])}) nor vla4d's "
        f"({', '.join(LAYOUTS['vla4d'][0])})"
    )


class LeRobotPolicy:
    """``reset`` / ``observe`` / ``act`` over a LeRobot checkpoint (see module doc)."""

    def __init__(self, folder: str | Path) -> None:
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.folder = Path(folder)
        raw = json.loads((self.folder / CONFIG_FILE).read_text())
        self.layout, self.cams, size = layout_of(self.folder, raw.get("input_features") or {})
        config = PreTrainedConfig.from_pretrained(self.folder)
        config.device = "cpu"
        self.policy = get_policy_class(config.type).from_pretrained(self.folder, config=config)
        self.policy.eval()
        self.pre, self.post = make_pre_post_processors(
            policy_cfg=config,
            pretrained_path=str(self.folder),
            preprocessor_overrides={"device_processor": {"device": "cpu"}},
        )
        self._torch = torch
        # what evaluate.run_episode reads: one command per call, every step observed
        self.cfg = SimpleNamespace(cameras=tuple(self.cams.values()), history=1, use_dt=False)
        self.provenance = {"observation_size": list(size), "lerobot_type": config.type, "layout": self.layout}
        self._images: dict[str, Any] | None = None

    def reset(self) -> None:
        self.policy.reset()
        self._images = None

    def observe(self, frames: dict[str, Any], time_s: float) -> None:
        torch = self._torch
        images = {}
        for key, cam in self.cams.items():
            rgb = frames[cam].rgb  # upright (H, W, 3) uint8
            if self.layout == "lerobot-libero":
                rgb = rgb[:, ::-1]  # robosuite's array rotated 180 degrees
            images[key] = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0
        self._images = images

    @property
    def images(self) -> dict[str, Any] | None:
        """The last observation's images as the checkpoint gets them: {feature key: (1, 3, H, W) float}."""
        return self._images

    def act(self, state: np.ndarray, instruction: str) -> tuple[np.ndarray, float]:
        torch = self._torch
        if self._images is None:
            raise RuntimeError("LeRobotPolicy.act before any observe()")
        state = np.asarray(state, np.float32)[None]
        if self.layout == "lerobot-libero":
            state = lerobot_state(state)
        obs = {**self._images, C.OBS_STATE: torch.from_numpy(state), "task": [instruction]}
        with torch.inference_mode():
            action = self.post(self.policy.select_action(self.pre(obs)))
        cmd = np.clip(np.asarray(action, dtype=np.float64).reshape(1, -1), -1.0, 1.0)
        if cmd.shape[1] != C.ACTION_DIM:
            raise CheckpointError(f"{self.folder / CONFIG_FILE}: actions have {cmd.shape[1]} dimensions, the "
                                  f"environment takes {C.ACTION_DIM}")
        return cmd, 1.0 / 20.0

"""What one rendered episode holds before it is written: the renderer's output, the dataset writer's input."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraTrack:
    """One camera over an episode, in :mod:`vla4d_data.sim`'s conventions."""

    rgb: np.ndarray  # (F, H, W, 3) uint8, upright
    depth: np.ndarray | None  # (F, H, W) float32 metres along the optical axis
    K: np.ndarray  # (F, 3, 3) float64
    T_world_cam: np.ndarray  # (F, 4, 4) float64, camera-to-world, OpenCV axes


@dataclass(frozen=True, eq=False)
class RenderedEpisode:
    """Everything one output episode holds, before it is written."""

    views: dict[str, CameraTrack]  # camera alias -> track
    state: np.ndarray  # (F, 9) eef pos, eef quat xyzw, gripper qpos
    joint_pos: np.ndarray  # (F, 7) radians
    sim_time: np.ndarray  # (F,) seconds
    action: np.ndarray  # (F, 7) float32, composed over each frame's window
    source_steps: np.ndarray  # (F,) index of each frame's state in the source demo
    num_noops: int  # source steps removed by the no-op rule
    num_clipped: int  # action components clipped to [-1, 1] by composition (fps < 20)
    init_state: np.ndarray  # (D,) states[0] of the source demo
    model_xml: str  # the source demo's MJCF
    state_error: np.ndarray | None = None  # (T - 1,) actions mode: ||replayed - recorded state|| per step
    replay_success: bool | None = None  # actions mode: the replay ended in task success
    source_substeps: np.ndarray | None = None  # (F,) fps > 20: physics substeps into each frame's step

    @property
    def num_frames(self) -> int:
        return len(self.source_steps)

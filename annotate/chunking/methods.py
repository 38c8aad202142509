"""One entry point over the chunking methods: `compute_starts(method, actions, fps, ...)`.

Each method lives in its own module (trend.py, awe.py, keyframe.py) as a pure function from arrays to
chunk start indices; this module only checks the inputs a method needs and dispatches by name.
"""

from __future__ import annotations

import numpy as np

from annotate.chunking.awe import AweConfig, awe_starts
from annotate.chunking.inputs import check_actions, check_fps
from annotate.chunking.keyframe import KeyframeConfig, keyframe_starts
from annotate.chunking.trend import TrendConfig, trend_starts

# Method name -> its config class; "trend" (the VLA-4D merge) is the default.
METHODS: dict[str, type] = {"trend": TrendConfig, "awe": AweConfig, "keyframe": KeyframeConfig}
DEFAULT_METHOD = "trend"

ChunkConfig = TrendConfig | AweConfig | KeyframeConfig


def compute_starts(
    method: str,
    actions: object,
    fps: float = 20.0,
    *,
    eef_pos: object | None = None,
    eef_quat: object | None = None,
    joint_vel: object | None = None,
    config: ChunkConfig | None = None,
) -> np.ndarray:
    """Chunks one episode with the named method.

    Args:
        method: "trend" (needs actions only), "awe" (needs eef_pos; eef_quat optional) or "keyframe"
            (needs joint_vel).
        actions: (T, 7) actions [dx, dy, dz, droll, dpitch, dyaw, gripper], gripper -1 open / +1 close.
        fps: Sampling frequency in Hz.
        eef_pos: (T, 3) end-effector positions in metres (awe).
        eef_quat: (T, 4) end-effector quaternions (x, y, z, w) (awe, optional: adds rotation error).
        joint_vel: (T, J) joint velocities in rad/s (keyframe).
        config: The method's config (`TrendConfig`, `AweConfig`, `KeyframeConfig`); None for defaults.

    Returns:
        (n_chunks,) int64 sorted chunk start indices, starts[0] == 0, all < T.

    Raises:
        ValueError: Unknown method, invalid arrays, or a required input missing.
        TypeError: A config of another method's type.
    """
    if method not in METHODS:
        raise ValueError(f"unknown chunking method {method!r}; valid methods: {', '.join(METHODS)}")
    want = METHODS[method]
    if config is not None and not isinstance(config, want):
        raise TypeError(f"method {method!r} takes a {want.__name__}, got {type(config).__name__}")
    a = check_actions(actions)
    fps = check_fps(fps)
    if method == "trend":
        return trend_starts(a, fps, config)
    if method == "awe":
        if eef_pos is None:
            raise ValueError("method 'awe' needs eef_pos (T, 3), the absolute end-effector positions")
        return awe_starts(eef_pos, a, eef_quat, config)
    if joint_vel is None:
        raise ValueError("method 'keyframe' needs joint_vel (T, J), the joint velocities")
    return keyframe_starts(a, joint_vel, config)

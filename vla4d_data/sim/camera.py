"""Camera geometry with the stored matrices: upright images, metric z-depth, ``K`` and the camera-to-world
pose
in OpenCV axes (the conventions of :class:`vla4d_data.sim.env.CameraFrame`)."""

from __future__ import annotations

import numpy as np

# Measured on Mesa llvmpipe with LIBERO's 4x MSAA: the depth resolve keeps MSAA sample 0, which sits at
# (+0.375, +0.875) of the pixel in upright image coordinates. Back-projecting with it instead of the pixel
# centre takes the table-height error from ~1.7 mm median (128 px) to ~0 (tests/test_sim_geometry.py).
DEPTH_SAMPLE_OFFSET: tuple[float, float] = (0.375, 0.875)


def backproject(
    depth: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    offset: tuple[float, float] = DEPTH_SAMPLE_OFFSET,
) -> np.ndarray:
    """World points (H, W, 3) of an upright metric depth image: X_world = T (z K^-1 [u, v, 1]).

    ``offset`` is where within the pixel the depth was sampled: (0.5, 0.5) for the centre,
    :data:`DEPTH_SAMPLE_OFFSET` for MuJoCo's MSAA depth resolve.
    """
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w) + offset[0], np.arange(h) + offset[1])  # (H, W)
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    pts = np.stack([x, y, depth], axis=-1)  # (H, W, 3) camera frame
    return pts @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]


def project(points: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) as (u, v) = (col, row) in the upright image of world points (N, 3)."""
    T_cam_world = np.linalg.inv(T_world_cam)
    pc = np.asarray(points) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    uvw = pc @ K.T
    return uvw[:, :2] / uvw[:, 2:3]

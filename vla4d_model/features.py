"""Per-frame model inputs from one view's RGB, metric depth and camera: the same code for the stored dataset
(training) and the live simulator (closed-loop evaluation), so both see identical preprocessing.

Each visual token covers a patch of the resized image; its 3D point is the mean of the world points of the
depth pixels under that patch, back-projected with the frame's own intrinsics and camera-to-world pose
(``vla4d_data.sim.backproject``: p3D = P^-1 (D K^-1 p2D) in the paper's notation). Points are clipped to a box
around the workspace so that far background pixels (the sky box at ~zfar) do not dominate a patch's mean.
"""

from __future__ import annotations

import cv2
import numpy as np

from vla4d_data.sim import backproject

# World box (metres) points are clipped to: LIBERO's tables stand near the origin, at most ~1 m tall.
POINT_LOW = np.array([-1.5, -1.5, -0.5], dtype=np.float32)
POINT_HIGH = np.array([1.5, 1.5, 2.0], dtype=np.float32)


def resize_image(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, size, size) uint8 (area interpolation, deterministic)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    out = (
        rgb if rgb.shape[:2] == (size, size) else cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
    )
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def patch_points(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, grid: int) -> np.ndarray:
    """(grid * grid, 3) float32 world points, one per patch (row-major), from an (H, W) metric depth image."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[..., 0]
    h, w = depth.shape
    if h % grid or w % grid:
        raise ValueError(f"depth image {h}x{w} does not split into a {grid}x{grid} grid of patches")
    pts = backproject(
        depth,
        np.asarray(K, dtype=np.float64).reshape(3, 3),
        np.asarray(T_world_cam, dtype=np.float64).reshape(4, 4),
    )
    pts = np.clip(pts, POINT_LOW, POINT_HIGH)
    pooled = pts.reshape(grid, h // grid, grid, w // grid, 3).mean(axis=(1, 3))
    return pooled.reshape(grid * grid, 3).astype(np.float32)


def view_inputs(
    rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, image_size: int, grid: int
) -> tuple[np.ndarray, np.ndarray]:
    """One view's (image (3, S, S) uint8, points (grid^2, 3) float32)."""
    return resize_image(rgb, image_size), patch_points(depth, K, T_world_cam, grid)

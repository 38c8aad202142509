"""Per-frame model inputs from one view's RGB, metric depth and camera: the same code for the stored dataset
(training) and the live simulator (closed-loop evaluation), so both see identical preprocessing.

Each visual token covers a patch of the resized image; its 3D point pools the world points of the depth
pixels under that patch, back-projected with the frame's own intrinsics and camera-to-world pose
(``vla4d_data.sim.backproject``: p3D = P^-1 (D K^-1 p2D) in the paper's notation). Two poolings
(``ModelConfig.point_pool``): ``workspace_mean``, the mean of the pixels whose points lie inside a box around
the workspace (far background, the sky box at ~zfar, is left out rather than averaged in; a patch with none
falls back to the clipped mean), and ``clip_mean``, the mean after clipping every point to that box (the
first model's).

Proprioception (``proprio_features``) is the dataset's 9-D state with the quaternion's sign fixed (q and -q
are the same rotation: w >= 0), so that training and closed loop see one representation of each pose.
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


def patch_points(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, grid: int,
                 pool: str = "clip_mean") -> np.ndarray:
    """(grid * grid, 3) float32 world points, one per patch (row-major), from an (H, W) metric depth image,
    pooled as ``pool`` says (module doc)."""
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
    clipped = np.clip(pts, POINT_LOW, POINT_HIGH).reshape(grid, h // grid, grid, w // grid, 3)
    pooled = clipped.mean(axis=(1, 3))  # (grid, grid, 3)
    if pool == "workspace_mean":
        inside = np.all((pts >= POINT_LOW) & (pts <= POINT_HIGH), axis=-1)
        inside = inside.reshape(grid, h // grid, grid, w // grid)
        n = inside.sum(axis=(1, 3))[..., None]  # (grid, grid, 1)
        total = (clipped * inside[..., None]).sum(axis=(1, 3))
        pooled = np.where(n > 0, total / np.maximum(n, 1), pooled)
    elif pool != "clip_mean":
        raise ValueError(f"point pool must be 'workspace_mean' or 'clip_mean', got {pool!r}")
    return pooled.reshape(grid * grid, 3).astype(np.float32)


def proprio_features(state: np.ndarray) -> np.ndarray:
    """(..., 9) state [eef pos (3), eef quat x y z w (4), fingers (2)] with the quaternion's sign fixed
    (w >= 0)."""
    out = np.array(state, dtype=np.float32, copy=True)
    flip = out[..., 6:7] < 0
    out[..., 3:7] = np.where(flip, -out[..., 3:7], out[..., 3:7])
    return out


def view_inputs(
    rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, image_size: int, grid: int,
    pool: str = "clip_mean",
) -> tuple[np.ndarray, np.ndarray]:
    """One view's (image (3, S, S) uint8, points (grid^2, 3) float32)."""
    return resize_image(rgb, image_size), patch_points(depth, K, T_world_cam, grid, pool)

"""Rotation helpers and object geometry read from the raw MuJoCo model/data (no LIBERO imports)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Gripper pointing straight down (the hand's z axis along world -z), closing axis (hand y) along world -y at
# yaw 0: LIBERO's Panda starts in (almost) this orientation.
R_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def quat_wxyz_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_axisangle(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of a rotation matrix."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-9:
        return np.zeros(3)
    if np.pi - angle < 1e-4:  # near 180 degrees: axis from the symmetric part
        M = (R + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(M)))
        axis = M[:, i] / np.sqrt(max(M[i, i], 1e-12))
        return axis * angle
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(angle))
    return axis * angle


def wrap_pi(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def wrap_half_pi(a: float) -> float:
    """Wraps an angle to [-pi/2, pi/2): the parallel gripper is symmetric under a half turn."""
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


def yaw_of_down_rot(R: np.ndarray) -> float:
    """Yaw of a (roughly) downward gripper orientation R = rot_z(yaw) @ R_DOWN."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


@dataclass(frozen=True)
class Box:
    """Axis-aligned world bounding box of an object's collision geoms."""

    lo: np.ndarray  # (3,)
    hi: np.ndarray  # (3,)

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo


def subtree_bodies(model, root: int) -> list[int]:
    out = [root]
    for b in range(root + 1, model.nbody):
        p = int(model.body_parentid[b])
        if p in out:
            out.append(b)
    return out


def collision_geoms(model, root: int) -> list[int]:
    bodies = set(subtree_bodies(model, root))
    return [
        g
        for g in range(model.ngeom)
        if int(model.geom_bodyid[g]) in bodies and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]


def geoms_points(model, data, geoms: list[int]) -> np.ndarray:
    """Corners (8 per geom) of the geoms' local AABBs in world coordinates."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    pts = []
    for g in geoms:
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        local = c + signs * h
        R = data.geom_xmat[g].reshape(3, 3)
        pts.append(local @ R.T + data.geom_xpos[g])
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def body_box(model, data, root: int) -> Box:
    pts = geoms_points(model, data, collision_geoms(model, root))
    return Box(pts.min(0), pts.max(0))


def body_local_extent(model, data, root: int) -> tuple[np.ndarray, np.ndarray]:
    """(half extents in the body's frame, centre in world) of the body's collision geoms."""
    pts = geoms_points(model, data, collision_geoms(model, root))
    R = data.xmat[root].reshape(3, 3)
    local = (pts - data.xpos[root]) @ R
    lo, hi = local.min(0), local.max(0)
    centre_world = data.xpos[root] + R @ ((lo + hi) / 2)
    return (hi - lo) / 2, centre_world

"""Read-only scene queries for the expert: object boxes, obstacles, hand collision checks (plain numpy)."""

from __future__ import annotations

import functools

import numpy as np

from . import geometry as G

ROBOT_PREFIXES = ("robot0_", "gripper0_", "mount0_")

# Panda hand in the grip-site frame, with c = closing axis, o = the other horizontal axis, z = up (m),
# measured from the model's collision geoms (hand box 2.6-12.4 cm above the grip site, fingers reach
# 1.2 cm below it).
HAND_BOX = ((-0.104, 0.104), (-0.032, 0.032), (0.026, 0.124))
FINGER_BOX_Z = (-0.012, 0.049)
FINGER_THICK = 0.022
FINGER_HALF_O = 0.011


class Scene:
    """Geometry of a LiberoSim's current state (live: reads env.model / env.data each call)."""

    def __init__(self, env) -> None:
        self.env = env
        self.m = env.model
        self.d = env.data
        self.objects = env.object_bodies()
        self.fixtures = env.fixture_bodies()
        self._grip_site = self.m.site("gripper0_grip_site").id
        self._hand = self.m.body("robot0_right_hand").id
        self._geom_cache: dict[int, tuple[int, ...]] = {}

    # -- robot -------------------------------------------------------------------------------------
    def eef_pos(self) -> np.ndarray:
        return self.d.site_xpos[self._grip_site].copy()

    def hand_R(self) -> np.ndarray:
        return self.d.xmat[self._hand].reshape(3, 3).copy()

    def gripper_width(self) -> float:
        q = self.env.proprio().gripper_qpos
        return float(q[0] - q[1])

    # -- objects -----------------------------------------------------------------------------------
    def body_of(self, name: str) -> int:
        body = self.objects.get(name) or self.fixtures.get(name) or name
        return self.m.body(body).id

    def pos(self, name: str) -> np.ndarray:
        return self.d.xpos[self.body_of(name)].copy()

    def box(self, name: str) -> G.Box:
        return G.body_box(self.m, self.d, self.body_of(name))

    def points(self, name: str) -> np.ndarray:
        return G.geoms_points(self.m, self.d, self._geoms_of(self.body_of(name)))

    def _geoms_of(self, body: int) -> tuple[int, ...]:
        if body not in self._geom_cache:
            self._geom_cache[body] = tuple(G.collision_geoms(self.m, body))
        return self._geom_cache[body]

    @functools.cached_property
    def _robot_bodies(self) -> frozenset[int]:
        return frozenset(b for b in range(self.m.nbody) if self.m.body(b).name.startswith(ROBOT_PREFIXES))

    def obstacle_geoms(self, exclude: tuple[str, ...] = ()) -> list[int]:
        ex = set()
        for name in exclude:
            ex |= set(G.subtree_bodies(self.m, self.body_of(name)))
        out = []
        for g in range(self.m.ngeom):
            b = int(self.m.geom_bodyid[g])
            if b == 0 or b in self._robot_bodies or b in ex:
                continue
            if self.m.geom_contype[g] or self.m.geom_conaffinity[g]:
                out.append(g)
        return out

    def obstacle_boxes(self, exclude: tuple[str, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
        """World AABBs (lo, hi), (N, 3) each, of every non-robot collision geom not in ``exclude``."""
        geoms = self.obstacle_geoms(exclude)
        if not geoms:
            return np.zeros((0, 3)), np.zeros((0, 3))
        pts = G.geoms_points(self.m, self.d, geoms).reshape(len(geoms), 8, 3)
        return pts.min(1), pts.max(1)

    def world_geom_top(
        self, xy: np.ndarray, radius: float, exclude: tuple[str, ...] = (), boxes=None
    ) -> float:
        """Highest obstacle top whose AABB comes within ``radius`` of ``xy`` (floor/table included)."""
        lo, hi = boxes if boxes is not None else self.obstacle_boxes(exclude)
        dx = np.maximum(0, np.maximum(lo[:, 0] - xy[0], xy[0] - hi[:, 0]))
        dy = np.maximum(0, np.maximum(lo[:, 1] - xy[1], xy[1] - hi[:, 1]))
        near = np.hypot(dx, dy) < radius
        return float(hi[near, 2].max()) if near.any() else -np.inf

    def corridor_top(
        self, a: np.ndarray, b: np.ndarray, radius: float, exclude: tuple[str, ...] = ()
    ) -> float:
        """Highest obstacle top near the straight xy segment a -> b."""
        top = -np.inf
        boxes = self.obstacle_boxes(exclude)
        n = max(2, int(np.linalg.norm(np.asarray(b[:2]) - a[:2]) / 0.02) + 1)
        for s in np.linspace(0, 1, n):
            top = max(top, self.world_geom_top(a[:2] + s * (b[:2] - a[:2]), radius, boxes=boxes))
        return top

    # -- hand collision model ----------------------------------------------------------------------
    def hand_points(self, pos: np.ndarray, yaw: float, width: float = 0.08) -> np.ndarray:
        """Sample points on the hand and fingers for a top-down gripper at ``pos`` with ``yaw``."""
        R = G.rot_z(yaw)
        c = R @ np.array([0.0, -1.0, 0.0])
        o = R @ np.array([1.0, 0.0, 0.0])
        z = np.array([0.0, 0.0, 1.0])
        pts = []
        for u in np.linspace(*HAND_BOX[0], 9):
            for v in np.linspace(*HAND_BOX[1], 3):
                for w in np.linspace(*HAND_BOX[2], 3):
                    pts.append(pos + u * c + v * o + w * z)
        for side in (-1, 1):
            for u in np.linspace(width / 2, width / 2 + FINGER_THICK, 2):
                for v in (-FINGER_HALF_O, FINGER_HALF_O):
                    for w in np.linspace(*FINGER_BOX_Z, 4):
                        pts.append(pos + side * u * c + v * o + w * z)
        return np.array(pts)

    def hand_collisions(
        self,
        pos: np.ndarray,
        yaw: float,
        exclude: tuple[str, ...],
        margin: float = 0.004,
        width: float = 0.08,
        boxes=None,
    ) -> int:
        lo, hi = boxes if boxes is not None else self.obstacle_boxes(exclude)
        pts = self.hand_points(pos, yaw, width)
        inside = np.all((pts[:, None, :] > lo[None] - margin) & (pts[:, None, :] < hi[None] + margin), axis=2)
        return int(inside.any(axis=1).sum())

    # -- sites and joints (through the sim's introspection) -----------------------------------------
    def site(self, name: str) -> dict:
        return self.env.site_info(name)

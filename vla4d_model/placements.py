"""How far a closed-loop episode got toward its goal, for telling failures apart: a missed grasp, a bowl
carried off, or a timeout with the bowl over the plate all read "failure" in a success rate. Read from the
simulator after each control step (``vla4d_model.evaluate.run_episode``); the policy never sees it."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from vla4d_data import sim

LIFTED_M = 0.03  # an object that rose this far above its start was picked up
AT_TARGET_M = 0.05  # an object whose centre ended this close (horizontally) to its target's got there


class PlacementTracker:
    """Follows the objects the goal moves, for telling failures apart: for every ``on`` / ``in`` goal
    predicate whose first argument is a movable object, the highest the object rose above where it started
    (``rise_m``; ~0 if it was never picked up), how high above its start it is at the end (``end_rise_m``: a
    bowl set down on the plate reads about the plate's thickness, one still held over it more) and the
    horizontal distance between its centre and its target's at the end (``end_xy_m``; the target is an object,
    a fixture or a site of the scene). A timeout that carried the bowl to the plate reads rise 0.1, xy 0.02;
    one that never picked it up, rise 0.0 (see :func:`failure_stage`). Simulator state, read after each
    control step; the policy never sees it."""

    def __init__(self, env: sim.LiberoSim) -> None:
        self.env = env
        bodies = {**env.fixture_bodies(), **env.object_bodies()}
        objects, sites = env.object_bodies(), set(env.site_names())
        self.items: list[tuple[str, str, str, str]] = []  # (object, its body, target, "body:"/"site:" name)
        for pred in env.goal():
            if len(pred) != 3 or pred[0].lower() not in ("on", "in") or pred[1] not in objects:
                continue
            target = pred[2]
            where = f"site:{target}" if target in sites else ""
            if target in bodies:
                where = f"body:{bodies[target]}"
            self.items.append((pred[1], objects[pred[1]], target, where))
        self.z0 = [float(env.body_pose(b)[0][2]) for _, b, _, _ in self.items]
        self.top = list(self.z0)

    def update(self) -> None:
        for i, (_, body, _, _) in enumerate(self.items):
            self.top[i] = max(self.top[i], float(self.env.body_pose(body)[0][2]))

    def _target_xy(self, where: str) -> np.ndarray | None:
        kind, _, name = where.partition(":")
        if kind == "body":
            return self.env.body_pose(name)[0][:2]
        if kind == "site":
            return np.asarray(self.env.site_info(name)["pos"])[:2]
        return None

    def summary(self) -> list[dict[str, Any]]:
        out = []
        for (obj, body, target, where), z0, top in zip(self.items, self.z0, self.top, strict=True):
            pos, xy = self.env.body_pose(body)[0], self._target_xy(where)
            end = None if xy is None else float(np.linalg.norm(pos[:2] - xy))
            out.append({"object": obj, "target": target, "rise_m": round(top - z0, 4),
                        "end_rise_m": round(float(pos[2]) - z0, 4),
                        "end_xy_m": None if end is None else round(end, 4)})
        return out


FAILURE_STAGES = ("not_lifted", "lifted", "at_target")


def failure_stage(placements: list[dict[str, Any]] | None) -> str | None:
    """How far a failed episode got, from its first placement (``Episode.placements``): ``"not_lifted"``
    (the object never rose ``LIFTED_M`` above its start), ``"lifted"`` (picked up, ended away from the
    target) or ``"at_target"`` (its centre ended within ``AT_TARGET_M`` of the target's, horizontally: a
    timeout over the plate, or a release off its middle); None when the episode recorded no placement."""
    if not placements:
        return None
    p = placements[0]
    if p["rise_m"] < LIFTED_M:
        return "not_lifted"
    if p["end_xy_m"] is not None and p["end_xy_m"] <= AT_TARGET_M:
        return "at_target"
    return "lifted"

"""Turns plan steps into primitive calls, resolving targets (objects or BDDL sites) to geometry."""

from __future__ import annotations

import numpy as np

from . import primitives as P
from .goals import Step


def place_target(ctx: P.Context, st: Step) -> tuple[np.ndarray, float, float, tuple[str, ...]]:
    """(xy, support_z, min grip-site z, names to ignore as obstacles) for placing ``st.obj`` on/in ``st.target``."""
    sc = ctx.scene
    env = ctx.env
    if st.target in sc.objects or st.target in sc.fixtures:
        box = sc.box(st.target)
        xy = sc.pos(st.target)[:2]
        if st.mode == "on":
            top = sc.world_geom_top(xy, 0.015, exclude=(st.obj,))
            return xy, float(max(top, box.lo[2])), -np.inf, (st.target,)
        return xy, float(box.lo[2]) + 0.01, float(box.hi[2]) - 0.02, (st.target,)
    info = env.site_info(st.target)
    pos, size = info["pos"], info["size"]
    parent = info["parent"]
    ignore = (parent,) if parent else ()
    if st.mode == "on":
        xy = pos[:2].copy()
        k, n = st.slot
        if n > 1:
            # side by side along x (toward / away from the robot), inside the region with a margin
            half = max(0.0, min(0.045, float(size[0]) - 0.025))
            xy[0] += (2 * k / (n - 1) - 1) * half
        top = sc.world_geom_top(xy, 0.015, exclude=(st.obj,))
        return xy, float(max(pos[2] + size[2], top)), -np.inf, ignore
    # "in" a site box: drop the object inside it; keep the hand above the container's rim
    min_z = -np.inf
    if parent in sc.objects:
        min_z = float(sc.box(parent).hi[2]) - 0.02
    return pos[:2], float(pos[2] - size[2]) + 0.01, min_z, ignore


def is_pushable(ctx: P.Context, obj: str) -> bool:
    """Flat and too wide to pinch (a plate): pushed over the table rather than carried."""
    pts = ctx.scene.points(obj)
    _, ext, _, _ = P.footprint(pts)
    return ext[0] > 0.09 and (pts[:, 2].max() - pts[:, 2].min()) < 0.03


def run_step(ctx: P.Context, st: Step) -> None:
    env = ctx.env
    if st.kind == "open":
        joint = P.slide_target_joint(ctx, st.obj)
        with ctx.phase("step", step=st.describe()):
            if env.joint_info(joint)["type"] == "slide":
                rng = env.joint_info(joint)["range"]
                q = env.joint_info(joint)["qpos"]
                if abs(q) < 0.8 * max(abs(rng[0]), abs(rng[1])):
                    P.open_drawer(ctx, st.obj)
                return
        raise P.PrimitiveFailed(f"no primitive to open {st.obj}")
    if st.kind == "close":
        joint = P.slide_target_joint(ctx, st.obj)
        with ctx.phase("step", step=st.describe()):
            if env.joint_info(joint)["type"] == "slide":
                P.close_drawer(ctx, st.obj)
                return
        raise P.PrimitiveFailed(f"no primitive to close {st.obj}")
    if st.kind == "turn_on":
        with ctx.phase("step", step=st.describe()):
            P.turn_knob(ctx, st.obj)
        return
    if st.kind == "place" and st.mode == "on" and is_pushable(ctx, st.obj) and st.target not in ctx.scene.objects:
        with ctx.phase("step", step=st.describe(), how="push"):
            xy, _, _, _ = place_target(ctx, st)
            if not P.slide_pinched(ctx, st.obj, xy):
                P.push(ctx, st.obj, xy)
        return
    if st.kind == "place":
        with ctx.phase("step", step=st.describe()):
            P.pick(ctx, st.obj)
            xy, support_z, min_z, _ = place_target(ctx, st)
            P.place(ctx, st.obj, xy, support_z, st.mode, exclude=(), min_z=min_z)
        return
    raise P.PrimitiveFailed(f"no primitive for step {st.describe()}")

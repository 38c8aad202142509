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
            return xy, float(box.hi[2]), -np.inf, (st.target,)
        return xy, float(box.lo[2]) + 0.01, float(box.hi[2]) - 0.02, (st.target,)
    info = env.site_info(st.target)
    pos, size = info["pos"], info["size"]
    parent = info["parent"]
    ignore = (parent,) if parent else ()
    if st.mode == "on":
        return pos[:2], float(pos[2] + size[2]), -np.inf, ignore
    # "in" a site box: drop the object inside it; keep the hand above the container's rim
    min_z = -np.inf
    if parent in sc.objects:
        min_z = float(sc.box(parent).hi[2]) - 0.02
    return pos[:2], float(pos[2] - size[2]) + 0.01, min_z, ignore


def run_step(ctx: P.Context, st: Step) -> None:
    if st.kind == "place":
        with ctx.phase("step", step=st.describe()):
            P.pick(ctx, st.obj)
            xy, support_z, min_z, ignore = place_target(ctx, st)
            P.place(ctx, st.obj, xy, support_z, st.mode, exclude=(), min_z=min_z)
        return
    raise P.PrimitiveFailed(f"no primitive for step {st.describe()}")

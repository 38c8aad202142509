"""Turns plan steps into primitive calls, resolving targets (objects or BDDL sites) to geometry."""

from __future__ import annotations

import numpy as np

from . import geometry as G
from . import inserting, placing
from . import primitives as P
from .goals import Step


def place_target(ctx: P.Context, st: Step) -> tuple[np.ndarray, float, float, tuple[str, ...]]:
    """(xy, support_z, min grip-site z, names to ignore as obstacles) for placing ``st.obj`` on/in
    ``st.target``."""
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
    if info["joints"] and env.joint_info(info["joints"][0])["type"] == "slide":
        return drawer_place_target(ctx, st, info)
    # "in" a site box: drop the object inside it; keep the hand above the container's rim
    min_z = -np.inf
    if parent in sc.objects:
        min_z = float(sc.box(parent).hi[2]) - 0.02
    return pos[:2], float(pos[2] - size[2]) + 0.01, min_z, ignore


def drawer_place_target(
    ctx: P.Context, st: Step, info: dict
) -> tuple[np.ndarray, float, float, tuple[str, ...]]:
    """Where to drop an object into an open drawer: in the part pulled out of the cabinet (the rest is under
    the
    cabinet's next shelf), inside the BDDL region box, on the drawer's floor."""
    return _drawer_place(ctx, st, info)[0]


def drawer_room(ctx: P.Context, st: Step, info: dict) -> float:
    """Free length (m) along the pull for ``st.obj`` in the open drawer's pulled-out part (< 0: it does not
    fit)."""
    return _drawer_place(ctx, st, info)[1]


def _drawer_place(ctx: P.Context, st: Step, info: dict) -> tuple[tuple, float]:
    sc = ctx.scene
    m = sc.m
    joint = info["joints"][0]
    _, pull, q = P.drawer_geometry(ctx, joint)
    body = int(m.jnt_bodyid[m.joint(joint).id])
    geoms = G.collision_geoms(m, body)
    dpts = G.geoms_points(m, sc.d, geoms)
    lat = np.array([-pull[1], pull[0], 0.0])
    width = float(np.ptp(dpts @ lat))
    # the front panel: the outermost geom spanning the drawer's width (the handle sticks out further)
    front = max(
        float((p @ pull).max())
        for p in (G.geoms_points(m, sc.d, [g]) for g in geoms)
        if float(np.ptp(p @ lat)) > 0.6 * width
    )
    face = front - abs(q)  # the cabinet's front (where the drawer front sits when closed)
    _, ext, _, _ = P.footprint(sc.points(st.obj))
    radius = 0.5 * float(ext[1])
    centre = info["pos"]
    half = np.abs(info["xmat"] @ info["size"])
    # along the pull: clear of the cabinet face by the object's radius, inside the drawer's front panel
    s_lo, s_hi = face + radius + 0.008, front - 0.016 - radius
    # the cabinet's parts above this drawer that stick out past its face (the handles of the drawers above):
    # the object and the hand holding it come down past them
    parent = info["parent"]
    if parent:
        own = set(G.subtree_bodies(m, body))
        floor_z = float(dpts[:, 2].min())
        l_lo, l_hi = float((dpts @ lat).min()), float((dpts @ lat).max())
        over = -np.inf
        for g in G.collision_geoms(m, sc.body_of(parent)):
            if int(m.geom_bodyid[g]) in own:
                continue
            gp = G.geoms_points(m, sc.d, [g])
            if gp[:, 2].min() < floor_z + 0.03 or (gp @ lat).max() < l_lo or (gp @ lat).min() > l_hi:
                continue
            over = max(over, float((gp @ pull).max()))
        if over > face + 0.002:
            # what is held reaches past the object's radius toward the cabinet when the hand is on that side
            back = radius
            if sc.gripper_width() > 0.002 and np.linalg.norm(sc.eef_pos()[:2] - sc.pos(st.obj)[:2]) < 0.12:
                back = max(radius, float((sc.pos(st.obj) - sc.eef_pos()) @ pull) + 0.035)
            s_lo = max(s_lo, over + back + 0.008)
    s_reg = float(centre @ pull)
    s_box = (s_reg - float(np.abs(pull) @ half) + 0.01, s_reg + float(np.abs(pull) @ half) - 0.01)
    s = (
        float(np.clip(0.5 * (s_lo + s_hi), max(s_lo, s_box[0]), min(s_hi, s_box[1])))
        if s_lo <= s_hi
        else s_lo
    )
    xy = centre[:2] + pull[:2] * (s - s_reg)
    floor = sc.world_geom_top(xy, 0.004, exclude=(st.obj,))
    return (xy, float(floor), -np.inf, ((parent,) if parent else ())), s_hi - s_lo


def drawer_too_short(ctx: P.Context, target: str) -> float | None:
    """The (negative) room when an object the plan puts "in" the open drawer ``target`` does not fit in its
    pulled-out part, else None."""
    env = ctx.env
    for st in ctx.plan:
        if st.kind == "place" and st.mode == "in" and st.target == target:
            room = drawer_room(ctx, st, env.site_info(target))
            if room < 0.0:
                return room
    return None


def is_pushable(ctx: P.Context, obj: str) -> bool:
    """Flat and too wide to pinch (a plate): pushed over the table rather than carried."""
    pts = ctx.scene.points(obj)
    _, ext, _, _ = P.footprint(pts)
    return ext[0] > 0.09 and (pts[:, 2].max() - pts[:, 2].min()) < 0.03


def under_opening_drawer(
    ctx: P.Context, joint: str, travel: float = 0.17
) -> list[tuple[str, np.ndarray, float]]:
    """Objects on the table right under where a drawer will be pulled out (their top below the drawer's
    bottom): (name, push direction, distance) that clears them sideways, toward the robot where possible.
    A hand cannot reach down to them past the open drawer."""
    sc = ctx.scene
    m = sc.m
    _, pull, q = P.drawer_geometry(ctx, joint)
    body = int(m.jnt_bodyid[m.joint(joint).id])
    dpts = G.geoms_points(m, sc.d, G.collision_geoms(m, body))
    lat = np.array([-pull[1], pull[0], 0.0])
    s_lo, s_hi = float((dpts @ pull).min()), float((dpts @ pull).max()) + travel - abs(q)
    l_lo, l_hi = float((dpts @ lat).min()), float((dpts @ lat).max())
    bottom = float(dpts[:, 2].min())
    out = []
    later = {s.obj for s in ctx.plan if s.kind == "place"}
    for name in sc.objects:
        if name not in later:  # only what the hand must reach down to later
            continue
        pts = sc.points(name)
        if pts[:, 2].max() > bottom - 0.005 or pts[:, 2].min() > bottom:
            continue
        ps, pl = pts @ pull, pts @ lat
        margin = 0.012
        if (
            ps.max() < s_lo - margin
            or ps.min() > s_hi + margin
            or pl.max() < l_lo - margin
            or pl.min() > l_hi + margin
        ):
            continue
        # clear sideways (either lateral side) or out past the drawer's front: the shortest that is not away
        # from the robot (+x)
        options = [
            (l_lo - margin - 0.012 - pl.max(), -lat),
            (pl.min() - l_hi - margin - 0.012, lat),
            (ps.min() - s_hi - margin - 0.012, pull),
        ]
        best = None
        for gap, direction in options:
            dist = -gap if gap < 0 else 0.0
            cost = dist + (0.5 if direction[0] > 0.3 else 0.0)
            if best is None or cost < best[0]:
                best = (cost, direction, dist)
        if best[2] > 0:
            out.append((name, best[1][:2].copy(), float(best[2])))
    return out


def run_step(ctx: P.Context, st: Step) -> None:
    env = ctx.env
    if st.kind == "open":
        joint = P.slide_target_joint(ctx, st.obj)
        with ctx.phase("step", step=st.describe()):
            if env.joint_info(joint)["type"] == "slide":
                rng = env.joint_info(joint)["range"]
                q = env.joint_info(joint)["qpos"]
                if abs(q) < 0.8 * max(abs(rng[0]), abs(rng[1])):
                    for name, direction, dist in under_opening_drawer(ctx, joint):
                        with ctx.phase("clear_drawer_path", obj=name, dist=round(dist, 3)):
                            P.push_straight(ctx, name, direction, dist)
                    P.open_drawer(ctx, st.obj)
                elif (
                    abs(q) < 0.97 * max(abs(rng[0]), abs(rng[1]))
                    and (room := drawer_too_short(ctx, st.obj)) is not None
                ):
                    # already open, but not far enough for what goes in: pulled out to its end
                    with ctx.phase("open_further", room=round(float(room), 3)):
                        full = rng[0] if abs(rng[0]) > abs(rng[1]) else rng[1]
                        placing.pull_drawer_from_inside(ctx, joint, 0.98 * full)
                return
        raise P.PrimitiveFailed(f"no primitive to open {st.obj}")
    if st.kind == "close":
        joint = P.slide_target_joint(ctx, st.obj)
        with ctx.phase("step", step=st.describe()):
            if env.joint_info(joint)["type"] == "slide":
                P.close_drawer(ctx, st.obj)
                return
            if env.joint_info(joint)["type"] == "hinge" and abs(env.joint_info(joint)["axis"][2]) > 0.9:
                P.close_door(ctx, st.obj)
                return
        raise P.PrimitiveFailed(f"no primitive to close {st.obj}")
    if st.kind == "turn_on":
        with ctx.phase("step", step=st.describe()):
            P.turn_knob(ctx, st.obj)
        return
    if (
        st.kind == "place"
        and st.mode == "on"
        and is_pushable(ctx, st.obj)
        and st.target not in ctx.scene.objects
    ):
        with ctx.phase("step", step=st.describe(), how="push"):
            xy, _, _, _ = place_target(ctx, st)
            if not P.slide_pinched(ctx, st.obj, xy):
                P.push(ctx, st.obj, xy)
            # the rim can slip out of the pinch: take it again from where it stopped
            for _ in range(2):
                if np.linalg.norm(ctx.scene.pos(st.obj)[:2] - xy) < 0.02 or ctx.env.check_success():
                    break
                if not P.slide_pinched(ctx, st.obj, xy):
                    break
        return
    if (
        st.kind == "place"
        and st.mode == "on"
        and st.target in env.site_names()
        and placing.tilted_site(env.site_info(st.target))
        and placing.is_tall(ctx, st.obj)
        and placing.sloped_support(ctx, env.site_info(st.target)) is not None
    ):
        # a tall object onto a sloped shelf's region (a bottle on a wine rack): laid down along the shelf
        with ctx.phase("step", step=st.describe(), how="lay"):
            placing.lay_on_slope(ctx, st.obj, st.target)
        return
    if (
        st.kind == "place"
        and st.mode == "in"
        and st.target in env.site_names()
        and env.site_info(st.target)["parent"]
        and placing.needs_lean(ctx, st.obj, st.target)
        and placing.slot_walls(
            ctx,
            env.site_info(st.target),
            ctx.scene.world_geom_top(env.site_info(st.target)["pos"][:2], 0.004, exclude=(st.obj,)),
        )
        is not None
    ):
        # upright on the compartment's floor its origin would stay below the region: leaned on a divider
        with ctx.phase("step", step=st.describe(), how="lean"):
            placing.lean_in_slot(ctx, st.obj, st.target)
        return
    if (
        st.kind == "place"
        and st.mode == "in"
        and st.target in env.site_names()
        and (side := inserting.plan_side_insert(ctx, st.obj, st.target)) is not None
    ):
        # a roofed cavity (a microwave's) too low for a hand above the object: pushed in through the open side
        with ctx.phase("step", step=st.describe(), how="side_insert"):
            if side["door_hits"] > 0 and inserting.door_joint(ctx, st.target) is not None:
                # the open door leaves too narrow a way in for the hand: swung further open first
                inserting.push_door_open(ctx, st.target)
                side = inserting.plan_side_insert(ctx, st.obj, st.target) or side
            inserting.insert_from_side(ctx, st.obj, st.target, side)
        return
    if st.kind == "place":
        with ctx.phase("step", step=st.describe()):
            P.pick(ctx, st.obj)
            xy, support_z, min_z, _ = place_target(ctx, st)
            half = None
            if st.mode == "in" and st.target in env.site_names():
                info = env.site_info(st.target)
                half = np.abs(info["xmat"] @ info["size"])[:2]
            P.place(ctx, st.obj, xy, support_z, st.mode, exclude=(), min_z=min_z, region_half=half)
        return
    raise P.PrimitiveFailed(f"no primitive for step {st.describe()}")

"""Placements that a top-down carry cannot do, selected from the target region's geometry: laying a tall
object
down on a sloped shelf (a wine bottle on a rack), leaning a flat object in a narrow compartment (a book in a
caddy), pulling an already open drawer further out from inside.

LIBERO's "on a site" test (``SiteObject.under``) maps the object's origin into the site frame with
``delta = xmat @ (p - site_pos)`` and wants ``|delta_x| < size_x``, ``|delta_y| < size_y`` and
``size_z - 0.005 < delta_z < size_z + 0.10``. For a wine rack's region the frame is tilted with the rack's
sloped shelf: the region is a thin slab along the shelf's front lip, so the bottle must lie on the shelf (its
origin, the bottom centre, ~2 cm above the shelf) and not stand on it.
"""

from __future__ import annotations

import numpy as np

from . import geometry as G
from . import primitives as P
from .scene import FINGER_HALF_O


def tilted_site(info: dict, min_tilt_deg: float = 30.0) -> bool:
    """Whether a site's "up" axis (the third row of the matrix LIBERO's ``under`` test applies) is tilted."""
    up = np.asarray(info["xmat"])[2]
    return abs(float(up[2])) < np.cos(np.deg2rad(min_tilt_deg))


def is_tall(ctx: P.Context, obj: str, ratio: float = 2.5) -> bool:
    pts = ctx.scene.points(obj)
    _, ext, _, _ = P.footprint(pts)
    return float(np.ptp(pts[:, 2])) > ratio * float(ext[1])


def sloped_support(ctx: P.Context, info: dict) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None:
    """The tilted board of the site's parent that the region lies on: (centre, upward normal, half thickness,
    world corner points), or None. The board is the parent's box geom whose face is nearest the site and whose
    in-plane extent contains it."""
    sc = ctx.scene
    m, d = sc.m, sc.d
    parent = info["parent"]
    if not parent:
        return None
    pos = np.asarray(info["pos"])
    best = None
    for g in G.collision_geoms(m, sc.body_of(parent)):
        if int(m.geom_type[g]) != 6:  # mjGEOM_BOX
            continue
        size = m.geom_size[g]
        k = int(np.argmin(size))
        R = d.geom_xmat[g].reshape(3, 3)
        n = R[:, k] * (1.0 if R[2, k] >= 0 else -1.0)
        if n[2] > np.cos(np.deg2rad(10)) or n[2] < 0.2:  # flat or vertical: not a slope
            continue
        c = d.geom_xpos[g]
        local = R.T @ (pos - c)
        inplane = [i for i in range(3) if i != k]
        if any(abs(local[i]) > size[i] + 0.02 for i in inplane):
            continue
        gap = abs(abs(float(local[k])) - float(size[k]))
        if best is None or gap < best[0]:
            best = (gap, c.copy(), n.copy(), float(size[k]), G.geoms_points(m, d, [g]))
    if best is None:
        return None
    return best[1], best[2], best[3], best[4]


def robot_base_xy(ctx: P.Context) -> np.ndarray:
    return ctx.scene.d.xpos[ctx.scene.m.body("robot0_base").id][:2].copy()


def board_z(surf: np.ndarray, n: np.ndarray, xy: np.ndarray) -> float:
    """Height of the (infinite) board plane through ``surf`` with normal ``n`` at ``xy``."""
    return float(surf[2] - (n[0] * (xy[0] - surf[0]) + n[1] * (xy[1] - surf[1])) / n[2])


def lay_on_slope(ctx: P.Context, obj: str, site: str, pitch: float = np.deg2rad(60)) -> bool:
    """Lays a tall object (a bottle) down on a sloped board, along the board, a few cm above the board's lip,
    and lets it roll against the lip. The top (the neck) is taken from above; the hand then pitches back
    toward the robot by ``pitch`` (the Panda's wrist bends that way far more easily than forward), so the
    bottle hangs tilted, its bottom toward the robot; its bottom is set down just above the board and the hand
    opens: the bottle tips down onto the board along its horizontal direction. Returns False (nothing done)
    when the
    site has no sloped board."""
    env, sc = ctx.env, ctx.scene
    info = env.site_info(site)
    board = sloped_support(ctx, info)
    if board is None:
        return False
    c, n, half_t, _ = board
    site_pos = np.asarray(info["pos"])
    up = np.array([0.0, 0.0, 1.0])
    uphill = up - (up @ n) * n
    uphill /= np.linalg.norm(uphill)
    lay = np.cross(n, uphill)  # horizontal, along the board
    if float(lay[:2] @ (site_pos[:2] - robot_base_xy(ctx))) < 0:
        lay = (
            -lay
        )  # away from the robot: the bottle's bottom goes toward the robot (-lay), its top along +lay
    surf = site_pos - n * (float((site_pos - c) @ n) - half_t)  # the site dropped onto the board's surface
    P.pick(ctx, obj)
    # the tilted hand: its approach axis (down) turned by ``pitch`` toward -lay, about the horizontal axis
    # across the board
    R0 = sc.hand_R()
    axis = np.cross(np.array([0.0, 0.0, -1.0]), -lay)
    R_t = G.rot_axis(axis, pitch) @ G.rot_z(ctx.current_yaw()) @ G.R_DOWN
    # the object's origin and lowest point relative to the grip site, once turned (rigid in the hand)
    rel = sc.points(obj) - sc.eef_pos()
    turn = R_t @ R0.T
    off_o = turn @ (sc.pos(obj) - sc.eef_pos())
    low = float((rel @ turn.T)[:, 2].min())
    # the origin's goal: over the site's line on the board, 2 cm uphill of it; the lowest point 1 cm above
    # the board there
    goal_xy = (surf + uphill * 0.02)[:2]
    goal_xy = goal_xy + lay[:2] * float((site_pos - surf)[:2] @ lay[:2])
    dest = np.array([goal_xy[0] - off_o[0], goal_xy[1] - off_o[1], 0.0])
    low_xy = dest[:2] + ((rel @ turn.T)[np.argmin((rel @ turn.T)[:, 2])])[:2]
    dest[2] = board_z(surf, n, low_xy) + 0.012 - low
    with ctx.phase("carry", obj=obj, mode="lay"):
        eef = sc.eef_pos()
        hang = eef[2] - sc.box(obj).lo[2]
        z_travel = max(
            P.travel_height(ctx, eef, dest, hang=hang, exclude=(obj,), margin=0.03), dest[2] + 0.05
        )
        P.move_R(
            ctx,
            [eef[0], eef[1], max(eef[2], z_travel)],
            R_t,
            tol=0.02,
            rot_tol=0.08,
            settle=False,
            max_steps=60,
        )
        P.move_R(ctx, [dest[0], dest[1], max(eef[2], z_travel)], R_t, tol=0.015, settle=False, max_steps=80)
        # re-aim with the offsets measured now
        rel = sc.points(obj) - sc.eef_pos()
        off_o = sc.pos(obj) - sc.eef_pos()
        dest = np.array([goal_xy[0] - off_o[0], goal_xy[1] - off_o[1], 0.0])
        k = int(np.argmin(rel[:, 2]))
        dest[2] = board_z(surf, n, dest[:2] + rel[k, :2]) + 0.012 - float(rel[k, 2])
        P.move_R(ctx, [dest[0], dest[1], max(eef[2], z_travel)], R_t, tol=0.008, max_steps=30)
    with ctx.phase("lower", obj=obj):
        P.move_R(ctx, dest, R_t, tol=0.004, vmax=0.006, max_steps=60)
    with ctx.phase("release", obj=obj):
        P.hold_R(ctx, R_t, 8, P.OPEN)
    with ctx.phase("retreat", obj=obj):
        P.move_R(
            ctx, sc.eef_pos() - R_t[:, 2] * 0.04 + [0, 0, 0.06], R_t, tol=0.02, settle=False, max_steps=25
        )
    return True


# ------------------------------------------------------------------------------------------------------
# Leaning a flat upright object into a slot (a book into a caddy's compartment)
# ------------------------------------------------------------------------------------------------------


def needs_lean(ctx: P.Context, obj: str, site: str) -> bool:
    """Whether ``obj`` standing upright on the floor under the "in" region would leave its origin below the
    region's lower bound (LIBERO's ``in_box``: lower bound = centre - half - 1 cm in z): e.g. a book whose
    origin is at its bottom edge, in a caddy compartment whose region starts above the compartment's floor."""
    sc = ctx.scene
    info = ctx.env.site_info(site)
    half = np.abs(np.asarray(info["xmat"]) @ np.asarray(info["size"]))
    lb_z = float(info["pos"][2] - half[2] - 0.01)
    floor = sc.world_geom_top(np.asarray(info["pos"])[:2], 0.004, exclude=(obj,))
    rest = floor + float(sc.pos(obj)[2] - sc.box(obj).lo[2])
    return bool(np.isfinite(floor) and rest < lb_z + 0.002)


def slot_walls(ctx: P.Context, info: dict, floor: float) -> dict | None:
    """The region's two walls across its narrow horizontal axis: {axis, sides: {+1/-1: (inner face, top)}}."""
    sc = ctx.scene
    m, d = sc.m, sc.d
    pos = np.asarray(info["pos"])
    half = np.abs(np.asarray(info["xmat"]) @ np.asarray(info["size"]))
    k = int(np.argmin(half[:2]))
    o = 1 - k
    sides: dict[int, tuple[float, float]] = {}
    for g in G.collision_geoms(m, sc.body_of(info["parent"])):
        pts = G.geoms_points(m, d, [g])
        lo, hi = pts.min(0), pts.max(0)
        if hi[2] < floor + 0.02 or lo[2] > floor + 0.03:
            continue
        if hi[o] < pos[o] - half[o] + 0.005 or lo[o] > pos[o] + half[o] - 0.005:
            continue
        if lo[k] >= pos[k] + half[k] - 0.015:
            if +1 not in sides or lo[k] < sides[+1][0]:
                sides[+1] = (float(lo[k]), float(hi[2]))
        elif hi[k] <= pos[k] - half[k] + 0.015 and (-1 not in sides or hi[k] > sides[-1][0]):
            sides[-1] = (float(hi[k]), float(hi[2]))
    if len(sides) < 2:
        return None
    return {"axis": k, "sides": sides}


def lean_in_slot(ctx: P.Context, obj: str, site: str) -> bool:
    """Puts a flat object (a book) into a narrow compartment leaning on the lower of its two walls (a
    divider):
    its bottom edge against the other wall, tilted so its origin rises into the region (a book standing
    straight on the floor leaves its origin, at its bottom edge, below the region). The object is tilted in
    the hand (wrist bent back toward the robot), set down just above the floor and let go; it settles on the
    divider's top edge. Returns False (nothing done) when the walls are not found."""
    env, sc = ctx.env, ctx.scene
    info = env.site_info(site)
    pos = np.asarray(info["pos"])
    floor = sc.world_geom_top(pos[:2], 0.004, exclude=(obj,))
    walls = slot_walls(ctx, info, floor)
    if walls is None:
        return False
    k = walls["axis"]
    o = 1 - k
    (f_p, top_p), (f_m, top_m) = walls["sides"][+1], walls["sides"][-1]
    s_lean = +1 if top_p < top_m else -1  # the top goes over the lower wall
    e = np.zeros(3)
    e[k] = 1.0
    lean = s_lean * e
    div_face, div_top = (f_p, top_p) if s_lean > 0 else (f_m, top_m)
    far_face = f_m if s_lean > 0 else f_p
    gap = abs(div_face - far_face)
    h_div = div_top - floor
    _, ext, _, _ = P.footprint(sc.points(obj))
    thick = float(ext[0])
    # the largest lean with the bottom against the far wall and the face on the divider's edge
    lo_a, hi_a = 0.0, np.deg2rad(60)
    for _ in range(30):
        a = 0.5 * (lo_a + hi_a)
        if thick / np.cos(a) + h_div * np.tan(a) < gap:
            lo_a = a
        else:
            hi_a = a
    alpha = max(0.0, lo_a - np.deg2rad(0.5))
    with ctx.phase("plan_lean", obj=obj, alpha_deg=round(float(np.degrees(alpha)), 1), side=s_lean):
        pass
    P.pick(ctx, obj)
    yaw = P.yaw_for_axis(e[:2], ctx.current_yaw())  # closing across the object's thickness, along the lean
    R_up = G.rot_z(yaw) @ G.R_DOWN
    tilt_axis = np.cross(np.array([0.0, 0.0, -1.0]), -lean)
    R_t = G.rot_axis(tilt_axis, alpha) @ R_up

    def aim(R_now: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
        """Grip-site goal for the object (rigid in the hand) turned from R_now to R_goal."""
        rel = (sc.points(obj) - sc.eef_pos()) @ (R_goal @ R_now.T).T
        dest = np.zeros(3)
        dest[k] = (far_face * s_lean + 0.002 - float((rel @ lean).min())) * s_lean
        ctr_o = 0.5 * (rel[:, o].min() + rel[:, o].max())
        dest[o] = pos[o] - ctr_o
        dest[2] = floor + 0.0015 - float(rel[:, 2].min())
        return dest

    with ctx.phase("carry", obj=obj, mode="lean"):
        eef = sc.eef_pos()
        dest = aim(sc.hand_R(), R_t)
        hang = eef[2] - sc.box(obj).lo[2]
        z_travel = max(
            P.travel_height(ctx, eef, dest, hang=hang, exclude=(obj,), margin=0.035), dest[2] + 0.06
        )
        if eef[2] < z_travel - 0.01:
            ctx.move([eef[0], eef[1], z_travel], None, tol=0.03, settle=False, max_steps=40)
        ctx.move([dest[0], dest[1], z_travel], yaw, tol=0.02, settle=False, max_steps=80)
    with ctx.phase("tilt", obj=obj):
        P.move_R(ctx, [dest[0], dest[1], z_travel], R_t, tol=0.015, rot_tol=0.05, max_steps=40)
        dest = aim(sc.hand_R(), R_t)
        P.move_R(ctx, [dest[0], dest[1], z_travel], R_t, tol=0.006, rot_tol=0.05, max_steps=30)
    with ctx.phase("lower", obj=obj):
        dest = aim(sc.hand_R(), R_t)
        P.move_R(ctx, dest + [0, 0, 0.03], R_t, tol=0.008, settle=False, max_steps=40)
        dest = aim(sc.hand_R(), R_t)
        P.move_R(ctx, dest, R_t, tol=0.004, vmax=0.005, max_steps=50)
        # the last millimetres closed-loop on the object itself (its back edge against the far wall)
        for _ in range(12):
            dest = aim(sc.hand_R(), R_t)
            if np.linalg.norm(dest - sc.eef_pos()) < 0.0015:
                break
            ctx.step(ctx.servo.action(sc.eef_pos(), sc.hand_R(), dest, R_t, ctx.grip_cmd, vmax=0.003))
    with ctx.phase("release", obj=obj):
        P.hold_R(ctx, R_t, 12, P.OPEN)
    with ctx.phase("retreat", obj=obj):
        # back out along the object's tilted face (the hand's approach axis), not straight up: open fingers
        # sliding up its back would drag its top back upright
        P.move_R(ctx, sc.eef_pos() - R_t[:, 2] * 0.08, R_t, tol=0.02, settle=False, max_steps=25)
    return True


# ------------------------------------------------------------------------------------------------------
# Pulling an open drawer further out from inside (fingers behind its front panel)
# ------------------------------------------------------------------------------------------------------


def pull_drawer_from_inside(ctx: P.Context, joint: str, q_goal: float) -> None:
    """Pulls an already open drawer further out: the closed fingers, pointing down, go in just behind the
    front panel and draw it toward the robot until the joint reaches ``q_goal``. Faster than re-taking the
    handle with a horizontal hand, and what a person does with a drawer that is already open."""
    sc = ctx.scene
    m, d = sc.m, sc.d
    _, pull, _ = P.drawer_geometry(ctx, joint)
    body = int(m.jnt_bodyid[m.joint(joint).id])
    geoms = G.collision_geoms(m, body)
    dpts = G.geoms_points(m, d, geoms)
    lat = np.array([-pull[1], pull[0], 0.0])
    width = float(np.ptp(dpts @ lat))
    panels = [G.geoms_points(m, d, [g]) for g in geoms]
    panel = max(
        (p for p in panels if float(np.ptp(p @ lat)) > 0.6 * width), key=lambda p: float((p @ pull).max())
    )
    s_in = float((panel @ pull).min())
    top = float(panel[:, 2].max())
    l_mid = 0.5 * float((dpts @ lat).min() + (dpts @ lat).max())
    s_grip = s_in - FINGER_HALF_O - 0.007
    grip = pull * s_grip + lat * l_mid
    grip = np.array([grip[0], grip[1], top - 0.02])
    yaw = P.yaw_for_axis(lat[:2], ctx.current_yaw())
    ctx.grip_cmd = P.CLOSE
    env = ctx.env
    with ctx.phase("reach_inside_drawer", joint=joint):
        start = sc.eef_pos()
        z_up = max(start[2], grip[2] + 0.08)
        with P.fast_rotation(ctx, 0.09):
            ctx.move([start[0], start[1], z_up], yaw, tol=0.03, rot_tol=0.5, settle=False, max_steps=30)
            ctx.move(grip + [0, 0, 0.08], yaw, tol=0.015, settle=False, max_steps=60)
        ctx.move(grip, yaw, tol=0.006, vmax=0.008, max_steps=40)
    with ctx.phase("pull_from_inside", joint=joint):
        goal = grip + pull * (abs(q_goal - env.joint_info(joint)["qpos"]) + 0.015)
        for _ in range(40):
            if abs(env.joint_info(joint)["qpos"]) >= abs(q_goal):
                break
            ctx.servo_step(goal, yaw, vmax=0.006)
    with ctx.phase("leave_drawer", joint=joint):
        ctx.move(sc.eef_pos() - pull * 0.01 + [0, 0, 0.07], yaw, tol=0.02, settle=False, max_steps=20)
        ctx.grip_cmd = P.OPEN

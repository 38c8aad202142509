"""Side insertion into a roofed container (a microwave's cavity), selected from the region's geometry.

A region "in" a fixture whose ceiling is lower than a top-down hand holding the object above the cavity's
floor cannot be reached from above: the object goes in horizontally through the open side. The hand pinches a
thin bar on the object's outward-facing side (a mug's handle) with its closing axis horizontal across the
opening and its fingers tilted forward (pointing into the cavity and down, ``TILT`` from vertical), so the
whole hand stays outside the opening while the object is pushed in; the object is carried just above the
cavity's floor, set down on it, released, and the hand backs out and rises clear of the fixture (a door may be
closed next).

LIBERO's ``In(obj, region)`` wants the object's origin inside the region box and a contact with the fixture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import geometry as G
from . import primitives as P
from .scene import FINGER_BOX_Z, FINGER_HALF_O, FINGER_THICK, HAND_BOX

TILT = np.deg2rad(60)  # fingers tilted from vertical toward the insertion direction (reachable, see notes)


@dataclass(frozen=True)
class Cavity:
    d: np.ndarray  # outward unit direction (xy, z = 0) through the open side
    lat: np.ndarray  # horizontal unit direction along the opening
    s_open: float  # coordinate (along d) of the opening's plane
    s_back: float  # coordinate of the back wall's inner face
    lat_lo: float  # inner side walls (along lat)
    lat_hi: float
    floor: float  # top of the cavity's floor
    ceil: float  # bottom of the cavity's ceiling
    top: float  # highest point of the fixture body


def _ray_hit(
    lo: np.ndarray, hi: np.ndarray, p: np.ndarray, d: np.ndarray, reach: float = 0.5
) -> float | None:
    """Distance along the horizontal ray p + t d (t > 0) to the first AABB it enters, or None."""
    best = None
    for t in np.arange(0.0, reach, 0.002):
        q = p + t * d
        inside = np.all((q > lo) & (q < hi), axis=1)
        if inside.any():
            best = t
            break
    return best


def cavity(ctx: P.Context, site: str) -> Cavity | None:
    """The roofed cavity the site region lies in, with exactly one open horizontal side, or None."""
    env, sc = ctx.env, ctx.scene
    m, d = sc.m, sc.d
    info = env.site_info(site)
    parent = info["parent"]
    if not parent or parent not in sc.fixtures:
        return None
    if info["joints"] and env.joint_info(info["joints"][0])["type"] == "slide":
        return None  # a drawer: handled by the drawer placement
    body = sc.body_of(parent)
    geoms = [g for g in G.collision_geoms(m, body) if int(m.geom_bodyid[g]) == body]
    if not geoms:
        return None
    pts = G.geoms_points(m, d, geoms).reshape(len(geoms), 8, 3)
    lo, hi = pts.min(1), pts.max(1)
    c = np.asarray(info["pos"], dtype=np.float64)
    over = (lo[:, 0] < c[0]) & (hi[:, 0] > c[0]) & (lo[:, 1] < c[1]) & (hi[:, 1] > c[1])
    above, below = over & (lo[:, 2] > c[2]), over & (hi[:, 2] < c[2])
    if not above.any() or not below.any():
        return None
    ceil, floor = float(lo[above, 2].min()), float(hi[below, 2].max())
    mid = np.array([c[0], c[1], 0.5 * (floor + ceil)])
    hits = {}
    for k, dirn in enumerate(
        (np.array([1.0, 0, 0]), np.array([-1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, -1.0, 0]))
    ):
        hits[k] = (dirn, _ray_hit(lo, hi, mid, dirn))
    open_sides = [v[0] for v in hits.values() if v[1] is None]
    if len(open_sides) != 1:
        return None
    dout = open_sides[0]
    lat = np.array([-dout[1], dout[0], 0.0])

    def hit_along(u: np.ndarray) -> float | None:
        return next(v[1] for v in hits.values() if np.allclose(v[0], u))

    back, lat_p, lat_m = hit_along(-dout), hit_along(lat), hit_along(-lat)
    if back is None or lat_p is None or lat_m is None:
        return None
    roof = np.concatenate([pts[above], pts[below]]).reshape(-1, 3)
    s_open = float((roof @ dout).max())
    s_c = float(mid @ dout)
    l_c = float(mid @ lat)
    return Cavity(dout, lat, s_open, s_c - back, l_c - lat_m, l_c + lat_p, floor, ceil, float(hi[:, 2].max()))


def needs_side_insert(ctx: P.Context, obj: str, cav: Cavity) -> bool:
    """A top-down hand (its palm ~10 cm tall above the object's top) holding ``obj`` on the floor would not
    fit
    under the ceiling, while the object alone does (with room to carry it a little above the floor)."""
    h = float(np.ptp(ctx.scene.points(obj)[:, 2]))
    hand_above_top = HAND_BOX[2][1] - 0.022
    return cav.floor + h + hand_above_top > cav.ceil and cav.floor + h + 0.025 < cav.ceil


def outer_bar(ctx: P.Context, obj: str, d: np.ndarray, lat: np.ndarray) -> np.ndarray | None:
    """Grip point (world) on a thin vertical bar on the object's side facing ``d`` (a mug's handle), or
    None."""
    pts = ctx.scene.points(obj)
    s = pts @ d
    bar = pts[s > s.max() - 0.012]
    if float(np.ptp(bar @ lat)) > 0.03 or float(np.ptp(bar[:, 2])) < 0.03:
        return None
    return 0.5 * (bar.min(0) + bar.max(0))


def tilted_R(
    ctx: P.Context, into: np.ndarray, lat: np.ndarray, tilt: float = TILT
) -> tuple[np.ndarray, np.ndarray]:
    """(hand rotation, approach) pointing ``tilt`` from straight down toward ``into``, closing axis along
    ``lat`` (the sign that needs the smaller turn from the current hand)."""
    a = np.array([into[0] * np.sin(tilt), into[1] * np.sin(tilt), -np.cos(tilt)])
    best = None
    for sgn in (1.0, -1.0):
        y = sgn * np.asarray(lat, dtype=np.float64)
        R = np.stack([np.cross(y, a), y, a], axis=1)
        err = float(np.linalg.norm(G.mat_to_axisangle(R @ ctx.scene.hand_R().T)))
        if best is None or err < best[0]:
            best = (err, R)
    return best[1], a


def hand_points_R(pos: np.ndarray, R: np.ndarray, width: float = 0.02) -> np.ndarray:
    """Sample points on the hand (palm box and fingers) at grip-site ``pos`` with rotation ``R``."""
    c, a = R[:, 1], R[:, 2]
    o = np.cross(a, c)
    back = -a
    pts = [
        pos + u * c + v * o + w * back
        for u in np.linspace(*HAND_BOX[0], 9)
        for v in np.linspace(*HAND_BOX[1], 3)
        for w in np.linspace(*HAND_BOX[2], 4)
    ]
    for side in (-1, 1):
        for u in (width / 2, width / 2 + FINGER_THICK):
            for v in (-FINGER_HALF_O, FINGER_HALF_O):
                for w in np.linspace(*FINGER_BOX_Z, 4):
                    pts.append(pos + side * u * c + v * o + w * back)
    return np.array(pts)


def obstacle_obbs(ctx: P.Context, exclude: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres (N, 3), rotations (N, 3, 3), half sizes (N, 3)) of the obstacle geoms: box geoms as their
    oriented
    boxes (a door swung open at an angle), the others as their world AABBs."""
    sc = ctx.scene
    m, d = sc.m, sc.d
    cs, Rs, hs = [], [], []
    for g in sc.obstacle_geoms(exclude):
        if int(m.geom_type[g]) == 6:  # mjGEOM_BOX
            cs.append(d.geom_xpos[g].copy())
            Rs.append(d.geom_xmat[g].reshape(3, 3).copy())
            hs.append(m.geom_size[g].copy())
        else:
            p = G.geoms_points(m, d, [g])
            cs.append(0.5 * (p.min(0) + p.max(0)))
            Rs.append(np.eye(3))
            hs.append(0.5 * (p.max(0) - p.min(0)))
    return np.array(cs), np.array(Rs), np.array(hs)


def _collisions(obbs, pts: np.ndarray, margin: float = 0.004, mask: np.ndarray | None = None) -> int:
    cs, Rs, hs = obbs
    if mask is not None:
        cs, Rs, hs = cs[mask], Rs[mask], hs[mask]
    local = np.einsum("nji,pnj->pni", Rs, pts[:, None, :] - cs[None])  # R^T (p - c) for every pair
    inside = np.all(np.abs(local) < hs[None] + margin, axis=2)
    return int(inside.any(axis=1).sum())


def door_joint(ctx: P.Context, site: str) -> str | None:
    """The vertical-axis hinge (a door) of the site's parent fixture, or None."""
    env = ctx.env
    info = env.site_info(site)
    joints = list(info["joints"]) or (list(env.object_joints(info["parent"])) if info["parent"] else [])
    for j in joints:
        ji = env.joint_info(j)
        if ji["type"] == "hinge" and abs(ji["axis"][2]) > 0.9:
            return j
    return None


def door_mask(ctx: P.Context, site: str, exclude: tuple[str, ...]) -> np.ndarray | None:
    """Which obstacle geoms (in ``obstacle_obbs`` order) move with the site's hinge joint (a door), or
    None."""
    sc = ctx.scene
    joint = door_joint(ctx, site)
    if joint is None:
        return None
    m = sc.m
    own = set(G.subtree_bodies(m, int(m.jnt_bodyid[m.joint(joint).id])))
    return np.array([int(m.geom_bodyid[g]) in own for g in sc.obstacle_geoms(exclude)])


def plan_side_insert(ctx: P.Context, obj: str, site: str) -> dict | None:
    """Grip, carry height and final pose for inserting ``obj`` into ``site``'s cavity from its open side, or
    None when the region is not a roofed cavity that needs it or the object offers no bar to hold."""
    sc, env = ctx.scene, ctx.env
    cav = cavity(ctx, site)
    if cav is None or not needs_side_insert(ctx, obj, cav):
        return None
    grip = outer_bar(ctx, obj, cav.d, cav.lat)
    if grip is None:
        return None
    o = sc.pos(obj)
    pts = sc.points(obj) - o
    s_rel, l_rel = pts @ cav.d, pts @ cav.lat
    bottom_rel = float(pts[:, 2].min())
    # along the insertion: the outermost point 4 mm inside the opening, clear of the back wall
    s_o = cav.s_open - 0.004 - float(s_rel.max())
    if s_o + float(s_rel.min()) < cav.s_back + 0.003:
        return None
    info = env.site_info(site)
    half = np.abs(info["xmat"] @ info["size"])
    rc = np.asarray(info["pos"], dtype=np.float64)
    l_reg = (
        float(rc @ cav.lat) - float(np.abs(cav.lat) @ half) + 0.01,
        float(rc @ cav.lat) + float(np.abs(cav.lat) @ half) - 0.01,
    )
    l_lo = max(cav.lat_lo + 0.008 - float(l_rel.min()), l_reg[0])
    l_hi = min(cav.lat_hi - 0.008 - float(l_rel.max()), l_reg[1])
    if l_lo > l_hi:
        return None
    g_rel = grip - o
    z_carry = cav.floor + 0.012 - bottom_rel  # origin height while carried, bottom 12 mm above the floor
    obbs = obstacle_obbs(ctx, exclude=(obj,))
    dmask = door_mask(ctx, site, (obj,))
    lift = np.array([grip[0], grip[1], grip[2] + max(0.03, z_carry - o[2])])
    best = []
    # the least tilt (the most comfortable wrist) whose hand path is free, at the lateral offset in the middle
    # of the free ones
    for k, tilt in enumerate(np.deg2rad([60, 65, 70])):
        R, a = tilted_R(ctx, -cav.d, cav.lat, tilt)
        n_grasp = sum(_collisions(obbs, hand_points_R(grip - a * back, R)) for back in (0.0, 0.04, 0.08))
        for l_o in np.linspace(l_lo, l_hi, max(2, int((l_hi - l_lo) / 0.004) + 1)):
            final_o = cav.d * s_o + cav.lat * l_o
            final = np.array([final_o[0], final_o[1], z_carry]) + g_rel
            stage = final + cav.d * 0.12
            n, nd = n_grasp, 0
            for p0, p1 in ((lift, stage), (stage, final)):
                for t in np.linspace(0, 1, 8):
                    hp = hand_points_R(p0 + t * (p1 - p0), R)
                    n += _collisions(obbs, hp)
                    if dmask is not None and dmask.any():
                        nd += _collisions(obbs, hp, mask=dmask)
            best.append((n, k, l_o, final - g_rel, stage - g_rel, R, a, nd))
    # the door (free to swing) is judged apart: where only it is in the way it is pushed further open first
    n_min = min(b[0] - b[7] for b in best)
    k_min = min(b[1] for b in best if b[0] - b[7] == n_min)
    ok = [b for b in best if b[0] - b[7] == n_min and b[1] == k_min]
    if any(b[7] == 0 for b in ok):
        ok = [b for b in ok if b[7] == 0]
    n, k, l_o, final_o, stage_o, R, a, n_door = ok[len(ok) // 2]
    return {
        "cavity": cav,
        "R": R,
        "approach": a,
        "grip": grip,
        "lift": lift,
        "stage_o": stage_o,
        "final_o": final_o,
        "collisions": n,
        "door_hits": n_door,
        "lat": round(float(l_o), 3),
        "tilt_deg": round(float(np.degrees(np.arccos(-a[2])))),
    }


def insert_from_side(ctx: P.Context, obj: str, site: str, plan: dict) -> None:
    sc = ctx.scene
    R, a, cav = plan["R"], plan["approach"], plan["cavity"]
    grip = plan["grip"]
    with ctx.phase("reach_bar", obj=obj):
        ctx.grip_cmd = P.OPEN
        pre = grip - a * 0.08
        with P.fast_rotation(ctx, 0.09):
            P.move_R(ctx, pre + [0, 0, 0.03], R, tol=0.02, rot_tol=0.1, settle=False, max_steps=80)
            P.move_R(ctx, pre, R, tol=0.008, rot_tol=0.05, max_steps=40)
        P.move_R(ctx, grip, R, tol=0.004, vmax=0.007, max_steps=40)
    with ctx.phase("grasp_bar", obj=obj):
        P.hold_R(ctx, R, 10, P.CLOSE)
    with ctx.phase("lift", obj=obj) as ph:
        P.move_R(ctx, plan["lift"], R, tol=0.01, vmax=0.008, settle=False, max_steps=30)
        ph["width"] = round(sc.gripper_width(), 4)
        if sc.gripper_width() < 0.004:
            raise P.PrimitiveFailed(f"grasp of {obj} missed (gripper closed on nothing)")
    with ctx.phase("insert", obj=obj, collisions=plan["collisions"], lat=plan["lat"], tilt=plan["tilt_deg"]):
        # aim with the in-hand offset measured now (the object may have swung in the pinch)
        off = sc.eef_pos() - sc.pos(obj)
        P.move_R(ctx, plan["stage_o"] + off, R, tol=0.01, settle=False, max_steps=60)
        off = sc.eef_pos() - sc.pos(obj)
        P.move_R(ctx, plan["final_o"] + off, R, tol=0.005, vmax=0.008, max_steps=60)
    with ctx.phase("set_down", obj=obj):
        P.move_R(ctx, sc.eef_pos() - [0, 0, 0.015], R, tol=0.004, vmax=0.005, max_steps=15)
        P.hold_R(ctx, R, 8, P.OPEN)
    with ctx.phase("back_out", obj=obj):
        P.move_R(ctx, sc.eef_pos() - a * 0.05 + cav.d * 0.03, R, tol=0.02, settle=False, max_steps=25)
        p = sc.eef_pos() + cav.d * 0.06
        p[2] = max(p[2], cav.top + 0.05)
        P.move_R(ctx, p, R, tol=0.03, rot_tol=0.5, settle=False, max_steps=40)


def push_door_open(ctx: P.Context, site: str, frac: float = 0.9, lead: float = 0.3) -> None:
    """Swings a vertical-axis hinged door further open (to ``frac`` of its range) when it is in the way of the
    insertion: the closed fingers, pointing down, press on its inner face (the side it closes toward) about
    60 %
    of the way out from the hinge and follow it around (close_door's sweep, the other way)."""
    env, sc = ctx.env, ctx.scene
    joint = door_joint(ctx, site)
    hinge, u, length, z_lo, z_hi, sign = P.door_geometry(ctx, joint)
    rng = env.joint_info(joint)["range"]
    q_end = frac * (rng[0] if abs(rng[0]) > abs(rng[1]) else rng[1])
    q0 = env.joint_info(joint)["qpos"]
    rho = 0.6 * length
    z = z_lo + 0.45 * (z_hi - z_lo)

    def frame(q: float) -> tuple[np.ndarray, np.ndarray]:
        return P.door_frame(u, sign, q0, q)

    def pusher(q: float, ahead: float, off: float) -> np.ndarray:
        uq, _ = frame(q)
        ua = G.rot_z(-sign * ahead)[:2, :2] @ uq
        va = sign * np.array([-ua[1], ua[0]])
        xy = hinge + rho * ua + off * va
        return np.array([xy[0], xy[1], z])

    ctx.grip_cmd = P.CLOSE
    with ctx.phase("reach_door_inside", joint=joint, q=round(float(q0), 3)):
        start = pusher(q0, 0.0, 0.045)
        uq, _ = frame(q0)
        yaw = P.yaw_for_axis(uq, ctx.current_yaw())
        cur = sc.eef_pos()
        above = start + [0, 0, z_hi - z + 0.05]
        if cur[2] < above[2] - 0.02:
            ctx.move([cur[0], cur[1], above[2]], yaw, tol=0.03, rot_tol=0.8, settle=False, max_steps=30)
        ctx.move(above, yaw, tol=0.02, settle=False, max_steps=70)
        ctx.move(start, yaw, tol=0.01, vmax=0.009, max_steps=40)
    with ctx.phase("sweep_door_open", joint=joint):
        for _ in range(70):
            q = env.joint_info(joint)["qpos"]
            if abs(q) >= abs(q_end):
                break
            uq, _ = frame(q)
            yaw = P.yaw_for_axis(uq, ctx.current_yaw())
            ctx.servo_step(pusher(q, lead, 0.02), yaw, vmax=0.009)
    with ctx.phase("leave_door", joint=joint):
        _, vq = frame(env.joint_info(joint)["qpos"])
        p = sc.eef_pos() + np.r_[vq * 0.03, 0.0]
        p[2] = z_hi + 0.05
        ctx.move(p, None, tol=0.03, settle=False, max_steps=30)

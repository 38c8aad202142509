"""Motion primitives: reach, grasp, lift, carry, place on / in, open / close, turn, push.

Each primitive drives the arm closed-loop through :class:`Context` (one OSC_POSE action per 20 Hz step) and
reads the scene live from the simulator; none of them edits the state.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np

from . import geometry as G
from .controller import PoseServo
from .scene import Scene

OPEN, CLOSE = -1.0, 1.0
TABLE_CLEAR = 0.011  # lowest grip-site height above the support (fingertips reach 1.2 cm below it)


class EpisodeDone(Exception):
    """Raised inside a primitive when the episode must stop (success held, or step budget spent)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class PrimitiveFailed(Exception):
    pass


NOISE_HOLD = 10  # control steps each noise offset is held (0.5 s at 20 Hz)
NOISE_NEAR, NOISE_FAR = 0.01, 0.05  # m from the servo's target: no noise within NEAR, full beyond FAR
DEFAULT_PLACE_DROP = 0.01  # m, Context.place_drop (the demos made before the option keep their bytes)


@dataclass
class Context:
    env: object
    rng: np.random.Generator
    max_steps: int
    servo: PoseServo = field(default_factory=PoseServo)
    post_success_steps: int = 6
    actions: list = field(default_factory=list)
    states: list = field(default_factory=list)
    phases: list = field(default_factory=list)
    t_success: int | None = None
    grip_cmd: float = OPEN
    speed_scale: float = 1.0
    plan: list = field(default_factory=list)  # the episode's plan steps (goals.Step), for look-ahead
    # Noise injection (DART, Laskey et al. 2017): the executed action is the expert's plus a Gaussian offset
    # on the 3 position dims (std ``action_noise`` in action units; rotation and gripper untouched),
    # redrawn every ``NOISE_HOLD`` steps and scaled by the distance to the servo's target (NOISE_NEAR to
    # NOISE_FAR), so that the hand drifts off the expert's path and the closed-loop servo steers back;
    # ``actions`` record what was executed, ``expert_actions`` the expert's own commands (the labels).
    action_noise: float = 0.0
    noise_rng: np.random.Generator | None = None
    expert_actions: list = field(default_factory=list)
    # How far above its support's top ``place`` releases a held object's bottom (m). The support's top is
    # the highest geom box near the target's centre, so for a dish that is its rim: 0.01 drops a bowl
    # ~1.5-2.5 cm onto a plate, where it slides 1-2 cm off-centre (benchmarks/expert_placement.py); 0.0
    # lowers it to the rim and lets lower_until_supported stop on contact.
    place_drop: float = DEFAULT_PLACE_DROP

    def __post_init__(self) -> None:
        self.scene = Scene(self.env)
        self._open_steps = 0
        self._noise = np.zeros(3)
        self._noise_gain = 0.0

    @property
    def t(self) -> int:
        return len(self.actions)

    @contextlib.contextmanager
    def phase(self, name: str, **info):
        start = self.t
        entry = {"name": name, "start": start, **info}
        self.phases.append(entry)
        try:
            yield entry
        finally:
            entry["end"] = self.t

    # -- stepping ----------------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> None:
        if self.t >= self.max_steps:
            raise EpisodeDone("max_steps")
        action = np.asarray(action, dtype=np.float64)
        if self.action_noise > 0:
            if self.t % NOISE_HOLD == 0:
                self._noise = self.noise_rng.normal(0.0, self.action_noise, 3)
            self.expert_actions.append(action)
            action = action.copy()
            action[:3] = np.clip(action[:3] + self._noise_gain * self._noise, -1.0, 1.0)
            self._noise_gain = 0.0  # set again by the next servo step; other steps run noiseless
        self.states.append(self.env.get_state())
        self.actions.append(action)
        self.env.step(action)
        self._open_steps = self._open_steps + 1 if action[6] < 0 else 0
        if self.env.check_success():
            if self.t_success is None:
                self.t_success = self.t
            if self.t - self.t_success >= self.post_success_steps and self._open_steps >= 3:
                raise EpisodeDone("success")
        else:
            self.t_success = None

    def servo_step(self, target_pos, target_yaw: float, vmax: float | None = None) -> None:
        sc = self.scene
        target_R = G.rot_z(target_yaw) @ G.R_DOWN
        v = None if vmax is None else vmax * self.speed_scale
        if v is None:
            v = self.servo.limits.vmax * self.speed_scale
        pos = sc.eef_pos()
        a = self.servo.action(pos, sc.hand_R(), target_pos, target_R, self.grip_cmd, vmax=v)
        # noise in transit only: full beyond NOISE_FAR of the target, none within NOISE_NEAR (the expert's
        # fine approach, grasp and release stay as precise as without noise)
        dist = float(np.linalg.norm(np.asarray(target_pos, dtype=np.float64) - pos))
        self._noise_gain = float(np.clip((dist - NOISE_NEAR) / (NOISE_FAR - NOISE_NEAR), 0.0, 1.0))
        self.step(a)

    def current_yaw(self) -> float:
        return G.yaw_of_down_rot(self.scene.hand_R() @ G.R_DOWN.T)

    # -- basic moves -------------------------------------------------------------------------------
    def move(self, target_pos, yaw: float | None = None, tol: float = 0.006, rot_tol: float = 0.06,
             max_steps: int = 90, vmax: float | None = None, settle: bool = True) -> bool:
        """Servo to ``target_pos`` (grip site) with the gripper pointing down at ``yaw``."""
        yaw = self.current_yaw() if yaw is None else yaw
        target_pos = np.asarray(target_pos, dtype=np.float64)
        target_R = G.rot_z(yaw) @ G.R_DOWN
        for _ in range(max_steps):
            sc = self.scene
            err = np.linalg.norm(target_pos - sc.eef_pos())
            rerr = np.linalg.norm(G.mat_to_axisangle(target_R @ sc.hand_R().T))
            slow = (not settle) or np.linalg.norm(self.servo.prev[:3]) < 0.25
            if err < tol and rerr < rot_tol and slow:
                return True
            self.servo_step(target_pos, yaw, vmax)
        return False

    def hold(self, steps: int) -> None:
        pos, yaw = self.scene.eef_pos(), self.current_yaw()
        for _ in range(steps):
            self.servo_step(pos, yaw)

    def set_gripper(self, cmd: float, min_steps: int = 4, max_steps: int = 14) -> None:
        """Closes/opens the gripper while holding the pose, until the fingers stop moving."""
        self.grip_cmd = cmd
        pos, yaw = self.scene.eef_pos(), self.current_yaw()
        prev = self.scene.gripper_width()
        still = 0
        for i in range(max_steps):
            self.servo_step(pos, yaw)
            w = self.scene.gripper_width()
            still = still + 1 if abs(w - prev) < 4e-4 else 0
            prev = w
            if i + 1 >= min_steps and still >= 2:
                break


# ------------------------------------------------------------------------------------------------------
# Grasp planning
# ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grasp:
    pos: np.ndarray  # grip-site position at the grasp
    yaw: float  # hand yaw (closing axis = rot_z(yaw) @ [0, -1, 0])
    kind: str  # "centre" or "rim"
    collisions: int


def yaw_for_axis(axis_xy: np.ndarray, ref_yaw: float = 0.0) -> float:
    """Hand yaw whose closing axis is along ``axis_xy`` (either sign), nearest to ``ref_yaw``."""
    yaw = float(np.arctan2(axis_xy[0], -axis_xy[1]))
    return ref_yaw + G.wrap_half_pi(yaw - ref_yaw)


def footprint(points: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Narrowest horizontal direction of a point set: (angle, extents (narrow, wide), centre xy, narrow
    axis)."""
    xy = points[:, :2]
    best = None
    for ang in np.deg2rad(np.arange(0, 180, 3)):
        u = np.array([np.cos(ang), np.sin(ang)])
        v = np.array([-u[1], u[0]])
        pu, pv = xy @ u, xy @ v
        wu, wv = pu.max() - pu.min(), pv.max() - pv.min()
        if best is None or wu < best[0] - 1e-9:
            c = u * (pu.max() + pu.min()) / 2 + v * (pv.max() + pv.min()) / 2
            best = (wu, wv, c, u, ang)
    wu, wv, c, u, ang = best
    return ang, np.array([wu, wv]), c, u


def top_knob(ctx: Context, obj: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(grip-site position, narrow axis) for pinching a small knob that sticks up >= 12 mm above the rest of
    an object's top (a lid knob), or None."""
    sc = ctx.scene
    m, d = sc.m, sc.d
    geoms = sc._geoms_of(sc.body_of(obj))
    tops = [(G.geoms_points(m, d, [g]), g) for g in geoms]
    zmax = max(p[:, 2].max() for p, _ in tops)
    high = [p for p, _ in tops if p[:, 2].max() > zmax - 0.004]
    rest = [p[:, 2].max() for p, _ in tops if p[:, 2].max() <= zmax - 0.004]
    if not high or not rest:
        return None
    below = max(rest)
    pts = np.concatenate(high)
    _, ext, c, u = footprint(pts)
    if zmax - below < 0.012 or ext[1] > 0.04:
        return None
    # finger bottoms (1.3 cm below the grip site) 2 mm above the surface the knob stands on
    z = max(below + 0.015, zmax - 0.012)
    return np.array([c[0], c[1], z]), u


def near_failed(g: Grasp, avoid: tuple[Grasp, ...], dist: float = 0.012, dyaw: float = 0.3) -> bool:
    """Whether ``g`` is (about) a grasp that already failed: the same place, the same closing axis. Rim grasps
    at the same yaw count as the same anywhere around the rim: the hand, 21 cm long across the rim, covers
    about the same ground (the walls of a drawer the bowl stands in)."""

    def same(a: Grasp) -> bool:
        if abs(G.wrap_half_pi(g.yaw - a.yaw)) >= dyaw:
            return False
        return (a.kind == g.kind == "rim") or np.linalg.norm(g.pos[:2] - a.pos[:2]) < dist

    return any(same(a) for a in avoid)


def plan_grasp(ctx: Context, obj: str, max_width: float = 0.072, avoid: tuple[Grasp, ...] = ()) -> Grasp:
    """Best grasp of ``obj`` from its current pose. ``avoid``: grasps that failed before (a re-grasp): those
    are ranked last, and a long box also gets grasps shifted along its length and turned a little more."""
    sc = ctx.scene
    pts = sc.points(obj)
    box = G.Box(pts.min(0), pts.max(0))
    h = box.size[2]
    _, ext, c, u = footprint(pts)
    ref = ctx.current_yaw()
    cands: list[tuple[float, Grasp]] = []
    if ext[0] <= max_width:
        depth = float(np.clip(0.5 * h, 0.008, 0.03))
        z = max(box.hi[2] - depth, box.lo[2] + TABLE_CLEAR)
        pos = np.array([c[0], c[1], z])
        # closing across the narrow side; a round-ish object (both sides pinchable) can be taken at any yaw
        offsets = np.deg2rad([0, 30, -30, 60, -60, 90]) if ext[1] <= max_width else np.deg2rad([0, 10, -10])
        for k, off in enumerate(offsets):
            axis = G.rot_z(off)[:2, :2] @ u
            width_there = ext[0] + (ext[1] - ext[0]) * abs(np.sin(off))
            if width_there > max_width:
                continue
            cands.append((0.02 * k, Grasp(pos, yaw_for_axis(axis, ref), "centre", 0)))
        if avoid and ext[1] > max_width:
            # re-grasp of a long box (the hand met a neighbour): off-centre along its length, turned up to 20
            # deg
            w = np.array([-u[1], u[0]])
            lim = max(0.0, 0.5 * ext[1] - 0.02)
            for s in (-0.024, -0.012, 0.0, 0.012, 0.024):
                if abs(s) > lim:
                    continue
                for off in np.deg2rad([0, 10, -10, 20, -20]):
                    axis = G.rot_z(off)[:2, :2] @ u
                    p2 = np.array([c[0] + s * w[0], c[1] + s * w[1], z])
                    cands.append(
                        (0.1 + 2.0 * abs(s) + 0.2 * abs(off), Grasp(p2, yaw_for_axis(axis, ref), "centre", 0))
                    )
    knob = top_knob(ctx, obj)
    if ext[0] > max_width and knob is not None:
        # a small protrusion on top (a moka pot's lid knob): pinch it, the object hangs straight below
        kpos, ku = knob
        for k, off in enumerate(np.deg2rad([0, 90, 30, -30])):
            axis = G.rot_z(off)[:2, :2] @ ku
            cands.append((0.02 * k, Grasp(kpos, yaw_for_axis(axis, ref), "knob", 0)))
    elif ext[0] > max_width:
        # rim / edge grasps around the outline (bowls, mugs, pots: anything too wide to pinch whole)
        ctr = box.center
        for k in range(16):
            ang = 2 * np.pi * k / 16
            d = np.array([np.cos(ang), np.sin(ang)])
            proj = (pts[:, :2] - ctr[:2]) @ d
            r = proj.max()
            inset = 0.012
            pos = np.array([ctr[0] + d[0] * (r - inset), ctr[1] + d[1] * (r - inset), box.hi[2] - 0.022])
            pos[2] = max(pos[2], box.lo[2] + TABLE_CLEAR)
            yaw = yaw_for_axis(d, ref)
            # prefer the side facing the robot (-x) and little wrist rotation
            cost = 1.0 + 0.3 * (d[0] + 1) + 0.2 * abs(yaw - ref)
            cands.append((cost, Grasp(pos, yaw, "rim", 0)))
    scored = []
    boxes = sc.obstacle_boxes(exclude=(obj,))
    for cost, g in cands:
        n = 0
        for dz in (0.0, 0.04, 0.10):
            n += sc.hand_collisions(g.pos + [0, 0, dz], g.yaw, exclude=(obj,), boxes=boxes)
        # the hand itself inside an obstacle 4 cm above the grasp (no margin): it would land on it (a wall
        # of the drawer a bowl stands in, a tall neighbour) and stall before the fingers reach the object
        hard = sc.hand_collisions(g.pos + [0, 0, 0.04], g.yaw, exclude=(obj,), margin=0.0, boxes=boxes)
        cost += 0.1 * hard
        scored.append((near_failed(g, avoid), n > 0, cost + 0.05 * n, Grasp(g.pos, g.yaw, g.kind, n)))
    scored.sort(key=lambda s: (s[0], s[1], s[2]))
    return scored[0][3]


# ------------------------------------------------------------------------------------------------------
# Primitives
# ------------------------------------------------------------------------------------------------------


def travel_height(
    ctx: Context, a: np.ndarray, b: np.ndarray, hang: float, exclude: tuple[str, ...], margin: float = 0.04
) -> float:
    """Grip-site height that carries ``hang`` metres of hand+object below the site over the path a -> b."""
    top = ctx.scene.corridor_top(a, b, radius=0.06, exclude=exclude)
    return float(np.clip(top + hang + margin, 0.0, a[2] + 0.6))


def segment_clear(
    ctx: Context,
    a: np.ndarray,
    b: np.ndarray,
    hang: float,
    exclude: tuple[str, ...],
    margin: float = 0.03,
    radius: float = 0.06,
) -> bool:
    """Whether the straight 3-D path a -> b keeps ``hang`` metres below the grip site ``margin`` above every
    obstacle near it (then a diagonal move replaces "up, across, down")."""
    sc = ctx.scene
    boxes = sc.obstacle_boxes(exclude)
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = max(2, int(np.linalg.norm(b - a) / 0.015) + 1)
    for t in np.linspace(0.0, 1.0, n):
        p = a + t * (b - a)
        if p[2] - hang - margin < sc.world_geom_top(p[:2], radius, boxes=boxes):
            return False
    return True


def via_point(
    ctx: Context,
    a: np.ndarray,
    b: np.ndarray,
    hang: float,
    exclude: tuple[str, ...],
    z_max: float,
    margin: float = 0.03,
) -> np.ndarray | None:
    """A waypoint w such that both straight legs a -> w -> b are clear (:func:`segment_clear`), the shortest
    such two-leg path (around the side of an obstacle, or over it only as high as needed), or None. Candidates
    lie between a and b along the way, beside the line by up to 8 cm, from the lower end's height up to
    ``z_max``."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    dxy = b[:2] - a[:2]
    n = float(np.linalg.norm(dxy))
    if n < 1e-6:
        return None
    u = dxy / n
    v = np.array([-u[1], u[0]])
    z_lo = min(a[2], b[2])
    best = None
    for z in np.arange(z_lo, z_max + 1e-9, 0.03):
        for f in (0.25, 0.5, 0.75):
            for lat in (0.0, 0.04, -0.04, 0.08, -0.08):
                w = np.r_[a[:2] + u * f * n + v * lat, z]
                cost = float(np.linalg.norm(w - a) + np.linalg.norm(b - w))
                if best is not None and cost >= best[0]:
                    continue
                if segment_clear(ctx, a, w, hang, exclude, margin) and segment_clear(
                    ctx, w, b, hang, exclude, margin
                ):
                    best = (cost, w)
    return None if best is None else best[1]


def descend_to(
    ctx: Context,
    target,
    yaw: float,
    block_z: float,
    tol: float = 0.004,
    vmax: float = 0.007,
    max_steps: int = 60,
) -> bool:
    """``ctx.move`` down to the grasp pose, except that it gives up (returns False) when the hand stops
    sinking
    with the grip site still above ``block_z``: it sits on something (a neighbour, a wall) and the fingers
    would close over the object."""
    target = np.asarray(target, dtype=np.float64)
    target_R = G.rot_z(yaw) @ G.R_DOWN
    sc = ctx.scene
    zs = []
    for _ in range(max_steps):
        err = np.linalg.norm(target - sc.eef_pos())
        rerr = np.linalg.norm(G.mat_to_axisangle(target_R @ sc.hand_R().T))
        if err < tol and rerr < 0.06 and np.linalg.norm(ctx.servo.prev[:3]) < 0.25:
            return True
        zs.append(float(sc.eef_pos()[2]))
        if len(zs) >= 8 and zs[-8] - zs[-1] < 0.002 and zs[-1] > block_z:
            return False
        ctx.servo_step(target, yaw, vmax)
    return sc.eef_pos()[2] <= block_z


def pick(ctx: Context, obj: str, attempts: int = 3) -> Grasp:
    """Reach, descend, close, lift. A grasp that misses (the hand stalls on something above the grasp pose, or
    the fingers close on nothing and the object stays down) is retried from the object's current pose: open,
    back up, re-plan avoiding the grasps that failed."""
    sc = ctx.scene
    failed: list[Grasp] = []
    why = ""
    for attempt in range(attempts):
        with ctx.phase("plan_grasp", obj=obj, attempt=attempt) as ph:
            g = plan_grasp(ctx, obj, avoid=tuple(failed))
            ph.update(kind=g.kind, yaw=round(g.yaw, 3), collisions=g.collisions)
        ok, why = _try_grasp(ctx, obj, g)
        if ok:
            return g
        failed.append(g)
        with ctx.phase("regrasp_backoff", obj=obj, why=why):
            if ctx.grip_cmd != OPEN:
                ctx.set_gripper(OPEN, min_steps=4, max_steps=10)
            ctx.move(sc.eef_pos() + [0, 0, 0.05], None, tol=0.015, settle=False, max_steps=20)
    raise PrimitiveFailed(f"grasp of {obj} missed ({why})")


def _try_grasp(ctx: Context, obj: str, g: Grasp) -> tuple[bool, str]:
    sc = ctx.scene
    jitter = ctx.rng.uniform(-0.004, 0.004, size=2)
    gpos = g.pos + np.array([jitter[0], jitter[1], 0.0])
    start = sc.eef_pos()
    above = gpos + np.array([0.0, 0.0, 0.065 + ctx.rng.uniform(0, 0.02)])
    # coming from a horizontal hand (after a drawer): turn faster, and turn while travelling
    tilted = np.linalg.norm(G.mat_to_axisangle(G.rot_z(g.yaw) @ G.R_DOWN @ sc.hand_R().T)) > 0.5
    with ctx.phase("reach", obj=obj), fast_rotation(ctx, 0.09 if tilted else ctx.servo.limits.rot_vmax):
        if not segment_clear(ctx, start, above, hang=0.03, exclude=(obj,)):
            z_travel = max(above[2], travel_height(ctx, start, above, hang=0.03, exclude=(obj,)))
            # from a horizontal hand (a drawer's handle just let go): around / over what is in the way only as
            # far as needed, turning on the way (instead of up to the safe height, across, down)
            # (the fingers more than ~30 deg off pointing down: not a mere yaw turn)
            horizontal = float(sc.hand_R()[2, 2]) > -np.cos(0.5)
            via = via_point(ctx, start, above, 0.03, (obj,), z_travel) if horizontal else None
            if via is not None:
                ctx.move(via, g.yaw, tol=0.03, rot_tol=np.pi, settle=False, max_steps=50)
            else:
                if start[2] < z_travel - 0.02:
                    ctx.move(
                        [start[0], start[1], z_travel],
                        g.yaw,
                        tol=0.03,
                        rot_tol=np.pi,
                        settle=False,
                        max_steps=40,
                    )
                ctx.move(
                    [above[0], above[1], max(above[2], z_travel)], g.yaw, tol=0.03, rot_tol=0.3, settle=False
                )
        ctx.move(above, g.yaw, tol=0.006, max_steps=60)
    with ctx.phase("descend", obj=obj) as ph:
        # blocked: the grip site stays above the object's top (the finger pads barely reach it)
        block_z = max(gpos[2] + 0.012, float(sc.box(obj).hi[2]) - 0.004)
        if not descend_to(ctx, gpos, g.yaw, block_z):
            ph["blocked"] = True
            return False, "the hand stalled above the grasp"
    with ctx.phase("grasp", obj=obj):
        ctx.set_gripper(CLOSE, min_steps=6, max_steps=16)
    with ctx.phase("lift", obj=obj) as ph:
        p = sc.eef_pos()
        z_obj = float(sc.pos(obj)[2])
        ctx.move(p + [0, 0, 0.06], g.yaw, tol=0.01, vmax=0.008, settle=False, max_steps=30)
        width = sc.gripper_width()
        rise_hand = float(sc.eef_pos()[2] - p[2])
        rise_obj = float(sc.pos(obj)[2]) - z_obj
        ph.update(width=round(width, 4), rise=round(rise_obj, 4))
        # fingers (almost) shut and the object left behind: a miss. A thin rim squeezed to < 4 mm that rises
        # with the hand is held.
        if width < 0.004 and rise_obj < 0.5 * rise_hand:
            return False, "gripper closed on nothing"
    return True, ""


def lower_until_supported(
    ctx: Context, dest: np.ndarray, yaw: float, obj: str, support_z: float, max_steps: int = 60
) -> None:
    """Lowers the held object toward ``dest`` and stops early once it rests on its support (it stops sinking
    within 6 cm of ``support_z`` although the hand is still being driven down). Stalled higher up, it keeps
    pressing, which seats an object that caught on a rim."""
    sc = ctx.scene
    target_R = G.rot_z(yaw) @ G.R_DOWN
    zs = []
    for _ in range(max_steps):
        err = np.linalg.norm(dest - sc.eef_pos())
        rerr = np.linalg.norm(G.mat_to_axisangle(target_R @ sc.hand_R().T))
        if err < 0.005 and rerr < 0.06 and np.linalg.norm(ctx.servo.prev[:3]) < 0.25:
            return
        ctx.servo_step(dest, yaw, 0.007)
        zs.append(float(sc.pos(obj)[2]))
        if (
            len(zs) >= 6
            and zs[-5] - zs[-1] < 0.001
            and sc.eef_pos()[2] > dest[2] + 0.004
            and sc.box(obj).lo[2] < support_z + 0.06
        ):
            return


def place(
    ctx: Context,
    obj: str,
    xy: np.ndarray,
    support_z: float,
    mode: str,
    exclude: tuple[str, ...],
    drop: float | None = None,
    min_z: float = -np.inf,
    region_half: np.ndarray | None = None,
) -> None:
    """Carries the held ``obj`` so its origin ends above ``xy`` and releases it with its bottom ``drop``
    above ``support_z`` (default ``ctx.place_drop``). With ``region_half`` (the target box's world x/y half
    extents) the hand turns a quarter turn on the way when that makes the object's footprint fit the box (a
    book into a slot)."""
    sc = ctx.scene
    drop = ctx.place_drop if drop is None else drop
    yaw = ctx.current_yaw()
    if region_half is not None:
        _, ext, _, u = footprint(sc.points(obj))
        w = np.array([-u[1], u[0]])

        def overhang(rot: float) -> float:
            R2 = G.rot_z(rot)[:2, :2]
            span = np.abs(R2 @ u) * ext[0] + np.abs(R2 @ w) * ext[1]
            return float(np.maximum(span - 2 * np.asarray(region_half)[:2], 0).sum())

        if overhang(np.pi / 2) + 0.01 < overhang(0.0):
            yaw = min(yaw + np.pi / 2, yaw - np.pi / 2, key=abs)
    with ctx.phase("carry", obj=obj, mode=mode):
        eef = sc.eef_pos()
        off = eef - sc.pos(obj)
        hang = eef[2] - sc.box(obj).lo[2]
        dest = np.array([xy[0] + off[0], xy[1] + off[1], support_z + hang + drop])
        z_travel = travel_height(ctx, eef, dest, hang=hang, exclude=(obj, *exclude), margin=0.035)
        z_travel = max(z_travel, dest[2] + 0.05)
        if eef[2] < z_travel - 0.01:
            ctx.move([eef[0], eef[1], z_travel], yaw, tol=0.03, settle=False, max_steps=40)
        ctx.move([dest[0], dest[1], z_travel], yaw, tol=0.025, settle=False, max_steps=80)
        # re-aim with the in-hand offset measured now (the object may have slipped or swung)
        eef = sc.eef_pos()
        off = eef - sc.pos(obj)
        hang = eef[2] - sc.box(obj).lo[2]
        dest = np.array([xy[0] + off[0], xy[1] + off[1], max(support_z + hang + drop, min_z)])
        ctx.move([dest[0], dest[1], z_travel], yaw, tol=0.006, max_steps=40)
    with ctx.phase("lower", obj=obj):
        lower_until_supported(ctx, dest, yaw, obj, support_z)
    with ctx.phase("release", obj=obj):
        ctx.set_gripper(OPEN, min_steps=4, max_steps=10)
    with ctx.phase("retreat", obj=obj):
        p = sc.eef_pos()
        ctx.move(p + [0, 0, 0.08], yaw, tol=0.02, settle=False, max_steps=25)


# ------------------------------------------------------------------------------------------------------
# Articulated fixtures: drawers (slide joints), knobs (hinges), pushing
# ------------------------------------------------------------------------------------------------------


def horizontal_R(approach: np.ndarray) -> np.ndarray:
    """Hand orientation pointing horizontally along ``approach`` with the closing axis vertical."""
    z = np.array([approach[0], approach[1], 0.0])
    z /= np.linalg.norm(z)
    y = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def move_R(
    ctx: Context,
    target_pos,
    target_R: np.ndarray,
    tol: float = 0.006,
    rot_tol: float = 0.06,
    max_steps: int = 90,
    vmax: float | None = None,
    settle: bool = True,
) -> bool:
    target_pos = np.asarray(target_pos, dtype=np.float64)
    for _ in range(max_steps):
        sc = ctx.scene
        err = np.linalg.norm(target_pos - sc.eef_pos())
        rerr = np.linalg.norm(G.mat_to_axisangle(target_R @ sc.hand_R().T))
        slow = (not settle) or np.linalg.norm(ctx.servo.prev[:3]) < 0.25
        if err < tol and rerr < rot_tol and slow:
            return True
        v = (vmax or ctx.servo.limits.vmax) * ctx.speed_scale
        a = ctx.servo.action(sc.eef_pos(), sc.hand_R(), target_pos, target_R, ctx.grip_cmd, vmax=v)
        ctx.step(a)
    return False


def hold_R(ctx: Context, R: np.ndarray, steps: int, grip: float) -> None:
    ctx.grip_cmd = grip
    pos = ctx.scene.eef_pos()
    for _ in range(steps):
        a = ctx.servo.action(ctx.scene.eef_pos(), ctx.scene.hand_R(), pos, R, ctx.grip_cmd)
        ctx.step(a)


def drawer_geometry(ctx: Context, joint: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(handle centre, pull direction (unit, world), q) of a drawer slide joint."""
    env, m, d = ctx.env, ctx.scene.m, ctx.scene.d
    info = env.joint_info(joint)
    body = int(m.jnt_bodyid[m.joint(joint).id])
    # opening moves q toward the far end of the range away from 0
    rng = info["range"]
    sign = -1.0 if abs(rng[0]) > abs(rng[1]) else 1.0
    pull = info["axis"] * sign
    geoms = G.collision_geoms(m, body)
    best, best_p = None, -np.inf
    for g in geoms:
        pts = G.geoms_points(m, d, [g])
        p = float((pts @ pull).max())
        if p > best_p + 1e-6:
            best, best_p = pts, p
    handle = (best.min(0) + best.max(0)) / 2
    return handle, pull, info["qpos"]


def slide_target_joint(ctx: Context, name: str) -> str:
    env = ctx.env
    if name in env.site_names():
        joints = env.site_info(name)["joints"]
    else:
        joints = env.object_joints(name)
    if not joints:
        raise PrimitiveFailed(f"{name} has no joint to actuate")
    return joints[0]


@contextlib.contextmanager
def fast_rotation(ctx: Context, rot_vmax: float = 0.09):
    """Lets the servo turn the hand faster (rad/step) for a while: reorienting to a horizontal grasp."""
    old = ctx.servo.limits.rot_vmax
    ctx.servo.limits.rot_vmax = rot_vmax
    try:
        yield
    finally:
        ctx.servo.limits.rot_vmax = old


def open_drawer(ctx: Context, name: str, travel: float = 0.17) -> None:
    """Pinches the drawer's handle bar with a horizontal hand (closing axis vertical) and pulls it open. The
    hand turns horizontal while it travels to the handle."""
    joint = slide_target_joint(ctx, name)
    handle, pull, _ = drawer_geometry(ctx, joint)
    R = horizontal_R(-pull)
    sc = ctx.scene
    rng = ctx.env.joint_info(joint)["range"]
    q_open = 0.92 * (rng[0] if abs(rng[0]) > abs(rng[1]) else rng[1])
    with ctx.phase("reach_handle", joint=joint):
        ctx.grip_cmd = OPEN
        start = sc.eef_pos()
        pre = handle + pull * 0.06
        with fast_rotation(ctx):
            if start[2] < pre[2] - 0.03:
                move_R(
                    ctx,
                    [start[0], start[1], pre[2] + 0.02],
                    R,
                    tol=0.03,
                    rot_tol=0.5,
                    settle=False,
                    max_steps=40,
                )
            move_R(ctx, pre, R, tol=0.02, rot_tol=0.1, settle=False, max_steps=70)
            move_R(ctx, handle + pull * 0.005, R, tol=0.005, vmax=0.008, max_steps=40)
    with ctx.phase("grasp_handle", joint=joint):
        hold_R(ctx, R, 6, CLOSE)
    with ctx.phase("pull", joint=joint):
        goal = sc.eef_pos() + pull * travel
        for _ in range(60):
            q = ctx.env.joint_info(joint)["qpos"]
            if abs(q) >= abs(q_open):
                break
            ctx.step(
                ctx.servo.action(
                    sc.eef_pos(), sc.hand_R(), goal, R, ctx.grip_cmd, vmax=0.011 * ctx.speed_scale
                )
            )
    with ctx.phase("release_handle", joint=joint):
        hold_R(ctx, R, 4, OPEN)
        # back along the pull, clear of the handle (where the next reach may start from)
        move_R(ctx, sc.eef_pos() + pull * 0.085 + [0, 0, 0.02], R, tol=0.015, settle=False, max_steps=20)


def tilted_down_R(push: np.ndarray, tilt: float, ref_yaw: float) -> np.ndarray:
    """A downward hand with its closing axis horizontal across ``push`` and its fingers tilted ``tilt`` rad
    toward ``push``: the fingertips lead the palm, so they reach a face flush with a wall above it."""
    lateral = np.array([-push[1], push[0]])
    R0 = G.rot_z(yaw_for_axis(lateral, ref_yaw)) @ G.R_DOWN
    c = R0[:, 1]
    R = G.rot_axis(c, tilt) @ R0
    if float(R[:2, 2] @ push[:2]) < 0:
        R = G.rot_axis(c, -tilt) @ R0
    return R


def close_drawer(ctx: Context, name: str, tilt: float = np.deg2rad(45)) -> None:
    """Pushes an open drawer shut with the closed fingertips on its front, the hand pointing down and tilted
    toward the cabinet (a horizontal hand would need room below the bottom drawer, an upright one hits the
    shelf above it in the last centimetres)."""
    joint = slide_target_joint(ctx, name)
    handle, pull, q = drawer_geometry(ctx, joint)
    m, d = ctx.scene.m, ctx.scene.d
    body = int(m.jnt_bodyid[m.joint(joint).id])
    pts = G.geoms_points(m, d, G.collision_geoms(m, body))
    front = float((pts @ pull).max())
    push_dir = -np.asarray(pull, dtype=np.float64)
    R = tilted_down_R(push_dir, tilt, ctx.current_yaw())
    sc = ctx.scene
    # the fingertips lead the grip site by ~1.8 cm along the push at this tilt
    start = handle + pull * (front - float(handle @ pull) + 0.03)
    start[2] = handle[2]
    with ctx.phase("reach_drawer", joint=joint):
        ctx.grip_cmd = CLOSE
        cur = sc.eef_pos()
        z_up = max(cur[2], start[2] + 0.08)
        move_R(ctx, [start[0], start[1], z_up], R, tol=0.02, rot_tol=0.15, settle=False, max_steps=60)
        move_R(ctx, start, R, tol=0.008, max_steps=40)
    with ctx.phase("push_drawer", joint=joint):
        push_to = start + push_dir * (abs(q) + 0.03 + 0.005)
        for _ in range(70):
            if ctx.env.joint_info(joint)["qpos"] > -0.002:
                break
            ctx.step(
                ctx.servo.action(
                    sc.eef_pos(), sc.hand_R(), push_to, R, ctx.grip_cmd, vmax=0.009 * ctx.speed_scale
                )
            )
    with ctx.phase("retreat", joint=joint):
        move_R(ctx, sc.eef_pos() + pull * 0.05 + [0, 0, 0.04], R, tol=0.02, settle=False, max_steps=20)


def door_geometry(ctx: Context, joint: str) -> tuple[np.ndarray, np.ndarray, float, float, float, float]:
    """(hinge xy, door direction u (unit xy, hinge -> door centre), door length, z_lo, z_hi, closing sign) of
    a
    vertical-axis hinged door; the closing sign is the direction q must move toward 0."""
    env, m, d = ctx.env, ctx.scene.m, ctx.scene.d
    info = env.joint_info(joint)
    body = int(m.jnt_bodyid[m.joint(joint).id])
    pts = G.geoms_points(m, d, G.collision_geoms(m, body))
    hinge = info["anchor"][:2]
    rel = pts[:, :2] - hinge
    c = rel.mean(0)
    u = c / np.linalg.norm(c)
    length = float((rel @ u).max())
    sign = 1.0 if info["qpos"] < 0 else -1.0
    sign *= 1.0 if info["axis"][2] >= 0 else -1.0
    return hinge, u, length, float(pts[:, 2].min()), float(pts[:, 2].max()), sign


def door_frame(u: np.ndarray, sign: float, q0: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """(door direction, door motion direction while closing), unit xy, of a hinged door at joint angle ``q``
    whose direction was ``u`` at ``q0`` (``sign`` from :func:`door_geometry`)."""
    uq = G.rot_z(sign * (abs(q0) - abs(q)))[:2, :2] @ u
    vq = sign * np.array([-uq[1], uq[0]])
    return uq, vq


def close_door(ctx: Context, name: str, lead: float = 0.3, tol: float = 0.004) -> None:
    """Sweeps a vertical-axis hinged door (a microwave's) shut: the closed fingers, pointing down, press on
    the
    door's face about 60 % of the way out from the hinge and follow it around the hinge as it turns."""
    env = ctx.env
    joint = slide_target_joint(ctx, name)
    hinge, u, length, z_lo, z_hi, sign = door_geometry(ctx, joint)
    q0 = env.joint_info(joint)["qpos"]
    rho = 0.6 * length
    z = z_lo + 0.45 * (z_hi - z_lo)
    sc = ctx.scene

    def frame(q: float) -> tuple[np.ndarray, np.ndarray]:
        return door_frame(u, sign, q0, q)

    def pusher(q: float, ahead: float, off: float) -> np.ndarray:
        uq, vq = frame(q)
        ua = G.rot_z(sign * ahead)[:2, :2] @ uq
        va = G.rot_z(sign * ahead)[:2, :2] @ vq
        xy = hinge + rho * ua - off * va
        return np.array([xy[0], xy[1], z])

    ctx.grip_cmd = CLOSE
    with ctx.phase("reach_door", joint=joint):
        start = pusher(q0, 0.0, 0.045)
        uq, _ = frame(q0)
        yaw = yaw_for_axis(uq, ctx.current_yaw())
        above = start + [0, 0, z_hi - z + 0.05]
        ctx.move(above, yaw, tol=0.02, settle=False, max_steps=70)
        ctx.move(start, yaw, tol=0.01, vmax=0.009, max_steps=40)
    with ctx.phase("sweep_door", joint=joint):
        for _ in range(90):
            q = env.joint_info(joint)["qpos"]
            if q * np.sign(q0) < tol:  # at (or pushed just past) the closed end
                break
            uq, _ = frame(q)
            yaw = yaw_for_axis(uq, ctx.current_yaw())
            ctx.servo_step(pusher(q, lead, 0.02), yaw, vmax=0.009)
    with ctx.phase("retreat", joint=joint):
        _, vq = frame(env.joint_info(joint)["qpos"])
        ctx.move(
            sc.eef_pos() - np.r_[vq * 0.04, 0] + [0, 0, 0.04], None, tol=0.02, settle=False, max_steps=20
        )


def turn_knob(ctx: Context, name: str, angle: float = 0.9) -> None:
    """Grasps a vertical-axis knob at its centre from above and twists it by ``angle`` (about +z)."""
    env, m, d = ctx.env, ctx.scene.m, ctx.scene.d
    joint = env.object_joints(name)[0]
    body = int(m.jnt_bodyid[m.joint(joint).id])
    pts = G.geoms_points(m, d, G.collision_geoms(m, body))
    ctr = (pts.min(0) + pts.max(0)) / 2
    # the ridge (the knob's top 2 cm): pinch across its narrow side at the knob's centre
    _, _, _, u = footprint(pts[pts[:, 2] > pts[:, 2].max() - 0.02])
    centre = np.array([ctr[0], ctr[1], pts[:, 2].max() - 0.014])
    yaw = yaw_for_axis(u, ctx.current_yaw())
    sc = ctx.scene
    with ctx.phase("reach_knob", joint=joint):
        ctx.grip_cmd = OPEN
        ctx.move(centre + [0, 0, 0.08], yaw, tol=0.008, max_steps=80)
        ctx.move(centre, yaw, tol=0.004, vmax=0.006, max_steps=50)
    with ctx.phase("grasp_knob", joint=joint):
        ctx.set_gripper(CLOSE, min_steps=5, max_steps=12)
    with ctx.phase("twist", joint=joint):
        target_yaw = yaw + angle
        p = sc.eef_pos()
        for _ in range(40):
            if env.joint_info(joint)["qpos"] > 0.55 and abs(ctx.current_yaw() - target_yaw) < 0.2:
                break
            ctx.servo_step(p, target_yaw)
    with ctx.phase("release_knob", joint=joint):
        ctx.set_gripper(OPEN, min_steps=4, max_steps=8)
        ctx.move(sc.eef_pos() + [0, 0, 0.06], None, tol=0.02, settle=False, max_steps=20)


def push_straight(ctx: Context, obj: str, d: np.ndarray, dist: float) -> None:
    """Pushes ``obj`` by ``dist`` metres along the horizontal unit vector ``d``: closed fingers against its
    side
    at mid-height, the hand's wide side across the push."""
    sc = ctx.scene
    d = np.asarray(d, dtype=np.float64)[:2]
    d = d / np.linalg.norm(d)
    pts = sc.points(obj)
    box = G.Box(pts.min(0), pts.max(0))
    p0 = sc.pos(obj)
    back = float(((pts[:, :2] - p0[:2]) @ -d).max())  # the object's extent behind its origin
    z = box.lo[2] + 0.5 * box.size[2]
    yaw = yaw_for_axis(np.array([-d[1], d[0]]), ctx.current_yaw())
    start = np.array([p0[0] - d[0] * (back + 0.02), p0[1] - d[1] * (back + 0.02), z])
    ctx.grip_cmd = CLOSE
    with ctx.phase("push_reach", obj=obj):
        cur = sc.eef_pos()
        above = start + [0, 0, max(0.06, box.hi[2] - z + 0.03)]
        if not segment_clear(ctx, cur, above, hang=0.03, exclude=(obj,)):
            z_travel = max(above[2], travel_height(ctx, cur, above, hang=0.03, exclude=(obj,)))
            ctx.move([above[0], above[1], z_travel], yaw, tol=0.03, settle=False, max_steps=60)
        ctx.move(above, yaw, tol=0.02, settle=False, max_steps=60)
        ctx.move(start, yaw, tol=0.006, vmax=0.009, max_steps=40)
    with ctx.phase("push", obj=obj):
        goal = start + np.r_[d * (dist + 0.012), 0.0]
        for _ in range(40):
            if float((sc.pos(obj)[:2] - p0[:2]) @ d) >= dist - 0.003:
                break
            ctx.servo_step(goal, yaw, vmax=0.010)
    with ctx.phase("push_retreat", obj=obj):
        ctx.move(sc.eef_pos() - np.r_[d * 0.015, 0] + [0, 0, 0.05], yaw, tol=0.03, settle=False, max_steps=12)


def slide_pinched(ctx: Context, obj: str, xy: np.ndarray, tol: float = 0.012) -> bool:
    """Moves a flat dish (a plate) over the table: pinches its rim low (one finger inside, one outside),
    slides it to ``xy`` without lifting it and lets go. Pushing it with a closed hand needs room on the far
    side of the dish (often a fixture, or out of reach) and rides over the low, sloped rim.

    Returns False (nothing done) when no rim point can be reached without collisions."""
    sc = ctx.scene
    xy = np.asarray(xy, dtype=np.float64)
    p0 = sc.pos(obj)
    e0 = xy - p0[:2]
    if np.linalg.norm(e0) < tol:
        return True
    d_goal = e0 / np.linalg.norm(e0)
    pts = sc.points(obj)
    box = G.Box(pts.min(0), pts.max(0))
    ctr = box.center
    z = box.lo[2] + 0.016  # finger bottoms ~3 mm above the table, pads over the rim's lower half
    boxes = sc.obstacle_boxes(exclude=(obj,))
    ref = ctx.current_yaw()
    cands = []
    for k in range(16):
        ang = 2 * np.pi * k / 16
        d = np.array([np.cos(ang), np.sin(ang)])
        r = float(((pts[:, :2] - ctr[:2]) @ d).max())
        pos = np.array([ctr[0] + d[0] * (r - 0.011), ctr[1] + d[1] * (r - 0.011), z])
        yaw = yaw_for_axis(d, ref)
        # the hand moves with the dish: check it at the start and at the goal
        end = pos + np.r_[e0, 0.0]
        n = sum(
            sc.hand_collisions(q + [0, 0, dz], yaw, exclude=(obj,), boxes=boxes)
            for q in (pos, end)
            for dz in (0.006, 0.04, 0.10)
        )
        # prefer the rim facing the robot (-x), short wrist turns, and the side the dish moves away from
        cost = 0.3 * (d[0] + 1) + 0.2 * abs(yaw - ref) + 0.2 * float(d @ d_goal)
        cands.append((n > 0, cost, pos, yaw, k))
    cands.sort(key=lambda c: (c[0], c[1]))
    blocked, _, pos, yaw, k = cands[0]
    if blocked:
        return False
    with ctx.phase("slide_reach", obj=obj, rim=k):
        ctx.grip_cmd = OPEN
        start = sc.eef_pos()
        above = pos + [0, 0, 0.07]
        z_travel = max(above[2], travel_height(ctx, start, above, hang=0.03, exclude=(obj,)))
        if start[2] < z_travel - 0.02:
            ctx.move([start[0], start[1], z_travel], yaw, tol=0.02, settle=False, max_steps=40)
        ctx.move([above[0], above[1], max(above[2], z_travel)], yaw, tol=0.01, settle=False)
        ctx.move(above, yaw, tol=0.006, max_steps=40)
        ctx.move(pos, yaw, tol=0.004, vmax=0.007, max_steps=50)
    with ctx.phase("slide_pinch", obj=obj):
        ctx.set_gripper(CLOSE, min_steps=5, max_steps=14)
    with ctx.phase("slide", obj=obj):
        for _ in range(90):
            p = sc.pos(obj)
            e = xy - p[:2]
            if np.linalg.norm(e) < tol:
                break
            eef = sc.eef_pos()
            ctx.servo_step(np.array([eef[0] + e[0], eef[1] + e[1], z]), yaw, vmax=0.009)
        ctx.hold(3)
    with ctx.phase("slide_release", obj=obj):
        ctx.set_gripper(OPEN, min_steps=4, max_steps=10)
        ctx.move(sc.eef_pos() + [0, 0, 0.07], yaw, tol=0.02, settle=False, max_steps=25)
    return True


def push(ctx: Context, obj: str, xy: np.ndarray, tol: float = 0.012, legs: int = 3) -> None:
    """Pushes ``obj`` over the table until its origin is within ``tol`` of ``xy`` (closed gripper, fingertips
    low). Each leg pushes from the collision-free side closest to "straight behind" the object."""
    sc = ctx.scene
    xy = np.asarray(xy, dtype=np.float64)
    ctx.grip_cmd = CLOSE
    for leg in range(legs):
        p0 = sc.pos(obj)
        e0 = xy - p0[:2]
        if np.linalg.norm(e0) < tol:
            break
        d0 = e0 / np.linalg.norm(e0)
        r = float(np.max(np.linalg.norm(sc.points(obj)[:, :2] - p0[:2], axis=1)))
        z = sc.box(obj).lo[2] + 0.02
        boxes = sc.obstacle_boxes(exclude=(obj,))
        choice = None
        for th in np.deg2rad([0, 20, -20, 40, -40, 60, -60, 80, -80]):
            d = G.rot_z(th)[:2, :2] @ d0
            start = np.array([p0[0] - d[0] * (r + 0.02), p0[1] - d[1] * (r + 0.02), z])
            yaw = yaw_for_axis(np.array([-d[1], d[0]]), ctx.current_yaw())
            n = sum(
                sc.hand_collisions(start + [0, 0, dz], yaw, exclude=(obj,), width=0.0, boxes=boxes)
                for dz in (0.0, 0.05, 0.10)
            )
            if n == 0:
                choice = (d, start, yaw, th)
                break
        if choice is None:
            raise PrimitiveFailed(f"no collision-free side to push {obj} from")
        d, start, yaw, th = choice
        with ctx.phase("push_reach", obj=obj, leg=leg, angle=round(float(th), 2)):
            ctx.move(start + [0, 0, 0.10], yaw, tol=0.01, max_steps=80)
            ctx.move(start, yaw, tol=0.01, vmax=0.007, max_steps=40)
        with ctx.phase("push", obj=obj, leg=leg):
            goal_along = float(e0 @ d)  # how far this direction takes the object toward the goal
            for _ in range(100):
                p = sc.pos(obj)
                e = xy - p[:2]
                if np.linalg.norm(e) < tol or float((p[:2] - p0[:2]) @ d) >= goal_along - 0.005:
                    break
                behind = p[:2] - d * (r + 0.005)
                tgt = np.array([behind[0] + d[0] * 0.06, behind[1] + d[1] * 0.06, z])
                ctx.servo_step(tgt, yaw, vmax=0.007)
        with ctx.phase("push_retreat", obj=obj, leg=leg):
            ctx.move(
                sc.eef_pos() - np.r_[d * 0.02, 0] + [0, 0, 0.08], yaw, tol=0.02, settle=False, max_steps=20
            )

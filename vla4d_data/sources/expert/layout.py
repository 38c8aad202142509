"""Initial layouts: seeded reset, perturbation within the BDDL regions, overlap rejection, settling.

The perturbation is part of producing the initial state (the only place the expert sets a state): after
``env.reset(seed)`` every object that BDDL puts on a region with ranges (and whatever is stacked on it) is
moved to a uniform random xy inside that region (``region_scale`` widens every region about its centre:
1.75 makes the layouts spread as LIBERO's benchmark init states do, see ``scaled_rect``); the
layout is rejected and resampled when objects then penetrate each other or move more than
``MAX_SETTLE_SHIFT`` while settling. The ``SETTLE_STEPS`` no-op steps (arm still, gripper open) run before
the demo's recorded part: a demo's states[0] is the settled state.
"""

from __future__ import annotations

import numpy as np

SETTLE_STEPS = 20
MAX_SETTLE_SHIFT = 0.012  # m an object may move horizontally while settling
MAX_PENETRATION = 0.003  # m of allowed object-object penetration right after the perturbation
NOOP = np.array([0, 0, 0, 0, 0, 0, -1.0])


def scaled_rect(rect: np.ndarray, scale: float) -> np.ndarray:
    """``rect`` ([x0, y0, x1, y1]) widened (scale > 1) or narrowed about its centre; scale 1 returns it as is
    (bit for bit: the default demos keep their bytes).

    The scale that makes our layouts spread (at least) as LIBERO's benchmark init states do: the
    libero_spatial plate has std ~9 mm over the 50 init states of tasks 4, 6 and 9 vs 4.5-6.7 mm in layouts
    sampled in the BDDL rects (benchmarks/layout_spread.py). The cause is LIBERO's own placement sampler:
    TableRegionSampler has ensure_object_boundary_in_range=True, so it draws x in uniform(x0 + r, x1 - r)
    with r the object's horizontal radius (0.025 m for the plate, bowls, ramekin, cookie box) on 0.02 m wide
    regions: numpy's uniform(low > high) samples the reversed interval, 2r - w = 0.03 m wide (std 8.7 mm),
    1.5x the rect. 1.75 (std 10.1 mm) was chosen from the test states' spread before that cause was found."""
    if scale == 1.0:
        return rect
    c = (rect[:2] + rect[2:]) / 2
    h = (rect[2:] - rect[:2]) / 2 * float(scale)
    return np.concatenate([c - h, c + h])


def _free_qpos_adr(env, body: str) -> int | None:
    m = env.model
    b = m.body(body).id
    if m.body_jntnum[b] < 1:
        return None
    j = int(m.body_jntadr[b])
    return int(m.jnt_qposadr[j]) if int(m.jnt_type[j]) == 0 else None


def _object_contacts(env, bodies: dict[str, str], allowed: set[frozenset]) -> float:
    """Deepest penetration between two distinct movable objects not allowed to touch."""
    m, d = env.model, env.data
    root_of = {}
    for name, body in bodies.items():
        root_of[m.body(body).id] = name
    worst = 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        b1 = int(m.body_rootid[m.geom_bodyid[c.geom1]])
        b2 = int(m.body_rootid[m.geom_bodyid[c.geom2]])
        n1, n2 = root_of.get(b1), root_of.get(b2)
        if n1 is None or n2 is None or n1 == n2 or frozenset((n1, n2)) in allowed:
            continue
        worst = max(worst, -float(c.dist))
    return worst


def region_rects(env) -> dict[str, tuple[str, np.ndarray]]:
    """Object -> (region name, [x0, y0, x1, y1] world rect) for init predicates On(obj,
    region-with-ranges)."""
    regions = env.regions()
    bodies = {**env.fixture_bodies(), **env.object_bodies()}
    out = {}
    for pred in env.initial_predicates():
        if pred[0].lower() != "on" or pred[2] not in regions:
            continue
        r = regions[pred[2]]
        if not r["ranges"]:
            continue
        tb = bodies.get(r["target"]) or ("table" if r["target"] == "main_table" else r["target"])
        try:
            base, _ = env.body_pose(tb)
        except KeyError:  # e.g. the floor of libero_object scenes: ranges are world xy
            base = np.zeros(3)
        x0, y0, x1, y1 = r["ranges"][0]
        out[pred[1]] = (pred[2], np.array([base[0] + x0, base[1] + y0, base[0] + x1, base[1] + y1]))
    return out


def stacked_on(env) -> dict[str, list[str]]:
    """base object -> objects BDDL puts on / in it (they move with it)."""
    objs = env.object_bodies()
    out: dict[str, list[str]] = {}
    for pred in env.initial_predicates():
        if pred[0].lower() in ("on", "in") and pred[1] in objs and pred[2] in objs:
            out.setdefault(pred[2], []).append(pred[1])
    return out


def prepare_layout(
    env,
    seed: int,
    rng: np.random.Generator,
    perturb: bool = True,
    max_tries: int = 12,
    region_scale: float = 1.0,
) -> dict:
    """Resets ``env`` to a new seeded layout, perturbs it (uniform in each BDDL region, widened by
    ``region_scale`` about its centre), settles it; returns the layout info."""
    if not region_scale > 0:
        raise ValueError(f"region_scale must be > 0, got {region_scale}")
    env.reset(seed)
    objs = env.object_bodies()
    rects = region_rects(env)
    stacks = stacked_on(env)
    allowed = {frozenset((a, b)) for b, on in stacks.items() for a in on}
    base_state = env.get_state()
    info: dict = {"seed": int(seed), "perturbed": {}, "tries": 0, "settle_steps": SETTLE_STEPS}
    if region_scale != 1.0:
        info["region_scale"] = float(region_scale)
    for attempt in range(max_tries):
        info["tries"] = attempt + 1
        state = base_state.copy()
        shifts: dict[str, list[float]] = {}
        if perturb:
            for name, (region, rect) in rects.items():
                adr = _free_qpos_adr(env, objs[name]) if name in objs else None
                if adr is None:
                    continue
                cur = state[1 + adr : 1 + adr + 2]
                if np.any(cur < rect[:2] - 0.03) or np.any(cur > rect[2:] + 0.03):
                    continue  # the region's frame does not match the reset's placement: leave it
                r = scaled_rect(rect, region_scale)
                new = np.array([rng.uniform(r[0], r[2]), rng.uniform(r[1], r[3])])
                delta = new - cur
                moved = [name, *stacks.get(name, [])]
                for other in moved:
                    a2 = _free_qpos_adr(env, objs[other])
                    if a2 is not None:
                        state[1 + a2 : 1 + a2 + 2] += delta
                shifts[name] = [round(float(x), 5) for x in delta]
            env.set_state(state)
        pen = _object_contacts(env, objs, allowed)
        if pen > MAX_PENETRATION:
            info.setdefault("rejected", []).append({"reason": "penetration", "depth": round(pen, 4)})
            continue
        before = {n: env.body_pose(b)[0][:2] for n, b in objs.items()}
        for _ in range(SETTLE_STEPS):
            env.step(NOOP)
        # objects spawn a few cm above their support and drop: only horizontal motion counts as a bad layout
        moved_far = {n: float(np.linalg.norm(env.body_pose(b)[0][:2] - before[n])) for n, b in objs.items()}
        worst = max(moved_far.values()) if moved_far else 0.0
        if worst > MAX_SETTLE_SHIFT and attempt < max_tries - 1:
            info.setdefault("rejected", []).append(
                {
                    "reason": "settle_shift",
                    "object": max(moved_far, key=moved_far.get),
                    "shift": round(worst, 4),
                }
            )
            env.set_state(base_state)
            continue
        info["perturbed"] = shifts
        info["max_settle_shift"] = round(worst, 5)
        break
    info["object_positions"] = {n: [round(float(x), 5) for x in env.body_pose(b)[0]] for n, b in objs.items()}
    return info

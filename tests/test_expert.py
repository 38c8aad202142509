"""Scripted expert checks in the real simulator (physics only). Each test stays under ~60 s here."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def spatial_env():
    from vla4d_data import sim

    env = sim.LiberoSim(sim.get_task("libero_spatial", 0), sim.SimConfig(render=False))
    yield env
    env.close()


@pytest.fixture(scope="module")
def spatial_demo(spatial_env):
    from vla4d_data.sources.expert import rollout

    return rollout(spatial_env, seed=7)


def test_rollout_succeeds_on_a_spatial_task(spatial_demo):
    r = spatial_demo
    assert r.success, r.info
    assert r.actions.shape == (len(r), 7) and r.states.shape[0] == len(r)
    assert r.actions.dtype == np.float64 and r.states.dtype == np.float64
    assert len(r) <= 220
    assert r.init_layout_info["seed"] == 7
    assert any(p["name"] == "grasp" for p in r.info["phases"])


def test_actions_bounded_and_smooth(spatial_demo):
    a = spatial_demo.actions
    assert np.all(np.abs(a) <= 1.0)
    assert np.all(np.isin(a[:, 6], (-1.0, 1.0)))  # a real gripper: open or close
    jerk = np.abs(np.diff(a[:, :6], axis=0))
    assert jerk.max() <= 0.12 + 1e-9


def test_rollout_is_deterministic(spatial_env, spatial_demo):
    from vla4d_data.sources.expert import rollout

    again = rollout(spatial_env, seed=7)
    np.testing.assert_array_equal(again.actions, spatial_demo.actions)
    np.testing.assert_array_equal(again.states, spatial_demo.states)
    assert again.success == spatial_demo.success


def test_open_loop_replay_reaches_success(spatial_env, spatial_demo):
    env, r = spatial_env, spatial_demo
    env.reset_from_xml(r.model_xml, r.states[0])
    np.testing.assert_array_equal(env.get_state(), r.states[0])
    for t, a in enumerate(r.actions):
        # Bit-exact: the expert records in the model rebuilt from its own XML, and reset_from_xml zeroes
        # robosuite's gripper command level, so the replay retraces the demo state for state.
        np.testing.assert_array_equal(env.get_state(), r.states[t], err_msg=f"step {t}")
        env.step(a)
    assert env.check_success()


def test_noise_injection_keeps_the_layout_records_the_labels_and_replays(spatial_env, spatial_demo):
    """``action_noise`` (DART): the seed's layout is the noiseless demo's; the executed actions are the
    expert's plus a position offset drawn every NOISE_HOLD steps and scaled by the distance to the servo's
    target (none close to it: grasps stay precise), rotation and gripper untouched; the expert's own commands
    come back as ``expert_actions``; and the executed actions still replay the recorded states."""
    from vla4d_data.sources.expert import rollout
    from vla4d_data.sources.expert.primitives import NOISE_HOLD

    env, clean = spatial_env, spatial_demo
    assert clean.expert_actions is None
    r = rollout(env, seed=7, action_noise=0.2)
    np.testing.assert_array_equal(r.states[0], clean.states[0])
    assert r.expert_actions.shape == r.actions.shape
    np.testing.assert_array_equal(r.actions[:, 3:], r.expert_actions[:, 3:])
    offset = r.actions[:, :3] - r.expert_actions[:, :3]
    size = np.linalg.norm(offset, axis=1)
    free = np.all(np.abs(r.actions[:, :3]) < 1.0, axis=1) & (size > 1e-9)  # noised, not bent by clipping
    for start in range(0, len(r), NOISE_HOLD):  # one direction per draw, only its gain changes
        unit = offset[start : start + NOISE_HOLD][free[start : start + NOISE_HOLD]]
        unit = unit / np.linalg.norm(unit, axis=1, keepdims=True)
        np.testing.assert_allclose(unit, np.broadcast_to(unit[:1], unit.shape), atol=1e-9)
    assert free.sum() > len(r) / 4 and (size == 0).sum() > 10  # noise in transit, none near the targets
    assert 0.1 < size.max() < 1.0
    assert np.abs(r.actions).max() <= 1.0
    env.reset_from_xml(r.model_xml, r.states[0])
    for t in range(40):
        np.testing.assert_array_equal(env.get_state(), r.states[t], err_msg=f"step {t}")
        env.step(r.actions[t])


def test_object_layout_perturbation_varies_target():
    from vla4d_data import sim
    from vla4d_data.sources.expert.layout import prepare_layout

    env = sim.LiberoSim(sim.get_task("libero_object", 0), sim.SimConfig(render=False))
    try:
        xy = []
        for seed in range(4):
            info = prepare_layout(env, seed, np.random.default_rng([seed, 0x5EED]))
            xy.append(info["object_positions"]["alphabet_soup_1"][:2])
            assert "alphabet_soup_1" in info["perturbed"]
        xy = np.asarray(xy)
        assert np.ptp(xy, axis=0).max() > 0.01  # the target moves by more than a centimetre across seeds
        assert np.all(np.abs(xy - [-0.12, -0.24]) < 0.03)  # ... but stays in its BDDL region
    finally:
        env.close()


def test_place_drop_zero_sets_the_bowl_down_near_the_plates_centre():
    """With the default ``place_drop`` (1 cm above the plate's rim height) the bowl drops and slides ~2 cm
    off the plate's centre on task 4, where LIBERO's ``On`` allows 3 cm; set down (``place_drop=0``) it stays
    within 1 cm, the episode still a success. Read as LIBERO reads it, body centres, after the scene rests."""
    from vla4d_data import sim
    from vla4d_data.sources.expert import rollout

    env = sim.LiberoSim(sim.get_task("libero_spatial", 4), sim.SimConfig(render=False))
    bodies = env.object_bodies()

    def offset(seed: int, drop: float) -> float:
        r = rollout(env, seed=seed, place_drop=drop)
        assert r.success, r.info
        env.set_state(r.states[-1])
        for _ in range(20):
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        xy = env.body_pose(bodies["akita_black_bowl_1"])[0][:2] - env.body_pose(bodies["plate_1"])[0][:2]
        return float(np.linalg.norm(xy))

    try:
        dropped, set_down = offset(2000, 0.01), offset(2000, 0.0)
        assert dropped > 0.012 and set_down < 0.01 and set_down < dropped - 0.005, (dropped, set_down)
    finally:
        env.close()


def test_region_scale_widens_the_layouts_about_the_region_centre():
    """`vla4d demos generate --layout-scale 1.75`: the plate of libero_spatial task 4 spreads wider than in
    the BDDL rect, centred as before, inside the widened rect; scale 1 is the rect itself."""
    from vla4d_data import sim
    from vla4d_data.sources.expert.layout import prepare_layout, region_rects, scaled_rect

    rect = np.array([0.0, 0.2, 0.02, 0.24])
    np.testing.assert_allclose(scaled_rect(rect, 1.0), rect)
    np.testing.assert_allclose(scaled_rect(rect, 2.0), [-0.01, 0.18, 0.03, 0.26])
    with pytest.raises(ValueError, match="region_scale must be > 0"):
        prepare_layout(None, 0, np.random.default_rng(0), region_scale=0)
    env = sim.LiberoSim(sim.get_task("libero_spatial", 4), sim.SimConfig(render=False))
    try:
        _, plate_rect = region_rects(env)["plate_1"]
        spread = {}
        for scale in (1.0, 1.75):
            xy = []
            for seed in range(8):
                info = prepare_layout(env, seed, np.random.default_rng([seed, 0x5EED]), region_scale=scale)
                assert "plate_1" in info["perturbed"] and info.get("region_scale", 1.0) == scale
                xy.append(info["object_positions"]["plate_1"][:2])
            xy = np.asarray(xy)
            wide = scaled_rect(plate_rect, scale)
            assert np.all(xy > wide[:2] - 0.013) and np.all(xy < wide[2:] + 0.013)  # + settling
            spread[scale] = xy.std(axis=0).mean()
        assert spread[1.75] > 1.3 * spread[1.0]
    finally:
        env.close()


def test_plan_orders_steps_and_gives_slots_on_a_shared_region():
    from vla4d_data.sources.expert.goals import plan_from_goal

    class FakeEnv:
        def object_bodies(self):
            return {"moka_pot_1": "m1", "moka_pot_2": "m2", "bowl_1": "b"}

        def site_info(self, name):
            return {"joints": ["drawer_joint"] if name == "cabinet_bottom_region" else []}

    goal = [
        ["on", "moka_pot_1", "stove_cook_region"],
        ["on", "moka_pot_2", "stove_cook_region"],
        ["turnon", "stove_1"],
        ["in", "bowl_1", "cabinet_bottom_region"],
        ["close", "cabinet_bottom_region"],
    ]
    steps = plan_from_goal(goal, FakeEnv())
    kinds = [s.kind for s in steps]
    assert kinds[0] in ("turn_on", "open") and kinds[-1] == "close"
    assert "open" in kinds and kinds.index("open") < kinds.index("place")
    slots = {s.obj: s.slot for s in steps if s.kind == "place"}
    assert slots["moka_pot_1"] == (0, 2) and slots["moka_pot_2"] == (1, 2)
    assert slots["bowl_1"] == (0, 1)


def test_microwave_cavity_is_entered_from_its_open_side():
    """The microwave's heating region is a roofed cavity open toward -y, too low for a top-down hand holding
    the
    mug: the planner picks a side insertion holding the mug's handle, with the mug ending inside the
    region."""
    from vla4d_data import sim
    from vla4d_data.sources.expert import inserting
    from vla4d_data.sources.expert import primitives as P
    from vla4d_data.sources.expert.layout import prepare_layout

    env = sim.LiberoSim(sim.get_task("libero_10", 9), sim.SimConfig(render=False))
    try:
        rng = np.random.default_rng([1000, 0x5EED])
        prepare_layout(env, 1000, rng)
        ctx = P.Context(env=env, rng=rng, max_steps=520)
        site, mug = "microwave_1_heating_region", "white_yellow_mug_1"
        cav = inserting.cavity(ctx, site)
        assert cav is not None and np.allclose(cav.d, [0, -1, 0])
        assert cav.floor < cav.ceil < cav.top
        plan = inserting.plan_side_insert(ctx, mug, site)
        assert plan is not None
        info = env.site_info(site)
        assert np.all(
            np.abs(plan["final_o"][:2] - info["pos"][:2]) < info["size"][:2]
        )  # origin in the region
        assert inserting.door_joint(ctx, site) == "microwave_1_microjoint"
        # a drawer's region is not a side-insertion cavity
        env2 = sim.LiberoSim(sim.get_task("libero_10", 3), sim.SimConfig(render=False))
        try:
            prepare_layout(env2, 1000, np.random.default_rng([1000, 0x5EED]))
            ctx2 = P.Context(env=env2, rng=np.random.default_rng(0), max_steps=520)
            assert inserting.cavity(ctx2, "white_cabinet_1_bottom_region") is None
        finally:
            env2.close()
    finally:
        env.close()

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
    from vla4d_data.expert import rollout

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
    from vla4d_data.expert import rollout

    again = rollout(spatial_env, seed=7)
    np.testing.assert_array_equal(again.actions, spatial_demo.actions)
    np.testing.assert_array_equal(again.states, spatial_demo.states)
    assert again.success == spatial_demo.success


def test_open_loop_replay_reaches_success(spatial_env, spatial_demo):
    env, r = spatial_env, spatial_demo
    env.reset_from_xml(r.model_xml, r.states[0])
    np.testing.assert_array_equal(env.get_state(), r.states[0])
    first = None
    for t, a in enumerate(r.actions):
        if t == 1:
            first = float(np.abs(env.get_state() - r.states[1]).max())
        env.step(a)
    # Not bit-exact: robosuite's gripper keeps a rate-limited internal command (-1 after the settle steps,
    # 0 after reset_from_xml), so the first steps differ by ~1e-4; the replay must still succeed.
    assert first is not None and first < 1e-2
    assert env.check_success()


def test_object_layout_perturbation_varies_target():
    from vla4d_data import sim
    from vla4d_data.expert.layout import prepare_layout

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

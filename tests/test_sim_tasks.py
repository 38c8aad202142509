"""The 40 tasks: the manifest matches the installed LIBERO, every task builds offline, lookups fail
clearly."""

from __future__ import annotations

import numpy as np
import pytest

from vla4d_data import sim
from vla4d_data.sim import catalog as tasks_manifest


def test_manifest_matches_installed_libero():
    assert tasks_manifest.load() == tasks_manifest.build_rows(), (
        "manifests/tasks.json is stale: regenerate with `make tasks-manifest`"
    )


def test_manifest_has_the_40_tasks():
    rows = tasks_manifest.load()
    assert len(rows) == 40
    for suite in sim.SUITES:
        suite_rows = [r for r in rows if r.suite == suite]
        assert [r.index for r in suite_rows] == list(range(10))
        limit = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}[suite]
        assert all(r.init_states == 50 and r.step_limit == limit for r in suite_rows)  # the field's limits
        assert all(r.language and r.bddl_file.endswith(".bddl") for r in suite_rows)


def test_lookup_by_index_and_name_agree():
    by_index = sim.get_task("libero_goal", 7)
    assert sim.get_task("libero_goal", "7") == by_index
    assert sim.get_task("libero_goal", by_index.name) == by_index
    assert by_index.name == "turn_on_the_stove"


def test_unknown_suite_lists_valid_suites():
    with pytest.raises(sim.SimError) as err:
        sim.get_task("libero_99", 0)
    assert all(s in str(err.value) for s in sim.SUITES)


def test_unknown_task_lists_valid_tasks():
    with pytest.raises(sim.SimError) as err:
        sim.get_task("libero_object", "pick_up_the_unicorn")
    msg = str(err.value)
    assert "pick_up_the_unicorn" in msg
    assert "pick_up_the_ketchup_and_place_it_in_the_basket" in msg
    with pytest.raises(sim.SimError, match="0-9"):
        sim.get_task("libero_object", 10)


@pytest.mark.slow
@pytest.mark.parametrize("suite", sim.SUITES)
def test_every_task_builds_and_resets_to_init_state_0(suite):
    rows = {r.name: r for r in tasks_manifest.load() if r.suite == suite}
    for spec in sim.list_tasks([suite]):
        with sim.LiberoSim(spec, sim.SimConfig(render=False)) as env:
            assert env.state_dim == rows[spec.name].state_dim, spec.name
            init = env.set_init_state(0)
            np.testing.assert_array_equal(env.get_state(), init)
            assert not env.check_success(), f"{spec.name} is already solved at init state 0"
            p = env.proprio()
            assert p.eef_pos.shape == (3,) and p.joint_pos.shape == (7,) and p.gripper_qpos.shape == (2,)
            assert abs(np.linalg.norm(p.eef_quat) - 1) < 1e-9
            env.step(np.zeros(7))  # physics runs
            assert np.isfinite(env.get_state()).all()


@pytest.mark.slow
def test_demo_model_from_another_machine_is_relocated_to_local_assets():
    """Official demos carry the recording machine's absolute asset paths: they must still restore."""
    spec = sim.get_task("libero_goal", 0)
    with sim.LiberoSim(spec, sim.SimConfig(render=False)) as env:
        env.reset(seed=1)
        xml, state = env.model_xml(), env.get_state()
        foreign = xml.replace(str(sim.assets_dir()), "/home/alice/LIBERO/libero/libero/assets")
        foreign = foreign.replace(
            str(sim.package_dir("robosuite")), "/opt/conda/lib/python3.8/site-packages/robosuite"
        )
        assert foreign != xml and "/home/alice/LIBERO" in foreign
        assert sim.relocate_assets(foreign) == xml
        env.reset_from_xml(foreign, state)
        np.testing.assert_array_equal(env.get_state(), state)


@pytest.mark.slow
def test_replay_after_reset_from_xml_does_not_depend_on_env_history():
    spec = sim.get_task("libero_spatial", 0)
    actions = np.tile([0.2, 0.0, -0.1, 0.0, 0.0, 0.0, 1.0], (8, 1))
    with sim.LiberoSim(spec, sim.SimConfig(render=False)) as env:
        env.reset(seed=4)
        xml, state = env.model_xml(), env.get_state()

        def replay():
            env.reset_from_xml(xml, state)
            for a in actions:
                env.step(a)
            return env.get_state()

        first = replay()
        for _ in range(3):  # leave the gripper half closed
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        np.testing.assert_array_equal(replay(), first)


@pytest.mark.slow
def test_seeded_reset_is_a_function_of_the_seed_not_of_earlier_resets():
    # libero_10 task 3 starts with a drawer state in its BDDL: LIBERO's property samplers used to pile up
    # with every hard reset, so the same seed drew a different layout each time (see LiberoSim._hard_reset).
    spec = sim.get_task("libero_10", 3)
    with sim.LiberoSim(spec, sim.SimConfig(render=False)) as env:
        first, xml = env.reset(seed=1001), env.model_xml()
        env.reset(seed=5)
        again = env.reset(seed=1001)
        np.testing.assert_array_equal(again, first)
        assert env.model_xml() == xml  # fixtures (model body poses) too
    with sim.LiberoSim(spec, sim.SimConfig(render=False)) as fresh:
        np.testing.assert_array_equal(fresh.reset(seed=1001), first)

"""Rendered frames show the visual object states LIBERO shows (issue: the stove's burner lost on restore).

LIBERO keeps the stove's flame in the model (a site's alpha), set by each scene's ``_post_process`` from the
stove's joint. A frame rendered right after its state is restored must show the flame exactly when the stove
is on, in both replay modes, and match LIBERO's own restore (``regenerate_obs_from_state``) pixel for pixel.
"""

from __future__ import annotations

import numpy as np
import pytest

from vla4d_data import sim
from vla4d_data.render.config import RenderConfig
from vla4d_data.render.renderer import render_demo
from vla4d_data.sources.demos import attempt_seed
from vla4d_data.sources.expert.rollout import rollout
from vla4d_data.sources.libero_hdf5 import open_demo_file
from vla4d_data.sources.scripted import write_demo_file

pytestmark = pytest.mark.slow

TURN_ON = 0.5  # FlatStove's default_turnon_ranges minimum (radians of its button joint)


@pytest.fixture(scope="module")
def stove_demo(tmp_path_factory):
    """A scripted-expert demo of libero_goal task 7, "turn on the stove" (the stove starts off)."""
    task = sim.get_task("libero_goal", 7)
    assert task.language == "turn on the stove"
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        for attempt in range(5):
            result = rollout(env, seed=attempt_seed(0, task.suite, task.index, attempt))
            if result.success:
                break
    assert result.success, "the expert did not turn the stove on in 5 attempts"
    path = write_demo_file(
        tmp_path_factory.mktemp("stove") / "demo.hdf5",
        task,
        [(result.actions, result.states, result.model_xml)],
    )
    with open_demo_file(path) as f:
        demo = f.load_demo(f.demo_keys[0])
    return task, demo


@pytest.fixture(scope="module")
def env(stove_demo):
    task, _ = stove_demo
    cfg = sim.SimConfig(cameras=("agentview",), height=128, width=128, depth=False)
    with sim.LiberoSim(task, cfg) as e:
        yield e


def _button(env: sim.LiberoSim) -> float:
    return float(env.data.qpos[env.model.jnt_qposadr[env.model.joint("flat_stove_1_button").id]])


@pytest.mark.parametrize("replay", ["states", "actions"])
def test_burner_shows_exactly_when_the_stove_is_on_and_matches_libero_restore(
    stove_demo, env, tmp_path, replay
):
    _, demo = stove_demo
    cfg = RenderConfig(
        inputs=(tmp_path,), output=tmp_path / "o", cameras=("agentview",), depth=False, replay=replay
    )
    ep = render_demo(env, demo, cfg)
    frames = ep.views["agentview"].rgb
    states = [demo.states[s] for s in ep.source_steps] if replay == "states" else None
    if states is None:  # actions replay: the re-simulated states (same steps; compared below by the flame)
        from vla4d_data.render.renderer import replay_actions

        replayed, *_ = replay_actions(env, demo)
        states = [replayed[s] for s in ep.source_steps]
    on = []
    for st in states:
        env.set_state(st)
        on.append(_button(env) >= TURN_ON)
    on = np.array(on)
    assert not on[0] and on[-1], "the demo must start with the stove off and end with it on"
    first_on = int(np.argmax(on))
    burner = env.model.site("flat_stove_1_burner").id
    for j in sorted({0, first_on - 1, first_on, first_on + 1, len(states) - 1}):
        # LIBERO's own restore of the same state, rendered by the same camera
        env._env.regenerate_obs_from_state(states[j])
        assert (env.model.site_rgba[burner, 3] > 0) == on[j]
        want = env.render(("agentview",))["agentview"].rgb
        np.testing.assert_array_equal(
            frames[j], want, err_msg=f"frame {j} ({replay} replay) != LIBERO restore"
        )
        # the flame is in the picture when on, and absent when off: the frame with the site hidden differs
        env.model.site_rgba[burner, 3] = 0.0
        hidden = env.render(("agentview",))["agentview"].rgb
        changed = int(np.any(hidden != frames[j], axis=-1).sum())
        if on[j]:
            assert changed > 20, f"frame {j}: stove on but the burner is not visible ({changed} px)"
        else:
            assert changed == 0, f"frame {j}: stove off but {changed} px of burner are drawn"
        env.set_state(states[j])  # restores the site's visibility from the state


def test_restore_rule_does_not_change_physics_or_the_state(stove_demo, env):
    _, demo = stove_demo
    env.reset_from_xml(demo.model_xml, demo.states[-1])
    np.testing.assert_array_equal(env.get_state(), demo.states[-1])
    assert sim.VISUAL_STATE_RULE == "libero_post_process_after_set_state"

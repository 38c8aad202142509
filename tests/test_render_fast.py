"""The fast render option: the reflection off (SimConfig.reflection=False / RenderConfig.reflection).

It must change RGB (the reflections really are gone), leave depth as it was, and survive the scene rebuilds
(demo restore, hard reset), after which robosuite's new render context has MuJoCo's default flags again.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from vla4d_data import sim

pytestmark = pytest.mark.slow

TASK = ("libero_spatial", 0)


@pytest.fixture(scope="module")
def env():
    # One sim, its config switched between renders: fixtures (the stove...) are placed when a model is built,
    # so two sims of one task would not show the same scene.
    e = sim.LiberoSim(sim.get_task(*TASK), sim.SimConfig(reflection=False))
    yield e
    e.close()


def _check(env: sim.LiberoSim) -> float:
    """Renders the current state without and with the reflection; returns the fraction of RGB pixels
    changed."""
    flags = env._sim._render_context_offscreen.scn.flags
    assert flags[mujoco.mjtRndFlag.mjRND_REFLECTION] == 0  # applied to the (possibly rebuilt) context
    fast = env.render()
    env.config = dataclasses.replace(env.config, reflection=True)
    try:
        default = env.render()
    finally:
        env.config = dataclasses.replace(env.config, reflection=False)
    for c in fast:
        assert np.abs(fast[c].depth - default[c].depth).max() <= 1e-3  # measured: identical
    return float(np.mean([np.any(fast[c].rgb != default[c].rgb, axis=-1).mean() for c in fast]))


def test_reflection_off_changes_rgb_not_depth_and_survives_resets(env):
    assert sim.SimConfig().reflection is True  # LIBERO's look stays the default
    env.set_init_state(0)
    changed = _check(env)
    assert changed > 0.001, "reflection=False rendered the same picture: the flag is not applied"

    env.reset_from_xml(env.model_xml(), env.get_state())  # what every demo restore does
    assert _check(env) > 0.001

    env.reset(seed=1)  # hard reset: a new model and render context
    assert _check(env) > 0.001

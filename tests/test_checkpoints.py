"""The checkpoints committed under models/: loadable from their files alone and acting in LIBERO (not a
re-evaluation: a few closed-loop steps)."""

from __future__ import annotations

from pathlib import Path

import pytest

CANDIDATE = Path(__file__).parents[1] / "models" / "candidates" / "vla4d_libero_spatial"


def test_the_committed_candidate_checkpoint_is_small_and_records_its_render():
    """The committed candidate loads from its files alone, within the 50 MB rule, and records what evaluation
    must reproduce: 64 px frames without mirror reflections, 20 Hz, no proprioception."""
    from vla4d_model.policy import Policy

    assert (CANDIDATE / "model.safetensors").stat().st_size < 50e6
    policy = Policy.load(CANDIDATE)
    assert policy.provenance["observation_size"] == [64, 64]
    assert policy.provenance["render_reflection"] is False
    assert policy.provenance["dataset_fps"] == 20
    assert not policy.cfg.proprio


@pytest.mark.slow
def test_the_committed_candidate_drives_the_arm_in_libero_for_a_few_steps():
    """A few closed-loop steps of the committed checkpoint on benchmark init state 0 of libero_spatial task 0:
    rendered as it was trained (64 px, no reflections), it acts, and the gripper leaves its start pose."""
    import numpy as np

    from vla4d_model.evaluate import Runner, start_episode

    runner = Runner(CANDIDATE, "libero_spatial", max_steps=30, max_hold=20)
    try:
        ep = runner.run(0, 0)
        assert runner.size == [64, 64] and runner.reflection is False
        assert ep.queries >= 1 and (ep.steps == 30 or ep.success)
        end = runner.env.proprio().state()[:3].copy()
        start_episode(runner.env, 0)
        start = runner.env.proprio().state()[:3]
        assert np.linalg.norm(end - start) > 0.01  # the arm moved more than a centimetre
    finally:
        runner.close()

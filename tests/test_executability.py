"""Executability measurement: chunk plans on literal arrays, and one short real demo in the simulator."""

from __future__ import annotations

import numpy as np
import pytest
from sim_helpers import record_states, smooth_actions, write_demo_file

from annotate.executability import RecordedPath, Variant, chunk_plan, measure_demo
from vla4d_data import sim
from vla4d_data.sources.libero_hdf5 import open_demo_file


def test_chunk_plan_holds_each_chunks_mean_over_the_kept_steps():
    actions = smooth_actions(30)
    T = len(actions)
    kept = np.flatnonzero(np.linalg.norm(actions[:, :6], axis=1) > 0.01)  # stand-in for the no-op rule
    rec = RecordedPath(np.zeros((T, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (T, 1)), np.zeros((T, 7)), kept)
    plan = chunk_plan(Variant("trend", "trend"), actions, rec)
    assert plan.actions.shape == (len(kept), 7)
    np.testing.assert_array_equal(plan.ref_steps, kept)
    assert plan.lengths.sum() == len(kept) and len(plan.lengths) < len(kept)
    # Holding the chunk mean commands the same total displacement as the kept steps, chunk by chunk.
    ends = np.cumsum(plan.lengths)
    np.testing.assert_allclose(
        np.add.reduceat(plan.actions[:, :6], ends - plan.lengths),
        np.add.reduceat(actions[kept, :6], ends - plan.lengths),
    )
    np.testing.assert_array_equal(plan.actions[:, 6], np.sign(actions[kept, 6]))


@pytest.mark.slow
def test_open_loop_replay_is_exact_and_trend_chunks_stay_close(tmp_path):
    task = sim.get_task("libero_spatial", 0)
    actions = smooth_actions(30)
    states, xml = record_states(task, actions, seed=3)
    path = write_demo_file(tmp_path / f"{task.name}_demo.hdf5", task, [(actions, states, xml)])
    demo = open_demo_file(path)["demo_0"]
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        rec, kept, trend = measure_demo(
            env,
            demo.actions,
            demo.states,
            demo.model_xml,
            [Variant("trend", "trend")],
            baselines=("recorded", "kept"),
        )
    assert rec.steps == 30 and rec.n_chunks == 30
    # Same model, same actions, same (zeroed) gripper level: the replay retraces the recording exactly.
    assert rec.path_err_max_mm < 1e-6 and rec.success == kept.success
    assert kept.steps == trend.steps < 30  # the 3 still steps at the start (and the pause) are no-ops
    assert trend.n_chunks < trend.steps
    # Chunking changes the speed profile, not the commanded totals: the path stays within a few cm.
    assert np.isfinite(trend.path_err_max_mm) and trend.path_err_max_mm < 30.0
    assert 0.0 < trend.path_err_mean_mm <= trend.path_err_max_mm

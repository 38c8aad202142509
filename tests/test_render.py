"""The render stage: pure frame planning on literal arrays, and end to end in the real simulator.

The end-to-end tests build a tiny demo file in the simulator (a scripted 30-step motion with no-ops),
render it into a LeRobot dataset and check the stored dataset alone against the simulator.
"""

from __future__ import annotations

import json

import cv2
import h5py
import numpy as np
import pytest

from vla4d_data import schema as C
from vla4d_data import sim
from vla4d_data.render import lerobot_io
from vla4d_data.render.actions import compose_actions, noop_mask, plan_frames, plan_substep_frames
from vla4d_data.render.config import SUBSTEP_FPS, RenderConfig
from vla4d_data.render.renderer import RenderError, run
from vla4d_data.schema import PHYSICS_HZ, SUBSTEPS_PER_CONTROL
from vla4d_data.sources.libero_hdf5 import open_demo_file
from vla4d_data.sources.scripted import record_states, write_demo_file

TABLE_Z = 0.9  # libero_spatial table top, metres (tests/test_sim_geometry.py reads it from the model)

# -- pure functions ----------------------------------------------------------------------------------


def _a(spatial: float, gripper: float) -> list[float]:
    return [spatial, 0, 0, 0, 0, 0, gripper]


def test_noop_mask_follows_openvla_rule():
    actions = np.array(
        [
            _a(0, -1),  # nothing kept yet: the spatial test alone decides -> no-op
            _a(0.5, -1),  # motion -> kept
            _a(0, -1),  # still, same gripper as the last kept step -> no-op
            _a(5e-5, -1),  # below 1e-4 -> no-op
            _a(0, 1),  # still but the gripper closes -> kept
            _a(0, 1),  # no-op
            _a(0.2, 1),  # kept
        ]
    )
    assert noop_mask(actions).tolist() == [True, False, True, True, False, True, False]


def test_plan_frames_subsamples_kept_steps_and_composes_windows():
    actions = np.array([_a(0, -1), _a(0.4, -1), _a(0.5, -1), _a(0, -1), _a(0.3, 1), _a(0.2, 1), _a(0.1, 1)])
    plan = plan_frames(actions, stride=2, drop_noops=True)
    assert plan.num_noops == 2
    assert plan.steps.tolist() == [1, 4, 6]
    assert [w.tolist() for w in plan.windows] == [[1, 2], [4, 5], [6]]
    composed, clipped = compose_actions(actions, plan.windows)
    np.testing.assert_allclose(composed[:, 0], [0.9, 0.5, 0.1], atol=1e-6)
    assert composed[:, 6].tolist() == [-1, 1, 1]  # the window's last gripper command
    assert clipped == 0
    no_drop = plan_frames(actions, stride=1, drop_noops=False)
    assert no_drop.steps.tolist() == list(range(7)) and no_drop.num_noops == 0


def test_plan_substep_frames_spaces_frames_evenly_and_drops_noop_steps():
    actions = np.array([_a(0.4, -1), _a(0, -1), _a(0.3, -1)])  # step 1 is a no-op
    # 10 substeps per frame (50 Hz), 25 per control step: frames at global substeps 0, 10, ..., 70
    plan = plan_substep_frames(actions, substeps_per_frame=10, substeps_per_control=25, drop_noops=True)
    assert plan.num_noops == 1
    assert plan.steps.tolist() == [0, 0, 0, 2, 2, 2]  # step 1's frames (substeps 30, 40) are dropped
    assert plan.substeps.tolist() == [0, 10, 20, 0, 10, 20]  # 50 = 2 * 25 -> step 2 at substep 0
    keep_all = plan_substep_frames(actions, 5, 25, drop_noops=False)  # 100 Hz: 5 frames per step
    assert keep_all.steps.tolist() == [t for t in range(3) for _ in range(5)]
    assert keep_all.substeps.tolist() == [0, 5, 10, 15, 20] * 3
    uneven = plan_substep_frames(actions, 20, 25, drop_noops=False)  # 25 Hz: 1 or 2 frames per step
    assert uneven.steps.tolist() == [0, 0, 1, 2] and uneven.substeps.tolist() == [0, 20, 15, 10]


def test_compose_actions_clips_and_counts():
    actions = np.array([_a(0.8, -1), _a(0.7, 1), [0, -0.9, 0, 0, 0, -0.6, 1], [0, -0.9, 0, 0, 0, -0.6, -1]])
    composed, clipped = compose_actions(actions, (np.array([0, 1]), np.array([2, 3])))
    np.testing.assert_allclose(composed, [[1, 0, 0, 0, 0, 0, 1], [0, -1, 0, 0, 0, -1, -1]], atol=1e-6)
    assert clipped == 3


def test_config_rejects_bad_fps_and_inputs(tmp_path):
    with pytest.raises(ValueError, match="does not divide"):
        RenderConfig(inputs=(tmp_path,), output=tmp_path / "o", fps=7)
    with pytest.raises(ValueError, match="not a whole number of 2 ms physics steps"):
        RenderConfig(inputs=(tmp_path,), output=tmp_path / "o", fps=40, replay="actions")
    with pytest.raises(ValueError, match="use replay='actions'"):
        RenderConfig(inputs=(tmp_path,), output=tmp_path / "o", fps=100)
    high = RenderConfig(inputs=(tmp_path,), output=tmp_path / "o", fps=100, replay="actions")
    assert high.substeps_per_frame == 5 and high.stride == 1
    assert SUBSTEP_FPS == (25, 50, 100, 125, 250, 500) and PHYSICS_HZ // 20 == SUBSTEPS_PER_CONTROL
    with pytest.raises(ValueError, match="inputs is empty"):
        RenderConfig(inputs=(), output=tmp_path / "o")
    with pytest.raises(ValueError, match="replay"):
        RenderConfig(inputs=(tmp_path,), output=tmp_path / "o", replay="video")
    assert RenderConfig(inputs=(tmp_path,), output=tmp_path / "o", fps=5).stride == 4


def test_missing_input_is_an_error_before_anything_is_written(tmp_path):
    cfg = RenderConfig(inputs=(tmp_path / "nope.hdf5",), output=tmp_path / "out", progress=False)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        run(cfg)
    assert not (tmp_path / "out").exists()


def test_output_holding_another_dataset_is_refused(tmp_path):
    out = tmp_path / "out"
    (out / "meta").mkdir(parents=True)
    (out / "meta" / "info.json").write_text("{}")
    (tmp_path / "x.hdf5").write_bytes(b"")
    for overwrite in (False, True):  # overwrite only replaces datasets vla4d wrote
        cfg = RenderConfig(inputs=(tmp_path / "x.hdf5",), output=out, overwrite=overwrite, progress=False)
        with pytest.raises(lerobot_io.OutputExistsError, match="already holds|did not write"):
            run(cfg)
    assert (out / "meta" / "info.json").read_text() == "{}"


# -- end to end in the simulator ---------------------------------------------------------------------

NUM_STEPS = 30
EXPECTED_NOOPS = 7  # steps 0-2 (nothing kept yet), 15-17 (still, gripper open), 19 (still, closed again)


def _scripted_actions() -> np.ndarray:
    """A smooth 30-step motion with still steps: 3 at the start, 3 mid-way, a still gripper close."""
    acts = np.zeros((NUM_STEPS, 7))
    acts[:, 6] = -1.0
    for t in range(3, 15):
        ph = np.pi * (t - 3) / 12
        acts[t, :6] = [0.3 * np.sin(ph), 0.2 * np.sin(2 * ph), -0.25, 0.0, 0.0, 0.1 * np.sin(ph)]
    acts[18:, 6] = 1.0  # step 18: still but closing -> kept; 19 still and closed -> no-op
    for t in range(20, NUM_STEPS):
        ph = np.pi * (t - 20) / 10
        acts[t, :6] = [-0.2 * np.sin(ph), 0.0, 0.3 * np.sin(ph), 0.05, 0.0, 0.0]
    return acts


@pytest.fixture(scope="module")
def demo_path(tmp_path_factory):
    """demo_1: the scripted motion; demo_0: a model MuJoCo rejects (so a simulator failure precedes the good
    demo); demo_2: its states deleted; demo_3: a NaN action."""
    task = sim.get_task("libero_spatial", 0)
    actions = _scripted_actions()
    # Recorded in the model rebuilt from its own saved XML, as an actions replay will run it
    # (vla4d_data.sources.scripted.record_states).
    [(states, xml)] = record_states(task, actions, [7])
    path = tmp_path_factory.mktemp("demos") / f"{task.name}_demo.hdf5"
    bad_model = "<mujoco><worldbody><geom type='nope'/></worldbody></mujoco>"
    write_demo_file(path, task, [(actions, states, bad_model)] + [(actions, states, xml)] * 3)
    with h5py.File(path, "r+") as f:
        del f["data/demo_2/states"]
        f["data/demo_3/actions"][5, 0] = np.nan
    assert noop_mask(actions).sum() == EXPECTED_NOOPS
    return path


@pytest.fixture(scope="module")
def rendered(demo_path, tmp_path_factory):
    """The default config (2 views, RGB + depth, 128 px, 20 fps, states replay) on the demo file."""
    out = tmp_path_factory.mktemp("render") / "ds"
    cfg = RenderConfig(inputs=(demo_path.parent,), output=out, repo_id="test/render", progress=False)
    with pytest.raises(RenderError, match="2 demos failed") as info:
        run(cfg)  # the corrupt demo is an error: the run fails *after* writing the dataset and report
    return cfg, info.value.report


@pytest.fixture(scope="module")
def reference(demo_path, rendered):
    """The simulator's own frames at the stored steps (rendered after the run: one renderer at a time)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg, _ = rendered
    ds = LeRobotDataset(cfg.repo_id, root=cfg.output)
    with open_demo_file(demo_path) as f:
        demo = f["demo_1"]
    record, _, _ = lerobot_io.read_sidecar(cfg.output, 0)
    steps = record[C.EP_SOURCE_STEPS]
    picks = [0, len(steps) // 2, len(steps) - 1]
    frames, table = {}, {}
    with sim.LiberoSim(sim.get_task("libero_spatial", 0), sim.SimConfig()) as env:
        env.reset_from_xml(demo.model_xml, demo.states[0])
        g = env.model.geom("table_visual").id  # a box: its top face is at centre z + half height
        table_z = float(env.data.geom_xpos[g][2] + env.model.geom_size[g][2])
        for j in picks:
            env.set_state(demo.states[steps[j]])
            frames[j] = env.render()
            seg = env.segmentation("agentview") == env.model.geom_bodyid[g]
            # eroded: silhouette pixels mix table and object depth (STACK.md)
            table[j] = cv2.erode(seg.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return ds, demo, steps, frames, table, table_z


@pytest.mark.slow
def test_report_counts_and_drop_reasons(rendered):
    _, report = rendered
    assert report.episodes_in == 4 and report.episodes_out == 1
    assert report.frames_out == NUM_STEPS - EXPECTED_NOOPS
    assert report.noops_removed == EXPECTED_NOOPS
    assert report.invalid_actions_rejected == 1
    reasons = {d["demo"]: (d["kind"], d["reason"]) for d in report.dropped}
    assert reasons["demo_0"][0] == "sim_error" and "XML" in reasons["demo_0"][1]
    assert reasons["demo_2"][0] == "corrupt_demo" and "states" in reasons["demo_2"][1]
    assert reasons["demo_3"][0] == "invalid_actions" and "NaN" in reasons["demo_3"][1]
    assert len(report.errors) == 2  # sim_error + corrupt_demo; invalid actions are cleaning


@pytest.mark.slow
def test_dataset_frames_actions_and_provenance(rendered, reference, demo_path):
    cfg, _ = rendered
    ds, demo, steps = reference[:3]
    assert ds.meta.total_episodes == 1 and len(ds) == NUM_STEPS - EXPECTED_NOOPS
    assert ds.fps == 20 and ds.meta.robot_type == C.ROBOT_TYPE
    keep = ~noop_mask(demo.actions)
    assert steps == np.flatnonzero(keep).tolist()
    for j in (0, 5, len(ds) - 1):
        item = ds[j]
        assert item[C.TASK] == sim.get_task("libero_spatial", 0).language
        np.testing.assert_allclose(item[C.ACTION].numpy(), demo.actions[steps[j]], atol=1e-6)
        assert abs(float(item[C.TIMESTAMP]) - j / 20) < 1e-6
        # stored as float64; LeRobot's torch transform hands it back as float32
        assert abs(float(item[C.OBS_SIM_TIME]) - demo.states[steps[j]][0]) < 1e-6
        assert item[C.image_key("agentview")].shape == (3, 128, 128)
        assert item[C.OBS_STATE].shape == (C.STATE_DIM,)
    record, init_state, xml = lerobot_io.read_sidecar(cfg.output, 0)
    assert np.array_equal(init_state, demo.states[0]) and xml == demo.model_xml
    assert record[C.EP_SOURCE_FILE] == str(demo_path) and record[C.EP_SOURCE_DEMO] == "demo_1"
    assert record[C.EP_VERSIONS]["mujoco"] == "3.3.2"
    report = json.loads((cfg.output / C.REPORT_FILE).read_text())
    assert report["episodes_out"] == 1 and len(report["dropped"]) == 3


@pytest.mark.slow
@pytest.mark.parametrize("camera", ["agentview", "wrist"])
def test_depth_and_cameras_match_the_simulator(reference, camera):
    ds, frames = reference[0], reference[3]
    for j, views in frames.items():
        item = ds[j]
        truth = views[camera]
        depth_mm = item[C.depth_key(camera)].numpy()  # LeRobot default: (1, H, W) millimetres
        assert depth_mm.shape == (1, 128, 128)
        # Every pixel, 4 cm (wrist: fingers) to 3.1 m (agentview: far wall). LeRobot's 12-bit log quantiser
        # (0.01-10 m) was measured here at up to 1.1 mm (wrist) and 1.3 mm (agentview).
        err = np.abs(depth_mm[0] / 1000.0 - truth.depth)
        assert err.max() < 0.0014, f"frame {j}: depth error up to {err.max() * 1000:.2f} mm"  # README: 1.4 mm
        np.testing.assert_allclose(item[C.intrinsics_key(camera)].numpy().reshape(3, 3), truth.K, rtol=1e-6)
        np.testing.assert_allclose(
            item[C.extrinsics_key(camera)].numpy().reshape(4, 4), truth.T_world_cam, atol=2e-6
        )
        rgb = item[C.image_key(camera)].numpy().transpose(1, 2, 0) * 255  # lossy AV1: only roughly equal
        assert np.abs(rgb - truth.rgb.astype(np.float64)).mean() < 12


@pytest.mark.slow
def test_table_top_backprojects_to_its_height_from_the_dataset_alone(reference):
    ds, table, table_z = reference[0], reference[4], reference[5]
    assert abs(table_z - TABLE_Z) < 1e-3
    for j, mask in table.items():  # the simulator's segmentation only says which pixels are table
        item = ds[j]
        depth = item[C.depth_key("agentview")].numpy()[0] / 1000.0
        K = item[C.intrinsics_key("agentview")].numpy().astype(np.float64).reshape(3, 3)
        T = item[C.extrinsics_key("agentview")].numpy().astype(np.float64).reshape(4, 4)
        pts = sim.backproject(depth, K, T, offset=sim.DEPTH_SAMPLE_OFFSET)[mask]  # (N, 3)
        on_table = (
            (np.abs(pts[:, 0]) < 0.45) & (np.abs(pts[:, 1]) < 0.55) & (np.abs(pts[:, 2] - TABLE_Z) < 0.05)
        )
        assert on_table.sum() > 2000
        err = np.abs(pts[on_table, 2] - TABLE_Z)
        assert np.percentile(err, 95) < 0.005, f"p95 {np.percentile(err, 95) * 1000:.2f} mm"


@pytest.mark.slow
def test_fps10_subsamples_and_composes(demo_path, tmp_path):
    cfg = RenderConfig(
        inputs=(demo_path,),
        output=tmp_path / "ds10",
        repo_id="test/fps10",
        fps=10,
        cameras=("agentview",),
        depth=False,
        demo_keys=("demo_1",),
        progress=False,
    )
    report = run(cfg)
    kept = NUM_STEPS - EXPECTED_NOOPS
    assert report.frames_out == (kept + 1) // 2 and report.episodes_in == 1 and not report.dropped
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(cfg.repo_id, root=cfg.output)
    assert ds.fps == 10 and len(ds) == (kept + 1) // 2
    with open_demo_file(demo_path) as f:
        actions = f["demo_1"].actions
    steps = np.flatnonzero(~noop_mask(actions))
    a1 = ds[1][C.ACTION].numpy()
    np.testing.assert_allclose(a1[:6], np.clip(actions[steps[2:4], :6].sum(0), -1, 1), atol=1e-6)
    assert a1[6] == actions[steps[3], 6]
    assert abs(float(ds[1][C.TIMESTAMP]) - 0.1) < 1e-6


@pytest.mark.slow
def test_actions_replay_drops_a_demo_that_does_not_succeed(demo_path, tmp_path):
    cfg = RenderConfig(
        inputs=(demo_path,),
        output=tmp_path / "dsa",
        repo_id="test/actions",
        replay="actions",
        demo_keys=("demo_1",),
        progress=False,
    )
    with pytest.raises(RenderError, match="no episode was rendered") as info:
        run(cfg)
    (drop,) = info.value.report.dropped
    assert drop["kind"] == "replay_failed" and "did not end in task success" in drop["reason"]
    # The scripted demo was recorded in this simulator: replaying its actions reproduces its states.
    assert drop["max_state_error"] < 1e-9


@pytest.mark.slow
def test_unknown_camera_fails_the_run_before_anything_is_published(demo_path, tmp_path):
    cfg = RenderConfig(
        inputs=(demo_path,), output=tmp_path / "dsc", cameras=("agentview", "nope"), progress=False
    )
    with pytest.raises(sim.SimError, match="unknown camera 'nope'"):
        run(cfg)
    assert not cfg.output.exists()  # only <output>.partial, which the next run clears


# -- above the control rate: physics substeps ------------------------------------------------------------


@pytest.fixture(scope="module")
def expert_demo_path(tmp_path_factory):
    """One successful scripted-expert demo (libero_spatial task 0), so that an actions replay keeps it."""
    from vla4d_data.sources.expert import rollout

    task = sim.get_task("libero_spatial", 0)
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        r = rollout(env, seed=7)
        assert env.substeps_per_control == SUBSTEPS_PER_CONTROL
        assert abs(env.model.opt.timestep * PHYSICS_HZ - 1.0) < 1e-12
    assert r.success, r.info
    path = tmp_path_factory.mktemp("expert") / f"{task.name}_demo.hdf5"
    return write_demo_file(path, task, [(r.actions, r.states, r.model_xml)])


@pytest.mark.slow
def test_step_capture_is_the_same_physics_as_step(expert_demo_path):
    with open_demo_file(expert_demo_path) as f:
        demo = f["demo_0"]
    with sim.LiberoSim(sim.get_task("libero_spatial", 0), sim.SimConfig(render=False)) as env:
        env.reset_from_xml(demo.model_xml, demo.states[0])
        for t in range(40):
            caught = env.step_capture(demo.actions[t], range(1, SUBSTEPS_PER_CONTROL + 1))
            # bit-exact: capturing never perturbs the physics, so the replay stays on the recorded states
            np.testing.assert_array_equal(env.get_state(), demo.states[t + 1])
            np.testing.assert_array_equal(caught[SUBSTEPS_PER_CONTROL], demo.states[t + 1])
            times = [caught[r][0] - demo.states[t][0] for r in range(1, SUBSTEPS_PER_CONTROL + 1)]
            np.testing.assert_allclose(times, np.arange(1, SUBSTEPS_PER_CONTROL + 1) / PHYSICS_HZ, atol=1e-9)
        with pytest.raises(ValueError, match="substeps must lie in 1..25"):
            env.step_capture(demo.actions[40], [0])


@pytest.mark.slow
def test_fps_above_control_rate_renders_physics_substeps(expert_demo_path, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    common = {"inputs": (expert_demo_path,), "cameras": ("wrist",), "height": 64, "width": 64,
              "replay": "actions", "progress": False}
    high = RenderConfig(output=tmp_path / "ds25", repo_id="test/fps25", fps=25, **common)
    base = RenderConfig(output=tmp_path / "ds20", repo_id="test/fps20", fps=20, **common)
    rep_high, rep_base = run(high), run(base)
    with open_demo_file(expert_demo_path) as f:
        actions = f["demo_0"].actions
    plan = plan_substep_frames(actions, PHYSICS_HZ // 25, SUBSTEPS_PER_CONTROL, drop_noops=True)
    assert rep_high.frames_out == len(plan.steps) > rep_base.frames_out
    assert not rep_high.dropped and rep_high.episodes_out == 1
    ds, ds20 = LeRobotDataset(high.repo_id, root=high.output), LeRobotDataset(base.repo_id, root=base.output)
    assert ds.fps == 25 and len(ds) == len(plan.steps)
    record, _, _ = lerobot_io.read_sidecar(high.output, 0)
    assert record[C.EP_SOURCE_STEPS] == plan.steps.tolist()
    assert record[C.EP_SOURCE_SUBSTEPS] == plan.substeps.tolist()
    sim_t = _column(ds, C.OBS_SIM_TIME).reshape(-1)
    g = plan.steps * SUBSTEPS_PER_CONTROL + plan.substeps  # global substep of each frame
    # 40 ms apart (LeRobot hands float64 columns out as float32 tensors: ~1e-7 s at a few seconds)
    np.testing.assert_allclose(sim_t - sim_t[0], (g - g[0]) / PHYSICS_HZ, atol=2e-6)
    # Each frame carries the recorded action of the control step it falls in, unscaled.
    np.testing.assert_array_equal(_column(ds, C.ACTION), actions[plan.steps].astype(np.float32))
    # Frames on a control step are the 20 Hz frames of that step; frames between them lie on the path.
    record20, _, _ = lerobot_io.read_sidecar(base.output, 0)
    index20 = {s: j for j, s in enumerate(record20[C.EP_SOURCE_STEPS])}
    state, state20 = _column(ds, C.OBS_STATE), _column(ds20, C.OBS_STATE)
    on_step = [j for j in range(len(ds)) if plan.substeps[j] == 0]
    assert len(on_step) >= len(ds) // 6
    for j in on_step:
        np.testing.assert_array_equal(state[j], state20[index20[int(plan.steps[j])]])
    between = [j for j in range(len(ds)) if plan.substeps[j] and plan.steps[j] + 1 in index20]
    assert len(between) >= len(ds) // 2
    for j in between:
        a, b = state20[index20[int(plan.steps[j])], :3], state20[index20[int(plan.steps[j]) + 1], :3]
        # between the two control-step positions (a 2 mm slack for the servo's curvature)
        detour = np.linalg.norm(state[j, :3] - a) + np.linalg.norm(b - state[j, :3])
        assert detour <= np.linalg.norm(b - a) + 2e-3


def _column(ds, key: str) -> np.ndarray:
    """A non-video column of a LeRobotDataset as one array (no video decoding)."""
    return np.stack([np.asarray(x) for x in ds.hf_dataset[key]])


@pytest.mark.slow
def test_actions_replay_flags_or_drops_a_drifting_demo(expert_demo_path, tmp_path):
    with open_demo_file(expert_demo_path) as f:
        demo = f["demo_0"]
        actions, states, xml = demo.actions, np.array(demo.states), demo.model_xml
    states[1:, 1] += 0.02  # the recording drifts 2 cm from what its actions re-simulate to (qpos[0])
    task = sim.get_task("libero_spatial", 0)
    path = write_demo_file(tmp_path / f"{task.name}_demo.hdf5", task, [(actions, states, xml)])
    common = {
        "inputs": (path,),
        "cameras": ("agentview",),
        "height": 64,
        "width": 64,
        "depth": False,
        "replay": "actions",
        "progress": False,
    }
    kept = run(RenderConfig(output=tmp_path / "kept", repo_id="test/kept", **common))
    assert kept.episodes_out == 1 and kept.replays_flagged == 1 and kept.episodes[0]["flagged"]
    assert abs(kept.episodes[0]["max_state_error"] - 0.02) < 1e-9
    with pytest.raises(RenderError, match="no episode was rendered") as info:
        run(RenderConfig(output=tmp_path / "strict", repo_id="test/strict", max_state_error=0.01, **common))
    (drop,) = info.value.report.dropped
    assert (
        drop["kind"] == "replay_diverged" and drop["step"] == 1 and "> max_state_error 0.01" in drop["reason"]
    )


@pytest.mark.slow
def test_a_noise_injected_demo_renders_its_labels_and_replays_what_was_executed(expert_demo_path, tmp_path):
    """With ``expert_actions`` (``vla4d demos generate --action-noise``) the action column, its no-op rule
    and its composition follow the expert's labels; physics (an actions replay) runs the executed actions."""
    import dataclasses

    from vla4d_data.render.renderer import render_demo

    with open_demo_file(expert_demo_path) as f:
        demo = f["demo_0"]
    labels = np.array(demo.actions)
    labels[:, :3] *= 0.5  # stand-in labels: a replay of these would not reproduce the recorded states
    labels[5] = [0, 0, 0, 0, 0, 0, labels[4, 6]]  # a no-op in the labels only
    noisy = dataclasses.replace(demo, expert_actions=labels)
    cfg = RenderConfig(inputs=(expert_demo_path,), output=tmp_path / "out", repo_id="test/noisy",
                       cameras=("agentview",), height=32, width=32, depth=False, replay="actions",
                       progress=False)
    task = sim.get_task("libero_spatial", 0)
    with sim.LiberoSim(task, sim.SimConfig(cameras=cfg.cameras, height=32, width=32, depth=False)) as env:
        ep = render_demo(env, noisy, cfg)
    plan = plan_frames(labels, cfg.stride, cfg.drop_noops)
    expected, _ = compose_actions(labels, plan.windows)
    assert 5 not in ep.source_steps.tolist() and ep.num_noops >= 1
    np.testing.assert_array_equal(ep.action, expected)
    assert ep.replay_success and float(ep.state_error.max()) == 0.0  # the executed actions replay bit-exact
    # the episode's sidecar says where its action column came from; a noiseless demo's keeps its bytes
    from vla4d_data.render.renderer import _provenance

    assert _provenance(cfg, expert_demo_path, noisy, ep, {})[C.EP_ACTION_SOURCE] == "expert_actions"
    assert C.EP_ACTION_SOURCE not in _provenance(cfg, expert_demo_path, demo, ep, {})

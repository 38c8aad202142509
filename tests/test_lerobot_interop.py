"""vla4d datasets in LeRobot's own tools: lerobot-train on a dataset as written, and the LIBERO-layout export
(keys, orientation, 8-D state, and 4D extras that still back-project onto the same world points)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vla4d_data import schema as C
from vla4d_data.interop import policy_input_features
from vla4d_data.interop.libero_layout import DEPTH_SAMPLE_OFFSET, flip_intrinsics, lerobot_state


def test_policy_features_are_the_rgb_views_and_the_state_never_depth(tmp_path):
    info = {
        "features": {
            "observation.images.agentview": {"dtype": "video", "shape": [128, 96, 3], "info": {}},
            "observation.depth.agentview": {
                "dtype": "video",
                "shape": [128, 96, 1],
                "info": {"is_depth_map": True},
            },
            "observation.camera.agentview.intrinsics": {"dtype": "float32", "shape": [9]},
            "observation.state": {"dtype": "float32", "shape": [9]},
            "action": {"dtype": "float32", "shape": [7]},
        }
    }
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps(info))
    assert policy_input_features(tmp_path) == {
        "observation.state": {"type": "STATE", "shape": [9]},
        "observation.images.agentview": {"type": "VISUAL", "shape": [3, 128, 96]},
    }
    with pytest.raises(FileNotFoundError, match="info.json"):
        policy_input_features(tmp_path / "nope")


def test_width_flip_of_k_projects_a_point_to_the_mirrored_column():
    K = np.array([[100.0, 0, 64], [0, 100, 64], [0, 0, 1]])
    Kf = flip_intrinsics(K, 128)
    for p in ([0.1, -0.2, 1.0], [-0.3, 0.05, 2.0]):
        u, v, w = K @ p
        uf, vf, wf = Kf @ p
        assert uf / wf == pytest.approx(128 - u / w) and vf / wf == pytest.approx(v / w)


def test_state_is_lerobots_axis_angle():
    q = np.array([0.0, 0.0, np.sin(0.4), np.cos(0.4)])  # 0.8 rad about z
    s9 = np.concatenate([[0.1, 0.2, 0.3], q, [0.02, -0.02]])[None]
    s8 = lerobot_state(s9)
    assert s8.shape == (1, 8)
    np.testing.assert_allclose(s8[0], [0.1, 0.2, 0.3, 0, 0, 0.8, 0.02, -0.02], atol=1e-6)


@pytest.mark.slow
def test_export_in_lerobots_libero_layout_keeps_4d_extras_exact(chunked, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from vla4d_data.interop.libero_layout import export
    from vla4d_data.render.lerobot_io import OutputExistsError, read_episode
    from vla4d_data.sim import DEPTH_SAMPLE_OFFSET as SRC_OFFSET
    from vla4d_data.sim import backproject

    out = tmp_path / "libero_layout"
    summary = export(chunked, out, progress=False)
    assert summary.episodes == 2 and summary.frames == 26
    info = json.loads((out / "meta" / "info.json").read_text())
    feats = info["features"]
    assert feats["observation.images.image"]["shape"] == [128, 128, 3]
    assert feats["observation.images.image2"]["shape"] == [128, 128, 3]
    assert feats["observation.state"]["shape"] == [8] and feats["action"]["shape"] == [7]
    assert "chunk.time_left" in feats and "observation.depth.agentview" in feats
    assert policy_input_features(out).keys() == {
        "observation.state",
        "observation.images.image",
        "observation.images.image2",
    }
    src = LeRobotDataset("s", root=chunked, depth_output_unit="m", return_uint8=True)
    dst = LeRobotDataset("d", root=out, depth_output_unit="m", return_uint8=True)
    a, b = read_episode(src, 1), read_episode(dst, 1)
    for cam, name in (("agentview", "image"), ("wrist", "image2")):
        # RGB: vla4d's upright frame mirrored in width (within a second lossy AV1 encode's error, far below
        # the unmirrored frame's difference)
        src_rgb, got = a[C.image_key(cam)].numpy().astype(int), b[C.image_key(name)].numpy().astype(int)
        mirrored, unmirrored = np.abs(got - src_rgb[..., ::-1]).mean(), np.abs(got - src_rgb).mean()
        assert mirrored < 3.0 and mirrored < 0.3 * unmirrored, (mirrored, unmirrored)
        # depth, K, pose: the mirrored frame back-projects onto the same world points, pixel for pixel
        for j in (0, 11):
            d_src, d_dst = a[C.depth_key(cam)][j, 0].numpy(), b[C.depth_key(cam)][j, 0].numpy()
            np.testing.assert_array_equal(d_dst, d_src[:, ::-1])
            K_src = a[C.intrinsics_key(cam)][j].numpy().astype(np.float64).reshape(3, 3)
            K_dst = b[C.intrinsics_key(cam)][j].numpy().astype(np.float64).reshape(3, 3)
            T = b[C.extrinsics_key(cam)][j].numpy().astype(np.float64).reshape(4, 4)
            p_src = backproject(d_src, K_src, T, SRC_OFFSET)
            p_dst = backproject(d_dst, K_dst, T, DEPTH_SAMPLE_OFFSET)
            np.testing.assert_allclose(p_dst[:, ::-1], p_src, atol=1e-5)
    np.testing.assert_array_equal(b["action"].numpy(), a["action"].numpy())
    np.testing.assert_array_equal(
        b["observation.state"].numpy(), lerobot_state(a["observation.state"].numpy())
    )
    assert (out / "meta" / "vla4d" / "export.json").is_file()
    assert (out / C.EPISODE_META_FILE.format(index=1)).is_file()  # the episode still restores in the sim
    with pytest.raises(OutputExistsError):
        export(chunked, out, progress=False)


def _run_offline(cmd: list[str]) -> None:
    """Runs a LeRobot command line with the hub offline; fails the test with its stderr's tail."""
    run = subprocess.run(
        cmd,
        check=False,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "HF_HUB_OFFLINE": "1"},
    )
    assert run.returncode == 0, run.stderr[-3000:]


def _lerobot_train(dataset: Path, out: Path) -> Path:
    """A few real ACT steps of LeRobot's own trainer (no pretrained backbone, a small ACT), told the policy's
    inputs with the one flag `vla4d lerobot-features` prints; returns the saved pretrained_model folder."""
    venv = Path(sys.executable).parent
    feats = subprocess.run(
        [venv / "vla4d", "lerobot-features", str(dataset)], capture_output=True, text=True, check=True
    ).stdout.strip()
    cmd = [
        str(venv / "lerobot-train"),
        f"--dataset.root={dataset}",
        "--dataset.repo_id=vla4d/libero",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.pretrained_backbone_weights=null",
        "--policy.push_to_hub=false",
        "--policy.dim_model=64",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.chunk_size=4",
        "--policy.n_action_steps=4",
        f"--policy.input_features={feats}",
        "--steps=2",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        f"--output_dir={out}",
        "--wandb.enable=false",
    ]
    _run_offline(cmd)
    model = next(out.rglob("pretrained_model"))
    assert (model / "model.safetensors").stat().st_size > 10_000
    return model


@pytest.mark.slow
def test_lerobot_train_runs_on_a_vla4d_dataset_as_written(chunked, tmp_path):
    model = _lerobot_train(chunked, tmp_path / "act")
    config = json.loads((model / "config.json").read_text())
    assert set(config["input_features"]) == {
        "observation.state",
        "observation.images.agentview",
        "observation.images.wrist",
    }


@pytest.mark.slow
def test_lerobot_eval_runs_offline_on_a_policy_trained_on_the_libero_layout(chunked, tmp_path):
    """export, lerobot-train, then LeRobot's own LIBERO evaluation (vla4d lerobot-eval): a short episode."""
    from vla4d_data.interop.libero_layout import export

    exported = export(chunked, tmp_path / "libero_layout", progress=False).output
    model = _lerobot_train(exported, tmp_path / "act")
    venv = Path(sys.executable).parent
    out = tmp_path / "eval"
    cmd = [
        str(venv / "vla4d"),
        "lerobot-eval",
        f"--policy.path={model}",
        "--env.type=libero",
        "--env.task=libero_spatial",
        "--env.task_ids=[0]",
        "--env.observation_height=128",
        "--env.observation_width=128",
        "--env.episode_length=8",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        f"--output_dir={out}",
    ]
    _run_offline(cmd)
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1 and "pc_success" in info["overall"]
    # The same checkpoint in vla4d's harness (vla4d-model eval): the benchmark init state, our protocol.
    from vla4d_model.evaluate import EvalConfig, evaluate

    ours = evaluate(
        EvalConfig(
            checkpoint=model, tasks=(0,), episodes=1, max_steps=4, out=tmp_path / "ours", progress=False
        )
    )
    ep = ours["episodes"][0]
    assert (ep["task"], ep["init_state"], ep["steps"], ep["queries"]) == (0, 0, 4, 4)  # one command per step
    assert (tmp_path / "ours" / "episodes.jsonl").is_file()
    # The two harnesses feed the policy the same observations (vla4d_model.crosscheck.trace): the same
    # orientation of both images and LeRobot's 8-D state, from LeRobot's own env and processors.
    from vla4d_model.crosscheck import trace

    tr = trace(model, "libero_spatial", 0, 1, 3)
    first = tr["rows"][0]  # after the settling steps, before any command: the same state and pixels
    assert first["state_pos_mm"] < 0.01 and first["state_rot_mrad"] < 0.1, first
    assert first["image_mean_abs_level"] < 0.5 and first["image2_mean_abs_level"] < 0.5, tr["rows"]
    assert tr["steps_compared"] == 3 and tr["summary"]["success_flags_equal"]
    assert tr["summary"]["state_pos_mm"]["max"] < 3.0, tr["rows"]  # robosuite's stale substep: ~1 mm


def test_a_lerobot_checkpoint_that_the_environment_cannot_feed_is_refused_naming_the_feature(tmp_path):
    from vla4d_model.lerobot_policy import CheckpointError, layout_of

    def feats(state=8, **cams):
        out = {k: {"type": "VISUAL", "shape": [3, 128, 128]} for k in cams}
        return {**out, "observation.state": {"type": "STATE", "shape": [state]}}

    libero = feats(**{"observation.images.image": 1, "observation.images.image2": 1})
    assert layout_of(tmp_path, libero) == (
        "lerobot-libero",
        {"observation.images.image": "agentview", "observation.images.image2": "wrist"},
        (128, 128),
    )
    assert layout_of(tmp_path, feats(9, **{"observation.images.agentview": 1}))[0] == "vla4d"
    with pytest.raises(CheckpointError, match=r"observation\.state has shape \[9\].*8-D"):
        layout_of(tmp_path, feats(9, **{"observation.images.image": 1}))
    with pytest.raises(CheckpointError, match=r"observation\.images\.top match neither"):
        layout_of(tmp_path, feats(8, **{"observation.images.top": 1}))
    with pytest.raises(CheckpointError, match=r"observation\.environment_state are not provided"):
        layout_of(tmp_path, {**libero, "observation.environment_state": {"type": "ENV", "shape": [3]}})

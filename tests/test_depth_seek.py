"""Every depth frame is readable through LeRobot's random access, also at episode boundaries.

LeRobot reads a frame by seeking to the keyframe before it and decoding forward (PyAV, the only depth
decoder). With LeRobot's default x265 options (open GOPs) the first frame of an episode that follows one of
259 frames is lost by that seek (FrameTimestampError), as 7 episodes of the first full build were; the depth
encoder options of ``lerobot_io.create_dataset`` (closed GOPs) must keep it. No simulator: synthetic episodes,
32x32.
"""

from __future__ import annotations

import numpy as np
import pytest

from vla4d_data import schema as C
from vla4d_data.inspect import validate as val
from vla4d_data.render import lerobot_io
from vla4d_data.render.config import RenderConfig
from vla4d_data.render.episode import CameraTrack, RenderedEpisode

SIZE = 32
# 259 = 256 + 3: the length after which the default encoding loses the next first frame; then an episode of
# lerobot_io.MIN_DEPTH_FRAMES, the shortest the renderer keeps
LENGTHS = (259, 3, 6)
# the model camera that K (f = 40 px at 32 px high) implies: what vla4d validate checks K against
MODEL_XML = (f'<mujoco><worldbody><camera name="agentview" fovy="{np.degrees(2 * np.arctan(16 / 40)):.6f}"/>'
             "</worldbody></mujoco>")


def _episode(n: int, phase: float) -> RenderedEpisode:
    """A smooth depth scene (tilted plane, a blob moving across it) and a matching RGB gradient."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    cx = 0.5 + 0.3 * np.sin((np.arange(n) + phase) / 20.0)[:, None, None]
    depth = (1.0 + 0.3 * yy - 0.2 * np.exp(-((xx - cx) ** 2 + (yy - 0.5) ** 2) / 0.02)).astype(np.float32)
    rgb = np.repeat((depth[..., None] * 120).astype(np.uint8), 3, axis=-1)
    K = np.array([[40.0, 0, SIZE / 2], [0, 40.0, SIZE / 2], [0, 0, 1]])
    track = CameraTrack(
        rgb=rgb, depth=depth, K=np.repeat(K[None], n, 0), T_world_cam=np.repeat(np.eye(4)[None], n, 0)
    )
    state = np.zeros((n, C.STATE_DIM), np.float32)
    state[:, 6] = 1.0  # unit quaternion (xyzw)
    return RenderedEpisode(
        views={"agentview": track},
        state=state,
        joint_pos=np.zeros((n, len(C.JOINT_NAMES)), np.float32),
        sim_time=np.arange(n) * 0.05,
        action=np.zeros((n, C.ACTION_DIM), np.float32),
        source_steps=np.arange(n),
        num_noops=0,
        num_clipped=0,
        init_state=np.zeros(3),
        model_xml=MODEL_XML,
    )


def _write(tmp_path, name: str, default_lerobot_encoder: bool = False):
    root = tmp_path / name
    cfg = RenderConfig(
        inputs=(tmp_path / "unused_demo.hdf5",),
        output=root,
        cameras=("agentview",),
        height=SIZE,
        width=SIZE,
        progress=False,
    )
    if default_lerobot_encoder:  # LeRobot's own defaults, as a dataset written without lerobot_io would be
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset.create(
            repo_id="test/seek",
            fps=cfg.fps,
            features=lerobot_io.features(cfg),
            root=root,
            use_videos=True,
            encoder_threads=1,
        )
    else:
        ds = lerobot_io.create_dataset(cfg, root, encoder_threads=1)
    episodes = [_episode(n, 7.0 * i) for i, n in enumerate(LENGTHS)]
    for ep in episodes:
        lerobot_io.write_episode(ds, ep, cfg, "push the blob", {})
    ds.finalize()
    return root, episodes


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("seek"), "ds")


def test_every_frame_reads_back_through_lerobot_random_access(written):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, episodes = written
    ds = LeRobotDataset(repo_id="test/seek", root=root, depth_output_unit="m")
    want = np.concatenate([ep.views["agentview"].depth for ep in episodes])
    assert len(ds) == sum(LENGTHS)
    for i in [*range(LENGTHS[0] - 3, len(ds)), *range(0, LENGTHS[0], 37)]:  # the boundary, then a sample
        d = ds[i][C.depth_key("agentview")].numpy()[0]
        # lossless x265 over LeRobot's 12-bit log quantisation: < 1 mm at ~1 m
        assert np.abs(d - want[i]).max() < 1e-3, f"frame {i}"
    info = ds.meta.features[C.depth_key("agentview")]["info"]
    assert info["video.extra_options"] == {"x265-params": lerobot_io.DEPTH_X265_PARAMS}  # provenance
    assert val.run(val.ValidateConfig(root)) == []


def test_validate_reports_the_frame_that_lerobot_default_encoding_loses(tmp_path):
    """Why lerobot_io does not use LeRobot's default depth encoding, and that validate finds what it breaks.
    (If this starts failing, a LeRobot/FFmpeg update fixed the seek and DEPTH_X265_PARAMS could be
    revisited.)"""
    root, _ = _write(tmp_path, "default", default_lerobot_encoder=True)
    problems = val.run(val.ValidateConfig(root))
    # the episode after the 259-frame one, and (default encoding only) the one after the 3-frame episode
    assert [(p.episode, p.message.split(":")[0]) for p in problems] == [
        (1, "frame 0 does not decode"),
        (2, "frame 0 does not decode"),
    ], problems
    assert all("FrameTimestampError" in p.message for p in problems)


def test_an_episode_too_short_for_depth_video_is_dropped_with_its_reason(tmp_path):
    """2 frames would break LeRobot's depth mp4 (or the next episode's first frame): dropped before rendering.
    (The written dataset above holds an episode of MIN_DEPTH_FRAMES = 3, which reads back whole.)"""
    from vla4d_data.render.renderer import DemoDropped, render_demo
    from vla4d_data.sources.libero_hdf5 import Demo

    steps = 40  # at 1 fps (every 20th control step): 2 frames
    actions = np.tile(np.array([0.5, 0, 0, 0, 0, 0, -1.0], np.float32), (steps, 1))
    demo = Demo(
        key="demo_0",
        actions=actions,
        states=np.zeros((steps, 3)),
        model_xml="<mujoco/>",
        init_state=np.zeros(3),
        num_samples=steps,
        rewards=np.zeros(steps),
        dones=np.zeros(steps),
    )
    cfg = RenderConfig(
        inputs=(tmp_path / "unused_demo.hdf5",), output=tmp_path / "out", fps=1, progress=False
    )
    with pytest.raises(DemoDropped) as info:
        render_demo(None, demo, cfg)  # dropped before the simulator is touched
    assert info.value.kind == "too_short" and "2 frame(s)" in info.value.reason

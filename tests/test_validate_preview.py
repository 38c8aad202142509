"""`vla4d validate` catches broken datasets and passes fresh ones; `vla4d preview` writes its pictures."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sim_helpers import record_states, smooth_actions, write_demo_file
from typer.testing import CliRunner

from annotate.run import ChunkRunConfig, run_chunk
from vla4d_data import sim
from vla4d_data.cli import app
from vla4d_data.inspect import validate as val
from vla4d_data.inspect.preview import PreviewConfig, frame_points, load_episode, view_agreement
from vla4d_data.inspect.preview import run as run_preview
from vla4d_data.render import lerobot_io
from vla4d_data.render.config import RenderConfig
from vla4d_data.render.renderer import render_demo, run
from vla4d_data.sources.libero_hdf5 import open_demo_file

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    task = sim.get_task("libero_spatial", 0)
    actions = smooth_actions(24)
    states, xml = record_states(task, actions, seed=3)
    return write_demo_file(tmp_path_factory.mktemp("demos") / f"{task.name}_demo.hdf5", task,
                           [(actions, states, xml), (actions[:16], states[:16], xml)])


@pytest.fixture(scope="module")
def dataset(demo_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "ds"
    run(RenderConfig(inputs=(demo_file,), output=out, repo_id="test/validate", progress=False))
    return out


def _copy(dataset, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(dataset, dst)
    return dst


def _messages(problems):
    return "\n".join(map(str, problems))


def test_fresh_dataset_is_valid(dataset):
    assert val.run(val.ValidateConfig(dataset)) == []
    result = CliRunner().invoke(app, ["validate", str(dataset)])
    assert result.exit_code == 0 and "valid" in result.output


def test_missing_video_file(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    victim = next((ds / "videos").glob("observation.depth.wrist/*/*.mp4"))
    victim.unlink()
    problems = val.run(val.ValidateConfig(ds))
    assert any("video file is missing" in str(p) and p.key == "observation.depth.wrist" for p in problems), (
        problems
    )
    result = CliRunner().invoke(app, ["validate", str(ds)])
    assert result.exit_code == 1 and "video file is missing" in result.output


def test_truncated_parquet(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    data = next((ds / "data").glob("*/*.parquet"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    msg = _messages(val.run(val.ValidateConfig(ds)))
    assert "parquet file cannot be read" in msg and str(data.relative_to(ds)) in msg


def test_depth_declared_in_another_unit(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    info_path = ds / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["observation.depth.agentview"]["info"]["depth_unit"] = "mm"
    info_path.write_text(json.dumps(info))
    assert "depth stored in 'mm', expected metres" in _messages(
        val.run(val.ValidateConfig(ds, sample_frames=0))
    )


def test_depth_written_in_millimetres(demo_file, tmp_path):
    """A writer bug that passes millimetres where LeRobot expects metres: the values saturate the range."""
    cfg = RenderConfig(inputs=(demo_file,), output=tmp_path / "mm", progress=False)
    with (
        open_demo_file(demo_file) as f,
        sim.LiberoSim(
            sim.get_task("libero_spatial", 0), sim.SimConfig(height=cfg.height, width=cfg.width)
        ) as env,
    ):
        ep = render_demo(env, f["demo_1"], cfg)
        task = f.language_instruction
    views = {c: dataclasses.replace(v, depth=v.depth * 1000.0) for c, v in ep.views.items()}
    ep = dataclasses.replace(ep, views=views)
    root = lerobot_io.prepare_output(cfg)
    ds = lerobot_io.create_dataset(cfg, root)
    lerobot_io.write_episode(ds, ep, cfg, task, {})
    ds.finalize()
    problems = val.run(val.ValidateConfig(root))
    assert any("not metric depth in metres" in str(p) for p in problems), _messages(problems)


def test_wrong_dt_label(dataset, tmp_path):
    annotated = tmp_path / "annotated"
    run_chunk(ChunkRunConfig(dataset=dataset, out=annotated, progress=False))
    assert val.run(val.ValidateConfig(annotated, sample_frames=1)) == []
    data = next((annotated / "data").glob("*/*.parquet"))
    table = pq.read_table(data)
    dt = table.column("chunk.dt").to_numpy().copy()
    dt[3] += 0.05  # one frame claims its chunk lasts 50 ms longer than its frames span
    table = table.set_column(table.schema.get_field_index("chunk.dt"), "chunk.dt", pa.array(dt))
    pq.write_table(table, data)
    msg = _messages(val.run(val.ValidateConfig(annotated, sample_frames=0)))
    assert "chunk.dt" in msg and "episode 0" in msg


def _set_column(path, name, change):
    table = pq.read_table(path)
    values = table.column(name).to_pylist()
    table = table.set_column(table.schema.get_field_index(name), name,
                             pa.array(change(values), type=table.schema.field(name).type))
    pq.write_table(table, path)


@pytest.fixture(scope="module")
def chunked_copy(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("chunked") / "annotated"
    run_chunk(ChunkRunConfig(dataset=dataset, out=out, progress=False))
    return out


@pytest.mark.parametrize("column", ["dt", "length"])
def test_a_chunk_table_that_disagrees_with_the_frames_is_caught(chunked_copy, tmp_path, column):
    """The hostile pass's case (a changed dt in meta/vla4d/chunks.parquet, per-frame labels untouched) and a
    changed length: both named, with the episode."""
    ds = _copy(chunked_copy, tmp_path)
    assert val.run(val.ValidateConfig(ds, sample_frames=0)) == []
    _set_column(ds / "meta" / "vla4d" / "chunks.parquet", column,
                lambda v: [v[0] + (0.05 if column == "dt" else 1), *v[1:]])
    msg = _messages(val.run(val.ValidateConfig(ds, sample_frames=0)))
    assert "chunks.parquet" in msg and f"key '{column}'" in msg and "episode 0" in msg, msg


def test_cameras_that_disagree_with_the_recorded_model_are_caught(dataset, tmp_path):
    """The agentview focal length x1.1, the wrist's x0.9, and the two views' extrinsics swapped (the fixed
    camera then moves): each caught from the data and its provenance alone."""
    from vla4d_data import schema as C

    data = lambda root: next((root / "data").glob("*/*.parquet"))
    for cam, scale in (("agentview", 1.1), ("wrist", 0.9)):
        ds = _copy(dataset, tmp_path / cam)
        key = C.intrinsics_key(cam)
        _set_column(data(ds), key, lambda v, s=scale: [[x * s if i in (0, 4) else x for i, x in enumerate(k)]
                                                       for k in v])
        msg = _messages(val.run(val.ValidateConfig(ds, sample_frames=0)))
        assert "focal length" in msg and key in msg, msg
    ds = _copy(dataset, tmp_path / "swapped")
    table = pq.read_table(data(ds))
    a, w = C.extrinsics_key("agentview"), C.extrinsics_key("wrist")
    ia, iw = table.schema.get_field_index(a), table.schema.get_field_index(w)
    ca, cw = table.column(a), table.column(w)
    table = table.set_column(ia, a, cw).set_column(iw, w, ca)
    pq.write_table(table, data(ds))
    msg = _messages(val.run(val.ValidateConfig(ds, sample_frames=0)))
    assert "fixed in the world" in msg and a in msg, msg
    # a pose 5 cm too high on every frame (still rigid and constant, K right): only the views' depth, back-
    # projected into the world, can tell
    ds = _copy(dataset, tmp_path / "shifted")
    _set_column(data(ds), a, lambda v: [[x + 0.05 if i == 11 else x for i, x in enumerate(T)] for T in v])
    msg = _messages(val.run(val.ValidateConfig(ds, sample_frames=3)))
    assert "views' depth disagree" in msg and "fixed in the world" not in msg, msg


def test_a_damaged_stretch_inside_a_video_is_found(dataset, tmp_path):
    """Bytes overwritten in the middle of a video's packets (the file still demuxes, every packet still
    there): decoding every frame finds it, naming the file, with no frame sample needed."""
    import av

    ds = _copy(dataset, tmp_path)
    video = next((ds / "videos").glob("observation.images.agentview/*/*.mp4"))
    with av.open(str(video)) as c:
        packets = [(p.pos, p.size) for p in c.demux(c.streams.video[0]) if p.size and p.pos is not None]
    pos, size = packets[len(packets) // 2]
    with open(video, "r+b") as fh:  # one packet in the middle: garbage of its own length
        fh.seek(pos + 8)
        fh.write(bytes(range(256)) * (max(size - 16, 1) // 256 + 1))
    msg = _messages(val.run(val.ValidateConfig(ds, sample_frames=0)))
    assert "observation.images.agentview" in msg and ("decod" in msg), msg
    assert val.run(val.ValidateConfig(ds, sample_frames=0, decode_all=False)) == []  # packets alone miss it


def test_one_changed_video_packet_changes_its_episodes_content_hash(dataset, tmp_path):
    """The manifest's content hash covers the videos: one byte changed in a packet of episode 1 (the last one
    in the file) changes that episode's hash and no other."""
    import av

    from vla4d_data.build.manifest import episode_hashes

    ds = _copy(dataset, tmp_path)
    video = next((ds / "videos").glob("observation.depth.wrist/*/*.mp4"))
    with av.open(str(video)) as c:
        pos, size = [(p.pos, p.size) for p in c.demux(c.streams.video[0]) if p.size and p.pos is not None][-1]
    with open(video, "r+b") as fh:
        fh.seek(pos + size // 2)
        byte = fh.read(1)
        fh.seek(pos + size // 2)
        fh.write(bytes([byte[0] ^ 0xFF]))
    before, after = episode_hashes(dataset), episode_hashes(ds)
    assert after[1] != before[1] and after[0] == before[0]


def test_preview_writes_video_and_contact_sheet(dataset, tmp_path):
    import av
    from PIL import Image

    paths = run_preview(PreviewConfig(dataset=dataset, episode=1, out=tmp_path))
    with av.open(str(paths["video"])) as c:
        frames = sum(1 for _ in c.decode(video=0))
    lengths = (
        pq.read_table(next((dataset / "meta" / "episodes").glob("*/*.parquet"))).column("length").to_pylist()
    )
    assert frames == lengths[1] == 16 - 4  # the demo's 16 steps minus its no-ops (steps 0-2 and 15)
    sheet = np.asarray(Image.open(paths["sheet"]))
    assert sheet.shape[0] > 300 and sheet.std() > 10
    points = np.asarray(Image.open(paths["points"]))
    assert points.shape[0] > 300 and points.std() > 10
    with pytest.raises(ValueError, match="no episode 7"):
        run_preview(PreviewConfig(dataset=dataset, episode=7, out=tmp_path))


def test_views_back_project_onto_each_other_unless_a_pose_is_off(dataset):
    """The point-cloud preview's number: the wrist camera's world points lie on the agentview's (median gap at
    the pixel spacing, a few mm) with the stored matrices; with its pose 3 cm off along its optical axis, or
    in
    OpenGL's axes instead of OpenCV's, the gap says so."""
    ep = load_episode(dataset, 0)
    for t in (0, len(ep["state"]) - 1):
        assert view_agreement(frame_points(ep, t))["wrist"] < 0.006
    T = ep["T"]["wrist"][0].copy()
    ep["T"]["wrist"][0] = T @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.03], [0, 0, 0, 1]])
    assert view_agreement(frame_points(ep, 0))["wrist"] > 0.015
    ep["T"]["wrist"][0] = T @ np.diag([1.0, -1.0, -1.0, 1.0])
    assert view_agreement(frame_points(ep, 0))["wrist"] > 0.05


def test_unfinished_build_output_is_not_valid(dataset, tmp_path):
    ds = _copy(dataset, tmp_path)
    run_file = ds / "meta" / "vla4d" / "run.json"
    record = json.loads(run_file.read_text())
    run_file.write_text(
        json.dumps(record | {"shards": ["libero_spatial-00-0000-0001"]})
    )  # as `vla4d build` writes
    msg = _messages(val.run(val.ValidateConfig(ds, sample_frames=0)))
    assert "COMPLETE" in msg and "not finished" in msg
    partial = ds.rename(tmp_path / "ds.partial")
    assert ".partial folder" in _messages(val.run(val.ValidateConfig(partial, sample_frames=0)))


def test_counts_against_a_manifest_and_unreadable_metadata_are_reported(dataset, tmp_path):
    meta = val.run(val.ValidateConfig(dataset, sample_frames=0))
    assert meta == []
    task = sim.get_task("libero_spatial", 0).language
    lengths = [
        int(n) for n in pq.read_table(next((dataset / "meta" / "episodes").glob("*/*.parquet")))["length"]
    ]
    right = tmp_path / "right.json"
    right.write_text(json.dumps({"tasks": {task: {"episodes": 2, "frames": sum(lengths)}}}))
    assert val.run(val.ValidateConfig(dataset, manifest=right, sample_frames=0)) == []
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"tasks": {task: {"episodes": 3, "frames": None}}}))  # null: not compared
    (p,) = val.run(val.ValidateConfig(dataset, manifest=wrong, sample_frames=0))
    assert p.where == str(wrong) and p.message == f"task '{task}': 2 episodes, manifest says 3"
    wider = tmp_path / "wider.json"  # the whole dataset's manifest against a download of one task
    wider.write_text(
        json.dumps(
            {
                "tasks": {
                    task: {"episodes": 2, "frames": sum(lengths)},
                    "another task": {"episodes": 50, "frames": None},
                }
            }
        )
    )
    (p,) = val.run(val.ValidateConfig(dataset, manifest=wider, sample_frames=0))
    assert p.message == "task 'another task': 0 episodes, manifest says 50"
    assert val.run(val.ValidateConfig(dataset, manifest=wider, sample_frames=0, held_tasks_only=True)) == []
    result = CliRunner().invoke(
        app, ["validate", str(dataset), "--manifest", str(wider), "--held-tasks-only", "--sample-frames", "0"]
    )
    assert result.exit_code == 0, result.output
    assert "valid (1 of the manifest's 2 tasks compared" in " ".join(result.output.split())
    assert CliRunner().invoke(app, ["validate", str(dataset), "--held-tasks-only"]).exit_code == 2
    other = tmp_path / "other.json"  # a task the manifest does not list is reported, subset or not
    other.write_text(json.dumps({"tasks": {"another task": {"episodes": 50, "frames": 9000}}}))
    (p,) = val.run(val.ValidateConfig(dataset, manifest=other, sample_frames=0, held_tasks_only=True))
    assert (
        p.where == str(other)
        and p.message == f"task '{task}': 2 episodes in the dataset, not in the manifest"
    )
    cut = tmp_path / "cut.json"
    cut.write_text(right.read_text()[:20])
    (p,) = val.run(
        val.ValidateConfig(dataset, manifest=cut, sample_frames=0)
    )  # reported, the rest still checked
    assert p.where == str(cut) and p.message.startswith("not a readable manifest (invalid JSON")
    result = CliRunner().invoke(app, ["validate", str(dataset), "--manifest", str(cut)])
    assert result.exit_code == 1 and "cut.json" in result.output
    ds = _copy(dataset, tmp_path)
    info = ds / "meta" / "info.json"
    info.write_text(info.read_text()[:50])
    (p,) = val.run(val.ValidateConfig(ds))
    assert p.where == "meta/info.json" and "not readable JSON" in p.message


def _snippet(text, marker):
    """The python block right after ``<!-- marker -->`` in a markdown text."""
    m = re.search(rf"<!-- {marker} -->\n```python\n(.*?)```", text, re.DOTALL)
    assert m, f"no python block marked '{marker}'"
    return m.group(1)


def test_readme_reading_snippet_gives_metric_world_points(dataset, repo_root):
    """The README's recipe for a frame's point cloud, run as written on a fresh render: the table top it shows
    (most of libero_spatial's agentview) lands at the table's height, 0.9 m."""
    code = _snippet((repo_root / "README.md").read_text(), "readme-snippet: read-points")
    root_line = 'root = "data/vla4d_libero_quick"'
    assert root_line in code
    ns: dict = {}
    code = compile(code.replace(root_line, f"root = {str(dataset)!r}"), "README.md:read-points", "exec")
    exec(code, ns)  # noqa: S102 (the README's own code, on purpose)
    points, colors = ns["points"], ns["colors"]
    assert points.shape == colors.shape == (128 * 128, 3)
    assert np.isfinite(points).all() and 0.0 <= colors.min() and colors.max() <= 1.0
    hist, edges = np.histogram(points[:, 2], bins=np.arange(0.5, 1.5, 0.002))
    assert abs(edges[hist.argmax()] + 0.001 - 0.9) < 0.003


def test_card_point_cloud_recipe_matches_backproject(dataset):
    """The dataset card's numpy-only recipe (for hub users without vla4d) gives sim.backproject's points."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from vla4d_data.publish import card

    code = _snippet(card.build_card(dataset, "me/validate"), "card-snippet: points")
    ds = LeRobotDataset("me/validate", root=dataset)
    ns: dict = {"ds": ds}
    exec(compile(code, "card:points", "exec"), ns)  # noqa: S102 (the card's own code, on purpose)
    item = ds[0]
    depth = item["observation.depth.agentview"].numpy()[0] / 1000.0
    K = item["observation.camera.agentview.intrinsics"].numpy().astype(np.float64).reshape(3, 3)
    T = item["observation.camera.agentview.extrinsics"].numpy().astype(np.float64).reshape(4, 4)
    np.testing.assert_allclose(ns["points"], sim.backproject(depth, K, T), atol=1e-9)

"""The `annotate` command line on tiny LeRobot datasets: chunk, review, apply, stats, and their errors.

One session-scoped dataset of 3 episodes x 40 frames with known structure (runs of +x / +y / +z moves
and gripper flips) is built once; each test chunks or edits it into its own tmp folder.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from annotate import TrendConfig
from annotate.run import (
    ApplyConfig,
    ChunkRunConfig,
    ReviewConfig,
    StatsConfig,
    run_apply,
    run_chunk,
    run_review,
    run_stats,
)
from annotate.stats import EpisodeChunks, chunk_stats
from vla4d_data.schema import (
    ACTION,
    ANNOTATION_FILE,
    CHUNK_DT,
    CHUNK_INDEX,
    CHUNK_KEYS,
    CHUNK_START,
    CHUNK_TIME_LEFT,
    CHUNKS_FILE,
    OBS_JOINT_POS,
    OBS_STATE,
    RUN_FILE,
)

TREND_1S = TrendConfig(max_duration_s=1.0)

FPS = 20
OPEN, CLOSE = -1.0, 1.0
X, Y, Z = [0.5, 0, 0, 0, 0, 0], [0, 0.5, 0, 0, 0, 0], [0, 0, 0.5, 0, 0, 0]

# (task, segments of (n_steps, motion, gripper)) and the chunk starts the default trend merge gives:
# a chunk per run, runs longer than 1 s (20 steps) split at 20, a chunk at every gripper change.
EPISODES = [
    ("push the block", [(12, X, OPEN), (12, Y, OPEN), (16, Z, CLOSE)], [0, 12, 24]),
    ("push the block", [(10, X, OPEN), (10, Y, OPEN), (10, Y, CLOSE), (10, X, CLOSE)], [0, 10, 20, 30]),
    ("lift the block", [(25, X, OPEN), (15, Z, CLOSE)], [0, 20, 25]),
]


def segment_actions(segments) -> np.ndarray:
    return np.array([np.r_[m, g] for n, m, g in segments for _ in range(n)], dtype=np.float32)


def features(action_dim: int = 7) -> dict:
    return {
        ACTION: {"dtype": "float32", "shape": (action_dim,), "names": None},
        OBS_STATE: {"dtype": "float32", "shape": (9,), "names": None},
        OBS_JOINT_POS: {"dtype": "float32", "shape": (7,), "names": None},
    }


def make_dataset(root: Path, episodes: list[tuple[str, np.ndarray]], feats: dict | None = None) -> Path:
    """Writes a LeRobot dataset of the given (task, (T, D) actions) episodes; state integrates the actions."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = feats or features()
    ds = LeRobotDataset.create(repo_id="test/tiny", root=root, fps=FPS, features=feats, use_videos=False)
    for task, actions in episodes:
        T = actions.shape[0]
        pos = 0.1 * np.cumsum(actions[:, :3], axis=0)  # 5 cm per step: corners beyond AWE budgets
        state = np.c_[pos, np.tile([0, 0, 0, 1], (T, 1)), np.full((T, 2), 0.04)].astype(np.float32)
        joints = np.tile(np.linspace(0, 1, T)[:, None], (1, 7)).astype(np.float32)
        for t in range(T):
            frame = {k: v[t] for k, v in ((ACTION, actions), (OBS_STATE, state), (OBS_JOINT_POS, joints))}
            ds.add_frame({k: v for k, v in frame.items() if k in feats} | {"task": task})
        ds.save_episode()
    ds.finalize()
    return root


def tree_digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def read_frames(root: Path) -> pd.DataFrame:
    return pd.concat([pd.read_parquet(p) for p in sorted((root / "data").rglob("*.parquet"))]).sort_values(
        "index"
    )


def starts_of(frames: pd.DataFrame, episode: int) -> list[int]:
    ep = frames[frames.episode_index == episode].sort_values("frame_index")
    return np.flatnonzero(ep[CHUNK_START].to_numpy()).tolist()


@pytest.fixture(scope="session")
def source(tmp_path_factory) -> Path:
    root = make_dataset(
        tmp_path_factory.mktemp("src") / "tiny",
        [(task, segment_actions(segs)) for task, segs, _ in EPISODES],
    )
    (root / RUN_FILE).parent.mkdir(parents=True)
    (root / RUN_FILE).write_text('{"renderer": "test"}\n')
    return root


@pytest.fixture(scope="session")
def chunked(source, tmp_path_factory) -> tuple[Path, dict, object]:
    """(output root, digest of the input before the run, summary)."""
    before = tree_digest(source)
    out = tmp_path_factory.mktemp("chunked") / "tiny_chunked"
    # 1 s chunks (not the 0.5 s default) so that the tiny dataset's 20-step runs stay one chunk each.
    summary = run_chunk(ChunkRunConfig(source, out, method_config=TREND_1S, progress=False))
    return out, before, summary


# ---------------------------------------------------------------------------------------------- chunk


def test_chunk_writes_labelled_dataset_lerobot_opens(chunked):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _, summary = chunked
    ds = LeRobotDataset("local/tiny_chunked", root=out)
    assert set(CHUNK_KEYS) <= set(ds.meta.features)
    assert ds.meta.total_episodes == 3 and len(ds) == 120
    item = ds[13]  # episode 0, frame 13: second chunk [12, 24)
    assert int(item[CHUNK_INDEX]) == 1 and not bool(item[CHUNK_START])
    assert float(item[CHUNK_DT]) == pytest.approx(12 / FPS)
    assert float(item[CHUNK_TIME_LEFT]) == pytest.approx(11 / FPS)
    assert {k: ds.meta.stats[k]["count"][0] for k in CHUNK_KEYS} == dict.fromkeys(CHUNK_KEYS, 120)
    assert (summary.episodes, summary.frames, summary.chunks) == (3, 120, 10)
    assert "12.00 frames per chunk" in summary.line()


def test_chunk_labels_partition_and_match_known_structure(chunked, source):
    out, _, _ = chunked
    frames, src = read_frames(out), read_frames(source)
    for e, (_, segs, want) in enumerate(EPISODES):
        ep = frames[frames.episode_index == e].sort_values("frame_index")
        T = len(ep)
        assert starts_of(frames, e) == want
        # the labels, written out frame by frame (not with labels_from_starts, the function under test)
        bounds = [*want, T]
        index = [c for c in range(len(want)) for _ in range(bounds[c], bounds[c + 1])]
        dt = [(bounds[c + 1] - bounds[c]) / FPS for c in index]
        left = [(bounds[c + 1] - t) / FPS for t, c in enumerate(index)]
        np.testing.assert_array_equal(ep[CHUNK_INDEX], index)
        np.testing.assert_allclose(ep[CHUNK_DT], dt, rtol=1e-6)
        np.testing.assert_allclose(ep[CHUNK_TIME_LEFT], left, rtol=1e-6)
        # dts of the chunks sum to the episode duration
        assert ep[CHUNK_DT].to_numpy()[want].sum() == pytest.approx(T / FPS)
        # every gripper change starts a chunk
        g = np.stack(ep[ACTION].to_numpy())[:, 6] > 0
        assert set(np.flatnonzero(g[1:] != g[:-1]) + 1) <= set(want)
    # recorded actions and observations are untouched
    for key in (ACTION, OBS_STATE, OBS_JOINT_POS):
        np.testing.assert_array_equal(np.stack(frames[key].to_numpy()), np.stack(src[key].to_numpy()))


def test_chunk_sidecars(chunked, source):
    from vla4d_data.render.lerobot_io import dataset_fingerprint

    out, _, _ = chunked
    ann = json.loads((out / ANNOTATION_FILE).read_text())
    assert ann["method"] == "trend" and ann["params"] == json.loads(
        json.dumps(dataclasses.asdict(TREND_1S))
    )
    assert (ann["num_samples"], ann["num_episodes"], ann["num_frames"], ann["fps"]) == (10, 3, 120, FPS)
    assert ann["edited_by_hand"] is False and ann["edited_episodes"] == []
    assert ann["input_dataset"] == {"path": str(source.resolve()), "data_hash": dataset_fingerprint(source)}
    table = pd.read_parquet(out / CHUNKS_FILE)
    assert len(table) == ann["num_samples"]
    e1 = table[table.episode_index == 1]
    assert e1.start.tolist() == [0, 10, 20, 30] and e1.length.tolist() == [10] * 4
    assert e1["index"].tolist() == [40, 50, 60, 70]
    # straight 10-step runs: each chunk's command is its run's constant action, its dt 10 / 20 Hz (literals,
    # not chunk_actions, the function under test)
    want = [[*X, OPEN, 0.5], [*Y, OPEN, 0.5], [*Y, CLOSE, 0.5], [*X, CLOSE, 0.5]]
    np.testing.assert_allclose(np.stack(e1.action.to_numpy()), want, atol=1e-6)
    assert (out / RUN_FILE).read_text() == (source / RUN_FILE).read_text()  # provenance carried over


def test_chunk_leaves_input_unchanged(chunked, source):
    _, before, _ = chunked
    assert tree_digest(source) == before


def test_chunk_refuses_existing_output_unless_overwrite(chunked, source):
    out, _, _ = chunked
    with pytest.raises(FileExistsError, match="--overwrite"):
        run_chunk(ChunkRunConfig(source, out, progress=False))
    with pytest.raises(ValueError, match="outside the input"):
        run_chunk(ChunkRunConfig(source, source / "inner", progress=False))


def test_chunk_overwrite_with_other_method(chunked, source, tmp_path):
    out = tmp_path / "awe"
    run_chunk(ChunkRunConfig(source, out, progress=False))  # an earlier annotation: ours to replace
    (out / "stale.txt").write_text("x")
    summary = run_chunk(ChunkRunConfig(source, out, method="awe", overwrite=True, progress=False))
    assert not (out / "stale.txt").exists()
    ann = json.loads((out / ANNOTATION_FILE).read_text())
    assert ann["method"] == "awe" and ann["num_samples"] == summary.chunks
    frames = read_frames(out)
    for e in range(3):  # straight-line runs: AWE keeps only the corners and gripper changes
        assert starts_of(frames, e) == {0: [0, 12, 24], 1: [0, 10, 20, 30], 2: [0, 25]}[e]


def test_rechunking_an_annotated_dataset_replaces_labels(chunked, tmp_path):
    out, _, _ = chunked
    run_chunk(ChunkRunConfig(out, tmp_path / "re", method="keyframe", progress=False))
    ann = json.loads((tmp_path / "re" / ANNOTATION_FILE).read_text())
    assert ann["method"] == "keyframe" and ann["previous_annotation"]["method"] == "trend"
    assert "observation.joint_pos" in ann["inputs"]["joint_vel"]
    frames = read_frames(tmp_path / "re")
    assert frames[CHUNK_DT].notna().all() and list(frames.columns).count(CHUNK_DT) == 1


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("no_action", r"has no 'action' feature"),
        ("nan", r"episode 1, frame 5: 'action'\[2\]"),
        ("dim6", r"feature 'action' has shape \(6,\), expected \(7,\)"),
    ],
)
def test_chunk_input_errors_name_dataset_episode_key(tmp_path, case, match):
    a = segment_actions([(8, X, OPEN)])
    feats, eps = features(), [("t", a), ("t", a.copy())]
    if case == "no_action":
        feats = {k: v for k, v in feats.items() if k != ACTION}
    elif case == "nan":
        eps[1][1][5, 2] = np.nan
    else:
        feats = features(action_dim=6)
        eps = [("t", a[:, :6])]
    root = make_dataset(tmp_path / f"bad_{case}", eps, feats)
    with pytest.raises((KeyError, ValueError), match=match) as err:
        run_chunk(ChunkRunConfig(root, tmp_path / "out", progress=False))
    assert str(root) in str(err.value)
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------- review / apply


def test_review_writes_png_and_chunk_file(chunked, tmp_path):
    out, _, _ = chunked
    written = run_review(ReviewConfig(out, tmp_path / "rev", episodes=(1,)))
    assert sorted(p.name for p in written) == ["episode_1.png", "episode_1_chunks.csv"]
    png = tmp_path / "rev" / "episode_1.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    df = pd.read_csv(tmp_path / "rev" / "episode_1_chunks.csv", comment="#")
    assert df[["start", "end"]].to_numpy().tolist() == [[0, 10], [10, 20], [20, 30], [30, 40]]
    assert df.dt.tolist() == [0.5] * 4 and df.gripper.tolist() == [-1, -1, 1, 1]
    with pytest.raises(ValueError, match="no episode"):
        run_review(ReviewConfig(out, tmp_path / "rev", episodes=(7,)))


def edit_file(chunked, tmp_path, rows: list[tuple[int, int]]) -> Path:
    out, _, _ = chunked
    run_review(ReviewConfig(out, tmp_path / "rev", episodes=(1,), plots=False))
    path = tmp_path / "rev" / "episode_1_chunks.csv"
    df = pd.read_csv(path, comment="#")
    df = pd.DataFrame({"chunk": range(len(rows)), "start": [r[0] for r in rows], "end": [r[1] for r in rows]})
    df.to_csv(path, index=False)  # a person's edit: the informational columns dropped
    return path


def test_apply_merge_changes_labels_and_records_edit(chunked, tmp_path):
    out, _, _ = chunked
    path = edit_file(chunked, tmp_path, [(0, 10), (10, 20), (20, 40)])  # merge the two closed chunks
    before = tree_digest(out)
    summary = run_apply(ApplyConfig(out, (path.parent,), tmp_path / "edited"))
    assert summary.edited_episodes == (1,) and summary.chunks == 9
    frames = read_frames(tmp_path / "edited")
    assert starts_of(frames, 1) == [0, 10, 20]
    assert starts_of(frames, 0) == [0, 12, 24]  # other episodes keep their labels
    ep1 = frames[frames.episode_index == 1].sort_values("frame_index")
    assert ep1[CHUNK_DT].tolist()[20:] == [1.0] * 20
    ann = json.loads((tmp_path / "edited" / ANNOTATION_FILE).read_text())
    assert ann["edited_by_hand"] is True and ann["edited_episodes"] == [1]
    assert ann["method"] == "trend" and ann["num_samples"] == 9
    assert ann["edit_files"] == [str(path.resolve())]
    assert len(pd.read_parquet(tmp_path / "edited" / CHUNKS_FILE)) == 9
    assert tree_digest(out) == before
    stats = run_stats(StatsConfig(tmp_path / "edited"))
    assert stats["edited_by_hand"] is True and stats["overall"]["chunks"] == 9


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        ([(0, 10), (10, 22), (20, 40)], r"episode 1: chunk 1 \[10, 22\) overlaps chunk 2"),
        ([(0, 10), (10, 18), (20, 40)], r"episode 1: gap between chunk 1 \(ends at 18\) and chunk 2"),
        ([(0, 10), (10, 20), (20, 38)], r"episode 1: last chunk 2 ends at 38.*40 frames"),
        ([(0, 10), (10, 30), (30, 40)], r"episode 1: chunk 1 \[10, 30\) spans a gripper change at frame 20"),
        ([(2, 10), (10, 40)], r"episode 1: chunk 0 starts at frame 2"),
    ],
)
def test_apply_refuses_broken_edits(chunked, tmp_path, rows, match):
    out, _, _ = chunked
    path = edit_file(chunked, tmp_path, rows)
    with pytest.raises(ValueError, match=match):
        run_apply(ApplyConfig(out, (path,), tmp_path / "edited"))
    assert not (tmp_path / "edited").exists()


# ---------------------------------------------------------------------------------------------- stats


def test_chunk_stats_literal():
    # one episode, 4 frames, chunks [0, 2) and [2, 4) at 2 Hz; dx = 1, 3 | 2, 2 -> means 2 and 2.
    a = np.zeros((4, 7))
    a[:, 0] = [1, 3, 2, 2]
    a[:, 6] = -1
    b = np.zeros((3, 7))
    b[:, 6] = [-1, 1, 1]  # chunks [0, 1) and [1, 3): no motion, deviation 0
    s = chunk_stats([EpisodeChunks("t1", a, np.array([0, 2])), EpisodeChunks("t2", b, np.array([0, 1]))], 2.0)
    t1, t2, o = s["per_task"]["t1"], s["per_task"]["t2"], s["overall"]
    assert (t1["frames"], t1["chunks"], t1["frames_per_chunk"]) == (4, 2, 2.0)
    assert t1["dev_max"] == 1.0 and t1["dev_mean"] == pytest.approx(2 / 24)  # |1-2| + |3-2| over 4x6
    assert t2["dev_max"] == 0.0 and t2["length_counts"] == {1: 1, 2: 1}
    assert (o["episodes"], o["frames"], o["chunks"]) == (2, 7, 4)
    assert o["frames_per_chunk"] == 1.75 and o["dt_mean"] == pytest.approx(0.875)
    assert o["dt_p50"] == 1.0 and o["dt_min"] == 0.5 and o["dt_max"] == 1.0
    assert o["dev_mean"] == pytest.approx(2 / 42)
    assert o["length_counts"] == {1: 1, 2: 3}


def test_stats_on_dataset_writes_json_and_histogram(chunked, tmp_path):
    out, _, _ = chunked
    s = run_stats(StatsConfig(out, tmp_path / "s.json", tmp_path / "h.png"))
    assert s["overall"]["frames_per_chunk"] == 12.0 and s["method"] == "trend"
    assert s["per_task"]["push the block"]["chunks"] == 7 and s["per_task"]["lift the block"]["chunks"] == 3
    assert s["overall"]["dev_max"] == 0.0  # every chunk is one constant run
    assert json.loads((tmp_path / "s.json").read_text())["overall"]["chunks"] == 10
    assert (tmp_path / "h.png").stat().st_size > 1000


# ------------------------------------------------------------------------------------------------ CLI


def test_cli_chunk_with_method_options_and_errors(source, tmp_path):
    from typer.testing import CliRunner

    from annotate.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["chunk", str(source), "--out", str(tmp_path / "o"), "--max-len", "5"])
    assert res.exit_code == 0, res.output
    assert "3 episodes, 120 frames ->" in res.output
    ann = json.loads((tmp_path / "o" / ANNOTATION_FILE).read_text())
    assert ann["params"]["max_len"] == 5 and ann["num_samples"] == 26  # every run cut into 5-step chunks
    res = runner.invoke(app, ["chunk", str(source), "--out", str(tmp_path / "o2"), "--budget", "0.01"])
    assert res.exit_code == 2 and "--budget (awe)" in res.output
    res = runner.invoke(app, ["chunk", str(source), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "--overwrite" in res.output
    res = runner.invoke(app, ["stats", str(tmp_path / "o")])
    assert res.exit_code == 0 and "push the block" in res.output
    res = runner.invoke(app, ["review", str(source), "--out", str(tmp_path / "r")])
    assert res.exit_code == 2 and "not annotated" in res.output


def test_chunk_carries_videos_over_unencoded(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cam = "observation.images.cam"
    feats = {ACTION: features()[ACTION], cam: {"dtype": "video", "shape": (64, 64, 3), "names": None}}
    src = LeRobotDataset.create(repo_id="test/vid", root=tmp_path / "v", fps=FPS, features=feats)
    a = segment_actions([(10, X, OPEN)])
    for _ in range(2):
        for t in range(10):
            src.add_frame({ACTION: a[t], cam: np.full((64, 64, 3), 20 * t, np.uint8), "task": "t"})
        src.save_episode()
    src.finalize()
    run_chunk(ChunkRunConfig(tmp_path / "v", tmp_path / "o", progress=False))
    videos = sorted(p.relative_to(tmp_path / "v") for p in (tmp_path / "v" / "videos").rglob("*.mp4"))
    assert videos and all(
        (tmp_path / "o" / v).read_bytes() == (tmp_path / "v" / v).read_bytes() for v in videos
    )
    out = LeRobotDataset("local/o", root=tmp_path / "o")
    ref = LeRobotDataset("local/v", root=tmp_path / "v")
    assert out[13][cam].shape == (3, 64, 64) and float(out[13][CHUNK_DT]) == 0.5
    np.testing.assert_array_equal(out[13][cam].numpy(), ref[13][cam].numpy())


def test_overwrite_never_deletes_a_folder_annotate_did_not_write(source, tmp_path):
    """`annotate chunk DATASET --out SOME_FOLDER --overwrite` on an unrelated folder (the hostile pass's
    case), and on a LeRobot dataset that annotate did not write: refused, exit 2, everything left in place; an
    empty folder may be used."""
    from typer.testing import CliRunner

    from annotate.cli import app

    unrelated = tmp_path / "thesis"
    unrelated.mkdir()
    (unrelated / "chapter1.tex").write_text("precious")
    res = CliRunner().invoke(app, ["chunk", str(source), "--out", str(unrelated), "--overwrite"])
    assert res.exit_code == 2 and "did not write" in res.output and "refusing to delete" in res.output
    assert (unrelated / "chapter1.tex").read_text() == "precious"
    foreign = tmp_path / "foreign_dataset"
    (foreign / "meta").mkdir(parents=True)
    (foreign / "meta" / "info.json").write_text("{}")
    with pytest.raises(FileExistsError, match="did not write"):
        run_chunk(ChunkRunConfig(source, foreign, overwrite=True, progress=False))
    assert (foreign / "meta" / "info.json").read_text() == "{}"
    empty = tmp_path / "empty"
    empty.mkdir()
    run_chunk(ChunkRunConfig(source, empty, overwrite=True, progress=False))
    assert (empty / ANNOTATION_FILE).is_file()


def test_content_hash_of_a_chunked_copy_is_its_renders_and_one_changed_row_changes_it(
    chunked, source, tmp_path
):
    """The manifest's per-episode content hashes: a chunked copy hashes as its source (no false alarm in
    `vla4d validate --manifest` on it), while one changed parquet value changes its episode's hash and only
    that one."""
    import shutil

    import pyarrow as pa
    import pyarrow.parquet as pq

    from vla4d_data.build.manifest import episode_hashes

    out, _, _ = chunked
    assert episode_hashes(out) == episode_hashes(source)
    tampered = tmp_path / "tampered"
    shutil.copytree(source, tampered)
    path = min((tampered / "data").glob("*/*.parquet"))
    table = pq.read_table(path)
    actions = table.column("action").to_pylist()
    row = next(i for i, e in enumerate(table.column("episode_index").to_pylist()) if e == 1)
    actions[row] = [a + 1e-6 for a in actions[row]]  # one row of episode 1, by a millionth
    table = table.set_column(table.schema.get_field_index("action"), "action",
                             pa.array(actions, type=table.schema.field("action").type))
    pq.write_table(table, path)
    before, after = episode_hashes(source), episode_hashes(tampered)
    assert after[1] != before[1] and {e: h for e, h in after.items() if e != 1} == {
        e: h for e, h in before.items() if e != 1
    }

"""``vla4d build``: sharded, resumable rendering merged into one dataset, on tiny real demos.

Two task files are recorded in the simulator (no expert): task 0 with 3 short demos, task 1 with 2 (one of
them with a NaN action, a cleaning drop). With 2 demos per shard that is 3 shards. One camera keeps the
rendering cheap (cameras are render.py's business, tested in test_render.py). Every build here must give the
same bytes as the uninterrupted 1-worker reference: killed and resumed with 2 workers, and on a local Ray
instance with 2 CPUs.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import procs_util
import pytest

from vla4d_data import procs, sim
from vla4d_data import schema as C
from vla4d_data.build import manifest as pipeline_manifest
from vla4d_data.build import merge as pipeline_merge
from vla4d_data.build import pipeline
from vla4d_data.build import plan as build_plan
from vla4d_data.build.manifest import ManifestMismatch
from vla4d_data.inspect import validate as val
from vla4d_data.sources.scripted import write_demo_file

pytestmark = pytest.mark.slow

DEMOS = {0: [(10, 1), (8, 2), (9, 3)], 1: [(9, 4), (8, 5)]}  # task index -> (steps, action seed) per demo
SHARD_IDS = ["libero_spatial-00-0000-0001", "libero_spatial-00-0002-0002", "libero_spatial-01-0000-0001"]
FRAMES = {0: 10 + 8 + 9, 1: 9}  # every step moves (no no-ops); task 1's demo_1 is dropped (NaN action)


def _actions(n: int, seed: int) -> np.ndarray:
    t = np.arange(n)[:, None]
    acts = np.zeros((n, 7))
    acts[:, :3] = 0.3 * np.sin(t / 3 + seed + np.array([0.0, 1.0, 2.0]))  # never still: no no-op steps
    acts[:, 6] = -1.0
    return acts


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("demos")
    for index, specs in DEMOS.items():
        task = sim.get_task("libero_spatial", index)
        recorded = []
        with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
            env.reset(seed=index)
            xml = env.model_xml()
            env.reset_from_xml(xml, env.get_state())  # record in the model a replay rebuilds
            start = env.get_state()
            for n, seed in specs:  # one layout per task (each reset rebuilds the model: seconds); own actions
                env.set_state(start)
                acts, states = _actions(n, seed), []
                for a in acts:
                    states.append(env.get_state())
                    env.step(a)
                recorded.append((acts, np.array(states), xml))
        path = build_plan.demo_file_path(root, task)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_demo_file(path, task, recorded)
    with h5py.File(build_plan.demo_file_path(root, sim.get_task("libero_spatial", 1)), "r+") as f:
        f["data/demo_1/actions"][3, 0] = np.nan
    return root


def _cfg(demos: Path, out: Path, **kw) -> build_plan.BuildConfig:
    kw = {"workers": 1, "manifest_out": out.parent / "manifest.json", "suites": ("libero_spatial",),
          "tasks": ("1", "0"), "shard_size": 2, "repo_id": "test/pipeline", "cameras": ("agentview",),
          "progress": False, **kw}
    return build_plan.BuildConfig(input=demos, output=out, **kw)


def tree(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, by relative path."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def reference(demos, tmp_path_factory):
    """The uninterrupted build with one local worker; every other build is compared with it."""
    out = tmp_path_factory.mktemp("ref") / "ds"  # the same folder name everywhere: it is recorded
    summary = pipeline.run(_cfg(demos, out))
    return out, summary


def test_plan_ids_and_order_are_fixed(demos):
    plan = build_plan.plan(_cfg(demos, demos.parent / "unused" / "ds"))  # tasks given as ("1", "0")
    assert [s.id for s in plan.shards] == SHARD_IDS
    assert [s.demo_keys for s in plan.shards] == [("demo_0", "demo_1"), ("demo_2",), ("demo_0", "demo_1")]
    few = build_plan.plan(_cfg(demos, demos.parent / "unused" / "ds", demos_per_task=1, shard_size=1))
    assert [s.id for s in few.shards] == ["libero_spatial-00-0000-0000", "libero_spatial-01-0000-0000"]
    with pytest.raises(FileNotFoundError, match="have no demo file"):
        build_plan.plan(_cfg(demos, demos.parent / "x", tasks=("0", "5")))
    with pytest.raises(ValueError, match="shard_size"):
        _cfg(demos, demos.parent / "x", shard_size=0)
    assert _cfg(demos, demos.parent / "x", workers=0).workers == procs.cpu_count() >= 1  # 0: one per CPU
    with pytest.raises(ValueError, match="gl_threads"):
        _cfg(demos, demos.parent / "x", gl_threads=0)


def test_uninterrupted_build_opens_validates_and_reports_drops(reference):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, summary = reference
    assert summary["shards"] == 3 and summary["shards_rendered"] == 3 and not summary["shards_failed"]
    assert pipeline_merge.is_complete(out) and not (out.parent / "ds.partial").exists()
    ds = LeRobotDataset("test/pipeline", root=out)
    assert ds.meta.total_episodes == 4 and len(ds) == FRAMES[0] + FRAMES[1]
    assert ds[len(ds) - 1][C.TASK] == sim.get_task("libero_spatial", 1).language
    # Sidecars under their merged indices, pointing back at their shard and source demo.
    record = json.loads((out / C.EPISODE_META_FILE.format(index=3)).read_text())
    got = (record["shard"], record[C.EP_SOURCE_DEMO], record["shard_episode_index"])
    assert got == (SHARD_IDS[2], "demo_0", 0)
    assert (out / record[C.EP_MODEL_FILE]).is_file() and record[C.EP_MODEL_FILE].endswith(
        "episode_000003.xml.gz"
    )
    report = json.loads((out / C.REPORT_FILE).read_text())
    assert [e["index"] for e in report["episodes"]] == [0, 1, 2, 3]
    (drop,) = report["dropped"]
    assert (drop["shard"], drop["demo"], drop["kind"]) == (SHARD_IDS[2], "demo_1", "invalid_actions")
    assert "NaN" in drop["reason"] and report["errors"] == 0 and report["episodes_in"] == 5
    run = json.loads((out / C.RUN_FILE).read_text())
    assert [s["id"] for s in run["shards"]] == SHARD_IDS and run["shards"][2]["episodes"] == [3, 4]
    assert "workers" not in run["config"] and "wall_s" not in report  # nothing run-dependent in the dataset
    assert "gl_threads" not in run["config"]
    # One llvmpipe thread per rendering process by default (its workers set LP_NUM_THREADS before any GL).
    markers = [
        json.loads(p.read_text())
        for p in (out.parent / "ds.work" / "shards").glob(f"*/{build_plan.SHARD_MARKER}")
    ]
    assert len(markers) == 3 and {m["gl_threads"] for m in markers} == {"1"}
    # The manifest records the platform its workers rendered on: a process that imports vla4d_data first (as
    # they do) is kernel-pinned, where this pytest process, which loaded numpy before, may not be.
    assert [m["platform"] for m in markers] == [procs_util.worker_platform()] * 3
    assert json.loads((out.parent / "manifest.json").read_text())["platform"] == markers[0]["platform"]
    info = subprocess.run(
        [
            str(Path(sys.executable).parent / "lerobot-edit-dataset"),
            "--repo_id",
            "test/pipeline",
            "--root",
            str(out),
            "--operation.type",
            "info",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert info.returncode == 0, info.stderr[-2000:]
    assert "Total episode: 4" in info.stdout and f"Total frame(Actual Count): {len(ds)}" in info.stdout
    manifest = out.parent / "manifest.json"
    assert (
        val.run(val.ValidateConfig(dataset=out, manifest=manifest, sample_frames=2)) == []
    )  # hashes compared
    tasks = json.loads(manifest.read_text())["tasks"]
    language = sim.get_task("libero_spatial", 0).language
    t0 = tasks[language]
    assert (t0["episodes"], t0["frames"], t0["dropped"]) == (3, FRAMES[0], 0)
    # The content hash is checked from the dataset alone: a manifest whose hash differs is reported.
    other = json.loads(manifest.read_text())
    other["tasks"][language]["content_hash"] = "0" * 64
    (out.parent / "other.json").write_text(json.dumps(other))
    (p,) = val.run(val.ValidateConfig(dataset=out, manifest=out.parent / "other.json", sample_frames=0))
    assert p.message.startswith(f"task '{language}': content differs from the manifest's content_hash")


def test_killed_build_with_two_workers_resumes_to_the_same_bytes(reference, demos, tmp_path):
    """kill -9 after the first shard, rerun: only unfinished shards are redone, and with 2 workers (before
    and after the kill) the bytes equal those of the 1-worker reference."""
    out = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "vla4d_data.cli",
        "build",
        "--input",
        str(demos),
        "--output",
        str(out),
        "--suite",
        "libero_spatial",
        "--task",
        "1",
        "--task",
        "0",
        "--shard-size",
        "2",
        "--workers",
        "2",
        "--repo-id",
        "test/pipeline",
        "--camera",
        "agentview",
        "--manifest-out",
        str(tmp_path / "m.json"),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    markers = out.with_name("ds.work") / "shards"
    deadline = time.monotonic() + 240
    try:
        while not list(markers.glob(f"*/{build_plan.SHARD_MARKER}")):
            assert proc.poll() is None, "the build ended before any shard completed"
            assert time.monotonic() < deadline, "no shard completed in time"
            time.sleep(0.2)
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # kill -9 of the driver only: its workers must die with it
        proc.wait()
    done = [json.loads(p.read_text()) for p in markers.glob(f"*/{build_plan.SHARD_MARKER}")]
    assert procs_util.wait_dead({m["pid"] for m in done}) == set()  # PDEATHSIG: dead within moments
    # Never mistaken for complete: no output folder; validate refuses it.
    assert not out.exists() and not pipeline_merge.is_complete(out.with_name("ds.partial"))
    assert val.run(val.ValidateConfig(dataset=out))[0].message.startswith("not a LeRobot dataset")
    summary = pipeline.run(_cfg(demos, out, workers=2, manifest_out=tmp_path / "m.json"))
    assert summary["shards_skipped"] >= 1 and summary["shards_rendered"] == 3 - summary["shards_skipped"]
    # The full build's cost is still measured: summed over all shards, the killed run's included.
    tot = summary["all_shards"]
    assert tot["shards_timed"] == tot["shards_with_cpu_s"] == 3 and tot["frames"] == summary["frames_out"]
    assert tot["cpu_s"] > 0 and tot["wall_s"] > 0
    assert tree(out) == tree(reference[0])
    assert (tmp_path / "m.json").read_bytes() == (reference[0].parent / "manifest.json").read_bytes()


def test_ray_engine_gives_the_same_bytes(reference, demos, tmp_path):
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=128 * 1024**2)
    try:
        summary = pipeline.run(_cfg(demos, tmp_path / "ds", engine="ray", workers=2, manifest_out=None))
    finally:
        ray.shutdown()
    assert summary["engine"] == "ray" and summary["shards_rendered"] == 3
    assert tree(tmp_path / "ds") == tree(reference[0])


def test_merge_killed_before_its_marker_is_not_complete(reference, demos, tmp_path, monkeypatch):
    out = tmp_path / "ds"
    shutil.copytree(reference[0].with_name("ds.work") / "shards", tmp_path / "ds.work" / "shards")

    def killed(*_args):
        raise KeyboardInterrupt  # stands for a kill between the last file and the marker

    monkeypatch.setattr(pipeline_merge, "_write_complete", killed)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(_cfg(demos, out, manifest_out=None))
    partial = tmp_path / "ds.partial"
    assert not out.exists() and (partial / "meta" / "info.json").is_file()
    with pytest.raises(pipeline_merge.IncompleteDatasetError, match="not a complete vla4d build"):
        pipeline_merge.require_complete(partial)
    monkeypatch.undo()
    summary = pipeline.run(_cfg(demos, out, manifest_out=None))
    assert summary["shards_skipped"] == 3 and summary["merged"]
    assert tree(out) == tree(reference[0]) and not partial.exists()


def test_manifest_check_passes_on_a_rerun_and_fails_with_a_readable_diff(reference, demos, tmp_path):
    out, _ = reference
    manifest = out.parent / "manifest.json"
    summary = pipeline.run(_cfg(demos, out, manifest_out=None, check_manifest=manifest))
    assert summary["manifest_check"] == "passed" and not summary["merged"] and summary["shards_skipped"] == 3
    bad = json.loads(manifest.read_text())
    language = sim.get_task("libero_spatial", 0).language
    bad["tasks"][language]["frames"] += 1
    bad_path = tmp_path / "bad.json"
    bad_path.write_text(json.dumps(bad))
    with pytest.raises(ManifestMismatch) as info:
        pipeline.run(_cfg(demos, out, manifest_out=None, check_manifest=bad_path))
    assert info.value.lines == [
        f"libero_spatial/0 '{language}': frames manifest {FRAMES[0] + 1}, regenerated {FRAMES[0]}"
    ]
    cli = subprocess.run(
        [
            sys.executable,
            "-m",
            "vla4d_data.cli",
            "build",
            "--input",
            str(demos),
            "--output",
            str(out),
            "--suite",
            "libero_spatial",
            "--task",
            "0",
            "--task",
            "1",
            "--shard-size",
            "2",
            "--repo-id",
            "test/pipeline",
            "--camera",
            "agentview",
            "--check-manifest",
            str(bad_path),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert cli.returncode == 1
    assert "manifest check failed" in cli.stdout and f"frames manifest {FRAMES[0] + 1}" in cli.stdout
    # A hash made on another platform differs, and the diff says that the platform differs.
    other = json.loads(manifest.read_text())
    other["tasks"][language]["source_hash"] = "0" * 64
    other["platform"] = {**other["platform"], "cpu": "another CPU"}  # whatever this machine is
    assert pipeline_manifest.diff(
        _cfg(demos, out), pipeline_manifest.task_entries(out, build_plan.plan(_cfg(demos, out))), other
    )[-1].startswith("note: the manifest was made on another platform")
    # A partial entry (frames and hashes not measured on the manifest's platform, null) is still checked on
    # the rest, and counted.
    partial = json.loads(manifest.read_text())
    partial["tasks"][language].update(frames=None, content_hash=None, source_hash=None)
    partial_path = tmp_path / "partial.json"
    partial_path.write_text(json.dumps(partial))
    # A manifest cut short is refused naming the file, before any work (the output is left as it was).
    cut = tmp_path / "cut.json"
    cut.write_text(partial_path.read_text()[:100])
    before = tree(out)
    with pytest.raises(ValueError, match=r"cut\.json: not a readable manifest \(invalid JSON"):
        pipeline.run(_cfg(demos, out, manifest_out=None, check_manifest=cut))
    assert tree(out) == before
    summary = pipeline.run(_cfg(demos, out, manifest_out=None, check_manifest=partial_path))
    assert summary["manifest_check"] == "passed" and summary["manifest_tasks_partial"] == 1
    partial["tasks"][language]["episodes"] += 1
    partial_path.write_text(json.dumps(partial))
    with pytest.raises(ManifestMismatch) as info:
        pipeline.run(_cfg(demos, out, manifest_out=None, check_manifest=partial_path))
    n = partial["tasks"][language]["episodes"]
    assert info.value.lines == [f"libero_spatial/0 '{language}': episodes manifest {n}, regenerated {n - 1}"]


def test_a_subset_is_checked_against_the_tasks_it_covers(reference, demos, tmp_path):
    """One task of a two-task manifest: rendered from the reference's shards (merge only), compared on that
    task."""
    out, _ = reference
    manifest = out.parent / "manifest.json"
    language = {i: sim.get_task("libero_spatial", i).language for i in (0, 1)}
    one = _cfg(
        demos,
        tmp_path / "ds",
        tasks=("0",),
        work_dir=out.parent / "ds.work",
        manifest_out=None,
        check_manifest=manifest,
    )
    summary = pipeline.run(one)
    assert summary["shards_skipped"] == 2 and summary["shards_rendered"] == 0
    assert summary["manifest_check"] == "passed"
    assert (summary["manifest_tasks_checked"], summary["manifest_tasks_outside_run"]) == (1, 1)
    want = json.loads(manifest.read_text())
    entries = {language[0]: want["tasks"][language[0]]}
    assert pipeline_manifest.diff(one, entries, want) == []
    # A task the run selects must be regenerated (here: task 1 selected, its entry missing).
    both = _cfg(demos, tmp_path / "ds", work_dir=out.parent / "ds.work", manifest_out=None)
    assert pipeline_manifest.diff(both, entries, want) == [
        f"libero_spatial/1 '{language[1]}': in the manifest, not in the regeneration"
    ]
    # The CLI's default manifest goes beside the output, not over the checked-in manifests/dataset.json.
    cli = subprocess.run(
        [
            sys.executable,
            "-m",
            "vla4d_data.cli",
            "build",
            "--input",
            str(demos),
            "--output",
            str(tmp_path / "cli"),
            "--work-dir",
            str(out.parent / "ds.work"),
            "--suite",
            "libero_spatial",
            "--task",
            "0",
            "--shard-size",
            "2",
            "--repo-id",
            "test/pipeline",
            "--camera",
            "agentview",
        ],
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert cli.returncode == 0, cli.stdout + cli.stderr
    written = json.loads((tmp_path / "cli.manifest.json").read_text())
    assert written["tasks"][language[0]]["content_hash"] == want["tasks"][language[0]]["content_hash"]
    assert not (tmp_path / "manifests").exists()


def test_status_counts_finished_shards_and_their_measured_cost(reference, demos, tmp_path):
    out, _ = reference
    st = pipeline.status(_cfg(demos, out, demos_per_task=3))
    row = st["suites"]["libero_spatial"]
    assert st["output_complete"] and (row["shards"], row["shards_done"]) == (3, 3)
    assert row["frames_done"] == FRAMES[0] + FRAMES[1] and row["steps_left"] == 0
    readable_steps = (
        sum(n for specs in DEMOS.values() for n, _ in specs) - DEMOS[1][1][0]
    )  # minus the NaN demo
    assert row["steps_done"] == readable_steps
    assert row["cpu_s_done"] > 0 and row["cpu_s_left_estimate"] == 0 and st["cpu_s_per_step"] > 0
    assert st["short"] == {str(build_plan.demo_file_path(demos, sim.get_task("libero_spatial", 1))): 2}
    text = pipeline.format_status(st)
    assert "3/3" in text and "fewer demos than requested" in text and "output: complete" in text
    # Another work folder has nothing done; a task without a demo file is counted, not an error.
    fresh = pipeline.status(_cfg(demos, tmp_path / "ds", tasks=("0", "1", "5")))
    row = fresh["suites"]["libero_spatial"]
    assert (row["shards_done"], row["tasks_without_demos"], row["cpu_s_left_estimate"]) == (0, 1, None)
    assert (row["steps_left"], row["steps_done"]) == (readable_steps, 0)
    assert not fresh["output_complete"] and len(fresh["missing"]) == 1


def test_cost_left_uses_each_suites_measured_cost_and_the_pooled_one_for_others():
    rows = {
        "libero_spatial": {"cpu_s_done": 270.0, "steps_timed": 1000, "steps_left": 100},
        "libero_object": {"cpu_s_done": 170.0, "steps_timed": 1000, "steps_left": 1000},
        "libero_goal": {"cpu_s_done": 0.0, "steps_timed": 0, "steps_left": 2000},
    }
    assert pipeline.estimate_cost_left(rows) == pytest.approx(0.22)  # (270 + 170) / 2000 steps
    assert [r["cpu_s_left_estimate"] for r in rows.values()] == [27.0, 170.0, 440.0]
    untimed = {"libero_10": {"cpu_s_done": 0.0, "steps_timed": 0, "steps_left": 10}}
    assert (
        pipeline.estimate_cost_left(untimed) is None and untimed["libero_10"]["cpu_s_left_estimate"] is None
    )


def test_two_level_merge_holds_the_same_episodes(reference, tmp_path):
    """Merging in groups (what the full build does with its 200 shards) gives the one-level merge's episodes:
    rows
    and video packets (stream copies), byte for byte in the same files while no file fills up, and the same
    per-episode content when LeRobot's file size limit splits the videos at other places."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _ = reference
    roots = [out.parent / "ds.work" / "shards" / sid for sid in SHARD_IDS]
    two = tmp_path / "two"
    pipeline_merge.aggregate("test/pipeline", roots, two, tmp_path / "scratch", group=2)
    assert not (tmp_path / "scratch").exists()

    def files(root: Path) -> dict[str, str]:
        return {k: v for k, v in tree(root).items() if k.startswith(("data/", "videos/"))}

    assert files(two) == files(out) and len(files(out)) >= 2
    a, b = LeRobotDataset("test/pipeline", root=out), LeRobotDataset("test/pipeline", root=two)
    assert len(a) == len(b) == FRAMES[0] + FRAMES[1]
    for i in (0, FRAMES[0] - 1, len(a) - 1):  # the first and last frames of the groups' episodes
        x, y = a[i], b[i]
        assert x[C.TASK] == y[C.TASK] and int(x["episode_index"]) == int(y["episode_index"])
        assert all((x[k] == y[k]).all() for k in x if k.startswith("observation.images"))
    # A tiny file size limit: LeRobot splits the videos into many files; the episodes are the same in both
    # merges.
    tiny = 1e-4
    pipeline_merge.aggregate(
        "test/pipeline", roots, tmp_path / "one_s", tmp_path / "s1", group=3, video_files_size_in_mb=tiny
    )
    pipeline_merge.aggregate(
        "test/pipeline", roots, tmp_path / "two_s", tmp_path / "s2", group=2, video_files_size_in_mb=tiny
    )
    assert len(list((tmp_path / "two_s" / "videos").rglob("*.mp4"))) > len(
        list((out / "videos").rglob("*.mp4"))
    )
    want = pipeline_manifest.episode_hashes(out)
    assert pipeline_manifest.episode_hashes(tmp_path / "one_s") == want
    assert pipeline_manifest.episode_hashes(tmp_path / "two_s") == want and len(want) == 4


def test_merge_group_size_follows_the_shards_video_size(tmp_path):
    """sqrt(200 MB / MB per source stream): 3 MB streams (the full build's 10-demo shards) -> groups of 8."""

    def shard(name: str, mb: float) -> Path:
        for key in ("observation.images.agentview", "observation.depth.agentview"):
            f = tmp_path / name / "videos" / key / "chunk-000" / "file-000.mp4"
            f.parent.mkdir(parents=True)
            with open(f, "wb") as fh:
                fh.truncate(int(mb * 1024**2))  # sparse: the size is what counts
        return tmp_path / name

    roots = [shard(f"s{i}", 3.0) for i in range(4)]
    assert pipeline_merge.group_size(roots * 50) == 8
    assert pipeline_merge.group_size(roots) == 4  # never more than the sources
    assert pipeline_merge.group_size([shard("big", 150.0)] * 10) == 2  # big sources: pairs


def test_a_second_build_in_a_work_folder_is_refused_and_a_killed_ones_lock_is_gone(tmp_path):
    """`vla4d build` holds <work>/LOCK: a second build there is refused naming the holder's pid; the lock
    dies with its process, so after a `kill -9` the rerun starts at once."""
    work = tmp_path / "work"
    script = (
        "import time; from pathlib import Path; from vla4d_data import procs\n"
        f"with procs.file_lock(Path({str(work / 'LOCK')!r}), 'test', wait=False):\n"
        "    print('held', flush=True); time.sleep(600)"
    )
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        refused = rf"another build is running in .*pid {holder.pid} holds"
        with pytest.raises(RuntimeError, match=refused), pipeline.work_lock(work):
            pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with pipeline.work_lock(work):  # the killed holder's lock is gone
        assert (work / "LOCK").read_text() == f"pid {os.getpid()}\n"

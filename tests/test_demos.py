"""`vla4d demos generate`: deterministic, resumable shards in LIBERO's format, independent of worker count."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import procs_util
import pytest

from vla4d_data import sim
from vla4d_data.sim import catalog as tasks_manifest
from vla4d_data.sources import demos, libero_hdf5


def test_attempt_seeds_are_stable_and_distinct():
    seeds = [demos.attempt_seed(0, "libero_spatial", 3, k) for k in range(100)]
    assert len(set(seeds)) == 100
    assert seeds == [demos.attempt_seed(0, "libero_spatial", 3, k) for k in range(100)]
    assert demos.attempt_seed(1, "libero_spatial", 3, 0) != seeds[0]
    assert demos.attempt_seed(0, "libero_goal", 3, 0) != seeds[0]


def test_config_errors_say_what_to_change(tmp_path):
    with pytest.raises(ValueError, match="valid suites"):
        demos.DemosConfig(out=tmp_path, suites=("libero_100",))
    with pytest.raises(ValueError, match="num must be"):
        demos.DemosConfig(out=tmp_path, num=0)
    with pytest.raises(ValueError, match="max_attempts"):
        demos.DemosConfig(out=tmp_path, num=5, max_attempts=2)
    with pytest.raises(ValueError, match=r"place_drop must be in \[-0.02, 0.05\] m, got 0.1"):
        demos.DemosConfig(out=tmp_path, place_drop=0.1)  # 0.1 read as cm would drop from 10 cm


def test_incomplete_shard_is_not_complete(tmp_path):
    task = sim.get_task("libero_spatial", 0)
    h5, report = demos.shard_paths(tmp_path, task)
    h5.parent.mkdir(parents=True)
    h5.write_bytes(b"partial")
    assert not demos.is_complete(tmp_path, task, 2)  # no report yet
    report.write_text("{not json")
    assert not demos.is_complete(tmp_path, task, 2)
    report.write_text(json.dumps({"version": demos.REPORT_VERSION, "kept": 1, "file": h5.name}))
    assert not demos.is_complete(tmp_path, task, 2)  # fewer demos than asked for
    report.write_text(json.dumps({"version": demos.REPORT_VERSION, "kept": 50, "file": h5.name}))
    assert demos.is_complete(tmp_path, task, 20)  # the first 20 of 50 seeded demos are the 20 asked for
    assert not demos.is_complete(tmp_path, task, 20, layout_scale=1.75)  # other layouts: regenerated
    assert not demos.is_complete(tmp_path, task, 20, action_noise=0.2)  # noise-injected demos: regenerated
    assert not demos.is_complete(tmp_path, task, 20, place_drop=0.0)  # set down, not dropped: regenerated
    report.write_text(
        json.dumps({"version": demos.REPORT_VERSION, "kept": 50, "file": h5.name, "place_drop": 0})
    )
    assert demos.is_complete(tmp_path, task, 20, place_drop=0.0) and not demos.is_complete(tmp_path, task, 20)
    # a default report says nothing of the option (its bytes are those of the reports made before it)
    assert "place_drop" not in demos.TaskReport("libero_spatial", task.name, 0).to_json()
    assert demos.TaskReport("libero_spatial", task.name, 0, place_drop=0.0).to_json()["place_drop"] == 0.0


def test_cli_place_drop_default_is_the_experts():
    """`vla4d demos generate` imports the expert lazily, so it spells its default out: that must stay the
    expert's (or a plain `generate` would write demos that `is_complete` calls foreign and regenerates)."""
    import inspect

    from vla4d_data.cli import demos_generate
    from vla4d_data.sources.expert.primitives import DEFAULT_PLACE_DROP

    assert inspect.signature(demos_generate).parameters["place_drop"].default == DEFAULT_PLACE_DROP


@pytest.mark.slow
def test_generate_resume_and_worker_independence(tmp_path):
    base = {"suites": ("libero_spatial",), "tasks": ("0", "1"), "num": 1, "seed": 7, "max_attempts": 4}
    one = demos.run(demos.DemosConfig(out=tmp_path / "w1", workers=1, **base))
    two = demos.run(demos.DemosConfig(out=tmp_path / "w2", workers=2, **base))
    assert one["complete"] and two["complete"]
    hashes = lambda s: {(r["suite"], r["task"]): r["content_hash"] for r in s["tasks"]}
    assert hashes(one) == hashes(two)  # same bytes whatever the number of workers
    # Each task's report names the platform its worker simulated on (kernel-pinned, as a fresh process is).
    assert [r["platform"] for r in one["tasks"]] == [procs_util.worker_platform()] * 2
    for r in one["tasks"]:
        path = tmp_path / "w1" / r["suite"] / r["file"]
        row = tasks_manifest.lookup(r["suite"], r["task"])
        with libero_hdf5.open_demo_file(path, expected_state_dim=row.state_dim) as f:
            assert len(f) == 1 and f.language_instruction == row.language
            assert [d.num_samples for d in f.iter_demos()] == r["lengths"]
            assert json.loads(json.dumps(f.env_info))["seeds"]["demo_0"] == r["seeds"][0]
    # A rerun keeps what is complete: nothing is regenerated, files are untouched.
    path = tmp_path / "w1" / one["tasks"][0]["suite"] / one["tasks"][0]["file"]
    mtime = path.stat().st_mtime_ns
    again = demos.run(demos.DemosConfig(out=tmp_path / "w1", workers=1, **base))
    assert hashes(again) == hashes(one) and path.stat().st_mtime_ns == mtime


@pytest.mark.slow
def test_killed_driver_leaves_no_worker_running(tmp_path):
    """kill -9 of `vla4d demos generate` mid-run: its process-pool workers die with it (no orphans still
    simulating and writing while a rerun starts), and nothing half-written counts as complete."""
    cmd = [sys.executable, "-m", "vla4d_data.cli", "demos", "generate", "--out", str(tmp_path / "d"),
           "--suite", "libero_spatial", "--task", "0", "--task", "1", "--num", "50", "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        kids: set[int] = set()
        while len(kids) < 3:  # multiprocessing's resource tracker and the two pool workers
            assert proc.poll() is None, "the run ended early"
            assert time.monotonic() < deadline, f"workers did not start: children {kids}"
            time.sleep(0.2)
            kids = procs_util.children(proc.pid)
        kids |= procs_util.children(proc.pid)
        # mid-run: every process has worked (imported LIBERO, built its scene) for a while, not only started,
        # and still long before 50 demos per task (no fixed sleep: a busy machine just takes longer)
        while min(procs_util.cpu_seconds(k) for k in procs_util.pool_workers(kids)) < 1.5:
            assert proc.poll() is None, "the run ended early"
            assert time.monotonic() < deadline, "workers did not get to work"
            time.sleep(0.2)
            kids |= procs_util.children(proc.pid)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert procs_util.wait_dead(kids) == set()
    for t in (0, 1):
        assert not demos.is_complete(tmp_path / "d", sim.get_task("libero_spatial", t), 50)

"""The checkpoints committed under models/: loadable from their files alone, the ones the committed episodes
evaluated, reproducible by make, and acting in LIBERO (not a re-evaluation: a few closed-loop steps)."""

from __future__ import annotations

import json
from pathlib import Path

import make_util
import pytest

ROOT = Path(__file__).parents[1]
PUBLISHED = ROOT / "models" / "vla4d_libero_spatial"
RESULTS = ROOT / "benchmarks" / "results" / "policy" / "libero_spatial"


def test_the_published_checkpoint_is_small_and_is_the_one_the_committed_episodes_evaluated():
    """The published libero_spatial model loads from its files alone, within the 50 MB rule, records what
    evaluation must reproduce (64 px frames without mirror reflections, 20 Hz, no proprioception), and is the
    checkpoint whose 500 standard-protocol episodes are committed: each task x init state 0-49 once."""
    from vla4d_model.evaluate import checkpoint_sha256
    from vla4d_model.policy import Policy

    weights = PUBLISHED / "model.safetensors"
    assert weights.stat().st_size < 50e6
    policy = Policy.load(PUBLISHED)
    assert policy.provenance["observation_size"] == [64, 64]
    assert policy.provenance["render_reflection"] is False
    assert policy.provenance["dataset_fps"] == 20
    assert not policy.cfg.proprio
    run = json.loads((RESULTS / "eval_run.json").read_text())
    assert run["checkpoint_sha256"] == checkpoint_sha256(PUBLISHED)  # its policy.json and weights
    episodes = [json.loads(line) for line in (RESULTS / "episodes.jsonl").read_text().splitlines() if line]
    played = sorted((e["task"], e["init_state"]) for e in episodes)
    assert played == [(t, i) for t in range(10) for i in range(50)]


def test_make_baseline_trains_the_published_checkpoints_configuration(monkeypatch):
    """`make baseline SUITE=libero_spatial` trains, on the dataset `make baseline-data` builds, the
    configuration the published checkpoint recorded (every option that changes the weights), and so does the
    train command that `publish` wrote beside it."""
    from vla4d_model.policy import Policy

    prov = Policy.load(PUBLISHED).provenance
    data = make_util.make_value("BASE_DATA", SUITE="libero_spatial") + "_chunked"
    assert Path(data) == Path(prov["dataset"])
    _assert_make_and_recorded_command_train_alike(monkeypatch, data, prov)


def _assert_make_and_recorded_command_train_alike(monkeypatch, data: str, prov: dict) -> None:
    """`make`'s BASELINE_TRAIN options on ``data`` and the train command recorded in ``prov`` give the same
    training (every option that changes the weights), run through the real CLI with training stubbed out."""
    import shlex
    from dataclasses import asdict

    from typer.testing import CliRunner

    from vla4d_model import cli
    from vla4d_model import train as train_mod

    seen, done = [], {"first_loss": 0, "final_loss": 0}
    monkeypatch.setattr(train_mod, "train", lambda cfg: seen.append(cfg) or done)
    for argv in (["train", data, "--out", "x", *shlex.split(make_util.make_value("BASELINE_TRAIN"))],
                 cli.train_command(prov, prov["dataset"], "x")[1:]):
        res = CliRunner().invoke(cli.app, argv)
        assert res.exit_code == 0, res.output

    def trajectory(c):
        return {k: v for k, v in asdict(c).items() if k not in ("out", "progress")}

    make_cfg, recorded_cfg = seen
    assert trajectory(make_cfg) == trajectory(recorded_cfg)


@pytest.mark.slow
def test_the_published_checkpoint_drives_the_arm_in_libero_for_a_few_steps():
    """A few closed-loop steps of the published checkpoint on benchmark init state 0 of libero_spatial task 0:
    rendered as it was trained (64 px, no reflections), it acts, and the gripper leaves its start pose."""
    import numpy as np

    from vla4d_model.evaluate import Runner, start_episode

    runner = Runner(PUBLISHED, "libero_spatial", max_steps=30, max_hold=20)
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

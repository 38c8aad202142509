"""Hostile inputs (no simulator): files that try to run code, folders that are not ours, secrets in URLs."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch


class _Payload:
    """Unpickling this runs ``os.system``-like code: here it only creates a marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _crafted(path: Path, marker: Path, wrap=lambda p: {"key": {}, "step": 1, "payload": p}) -> Path:
    torch.save(wrap(_Payload(marker)), path)
    return path


def test_a_crafted_training_state_is_refused_without_running_code(tmp_path):
    from vla4d_model.train import _load_state

    marker = tmp_path / "pwned"
    state = _crafted(tmp_path / "train_state.pt", marker)
    with pytest.raises(ValueError, match="train_state.pt: not a training state"):
        _load_state(state, {"a": 1})
    assert not marker.exists()
    # a bare object at the top level (not even a dict) is refused the same way
    bare = _crafted(tmp_path / "bare.pt", marker, wrap=lambda p: p)
    with pytest.raises(ValueError, match="bare.pt"):
        _load_state(bare, {"a": 1})
    assert not marker.exists()


def test_a_real_training_state_still_loads(tmp_path):
    from vla4d_model.train import _load_state

    key = {"model": {"cameras": ("agentview", "wrist"), "width": 64}, "lr": 3e-3, "cache": None}
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(net.parameters())
    net(torch.ones(1, 3)).sum().backward()
    opt.step()
    saved = {"key": key, "step": 7, "model": net.state_dict(), "opt": opt.state_dict(),
             "torch_rng": torch.get_rng_state(), "log": {"train": [{"step": 7, "total": 0.5}]},
             "window": [{"total": 0.5}], "wall_s": 1.5}
    torch.save(saved, tmp_path / "s.pt")
    back = _load_state(tmp_path / "s.pt", key)
    assert back["step"] == 7 and torch.equal(back["model"]["weight"], net.state_dict()["weight"])
    with pytest.raises(ValueError, match="another training run"):
        _load_state(tmp_path / "s.pt", {**key, "lr": 1e-3})


def test_init_states_load_numpy_but_not_code(tmp_path):
    from vla4d_data import sim

    good = tmp_path / "good.pruned_init"
    states = np.random.default_rng(0).normal(size=(50, 92))
    torch.save(states, good)  # what LIBERO's init files hold: a pickled numpy array
    assert np.array_equal(sim.load_init_states(SimpleNamespace(init_states_path=good)), states)
    marker = tmp_path / "pwned"
    bad = _crafted(tmp_path / "bad.pruned_init", marker, wrap=lambda p: p)
    with pytest.raises(sim.SimError, match="bad.pruned_init: not a LIBERO init-state file"):
        sim.load_init_states(SimpleNamespace(init_states_path=bad))
    assert not marker.exists() and not os.path.exists(marker)


def test_render_overwrite_never_deletes_its_own_inputs(tmp_path):
    """`vla4d render INPUT --output OUT --overwrite` with the demos inside OUT (OUT a dataset vla4d wrote):
    refused before anything is deleted; the same for the output being the input folder itself."""
    from typer.testing import CliRunner

    from vla4d_data import schema as C
    from vla4d_data.cli import app
    from vla4d_data.render.config import RenderConfig
    from vla4d_data.render.lerobot_io import OutputExistsError, prepare_output

    out = tmp_path / "out"
    (out / "meta" / "vla4d").mkdir(parents=True)
    (out / "meta" / "info.json").write_text("{}")
    (out / C.RUN_FILE).write_text("{}")  # looks like ours: --overwrite would otherwise replace it
    demos = out / "demos"
    demos.mkdir()
    (demos / "task_demo.hdf5").write_bytes(b"demo bytes")
    res = CliRunner().invoke(app, ["render", str(demos), "--output", str(out), "--overwrite"])
    assert res.exit_code == 2 and "holds the input" in res.output, res.output
    assert (demos / "task_demo.hdf5").read_bytes() == b"demo bytes" and (out / C.RUN_FILE).exists()
    with pytest.raises(OutputExistsError, match="holds the input"):
        prepare_output(RenderConfig(inputs=(demos,), output=demos, overwrite=True))
    assert (demos / "task_demo.hdf5").exists()


def test_build_refuses_an_output_or_work_folder_holding_its_input(tmp_path):
    from vla4d_data.build.plan import BuildConfig

    with pytest.raises(ValueError, match="output .* holds the input"):
        BuildConfig(input=tmp_path / "ds" / "demos", output=tmp_path / "ds")
    with pytest.raises(ValueError, match="work_dir .* holds the input"):
        BuildConfig(input=tmp_path / "w" / "demos", output=tmp_path / "ds", work_dir=tmp_path / "w")
    BuildConfig(input=tmp_path / "demos", output=tmp_path / "ds")  # siblings are fine


def _demo_file(path: Path) -> Path:
    from vla4d_data.sources.libero_hdf5 import DemoWriter

    rng = np.random.default_rng(0)
    with DemoWriter(path, problem_info={"problem_name": "p", "domain_name": "robosuite",
                                        "language_instruction": "open the drawer"},
                    bddl_file_name="x.bddl", bddl_content="(define)", env_args={"env_name": "X"}) as writer:
        writer.add_demo(actions=rng.uniform(-1, 1, (4, 7)), states=rng.normal(size=(4, 5)),
                        model_xml="<mujoco/>")
    return path


@pytest.mark.parametrize("output", ["/sys/vla4d_unwritable", "/proc/vla4d_unwritable/out"])
def test_an_unwritable_output_is_an_error_not_a_traceback(tmp_path, output):
    from typer.testing import CliRunner

    from vla4d_data.cli import app

    demo = _demo_file(tmp_path / "task_demo.hdf5")
    res = CliRunner().invoke(app, ["render", str(demo), "--output", output])
    assert res.exit_code == 2 and "error:" in res.output and "Traceback" not in res.output, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)


def test_validate_reports_what_a_failed_render_left(tmp_path):
    """A folder with meta/info.json but no episode metadata (a write that never finalised): a problem named,
    not an AttributeError."""
    from typer.testing import CliRunner

    from vla4d_data.cli import app

    root = tmp_path / "failed"
    (root / "meta").mkdir(parents=True)
    info = {"codebase_version": "v3.0", "fps": 20, "total_episodes": 0, "total_frames": 0, "features": {},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", "chunks_size": 1000,
            "robot_type": "panda", "total_tasks": 0, "splits": {}}
    (root / "meta" / "info.json").write_text(__import__("json").dumps(info))
    res = CliRunner().invoke(app, ["validate", str(root)])
    assert res.exit_code == 1 and "Traceback" not in res.output, res.output
    assert "never finalised" in res.output


def test_a_file_level_error_names_the_missing_attribute(tmp_path):
    import h5py

    from vla4d_data.render.renderer import _demo_results
    from vla4d_data.render.report import RunReport

    path = _demo_file(tmp_path / "task_demo.hdf5")
    with h5py.File(path, "r+") as f:
        del f["data"].attrs["bddl_file_name"]
    report = RunReport()
    assert list(_demo_results(path, report)) == []
    assert report.dropped[0]["kind"] == "unreadable_file"
    reason = report.dropped[0]["reason"]
    assert "bddl_file_name" in reason and "missing required attribute" in reason

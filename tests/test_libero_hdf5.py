"""Tests for vla4d_data.sources.libero_hdf5 on tiny synthetic files (no simulator needed)."""

import dataclasses
import hashlib
import json
import logging
import pickle
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from vla4d_data.sources.libero_hdf5 import (
    Demo,
    DemoFormatError,
    DemoWriter,
    canonical_model_xml,
    content_hash,
    demo_content_hash,
    open_demo_file,
)

STATE_DIM = 5
NUM_STEPS = 4

FILE_KWARGS: dict[str, Any] = {
    "problem_info": {
        "problem_name": "libero_kitchen_tabletop_manipulation",
        "domain_name": "robosuite",
        "language_instruction": "open the top drawer of the cabinet",
    },
    "bddl_file_name": "libero/bddl_files/libero_goal/open_the_top_drawer_of_the_cabinet.bddl",
    "bddl_content": "(define (problem LIBERO_Kitchen_Tabletop_Manipulation))\n",
    "env_args": {
        "env_name": "Libero_Kitchen_Tabletop_Manipulation",
        "type": 1,
        "env_kwargs": {"control_freq": 20},
    },
    "env_info": {"robots": ["Panda"]},
}


def make_demo(seed: int, num_steps: int = NUM_STEPS) -> dict[str, Any]:
    """Returns add_demo keyword arguments with small random arrays."""
    rng = np.random.default_rng(seed)
    return {
        "actions": rng.uniform(-1.0, 1.0, (num_steps, 7)),
        "states": rng.normal(size=(num_steps, STATE_DIM)),
        "model_xml": f"<mujoco model='demo{seed}'/>",
        "robot_states": rng.normal(size=(num_steps, 9)),
        "obs": {
            "agentview_rgb": rng.integers(0, 256, (num_steps, 4, 4, 3), dtype=np.uint8),
            "ee_pos": rng.normal(size=(num_steps, 3)),
        },
    }


def write_file(path: Path, num_demos: int = 3, **writer_kwargs: Any) -> list[dict[str, Any]]:
    """Writes ``num_demos`` synthetic demos to ``path`` and returns their inputs."""
    demos = [make_demo(seed) for seed in range(num_demos)]
    with DemoWriter(path, **FILE_KWARGS, **writer_kwargs) as writer:
        for demo in demos:
            writer.add_demo(**demo)
    return demos


def mutate(path: Path, change: Callable[[h5py.File], None]) -> None:
    with h5py.File(path, "r+") as f:
        change(f)


def set_element(name: str, index: tuple[int, ...], value: float) -> Callable[[h5py.File], None]:
    def change(f: h5py.File) -> None:
        array = f[name][()]
        array[index] = value
        f[name][...] = array

    return change


def replace_dataset(name: str, data: np.ndarray) -> Callable[[h5py.File], None]:
    def change(f: h5py.File) -> None:
        del f[name]
        f[name] = data

    return change


def set_attr(name: str, attr: str, value: Any) -> Callable[[h5py.File], None]:
    def change(f: h5py.File) -> None:
        f[name].attrs[attr] = value

    return change


def overwrite_bytes(path: Path, offset: int, size: int, fill: bytes) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        f.write(fill * size)


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def demo_path(tmp_path: Path) -> Path:
    path = tmp_path / "open_the_top_drawer_of_the_cabinet_demo.hdf5"
    write_file(path)
    return path


# --- round trip -------------------------------------------------------------


def test_round_trip_preserves_arrays_and_attrs(tmp_path: Path) -> None:
    path = tmp_path / "task_demo.hdf5"
    inputs = write_file(path)
    with open_demo_file(path, expected_state_dim=STATE_DIM) as demo_file:
        assert demo_file.path == path
        assert demo_file.problem_info == FILE_KWARGS["problem_info"]
        assert demo_file.language_instruction == "open the top drawer of the cabinet"
        assert demo_file.env_args == FILE_KWARGS["env_args"]
        assert demo_file.env_info == FILE_KWARGS["env_info"]
        assert demo_file.env_name == "Libero_Kitchen_Tabletop_Manipulation"
        assert demo_file.bddl_file_name == FILE_KWARGS["bddl_file_name"]
        assert demo_file.bddl_content == FILE_KWARGS["bddl_content"]
        assert demo_file.image_convention == "opengl"
        assert (demo_file.num_demos, demo_file.total) == (3, 3 * NUM_STEPS)
        assert len(demo_file) == 3 and demo_file.demo_keys == ["demo_0", "demo_1", "demo_2"]
        demos = list(demo_file.iter_demos(load_obs=True))
    for demo, given in zip(demos, inputs, strict=True):
        np.testing.assert_array_equal(demo.actions, given["actions"])
        np.testing.assert_array_equal(demo.states, given["states"])
        np.testing.assert_array_equal(demo.robot_states, given["robot_states"])
        np.testing.assert_array_equal(demo.init_state, given["states"][0])
        assert demo.model_xml == given["model_xml"]
        assert demo.num_samples == NUM_STEPS and demo.state_dim == STATE_DIM
        # LIBERO's convention for a successful demo: only the last step is done/rewarded.
        np.testing.assert_array_equal(demo.dones, [0, 0, 0, 1])
        np.testing.assert_array_equal(demo.rewards, [0, 0, 0, 1])
        assert set(demo.obs) == {"agentview_rgb", "ee_pos"}
        for name, array in given["obs"].items():
            np.testing.assert_array_equal(demo.obs[name], array)
            assert demo.obs[name].dtype == array.dtype


def test_writer_uses_libero_layout(demo_path: Path) -> None:
    with h5py.File(demo_path, "r") as f:
        data = f["data"]
        assert set(data.attrs) == {
            "env_name",
            "env_args",
            "env_info",
            "problem_info",
            "macros_image_convention",
            "bddl_file_name",
            "bddl_file_content",
            "num_demos",
            "total",
        }
        assert json.loads(data.attrs["problem_info"]) == FILE_KWARGS["problem_info"]
        demo = data["demo_0"]
        assert set(demo) == {"obs", "actions", "states", "robot_states", "rewards", "dones"}
        assert set(demo.attrs) == {"num_samples", "model_file", "init_state"}
        assert demo["actions"].shape == (NUM_STEPS, 7) and demo["actions"].dtype == np.float64
        assert demo["dones"].dtype == np.uint8
        assert demo.attrs["init_state"].shape == (STATE_DIM,)


def test_demo_keys_use_natural_order(tmp_path: Path) -> None:
    path = tmp_path / "many_demo.hdf5"
    with DemoWriter(path, **FILE_KWARGS) as writer:
        for seed in range(12):
            demo = make_demo(seed, num_steps=2)
            writer.add_demo(demo["actions"], demo["states"], demo["model_xml"])
    expected = [f"demo_{k}" for k in range(12)]
    with open_demo_file(path) as demo_file:
        assert demo_file.demo_keys == expected  # demo_10 after demo_9, not after demo_1
        assert [demo.key for demo in demo_file.iter_demos()] == expected
        assert demo_file.total == 24


def test_obs_are_loaded_only_on_request(demo_path: Path) -> None:
    with open_demo_file(demo_path) as demo_file:
        assert demo_file["demo_0"].obs == {}
        assert demo_file.obs_keys("demo_0") == ["agentview_rgb", "ee_pos"]
        assert set(demo_file.load_demo("demo_0", load_obs=["ee_pos"]).obs) == {"ee_pos"}
        assert set(demo_file.load_demo("demo_0", load_obs="ee_pos").obs) == {"ee_pos"}
        with pytest.raises(DemoFormatError) as info:
            demo_file.load_demo("demo_0", load_obs=["depth"])
        assert info.value.key == "obs/depth"
        with pytest.raises(KeyError):
            demo_file["demo_99"]


def test_demo_is_frozen(demo_path: Path) -> None:
    with open_demo_file(demo_path) as demo_file:
        demo = demo_file.load_demo("demo_0", load_obs=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        demo.key = "demo_9"  # type: ignore[misc]
    with pytest.raises(ValueError):
        demo.actions[0, 0] = 0.5
    with pytest.raises(TypeError):
        demo.obs["ee_pos"] = demo.actions  # type: ignore[index]


def test_bytes_attrs_from_older_writers_are_decoded(demo_path: Path) -> None:
    text = json.dumps(FILE_KWARGS["problem_info"])
    mutate(demo_path, set_attr("data", "problem_info", np.bytes_(text.encode())))
    with open_demo_file(demo_path) as demo_file:
        assert demo_file.problem_info == FILE_KWARGS["problem_info"]


# --- writer: determinism and atomicity ----------------------------------------


@pytest.mark.parametrize("compression", [None, "gzip"])
def test_two_writes_are_byte_identical(tmp_path: Path, compression: str | None) -> None:
    start = int(time.time())
    first, second = tmp_path / "a_demo.hdf5", tmp_path / "b_demo.hdf5"
    write_file(first, compression=compression)
    write_file(second, compression=compression)
    assert sha256(first) == sha256(second)
    assert content_hash(first) == content_hash(second)
    # Equal bytes within one second could hide timestamps; look for them directly.
    data = first.read_bytes()
    stamps = [t for t in range(start - 1, int(time.time()) + 2) if struct.pack("<I", t) in data]
    assert stamps == []


def test_json_key_order_does_not_change_bytes(tmp_path: Path) -> None:
    first, second = tmp_path / "a_demo.hdf5", tmp_path / "b_demo.hdf5"
    write_file(first)
    reordered = dict(FILE_KWARGS, env_args=dict(reversed(list(FILE_KWARGS["env_args"].items()))))
    with DemoWriter(second, **reordered) as writer:
        for seed in range(3):
            writer.add_demo(**make_demo(seed))
    assert sha256(first) == sha256(second)


def test_partial_file_is_removed_on_exception(tmp_path: Path) -> None:
    path = tmp_path / "task_demo.hdf5"
    with pytest.raises(RuntimeError, match="simulated crash"), DemoWriter(path, **FILE_KWARGS) as writer:
        writer.add_demo(**make_demo(0))
        # While writing, only the .partial exists: the final name means "complete".
        assert writer.partial_path.exists()
        assert not path.exists()
        raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_bad_demo_and_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "task_demo.hdf5"
    demo = make_demo(0)
    demo["actions"][1, 2] = np.nan
    with pytest.raises(DemoFormatError) as info, DemoWriter(path, **FILE_KWARGS) as writer:
        writer.add_demo(**make_demo(1))
        writer.add_demo(**demo)
    assert (info.value.demo, info.value.key) == ("demo_1", "actions")
    assert "contains NaN at row 1" in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_writer_refuses_to_clobber_and_checks_metadata(demo_path: Path, tmp_path: Path) -> None:
    with pytest.raises(FileExistsError):
        DemoWriter(demo_path, **FILE_KWARGS)
    with pytest.raises(ValueError, match="image_convention"):
        DemoWriter(tmp_path / "x.hdf5", **FILE_KWARGS, image_convention="directx")
    with pytest.raises(ValueError, match="language_instruction"):
        DemoWriter(tmp_path / "x.hdf5", **dict(FILE_KWARGS, problem_info={"problem_name": "p"}))
    assert not (tmp_path / "x.hdf5.partial").exists()


# --- per-demo errors ----------------------------------------------------------

BAD_DEMO_CASES = {
    "missing_actions": (
        lambda f: f.__delitem__("data/demo_1/actions"),
        "actions",
        "missing required dataset",
    ),
    "wrong_action_dims": (
        replace_dataset("data/demo_1/actions", np.zeros((NUM_STEPS, 6))),
        "actions",
        f"expected shape (T, 7), got ({NUM_STEPS}, 6)",
    ),
    "nan_action": (set_element("data/demo_1/actions", (2, 3), np.nan), "actions", "contains NaN at row 2"),
    "action_out_of_range": (set_element("data/demo_1/actions", (0, 6), 1.5), "actions", "outside [-1, 1]"),
    "inf_state": (set_element("data/demo_1/states", (1, 0), np.inf), "states", "contains inf at row 1"),
    "state_rows": (
        replace_dataset("data/demo_1/states", np.zeros((NUM_STEPS + 1, STATE_DIM))),
        "states",
        f"has {NUM_STEPS + 1} rows",
    ),
    "init_state_length": (
        set_attr("data/demo_1", "init_state", np.zeros(STATE_DIM - 1)),
        "init_state",
        "expected shape",
    ),
    "num_samples": (set_attr("data/demo_1", "num_samples", NUM_STEPS + 1), "num_samples", "is 5 but"),
    "empty_model_file": (set_attr("data/demo_1", "model_file", ""), "model_file", "non-empty"),
    "bad_dones": (
        replace_dataset("data/demo_1/dones", np.full(NUM_STEPS, 2, np.uint8)),
        "dones",
        "0 or 1",
    ),
}


@pytest.mark.parametrize("case", BAD_DEMO_CASES, ids=list(BAD_DEMO_CASES))
def test_bad_demo_error_names_file_demo_and_key(demo_path: Path, case: str) -> None:
    change, key, reason = BAD_DEMO_CASES[case]
    mutate(demo_path, change)
    with open_demo_file(demo_path) as demo_file:
        with pytest.raises(DemoFormatError) as info:
            demo_file.load_demo("demo_1")
        # The neighbours of a bad demo stay readable.
        assert demo_file["demo_0"].key == "demo_0" and demo_file["demo_2"].key == "demo_2"
    error = info.value
    assert (error.file, error.demo, error.key) == (str(demo_path), "demo_1", key)
    message = str(error)
    assert message.startswith(f"{demo_path}: demo_1: key '{key}': ")
    assert reason in message


def test_expected_state_dim_mismatch(demo_path: Path) -> None:
    with (
        open_demo_file(demo_path, expected_state_dim=STATE_DIM + 1) as demo_file,
        pytest.raises(DemoFormatError) as info,
    ):
        demo_file.load_demo("demo_0")
    assert (info.value.demo, info.value.key) == ("demo_0", "states")
    assert f"state dim {STATE_DIM} != expected {STATE_DIM + 1}" in str(info.value)


def test_one_bad_demo_among_good_ones(demo_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    mutate(demo_path, set_element("data/demo_1/actions", (3, 0), np.nan))
    with open_demo_file(demo_path) as demo_file:
        results = dict(demo_file.iter_results())
        with caplog.at_level(logging.WARNING, logger="vla4d_data.sources.libero_hdf5"):
            skipped = [demo.key for demo in demo_file.iter_demos(on_error="skip")]
        errors = demo_file.find_errors()
        with pytest.raises(DemoFormatError):
            list(demo_file.iter_demos())
    assert list(results) == ["demo_0", "demo_1", "demo_2"]
    assert isinstance(results["demo_0"], Demo) and isinstance(results["demo_2"], Demo)
    assert isinstance(results["demo_1"], DemoFormatError)
    assert skipped == ["demo_0", "demo_2"]
    assert "demo_1" in caplog.text
    assert [(e.demo, e.key) for e in errors] == [("demo_1", "actions")]


def test_unreadable_chunk_affects_only_its_demo(tmp_path: Path) -> None:
    path = tmp_path / "task_demo.hdf5"
    write_file(path, compression="gzip")
    with h5py.File(path, "r") as f:
        chunk = f["data/demo_1/actions"].id.get_chunk_info(0)
    # Zeros are not a valid zlib stream, so HDF5's gzip filter fails on this chunk.
    overwrite_bytes(path, chunk.byte_offset, chunk.size, b"\x00")
    with open_demo_file(path) as demo_file:
        assert demo_file["demo_0"].num_samples == NUM_STEPS
        assert demo_file["demo_2"].num_samples == NUM_STEPS
        with pytest.raises(DemoFormatError) as info:
            demo_file["demo_1"]
    assert (info.value.demo, info.value.key) == ("demo_1", "actions")
    assert "unreadable" in str(info.value)


def test_reading_one_demo_does_not_touch_others(demo_path: Path) -> None:
    with h5py.File(demo_path, "r") as f:
        states = f["data/demo_2/states"]
        offset, size = states.id.get_offset(), states.id.get_storage_size()
    # All-ones bytes decode as NaN: any read of demo_2's states would be rejected.
    overwrite_bytes(demo_path, offset, size, b"\xff")
    with open_demo_file(demo_path) as demo_file:
        assert demo_file["demo_0"].key == "demo_0"
        with pytest.raises(DemoFormatError, match="contains NaN at row 0"):
            demo_file["demo_2"]


def test_image_obs_are_not_read_unless_requested(tmp_path: Path) -> None:
    path = tmp_path / "task_demo.hdf5"
    write_file(path, compression="gzip")
    with h5py.File(path, "r") as f:
        chunk = f["data/demo_0/obs/agentview_rgb"].id.get_chunk_info(0)
    overwrite_bytes(path, chunk.byte_offset, chunk.size, b"\x00")
    with open_demo_file(path) as demo_file:
        assert demo_file["demo_0"].obs == {}
        assert set(demo_file.load_demo("demo_0", load_obs=["ee_pos"]).obs) == {"ee_pos"}
        with pytest.raises(DemoFormatError) as info:
            demo_file.load_demo("demo_0", load_obs=True)
    assert info.value.key == "obs/agentview_rgb"


# --- file-level errors ----------------------------------------------------------


@pytest.mark.parametrize("fraction", [0.5, 0.1])
def test_truncated_file(demo_path: Path, fraction: float) -> None:
    data = demo_path.read_bytes()
    demo_path.write_bytes(data[: int(len(data) * fraction)])
    with pytest.raises(DemoFormatError) as info:
        open_demo_file(demo_path)
    assert (info.value.file, info.value.demo, info.value.key) == (str(demo_path), None, None)
    assert str(demo_path) in str(info.value)


def test_missing_file_is_not_a_format_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        open_demo_file(tmp_path / "absent_demo.hdf5")


BAD_FILE_CASES = {
    "no_data_group": (lambda f: f.move("data", "other"), "data", "missing top-level 'data' group"),
    "missing_env_args": (lambda f: f["data"].attrs.__delitem__("env_args"), "env_args", "missing"),
    "bad_json": (set_attr("data", "problem_info", "{not json"), "problem_info", "not valid JSON"),
    "no_instruction": (
        set_attr("data", "problem_info", json.dumps({"problem_name": "p", "domain_name": "d"})),
        "problem_info",
        "language_instruction",
    ),
    "image_convention": (
        set_attr("data", "macros_image_convention", "directx"),
        "macros_image_convention",
        "",
    ),
    "num_demos": (set_attr("data", "num_demos", 7), "num_demos", "is 7 but the file has 3 demos"),
}


@pytest.mark.parametrize("case", BAD_FILE_CASES, ids=list(BAD_FILE_CASES))
def test_bad_file_header(demo_path: Path, case: str) -> None:
    change, key, reason = BAD_FILE_CASES[case]
    mutate(demo_path, change)
    with pytest.raises(DemoFormatError) as info:
        open_demo_file(demo_path)
    assert (info.value.file, info.value.demo, info.value.key) == (str(demo_path), None, key)
    assert f"key '{key}'" in str(info.value) and reason in str(info.value)


def test_error_survives_pickling() -> None:
    error = DemoFormatError("/x/task_demo.hdf5", "demo_3", "actions", "contains NaN at row 12")
    assert str(error) == "/x/task_demo.hdf5: demo_3: key 'actions': contains NaN at row 12"
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.file, copy.demo, copy.key, str(copy)) == (error.file, error.demo, error.key, str(error))


# --- content hashes ---------------------------------------------------------------


def test_content_hashes(demo_path: Path, tmp_path: Path) -> None:
    with open_demo_file(demo_path) as demo_file:
        first, again = demo_file["demo_0"], demo_file["demo_0"]
        other = demo_file["demo_1"]
        with_obs = demo_file.load_demo("demo_0", load_obs=True)
    assert demo_content_hash(first) == demo_content_hash(again)
    assert demo_content_hash(first) != demo_content_hash(other)
    assert demo_content_hash(first) != demo_content_hash(with_obs)
    # The key is a position in one file, not part of the demo's content.
    assert demo_content_hash(dataclasses.replace(first, key="demo_7")) == demo_content_hash(first)

    # Asset paths are where the demo was recorded or installed, not content: another machine's paths (here
    # the official files' kind: the authors' robosuite and libero/libero/assets) hash the same; another mesh
    # does not.
    xml = ('<mujoco><asset><mesh file="/home/a/robosuite/robosuite/models/assets/robots/panda/link0.stl"/>'
           '<texture file="/home/a/LIBERO/libero/libero/assets/scenes/floor.png"/></asset></mujoco>')
    moved = xml.replace("/home/a/robosuite", "/srv/venv/lib/python3.12/site-packages").replace(
        "/home/a/LIBERO/libero/libero/assets", "/srv/venv/lib/python3.12/site-packages/libero_assets/assets")
    assert canonical_model_xml(xml) == canonical_model_xml(moved) and 'file="assets/scenes/floor.png"' in \
        canonical_model_xml(xml)
    here, there = dataclasses.replace(first, model_xml=xml), dataclasses.replace(first, model_xml=moved)
    assert demo_content_hash(here) == demo_content_hash(there)
    assert demo_content_hash(here) != demo_content_hash(dataclasses.replace(first, model_xml=xml.replace(
        "link0.stl", "link1.stl")))

    before = content_hash(demo_path)
    assert content_hash(demo_path, include_obs=False) != before
    mutate(demo_path, set_element("data/demo_2/actions", (0, 0), 0.25))
    assert content_hash(demo_path) != before


# A broken file is an error; values a recording should not hold are a demo to clean (DemoFormatError.values).
VALUE_CASES = {"nan_action", "action_out_of_range", "inf_state"}


@pytest.mark.parametrize("case", BAD_DEMO_CASES, ids=list(BAD_DEMO_CASES))
def test_bad_values_are_told_apart_from_a_broken_file(demo_path: Path, case: str) -> None:
    change, _, _ = BAD_DEMO_CASES[case]
    mutate(demo_path, change)
    with open_demo_file(demo_path) as demo_file, pytest.raises(DemoFormatError) as info:
        demo_file.load_demo("demo_1")
    assert info.value.values is (case in VALUE_CASES), (case, info.value)
    assert pickle.loads(pickle.dumps(info.value)).values is info.value.values  # crosses process pools


@pytest.mark.parametrize(
    ("change", "key", "reason"),
    [
        (replace_dataset("data/demo_1/actions", np.full((NUM_STEPS, 7), "x", "S1")), "actions", "dtype"),
        (set_element("data/demo_1/states", (2, 4), 1e30), "states", "outside any sane range"),
        (set_attr("data/demo_1", "init_state", np.full(STATE_DIM, -1e30)), "init_state", "outside any sane"),
    ],
    ids=["string_actions", "absurd_state", "absurd_init_state"],
)
def test_schema_errors_and_absurd_states_are_broken_files(demo_path: Path, change, key, reason) -> None:
    mutate(demo_path, change)
    with open_demo_file(demo_path) as demo_file, pytest.raises(DemoFormatError) as info:
        demo_file.load_demo("demo_1")
    assert (info.value.demo, info.value.key, info.value.values) == ("demo_1", key, False)
    assert reason in str(info.value)


def test_unreadable_action_bytes_are_a_broken_file_for_the_renderer(tmp_path: Path) -> None:
    from vla4d_data.render.renderer import _drop_bad_demo
    from vla4d_data.render.report import RunReport

    path = tmp_path / "task_demo.hdf5"
    write_file(path, compression="gzip")
    with h5py.File(path, "r") as f:
        chunk = f["data/demo_1/actions"].id.get_chunk_info(0)
    overwrite_bytes(path, chunk.byte_offset, chunk.size, b"\x00")  # garbage bytes in `actions`
    mutate(path, set_element("data/demo_2/actions", (1, 1), np.nan))
    report = RunReport()
    with open_demo_file(path) as demo_file:
        for key, result in demo_file.iter_results():
            if isinstance(result, DemoFormatError):
                _drop_bad_demo(report, path, key, result)
    kinds = {d["demo"]: d["kind"] for d in report.dropped}
    assert kinds == {"demo_1": "corrupt_demo", "demo_2": "invalid_actions"}
    assert [e["demo"] for e in report.errors] == ["demo_1"] and report.invalid_actions_rejected == 1


def test_expert_actions_round_trip_and_enter_the_hash_only_when_recorded(tmp_path: Path) -> None:
    """Noise-injected demos keep LIBERO's meaning of ``actions`` (what was executed) and carry the expert's
    own commands as ``expert_actions`` (the labels); files without them read and hash as before."""
    plain, noisy = tmp_path / "plain.hdf5", tmp_path / "noisy.hdf5"
    demo = make_demo(0)
    labels = np.clip(demo["actions"] * 0.5, -1, 1)
    with DemoWriter(plain, **FILE_KWARGS) as writer:
        writer.add_demo(**demo)
    with DemoWriter(noisy, **FILE_KWARGS) as writer:
        writer.add_demo(**demo, expert_actions=labels)
    with open_demo_file(plain) as f:
        p = f["demo_0"]
    with open_demo_file(noisy) as f:
        n = f["demo_0"]
    with h5py.File(noisy, "r") as h:  # right after the actions they label
        keys = list(h["data/demo_0"].keys())
    assert keys.index("expert_actions") == keys.index("actions") + 1
    assert p.expert_actions is None and p.labels is p.actions
    np.testing.assert_array_equal(n.actions, demo["actions"])
    np.testing.assert_array_equal(n.expert_actions, labels)
    np.testing.assert_array_equal(n.labels, labels)
    assert not n.expert_actions.flags.writeable
    # a plain demo hashes as before expert_actions existed: as the noisy file's demo without them
    assert demo_content_hash(p) == demo_content_hash(dataclasses.replace(n, expert_actions=None))
    assert demo_content_hash(n) != demo_content_hash(p)

    with pytest.raises(DemoFormatError) as err, DemoWriter(tmp_path / "bad.hdf5", **FILE_KWARGS) as writer:
        writer.add_demo(**demo, expert_actions=labels[:-1])
    assert err.value.key == "expert_actions" and "rows" in err.value.reason
    mutate(noisy, set_element("data/demo_0/expert_actions", (1, 2), 3.0))
    with open_demo_file(noisy) as f, pytest.raises(DemoFormatError) as err:
        f.load_demo("demo_0")
    assert (err.value.demo, err.value.key, err.value.values) == ("demo_0", "expert_actions", True)

"""The checked-in manifests agree with what `make render` would write; `vla4d manifest combine` (no
simulator)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vla4d_data import provenance
from vla4d_data.build import manifest as pm
from vla4d_data.build.plan import BuildConfig
from vla4d_data.cli import app
from vla4d_data.provenance import package_versions

MANIFESTS = Path(__file__).resolve().parents[1] / "manifests"

CONFIG = {"demos_per_task": 50, "fps": 20, "depth": True}
VERSIONS = {"mujoco": "3.3.2", "robosuite": "1.4.0"}
HERE = {"machine": "x86_64", "cpu": "cpu A", "numpy_simd": ["AVX2"], "openblas_core": "Haswell"}
THERE = {**HERE, "cpu": "cpu B", "numpy_simd": ["AVX2", "AVX512F"], "openblas_core": "SkylakeX"}


@pytest.mark.parametrize(
    ("name", "demos_per_task", "suites"),
    [
        ("dataset.json", 50, ("libero_spatial", "libero_object", "libero_goal", "libero_10")),
        ("quick.json", 2, ("libero_spatial",)),
    ],
)
def test_checked_in_manifest_matches_the_current_build(name, demos_per_task, suites):
    """A change of render options, encoder settings or pinned versions must come with regenerated manifests
    (or entries whose changed fields are null, `vla4d manifest combine --base`), never a stale one."""
    m = json.loads((MANIFESTS / name).read_text())
    assert m["config"] == {"demos_per_task": demos_per_task, **BuildConfig().render_options()}, (
        f"manifests/{name} was made with other render options: regenerate it (README, 'What make render "
        "produces')"
    )
    assert m["versions"] == package_versions(), f"manifests/{name} was made with other package versions"
    assert set(m["platform"]) == {"machine", "cpu", "numpy_simd", "openblas_core"}
    for lang, e in m["tasks"].items():  # an entry measured on another machine than the manifest's says which
        own = e.get("platform", [])  # one platform, or a list where the task's shards ran on several
        assert own != m["platform"] and own != [m["platform"]], lang
        assert all(set(p) == set(m["platform"]) for p in (own if isinstance(own, list) else [own])), lang
    tasks = json.loads((MANIFESTS / "tasks.json").read_text())["tasks"]
    want = [t for t in tasks if t["suite"] in suites]
    if name == "quick.json":
        want = [t for t in want if t["index"] == 0]
    assert [(e["suite"], e["task_index"], e["task"], lang) for lang, e in m["tasks"].items()] == [
        (t["suite"], t["index"], t["name"], t["language"]) for t in want
    ]  # every task once, in build order
    for lang, e in m["tasks"].items():
        assert e["demos_in"] == demos_per_task and e["episodes"] + e["dropped"] == e["demos_in"], lang
    assert m["totals"] == pm.task_totals(m["tasks"])


def entry(suite: str, index: int, frames: int, tag: str) -> dict:
    return {
        "suite": suite,
        "task_index": index,
        "task": f"{suite}_{index}",
        "episodes": 50,
        "frames": frames,
        "demos_in": 50,
        "dropped": 0,
        "content_hash": f"c-{tag}",
        "source_hash": f"s-{tag}",
    }


def manifest(tasks: list[dict], platform: dict = HERE, config: dict = CONFIG) -> dict:
    return {
        "version": 1,
        "scope": "test",
        "config": config,
        "versions": VERSIONS,
        "platform": platform,
        "totals": {},
        "tasks": {f"do {e['suite']} {e['task_index']}": e for e in tasks},
    }


def write(tmp_path, name: str, payload: dict):
    path = tmp_path / name
    path.write_text(json.dumps(payload))
    return path


def test_parts_replace_base_entries_and_the_rest_lose_what_other_versions_measured(tmp_path):
    base = write(
        tmp_path,
        "base.json",
        {
            **manifest(
                [
                    entry("libero_spatial", 0, 100, "old0"),
                    entry("libero_spatial", 1, 110, "old1"),
                    entry("libero_10", 4, 300, "old4"),
                ]
            ),
            "versions": {**VERSIONS, "mujoco": "3.1.0"},
        },
    )
    # Parts in any order, each a build of other tasks; libero_10 4 replaces the base's entry.
    p1 = write(tmp_path, "a.json", manifest([entry("libero_10", 4, 301, "new4")]))
    p2 = write(tmp_path, "b.json", manifest([entry("libero_spatial", 1, 111, "new1")]))
    out = pm.combine([p1, p2], base=base)
    assert list(out["tasks"]) == ["do libero_spatial 0", "do libero_spatial 1", "do libero_10 4"]
    assert out["tasks"]["do libero_10 4"]["content_hash"] == "c-new4"
    assert out["tasks"]["do libero_spatial 1"]["frames"] == 111
    kept = out["tasks"]["do libero_spatial 0"]
    assert (kept["episodes"], kept["demos_in"], kept["dropped"]) == (50, 50, 0)
    assert kept["frames"] is None and kept["content_hash"] is None and kept["source_hash"] is None
    assert out["platform"] == HERE and out["config"] == CONFIG and out["versions"] == VERSIONS
    assert out["totals"] == {"tasks": 3, "episodes": 150, "frames": None}
    assert "2 of 3 tasks with every field" in out["scope"] and "1 kept from base.json" in out["scope"]
    assert not any("platform" in e for e in out["tasks"].values())
    # Deterministic: the same inputs give the same bytes.
    a, b = tmp_path / "x.json", tmp_path / "y.json"
    pm.write_json(out, a)
    pm.write_json(pm.combine([p1, p2], base=base), b)
    assert a.read_bytes() == b.read_bytes()


def test_a_base_from_the_same_platform_keeps_its_entries_whole(tmp_path):
    base = write(tmp_path, "base.json", manifest([entry("libero_goal", 3, 200, "g3")]))
    part = write(tmp_path, "a.json", manifest([entry("libero_object", 2, 150, "o2")]))
    out = pm.combine([part], base=base)
    assert out["tasks"]["do libero_goal 3"]["content_hash"] == "c-g3"
    assert out["totals"] == {"tasks": 2, "episodes": 100, "frames": 350}


def test_pieces_built_on_other_machines_keep_their_hashes_with_the_platform_that_made_them(tmp_path):
    """A dataset rendered pair by pair over several sessions, whose machines differ: nothing measured is lost,
    and each entry says where it was measured, so a check knows which hashes it can expect to reproduce."""
    base = write(
        tmp_path,
        "base.json",
        manifest([entry("libero_goal", 0, 200, "g0"), entry("libero_goal", 1, 210, "g1")], platform=THERE),
    )
    part = write(
        tmp_path, "a.json", manifest([entry("libero_10", 0, 300, "t0"), entry("libero_goal", 1, 211, "g1b")])
    )
    out = pm.combine([part], base=base)
    assert out["platform"] == THERE  # the base's: its entries stay as they were
    assert out["tasks"]["do libero_goal 0"] == entry("libero_goal", 0, 200, "g0")
    assert out["tasks"]["do libero_10 0"] == {**entry("libero_10", 0, 300, "t0"), "platform": HERE}
    assert out["tasks"]["do libero_goal 1"] == {**entry("libero_goal", 1, 211, "g1b"), "platform": HERE}
    assert [pm.entry_platform(out, e) for e in out["tasks"].values()] == [THERE, HERE, HERE]
    assert out["totals"] == {"tasks": 3, "episodes": 150, "frames": 711}
    assert "2 on the one in their entry" in out["scope"]
    # Combined again (the result as the base of the next piece, or as a part): entries keep their platforms,
    # and an entry whose platform becomes the manifest's drops its own.
    nxt = write(tmp_path, "b.json", manifest([entry("libero_10", 1, 310, "t1")]))
    again = pm.combine([nxt], base=write(tmp_path, "out.json", out))
    assert (
        again["tasks"]["do libero_10 0"]["platform"] == HERE
        and "platform" not in again["tasks"]["do libero_goal 0"]
    )
    assert again["tasks"]["do libero_10 1"]["platform"] == HERE
    flipped = pm.combine(
        [write(tmp_path, "out.json", out), nxt]
    )  # no base: the first part's platform (THERE)
    assert flipped["platform"] == THERE and flipped["tasks"]["do libero_10 1"]["platform"] == HERE
    assert (
        pm.combine([nxt, write(tmp_path, "out.json", out)])["tasks"]["do libero_goal 0"]["platform"] == THERE
    )
    assert "platform" not in pm.combine([nxt, write(tmp_path, "out.json", out)])["tasks"]["do libero_10 0"]


def test_a_diff_names_the_platform_of_the_entries_that_differ():
    from vla4d_data import sim

    cfg = BuildConfig(suites=("libero_10",), tasks=("0", "1"))
    here = provenance.platform_info()
    tasks = [sim.get_task("libero_10", i) for i in (0, 1)]
    have = {t.language: {**entry("libero_10", t.index, 10, "x"), "task": t.name} for t in tasks}
    want = {
        "config": pm._config(cfg),
        "versions": package_versions(),
        "platform": here,
        "tasks": {lang: dict(e) for lang, e in have.items()},
    }
    assert pm.diff(cfg, have, want) == []
    want["tasks"][tasks[1].language]["content_hash"] = "c-y"  # measured here, yet different: no platform note
    assert len(pm.diff(cfg, have, want)) == 1
    want["tasks"][tasks[1].language]["platform"] = THERE
    lines = pm.diff(cfg, have, want)
    assert (
        lines[0].startswith("libero_10/1 ") and "content_hash manifest 'c-y', regenerated 'c-x'" in lines[0]
    )
    assert lines[1].startswith("note: the manifest was made on another platform") and "cpu B" in lines[1]


def test_a_build_records_the_platform_its_workers_rendered_on():
    """The entries of a build name where their shards were rendered; the manifest takes the platform most of
    them
    share, and only the others keep their own (a list where one task's shards ran on several)."""
    a, b, c = (entry("libero_10", i, 10, str(i)) for i in range(3))
    top, tasks = pm.hoist_platform(
        {"a": {**a, "platform": THERE}, "b": {**b, "platform": HERE}, "c": {**c, "platform": THERE}}
    )
    assert top == THERE and tasks == {"a": a, "b": {**b, "platform": HERE}, "c": c}
    assert list(top) == list(THERE)  # as recorded, key order too
    top, tasks = pm.hoist_platform({"a": {**a, "platform": HERE}, "b": {**b, "platform": [HERE, THERE]}})
    assert top == HERE and tasks == {"a": a, "b": {**b, "platform": [HERE, THERE]}}
    assert (
        pm.hoist_platform({"a": {**a, "platform": THERE}, "b": {**b, "platform": HERE}})[0] == THERE
    )  # first
    assert pm.hoist_platform({"a": a}) == (
        provenance.platform_info(),
        {"a": a},
    )  # nothing named: this process's
    # A check by workers on the manifest's platform adds no platform note, whatever this process runs.
    cfg = BuildConfig(suites=("libero_10",), tasks=("0",))
    from vla4d_data import sim

    t = sim.get_task("libero_10", 0)
    want = {
        "config": pm._config(cfg),
        "versions": package_versions(),
        "platform": THERE,
        "tasks": {t.language: {**a, "task": t.name, "frames": 11}},
    }
    lines = pm.diff(cfg, {t.language: {**a, "task": t.name, "platform": THERE}}, want)
    assert lines == [f"libero_10/0 '{t.language}': frames manifest 11, regenerated 10"]
    lines = pm.diff(cfg, {t.language: {**a, "task": t.name, "platform": HERE}}, want)
    assert lines[1].startswith("note: the manifest was made on another platform") and "cpu B" in lines[1]
    assert "here {'machine': 'x86_64', 'cpu': 'cpu A'" in lines[1]


def test_parts_that_do_not_describe_one_dataset_are_refused_naming_the_file(tmp_path):
    a = write(tmp_path, "a.json", manifest([entry("libero_10", 0, 10, "a")]))
    other_versions = write(tmp_path, "b.json", {**manifest([entry("libero_10", 1, 10, "b")]), "versions": {}})
    with pytest.raises(ValueError, match=r"b\.json: its versions differ from .*a\.json"):
        pm.combine([a, other_versions])
    other_fps = write(
        tmp_path, "c.json", manifest([entry("libero_10", 1, 10, "b")], config={**CONFIG, "fps": 10})
    )
    with pytest.raises(ValueError, match=r"c\.json: its config differs"):
        pm.combine([a, other_fps])
    clash = write(tmp_path, "d.json", manifest([entry("libero_10", 0, 11, "a2")]))
    with pytest.raises(ValueError, match=r"d\.json: task 'do libero_10 0' has another entry in .*a\.json"):
        pm.combine([a, clash])
    with pytest.raises(ValueError, match=r"base\.json: its config differs"):
        pm.combine([a], base=write(tmp_path, "base.json", manifest([], config={**CONFIG, "depth": False})))
    not_manifest = write(tmp_path, "e.json", {"tasks": {}})
    with pytest.raises(
        ValueError, match=r"e\.json: not a vla4d build manifest \(missing config, versions, platform"
    ):
        pm.combine([not_manifest])


def test_cli_writes_the_combined_manifest_and_reports_bad_input(tmp_path):
    a = write(tmp_path, "a.json", manifest([entry("libero_10", 0, 10, "a")]))
    b = write(tmp_path, "b.json", manifest([entry("libero_10", 1, 12, "b")]))
    out = tmp_path / "out" / "dataset.json"
    res = CliRunner().invoke(app, ["manifest", "combine", str(a), str(b), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "2 tasks (2 with every field), 100 episodes, 22 frames" in " ".join(
        res.output.split()
    )  # rich wraps
    assert json.loads(out.read_text())["totals"] == {"tasks": 2, "episodes": 100, "frames": 22}
    res = CliRunner().invoke(app, ["manifest", "combine", str(tmp_path / "missing.json"), "--out", str(out)])
    assert res.exit_code == 2 and "missing.json: not a readable manifest" in " ".join(res.output.split())


def test_every_reader_names_the_manifest_file_it_cannot_read(tmp_path):
    """`read_manifest` backs combine, `vla4d build --check-manifest` and `vla4d validate --manifest`."""
    with pytest.raises(FileNotFoundError, match=r"nothere\.json: not a readable manifest \(no such file\)"):
        pm.read_manifest(tmp_path / "nothere.json")
    (tmp_path / "cut.json").write_text('{"tasks": {"a": {"episodes": 5')  # a copy cut short
    with pytest.raises(ValueError, match=r"cut\.json: not a readable manifest \(invalid JSON"):
        pm.read_manifest(tmp_path / "cut.json")
    (tmp_path / "list.json").write_text("[]")
    with pytest.raises(ValueError, match=r"list\.json: not a manifest \(a JSON list, not an object\)"):
        pm.read_manifest(tmp_path / "list.json")
    (tmp_path / "tasks.json").write_text('{"tasks": ["a"]}')
    with pytest.raises(ValueError, match=r"tasks\.json: not a manifest \('tasks' is a list"):
        pm.combine([tmp_path / "tasks.json"])
    good = write(tmp_path, "good.json", manifest([entry("libero_10", 0, 10, "a")]))
    assert pm.read_manifest(good) == json.loads(good.read_text())

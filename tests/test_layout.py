"""The module layout stays as designed (README, *Module map*): no import cycles, no import from a lower layer
to a
higher one (the import-linter contracts in pyproject.toml), and no module much longer than ~500 lines without
a
reason recorded here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import grimp

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("vla4d_data", "annotate", "vla4d_model")
MAX_LINES = 520
LONG_ON_PURPOSE = {  # module -> why it stays one file
    "vla4d_data/sim/env.py": "LiberoSim is one boundary class (restore, step, cameras, proprio) of ~370 "
    "lines; the module also holds LIBERO's offline setup and task catalogue it needs",
    "vla4d_data/cli.py": "one thin Typer command per stage (tasks, snapshot, demos, render, build, validate, "
    "preview, push, pull, manifest), sharing the option types defined at its top",
    "vla4d_data/publish/hub.py": "push (batched commits, resume, tag last) and pull (hash-verified) "
    "share the retry, redaction and remote-listing helpers around huggingface_hub",
    "vla4d_data/sources/expert/primitives.py": "the motion primitives share one controller loop and its "
    "helpers; every primitive is a short function",
}


def _graph() -> grimp.ImportGraph:
    return grimp.build_graph(*PACKAGES, include_external_packages=False)


def test_import_contracts_hold():
    linter = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run(
        [str(linter), "--config", str(ROOT / "pyproject.toml")],
        cwd=ROOT,
        capture_output=True,
        check=False,
        text=True,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_no_import_cycles():
    graph = _graph()
    cycles = []
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if (
                back is not None
                and not importer.startswith(imported + ".")
                and not imported.startswith(importer + ".")
            ):
                cycles.append(" -> ".join((importer, *back)))
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_a_cycle_is_caught(tmp_path):
    pkg = tmp_path / "cyclic_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from cyclic_pkg import b\n")
    (pkg / "b.py").write_text("from cyclic_pkg import a\n")
    sys.path.insert(0, str(tmp_path))
    try:
        graph = grimp.build_graph("cyclic_pkg", cache_dir=None)
    finally:
        sys.path.remove(str(tmp_path))
    assert graph.find_shortest_chain(importer="cyclic_pkg.b", imported="cyclic_pkg.a") is not None
    assert graph.find_shortest_chain(importer="cyclic_pkg.a", imported="cyclic_pkg.b") is not None


def test_modules_stay_short():
    long = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            rel = path.relative_to(ROOT).as_posix()
            n = len(path.read_text().splitlines())
            if n > MAX_LINES and rel not in LONG_ON_PURPOSE:
                long[rel] = n
    assert not long, f"modules over {MAX_LINES} lines (split them, or say why in LONG_ON_PURPOSE): {long}"

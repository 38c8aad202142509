"""The task manifest (``manifests/tasks.json``): the 40 tasks with what a user needs to know about each."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from vla4d_data import sim

MANIFEST_PATH = Path(__file__).resolve().parents[2] / "manifests" / "tasks.json"
MANIFEST_VERSION = 1


@dataclass(frozen=True)
class TaskRow:
    """One manifest row: a task's identity plus the numbers downstream stages rely on."""

    suite: str
    index: int
    name: str
    language: str
    bddl_file: str
    scene: str
    init_states: int  # number of benchmark init states (reserved for evaluation)
    state_dim: int  # length of the flattened simulator state
    step_limit: int  # evaluation step limit for the suite


def build_rows(suites: tuple[str, ...] = sim.SUITES) -> list[TaskRow]:
    """Reads every task from the installed LIBERO (init-state files give the counts and state dims)."""
    rows = []
    for t in sim.list_tasks(suites):
        states = sim.load_init_states(t)
        rows.append(
            TaskRow(
                suite=t.suite,
                index=t.index,
                name=t.name,
                language=t.language,
                bddl_file=t.bddl_file,
                scene=t.scene,
                init_states=int(states.shape[0]),
                state_dim=int(states.shape[1]),
                step_limit=t.step_limit,
            )
        )
    return rows


def to_json(rows: list[TaskRow]) -> str:
    payload = {"version": MANIFEST_VERSION, "tasks": [asdict(r) for r in rows]}
    return json.dumps(payload, indent=2, ensure_ascii=False) + "\n"


def write(rows: list[TaskRow], path: Path = MANIFEST_PATH) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(to_json(rows))
    tmp.replace(path)
    return path


def load(path: Path = MANIFEST_PATH) -> list[TaskRow]:
    """Reads the checked-in manifest.

    Raises:
        FileNotFoundError: if the manifest is missing (regenerate with ``make tasks-manifest``).
    """
    data = json.loads(Path(path).read_text())
    if data.get("version") != MANIFEST_VERSION:
        raise ValueError(f"{path}: manifest version {data.get('version')}, expected {MANIFEST_VERSION}")
    return [TaskRow(**r) for r in data["tasks"]]


def lookup(suite: str, name: str, path: Path = MANIFEST_PATH) -> TaskRow:
    for row in load(path):
        if row.suite == suite and row.name == name:
            return row
    raise KeyError(f"{path}: no task '{name}' in suite '{suite}'")

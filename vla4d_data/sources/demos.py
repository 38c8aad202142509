"""Scripted-expert demonstrations in LIBERO's own HDF5 format: ``vla4d demos generate``.

One shard per task: ``<out>/<suite>/<task>_demo.hdf5`` (LIBERO's layout, drop-in for official files) and
``<out>/<suite>/<task>_report.json``. A task's attempts run in order with seeds derived from
(base seed, suite, task index, attempt), and the first ``num`` successes are kept, so the output does not
depend on the number of workers. Files are written atomically (``.partial`` then rename) and the report is
written last, so a task with a report is complete; a rerun skips complete tasks and redoes the others.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from queue import Empty

import numpy as np

from vla4d_data import procs, sim
from vla4d_data.provenance import platform_info
from vla4d_data.sources import libero_hdf5
from vla4d_data.sources.expert import rollout
from vla4d_data.sources.expert.primitives import DEFAULT_PLACE_DROP, NOISE_HOLD

REPORT_VERSION = 1
GENERATOR = "vla4d scripted expert"


@dataclass(frozen=True)
class DemosConfig:
    """What ``vla4d demos generate`` makes."""

    out: Path  # output folder: <out>/<suite>/<task>_demo.hdf5
    suites: tuple[str, ...] = sim.SUITES  # suites to generate
    tasks: tuple[str, ...] = ()  # task indices or names within the suites; empty = all 10
    num: int = 50  # kept (successful) demos per task
    seed: int = 0  # base seed; per-attempt seeds derive from it
    max_attempts: int | None = None  # per task; default 2 * num + 10
    workers: int = 0  # worker processes; 0 = one per core
    max_steps: int | None = None  # per demo; default: the expert's own limit
    layout_scale: float = 1.0  # widens the BDDL regions the layouts are sampled in (prepare_layout)
    action_noise: float = 0.0  # noise injected into the executed actions (expert.primitives.Context)
    place_drop: float = DEFAULT_PLACE_DROP  # m above its support a placed object is released (Context)

    def __post_init__(self) -> None:
        for s in self.suites:
            if s not in sim.SUITES:
                raise ValueError(f"unknown suite '{s}'; valid suites: {', '.join(sim.SUITES)}")
        if self.num < 1:
            raise ValueError(f"num must be >= 1 (kept demos per task), got {self.num}")
        if self.max_attempts is not None and self.max_attempts < self.num:
            raise ValueError(f"max_attempts ({self.max_attempts}) must be >= num ({self.num})")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0 (0 = one per core), got {self.workers}")
        if not self.layout_scale > 0:
            raise ValueError(f"layout_scale must be > 0, got {self.layout_scale}")
        if not 0 <= self.action_noise < 1:
            raise ValueError(f"action_noise must be in [0, 1) (std in action units), got {self.action_noise}")
        if not -0.02 <= self.place_drop <= 0.05:
            raise ValueError(f"place_drop must be in [-0.02, 0.05] m, got {self.place_drop}")

    @property
    def attempts_limit(self) -> int:
        return self.max_attempts if self.max_attempts is not None else 2 * self.num + 10


@dataclass
class TaskReport:
    """Per-task outcome, written as ``<task>_report.json`` once the task's HDF5 file is complete."""

    suite: str
    task: str
    index: int
    attempts: int = 0
    successes: int = 0
    kept: int = 0
    lengths: list[int] = field(default_factory=list)  # kept demos' lengths (steps)
    seeds: list[int] = field(default_factory=list)  # kept demos' seeds, in demo order
    layout_scale: float = 1.0  # the region scale the layouts were sampled with
    action_noise: float = 0.0  # the noise injected into the executed actions
    place_drop: float = DEFAULT_PLACE_DROP  # the release height above the support (m)
    failures: dict[str, int] = field(default_factory=dict)  # reason -> count
    seconds: float = 0.0
    file: str = ""
    content_hash: str = ""
    platform: dict = field(default_factory=dict)  # where the demos were simulated (the hashes depend on it)

    @property
    def success_rate(self) -> float:
        return self.successes / self.attempts if self.attempts else 0.0

    def to_json(self) -> dict:
        d = asdict(self)
        d["success_rate"] = round(self.success_rate, 4)
        d["mean_length"] = float(np.mean(self.lengths)) if self.lengths else 0.0
        d["max_length"] = int(max(self.lengths)) if self.lengths else 0
        d["version"] = REPORT_VERSION
        if self.place_drop == DEFAULT_PLACE_DROP:
            del d["place_drop"]  # default demos' reports keep the bytes of those made before the option
        return d


def attempt_seed(base: int, suite: str, index: int, attempt: int) -> int:
    """A 31-bit seed for one attempt, independent of worker scheduling."""
    suite_id = sim.SUITES.index(suite)
    return int(np.random.SeedSequence([base, suite_id, index, attempt]).generate_state(1)[0] & 0x7FFFFFFF)


def shard_paths(out: Path, task: sim.TaskSpec) -> tuple[Path, Path]:
    folder = out / task.suite
    return folder / f"{task.name}_demo.hdf5", folder / f"{task.name}_report.json"


def is_complete(
    out: Path,
    task: sim.TaskSpec,
    num: int,
    layout_scale: float = 1.0,
    action_noise: float = 0.0,
    place_drop: float = DEFAULT_PLACE_DROP,
) -> bool:
    """A shard is complete when its report exists, names its file, the file holds at least ``num`` demos (a
    task's attempts are seeded and the first successes kept, so the first ``num`` of more are the ones ``num``
    would generate: `vla4d build --demos-per-task` reads those), and its layouts were sampled with
    ``layout_scale``, its actions noised with ``action_noise`` and its objects released ``place_drop`` above
    their supports."""
    h5, report = shard_paths(out, task)
    if not (h5.exists() and report.exists()):
        return False
    try:
        data = json.loads(report.read_text())
    except json.JSONDecodeError:
        return False
    return (
        data.get("version") == REPORT_VERSION
        and int(data.get("kept") or 0) >= num
        and data.get("file") == h5.name
        and float(data.get("layout_scale", 1.0)) == float(layout_scale)
        and float(data.get("action_noise", 0.0)) == float(action_noise)
        and float(data.get("place_drop", DEFAULT_PLACE_DROP)) == float(place_drop)
    )


def _env_args(task: sim.TaskSpec) -> dict:
    # robomimic/LIBERO-style env_args, so that LIBERO's own tools recognise the file.
    return {
        "env_name": task.scene,
        "type": 1,
        "env_kwargs": {
            "bddl_file_name": task.bddl_file,
            "robots": ["Panda"],
            "controller": "OSC_POSE",
            "control_freq": sim.CONTROL_FREQ_HZ,
            "has_renderer": False,
            "has_offscreen_renderer": False,
            "use_camera_obs": False,
        },
    }


def generate_task(task: sim.TaskSpec, cfg: DemosConfig, progress=None) -> TaskReport:
    """Runs expert attempts for one task until ``cfg.num`` succeed; writes the shard; returns its report."""

    h5_path, report_path = shard_paths(cfg.out, task)
    h5_path.parent.mkdir(parents=True, exist_ok=True)
    report = TaskReport(
        suite=task.suite,
        task=task.name,
        index=task.index,
        file=h5_path.name,
        platform=platform_info(),
        layout_scale=float(cfg.layout_scale),
        action_noise=float(cfg.action_noise),
        place_drop=float(cfg.place_drop),
    )
    t0 = time.perf_counter()
    env = sim.LiberoSim(task, sim.SimConfig(render=False))
    kept = []
    try:
        while report.kept < cfg.num and report.attempts < cfg.attempts_limit:
            seed = attempt_seed(cfg.seed, task.suite, task.index, report.attempts)
            report.attempts += 1
            result = rollout(env, seed=seed, max_steps=cfg.max_steps, layout_scale=cfg.layout_scale,
                             action_noise=cfg.action_noise, place_drop=cfg.place_drop)
            if not result.success:
                reason = str(result.info.get("failure", "no success at the end"))
                report.failures[reason] = report.failures.get(reason, 0) + 1
            else:
                report.successes += 1
                report.kept += 1
                report.lengths.append(len(result.actions))
                report.seeds.append(seed)
                kept.append(result)
            if progress is not None:
                progress.put((task.suite, task.name, bool(result.success)))
    finally:
        env.close()
    if report.kept < cfg.num:
        report.seconds = round(time.perf_counter() - t0, 2)
        return report  # incomplete: no files written, the rerun tries again
    env_info = {
        "generator": GENERATOR,
        "base_seed": cfg.seed,
        "seeds": {f"demo_{i}": s for i, s in enumerate(report.seeds)},
        "versions": sim.versions(),
    }
    # Only when not the default, so that default demos keep the bytes of the files made before these options
    if cfg.layout_scale != 1:
        env_info["layout_scale"] = float(cfg.layout_scale)
    if cfg.action_noise:
        env_info["action_noise"] = {"std": float(cfg.action_noise), "hold_steps": NOISE_HOLD,
                                    "labels": "expert_actions"}
    if cfg.place_drop != DEFAULT_PLACE_DROP:
        env_info["place_drop"] = float(cfg.place_drop)
    problem_info = {
        "problem_name": task.scene,
        "domain_name": "robosuite",
        "language_instruction": task.language,
    }
    with libero_hdf5.DemoWriter(
        h5_path,
        problem_info=problem_info,
        bddl_file_name=task.bddl_file,
        bddl_content=task.bddl_path.read_text(),
        env_args=_env_args(task),
        env_info=env_info,
        overwrite=True,
    ) as writer:
        for r in kept:
            writer.add_demo(actions=r.actions, states=r.states, model_xml=r.model_xml,
                            expert_actions=r.expert_actions)
    report.content_hash = libero_hdf5.content_hash(h5_path)
    report.seconds = round(time.perf_counter() - t0, 2)
    tmp = report_path.with_suffix(".tmp")
    tmp.write_text(json.dumps(report.to_json(), indent=2) + "\n")
    tmp.replace(report_path)  # the report is the completion marker: written last
    return report


_PROGRESS = None  # a worker's queue of attempt outcomes to the driver (set by _init_worker)


def _init_worker(parent: int, progress) -> None:
    """Pool initializer: the worker dies with the driver, and reports each attempt on ``progress``."""
    global _PROGRESS
    procs.die_with_parent(parent)
    _PROGRESS = progress


def _worker(task: sim.TaskSpec, cfg: DemosConfig) -> dict:
    return generate_task(task, cfg, _PROGRESS).to_json()


def select_tasks(cfg: DemosConfig) -> list[sim.TaskSpec]:
    if not cfg.tasks:
        return sim.list_tasks(cfg.suites)
    return [sim.get_task(s, t) for s in cfg.suites for t in cfg.tasks]


def run(cfg: DemosConfig, on_event=None) -> dict:
    """Generates every selected task not already complete; returns the run summary (also written to disk).

    Args:
        cfg: what to generate.
        on_event: optional callback ``(kind, payload)`` for progress ("start", "attempt", "done").
    """
    tasks = select_tasks(cfg)
    todo = [
        t for t in tasks
        if not is_complete(cfg.out, t, cfg.num, cfg.layout_scale, cfg.action_noise, cfg.place_drop)
    ]
    skipped = [t for t in tasks if t not in todo]
    if on_event:
        on_event(
            "start",
            {
                "tasks": len(tasks),
                "todo": len(todo),
                "skipped": len(skipped),
                "attempts_upper": len(todo) * cfg.num,
            },
        )
    workers = cfg.workers or procs.cpu_count()
    reports: dict[str, dict] = {}
    for t in skipped:
        reports[f"{t.suite}/{t.name}"] = json.loads(shard_paths(cfg.out, t)[1].read_text())
    ctx = mp.get_context("spawn")  # MuJoCo/GL state is not fork-safe
    # A plain queue handed to the workers at start (no manager process that could outlive a killed driver);
    # the workers themselves die with the driver, so a killed run leaves no orphans and its rerun redoes
    # the unfinished tasks.
    queue = ctx.Queue()

    def drain() -> None:
        while True:
            try:
                suite, name, ok = queue.get_nowait()
            except Empty:
                return
            if on_event:
                on_event("attempt", {"task": f"{suite}/{name}", "success": ok})

    with ProcessPoolExecutor(
        max_workers=min(workers, max(len(todo), 1)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(os.getpid(), queue),
    ) as pool:
        futures = {pool.submit(_worker, t, cfg): t for t in todo}
        pending = set(futures)
        while pending:
            drain()
            done = [f for f in pending if f.done()]
            for f in done:
                pending.discard(f)
                t = futures[f]
                rep = f.result()  # a crashed worker propagates its exception
                reports[f"{t.suite}/{t.name}"] = rep
                if on_event:
                    on_event("done", rep)
            if pending:
                time.sleep(0.2)
    drain()
    queue.close()
    summary = summarise(cfg, tasks, reports)
    cfg.out.mkdir(parents=True, exist_ok=True)
    (cfg.out / "report.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def summarise(cfg: DemosConfig, tasks: list[sim.TaskSpec], reports: dict[str, dict]) -> dict:
    rows = [reports[f"{t.suite}/{t.name}"] for t in tasks if f"{t.suite}/{t.name}" in reports]
    per_suite = {}
    for suite in cfg.suites:
        lens = [n for r in rows if r["suite"] == suite for n in r["lengths"]]
        att = sum(r["attempts"] for r in rows if r["suite"] == suite)
        suc = sum(r["successes"] for r in rows if r["suite"] == suite)
        per_suite[suite] = {
            "attempts": att,
            "successes": suc,
            "success_rate": round(suc / att, 4) if att else 0.0,
            "mean_length": round(float(np.mean(lens)), 1) if lens else 0.0,
            "max_length": int(max(lens)) if lens else 0,
        }
    incomplete = [f"{r['suite']}/{r['task']}" for r in rows if r["kept"] < cfg.num]
    return {
        "version": REPORT_VERSION,
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
        "complete": not incomplete and len(rows) == len(tasks),
        "incomplete": incomplete,
        "suites": per_suite,
        "tasks": rows,
    }

"""The full-scale render (``vla4d build``, ``make render``): sharded, resumable, merged into one dataset.

The work is cut into shards of ``shard_size`` demos of one task file; shard ids and their order are fixed by
(suite, task index, demo range), never by scheduling. Each shard is rendered by :func:`vla4d_data.render.run`
into its own LeRobot dataset under ``<work>/shards/<id>`` (built in ``<id>.partial`` and renamed), and a
completion marker holding the shard's fingerprint (inputs, their content hashes, render options, versions)
is written into it last. A rerun skips shards whose marker matches and redoes the others, so a run killed
at any moment (``kill -9``) resumes where it stopped. Once every shard is complete they are merged, in shard
order, by LeRobot's own ``aggregate_datasets`` into ``<output>.partial``, which gets vla4d's re-indexed
sidecars, the merged run record and report, and a ``meta/vla4d/COMPLETE`` marker, and is then renamed to
``<output>`` (see :mod:`vla4d_data.pipeline_merge`).

Determinism (measured, see the module tests): rendering the same demo twice gives byte-identical parquet and
mp4 files; SVT-AV1 (RGB) gives identical bytes for every encoder thread count, and x265 (depth) identical coded
frames but records its ``frame-threads`` option in an SEI string, so the encoder thread count is pinned
(``encoder_threads``). Timings are kept out of the dataset (they go into ``<work>/build_summary.json``), so the
output has the same bytes whatever the number of workers, the engine, or the interruptions.

Engines: local worker processes (spawned, each dies with the driver) or Ray (``engine="ray"``, an existing
cluster at ``address`` or a local instance with ``workers`` CPUs). With a multi-node cluster the work
folder must be on storage every node sees.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vla4d_data import constants as C
from vla4d_data import lerobot_io, procs, sim
from vla4d_data.render_config import CONTROL_FREQ_HZ, RenderConfig, ReplayMode

logger = logging.getLogger(__name__)

PIPELINE_VERSION = 1  # bump when a change makes earlier shards unusable (their fingerprints then differ)
SHARD_MARKER = f"{C.VLA4D_META_DIR}/SHARD_COMPLETE.json"  # written last into a rendered shard
Engine = Literal["local", "ray"]


class BuildError(RuntimeError):
    """The build ended with failed shards (nothing merged) or with demo errors (merged, then raised).

    Attributes:
        summary: the run summary (also written to ``<work>/build_summary.json``).
    """

    def __init__(self, message: str, summary: dict[str, Any]) -> None:
        super().__init__(message)
        self.summary = summary


@dataclass(frozen=True)
class BuildConfig:
    """What ``vla4d build`` renders, how it is split, and where it goes."""

    input: Path = Path("data/demos")  # folder of LIBERO files <input>/<suite>/<task>_demo.hdf5
    output: Path = Path("data/vla4d_libero")  # merged dataset root (built in <output>.partial, then renamed)
    work_dir: Path | None = None  # shard datasets and markers; default <output>.work (kept for resumes)
    suites: tuple[str, ...] = sim.SUITES  # suites to render (always processed in sim.SUITES order)
    tasks: tuple[str, ...] = ()  # task indices or names within each suite; empty = all 10
    demos_per_task: int | None = None  # the first N demos of each file (natural order); None = all
    shard_size: int = 10  # demos per shard
    workers: int = 0  # rendering processes (about 2 GB of memory and one core each); 0 = one per CPU
    # Mesa llvmpipe rasteriser threads per rendering process (LP_NUM_THREADS; None: llvmpipe's default, one per
    # CPU). 1 with one process per core: the scenes are vertex-bound (single-threaded in llvmpipe), extra
    # rasteriser threads only contend (benchmarks/results/render.md, section 2). No effect on a GPU (EGL).
    gl_threads: int | None = 1
    engine: Engine = "local"  # "local": worker processes; "ray": Ray tasks
    address: str | None = None  # Ray cluster address (e.g. "auto"); None = a local instance of `workers` CPUs
    repo_id: str = "vla4d/libero"  # LeRobot repo id recorded in the dataset
    cameras: tuple[str, ...] = sim.DEFAULT_CAMERAS  # as in RenderConfig
    height: int = 128  # image height, px
    width: int = 128  # image width, px
    fps: int = CONTROL_FREQ_HZ  # as in RenderConfig: divides 20, or divides 500 with replay="actions"
    replay: ReplayMode = "states"  # "states" (exact) or "actions" (re-simulate, keep successes)
    drop_noops: bool = True  # OpenVLA's no-op rule
    max_state_error: float | None = None  # actions replay: drop demos drifting further (RenderConfig)
    depth: bool = True  # metric depth videos
    reflection: bool = True  # the table's mirror reflection (RenderConfig.reflection); False: ~2x faster, other RGB
    encoder_threads: int = 1  # pinned for byte-identical videos on every machine (see the module doc)
    overwrite: bool = False  # replace a different dataset vla4d built at `output`
    manifest_out: Path | None = None  # write the per-task manifest here (None: do not write one)
    check_manifest: Path | None = None  # compare the per-task entries against this manifest; fail on a diff
    scope: str | None = None  # free text stored in the manifest (what this run covers)
    progress: bool = True  # tqdm progress bar

    def __post_init__(self) -> None:
        for name in ("input", "output"):
            object.__setattr__(self, name, Path(getattr(self, name)))
        for name in ("work_dir", "manifest_out", "check_manifest"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, Path(getattr(self, name)))
        object.__setattr__(self, "suites", tuple(self.suites))
        object.__setattr__(self, "tasks", tuple(str(t) for t in self.tasks))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        unknown = [s for s in self.suites if s not in sim.SUITES]
        if unknown or not self.suites:
            raise ValueError(f"unknown or no suites {unknown}; valid suites: {', '.join(sim.SUITES)}")
        if self.shard_size < 1:
            raise ValueError(f"shard_size must be >= 1 (demos per shard), got {self.shard_size}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 1, or 0 for one per CPU; got {self.workers}")
        if self.workers == 0:
            object.__setattr__(self, "workers", procs.cpu_count())
        if self.gl_threads is not None and self.gl_threads < 1:
            raise ValueError(f"gl_threads must be >= 1 or None (llvmpipe's default), got {self.gl_threads}")
        if self.demos_per_task is not None and self.demos_per_task < 1:
            raise ValueError(f"demos_per_task must be >= 1 or None (all), got {self.demos_per_task}")
        if self.engine not in ("local", "ray"):
            raise ValueError(f"engine must be 'local' or 'ray', got {self.engine!r}")
        if self.address is not None and self.engine != "ray":
            raise ValueError("address is for engine='ray' only; pass --engine ray with --address")
        if self.encoder_threads < 1:
            raise ValueError(f"encoder_threads must be >= 1 (pinned for determinism), got {self.encoder_threads}")
        self.render_config(Path("shard"), ())  # checks the render options (fps, cameras, size, replay)

    @property
    def work(self) -> Path:
        return self.work_dir if self.work_dir is not None else self.output.with_name(self.output.name + ".work")

    def render_config(self, output: Path, demo_keys: tuple[str, ...], source: Path | None = None) -> RenderConfig:
        """The single-run render config of one shard."""
        return RenderConfig(
            inputs=(source or self.input,), output=output, repo_id=self.repo_id, cameras=self.cameras,
            height=self.height, width=self.width, fps=self.fps, replay=self.replay, drop_noops=self.drop_noops,
            depth=self.depth, reflection=self.reflection, overwrite=True, progress=False, demo_keys=demo_keys,
            max_state_error=self.max_state_error,
        )

    def render_options(self) -> dict[str, Any]:
        """The options that change rendered bytes (part of every shard's fingerprint)."""
        options = {
            "repo_id": self.repo_id, "cameras": list(self.cameras), "height": self.height, "width": self.width,
            "fps": self.fps, "replay": self.replay, "drop_noops": self.drop_noops, "depth": self.depth,
            "reflection": self.reflection, "encoder_threads": self.encoder_threads,
        }
        if self.depth:  # closed GOPs since the first full build (see lerobot_io.DEPTH_X265_PARAMS)
            options["depth_x265_params"] = lerobot_io.DEPTH_X265_PARAMS
        if self.max_state_error is not None:  # only when set: fingerprints and manifests of older runs hold
            options["max_state_error"] = self.max_state_error
        return options

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k, v in out.items()}


# --------------------------------------------------------------------------------------------------
# Planning
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Shard:
    """A range of demos of one task file, rendered into one LeRobot dataset."""

    id: str  # "<suite>-<task index:02d>-<first:04d>-<last:04d>" (positions in the file's demo order)
    suite: str
    task_index: int
    task: str  # LIBERO task name
    language: str  # the task's instruction (LeRobot's task string)
    file: str  # the demo file, as found under the input folder
    demo_keys: tuple[str, ...]
    source_hashes: tuple[str, ...]  # libero_hdf5.demo_content_hash per demo ("unreadable: ..." if bad)
    fingerprint: str  # sha256 of everything that decides the shard's bytes
    source_steps: int = 0  # recorded control steps of its demos (what rendering costs scale with)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["demo_keys"], d["source_hashes"] = list(self.demo_keys), list(self.source_hashes)
        return d


@dataclass
class Plan:
    shards: list[Shard]
    unreadable: list[dict[str, Any]] = field(default_factory=list)  # files that cannot be opened (dropped)
    missing: list[str] = field(default_factory=list)  # selected tasks without a demo file (plan(allow_missing))
    short: dict[str, int] = field(default_factory=dict)  # files holding fewer demos than demos_per_task

    @property
    def fingerprint(self) -> str:
        return _sha256({"shards": [s.fingerprint for s in self.shards], "unreadable": self.unreadable})


def _sha256(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def package_versions() -> dict[str, str]:
    """Versions that decide rendered bytes (sim.versions() without the GL backend: EGL and OSMesa agree)."""
    return {k: v for k, v in sim.versions().items() if k != "MUJOCO_GL"}


def selected_tasks(cfg: BuildConfig) -> list[sim.TaskSpec]:
    suites = [s for s in sim.SUITES if s in cfg.suites]  # fixed order whatever the command line's order
    if not cfg.tasks:
        return sim.list_tasks(suites)
    picked = {(t.suite, t.index): t for s in suites for t in (sim.get_task(s, x) for x in cfg.tasks)}
    return [picked[k] for k in sorted(picked, key=lambda k: (sim.SUITES.index(k[0]), k[1]))]


def demo_file_path(root: Path, task: sim.TaskSpec) -> Path:
    """LIBERO's layout, which ``vla4d demos generate`` also writes: ``<root>/<suite>/<task>_demo.hdf5``."""
    return root / task.suite / f"{task.name}_demo.hdf5"


def plan(cfg: BuildConfig, allow_missing: bool = False) -> Plan:
    """Lists the shards of a build (reads every selected demo once to hash it).

    Args:
        cfg: the build.
        allow_missing: list tasks without a demo file in ``Plan.missing`` instead of raising (for a status).

    Raises:
        FileNotFoundError: the input folder is missing, or a selected task has no demo file.
    """
    from vla4d_data.libero_hdf5 import DemoFormatError, demo_content_hash, open_demo_file

    if not cfg.input.is_dir():
        raise FileNotFoundError(f"input folder {cfg.input} does not exist (run `make demos`, or pass --input)")
    tasks = selected_tasks(cfg)
    missing = [str(demo_file_path(cfg.input, t)) for t in tasks if not demo_file_path(cfg.input, t).is_file()]
    if missing and allow_missing:
        tasks = [t for t in tasks if str(demo_file_path(cfg.input, t)) not in missing]
    elif missing:
        raise FileNotFoundError(
            f"{len(missing)} of {len(tasks)} selected tasks have no demo file (run `make demos`, or choose"
            f" --suite/--task): " + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else "")
        )
    options, versions = cfg.render_options(), package_versions()
    out = Plan(shards=[], missing=missing if allow_missing else [])
    for t in tasks:
        path = demo_file_path(cfg.input, t)
        try:
            demo_file = open_demo_file(path)
        except DemoFormatError as exc:
            out.unreadable.append({"file": str(path), "demo": None, "kind": "unreadable_file", "reason": exc.reason})
            continue
        with demo_file:
            keys = list(demo_file.demo_keys)[: cfg.demos_per_task]
            if cfg.demos_per_task is not None and len(keys) < cfg.demos_per_task:
                out.short[str(path)] = len(keys)
            hashes, steps = [], []
            for k in keys:
                try:
                    demo = demo_file.load_demo(k)
                    hashes.append(demo_content_hash(demo))
                    steps.append(demo.num_samples)
                except DemoFormatError as exc:
                    hashes.append(f"unreadable: {exc.reason}")  # the shard's render reports the drop
                    steps.append(0)
        for start in range(0, len(keys), cfg.shard_size):
            stop = min(start + cfg.shard_size, len(keys))
            sid = f"{t.suite}-{t.index:02d}-{start:04d}-{stop - 1:04d}"
            spec = {"version": PIPELINE_VERSION, "file": str(path), "keys": keys[start:stop],
                    "hashes": hashes[start:stop], "options": options, "versions": versions}
            out.shards.append(Shard(id=sid, suite=t.suite, task_index=t.index, task=t.name, language=t.language,
                                    file=str(path), demo_keys=tuple(keys[start:stop]),
                                    source_hashes=tuple(hashes[start:stop]), fingerprint=_sha256(spec),
                                    source_steps=sum(steps[start:stop])))
    if out.short:
        logger.warning("%d demo files hold fewer than %d demos (each renders what it has): %s", len(out.short),
                       cfg.demos_per_task, ", ".join(f"{Path(p).name} ({n})" for p, n in list(out.short.items())[:5]))
    return out


def status(cfg: BuildConfig) -> dict[str, Any]:
    """Where a build stands, without rendering: shards done per suite, their measured cost, the cost left.

    The cost left is the recorded control steps of the unfinished shards times the CPU seconds per step
    measured on the finished ones (this machine, these options; see :func:`estimate_cost_left`).
    """
    from vla4d_data import pipeline_merge

    the_plan = plan(cfg, allow_missing=True)
    tasks = selected_tasks(cfg)
    rows: dict[str, dict[str, Any]] = {}
    for s in [x for x in sim.SUITES if x in cfg.suites]:
        rows[s] = {"tasks": sum(t.suite == s for t in tasks),
                   "tasks_without_demos": sum(Path(p).parent.name == s for p in the_plan.missing),
                   "files_short": sum(Path(p).parent.name == s for p in the_plan.short),
                   "shards": 0, "shards_done": 0, "frames_done": 0, "steps_done": 0, "steps_left": 0,
                   "cpu_s_done": 0.0, "wall_s_done": 0.0, "steps_timed": 0}
    for sh in the_plan.shards:
        row = rows[sh.suite]
        row["shards"] += 1
        marker = complete_marker(cfg.work, sh)
        if marker is None:
            row["steps_left"] += sh.source_steps
            continue
        row["shards_done"] += 1
        row["steps_done"] += sh.source_steps
        row["frames_done"] += marker["frames_out"]
        row["wall_s_done"] += marker["wall_s"]
        if "cpu_s" in marker:
            row["cpu_s_done"] += marker["cpu_s"]
            row["steps_timed"] += sh.source_steps
    per_step = estimate_cost_left(rows)
    for row in rows.values():
        row["cpu_s_done"], row["wall_s_done"] = round(row["cpu_s_done"], 2), round(row["wall_s_done"], 2)
    total = {k: sum(r[k] for r in rows.values()) for k in next(iter(rows.values()))
             if k not in ("cpu_s_left_estimate", "cpu_s_per_step")}
    lefts = [r["cpu_s_left_estimate"] for r in rows.values()]
    total["cpu_s_left_estimate"] = None if None in lefts else round(sum(lefts), 1)
    complete = not the_plan.missing and pipeline_merge.is_built(cfg.output, the_plan)
    return {"work": str(cfg.work), "output_complete": complete,
            "cpu_s_per_step": per_step, "suites": rows, "total": total,
            "missing": the_plan.missing, "short": the_plan.short}


def estimate_cost_left(rows: dict[str, dict[str, Any]]) -> float | None:
    """Fills each suite row's ``cpu_s_per_step`` and ``cpu_s_left_estimate``; returns the pooled CPU s per step.

    A suite's own measured cost per step is used once one of its shards is timed (suites differ: libero_object's
    scenes render ~1.6x faster than libero_spatial's); a suite with none uses the pooled cost of all timed
    shards. Both are None until some shard anywhere has a CPU time.
    """
    cpu = sum(r["cpu_s_done"] for r in rows.values() if r["steps_timed"])
    steps = sum(r["steps_timed"] for r in rows.values())
    pooled = cpu / steps if steps else None
    for r in rows.values():
        own = r["cpu_s_done"] / r["steps_timed"] if r["steps_timed"] else pooled
        r["cpu_s_per_step"] = own
        r["cpu_s_left_estimate"] = round(r["steps_left"] * own, 1) if own is not None else None
    return pooled


def format_status(st: dict[str, Any]) -> str:
    """A table of :func:`status` for the console."""
    def hours(x: float | None) -> str:
        return "-" if x is None else f"{x / 3600:.2f}"

    head = f"{'suite':16s} {'tasks':>5s} {'no demos':>8s} {'shards':>11s} {'frames':>8s} {'CPU-h done':>10s}" \
           f" {'CPU-h left':>10s}"
    lines = [f"build work folder {st['work']}", head]
    for name, r in [*st["suites"].items(), ("total", st["total"])]:
        lines.append(f"{name:16s} {r['tasks']:5d} {r['tasks_without_demos']:8d} {r['shards_done']:5d}/{r['shards']:<5d}"
                     f" {r['frames_done']:8d} {hours(r['cpu_s_done']):>10s} {hours(r['cpu_s_left_estimate']):>10s}")
    if st["cpu_s_per_step"] is not None:
        own = ", ".join(f"{n} {r['cpu_s_per_step'] * 1000:.0f}" for n, r in st["suites"].items() if r["steps_timed"])
        lines.append(f"measured: {st['cpu_s_per_step'] * 1000:.0f} ms CPU per recorded step over the finished shards"
                     f" ({own}); 'left' = unfinished shards' steps x their suite's cost (the pooled one for a suite"
                     " not timed yet; tasks without demo files not counted)")
    if st["short"]:
        lines.append(f"{len(st['short'])} demo files hold fewer demos than requested (make demos is unfinished?)")
    lines.append("output: " + ("complete" if st["output_complete"] else "not merged yet"))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# One shard (runs in a worker process or a Ray task)
# --------------------------------------------------------------------------------------------------


def shard_root(work: Path, shard: Shard) -> Path:
    return work / "shards" / shard.id


def read_marker(root: Path) -> dict[str, Any] | None:
    try:
        return json.loads((root / SHARD_MARKER).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def complete_marker(work: Path, shard: Shard) -> dict[str, Any] | None:
    """The shard's completion marker if it was rendered from exactly these inputs and options, else None."""
    marker = read_marker(shard_root(work, shard))
    return marker if marker is not None and marker.get("fingerprint") == shard.fingerprint else None


def shard_is_complete(work: Path, shard: Shard) -> bool:
    return complete_marker(work, shard) is not None


def render_shard(cfg: BuildConfig, shard: Shard) -> dict[str, Any]:
    """Renders one shard into ``<work>/shards/<id>`` and writes its completion marker last; returns the marker.

    Demo drops and demo errors are recorded in the shard's report (the marker repeats its counts); anything
    else (a bug, a crash, a full disk) propagates and leaves no marker, so the shard is redone on a rerun.
    """
    from vla4d_data import render
    from vla4d_data.lerobot_io import partial_path
    from vla4d_data.pipeline_manifest import platform_info

    procs.set_gl_threads(cfg.gl_threads)  # before this worker's first GL context
    cpu0 = time.process_time()  # all of this process's threads (the video encoders' included)
    root = shard_root(cfg.work, shard)
    for stale in (root, partial_path(root)):
        if stale.exists():
            shutil.rmtree(stale)  # left by an interrupted run or rendered with other options
    root.parent.mkdir(parents=True, exist_ok=True)
    rcfg = cfg.render_config(root, shard.demo_keys, Path(shard.file))
    try:
        report = render.run(rcfg, encoder_threads=cfg.encoder_threads)
    except render.RenderError as err:  # demo errors or nothing rendered: the dataset and report are written
        report = err.report
    rep = report.to_dict()
    marker = {
        "id": shard.id,
        "fingerprint": shard.fingerprint,
        "episodes_in": rep["episodes_in"],
        "episodes_out": rep["episodes_out"],
        "frames_out": rep["frames_out"],
        "dropped": len(rep["dropped"]),
        "errors": rep["errors"],
        "render_s": rep["render_s"],
        "write_s": rep["write_s"],
        "wall_s": rep["wall_s"],
        "cpu_s": round(time.process_time() - cpu0, 2),
        "gl_threads": os.environ.get("LP_NUM_THREADS"),  # what the times above were measured with
        "pid": os.getpid(),
        "platform": platform_info(),  # this worker's (the manifest records where its shards were rendered)
    }
    tmp = root / (SHARD_MARKER + ".tmp")
    tmp.write_text(json.dumps(marker, indent=1) + "\n")
    tmp.replace(root / SHARD_MARKER)
    return marker


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------


@contextmanager
def work_lock(work: Path) -> Iterator[None]:
    """One build per work folder at a time (the lock dies with the process, even on ``kill -9``)."""
    work.mkdir(parents=True, exist_ok=True)
    with open(work / "LOCK", "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"another build is running in {work} (it holds {work / 'LOCK'})") from None
        yield


def run(cfg: BuildConfig) -> dict[str, Any]:
    """Renders the missing shards, merges them into ``cfg.output``, writes/checks the manifest.

    Returns:
        The run summary (also written to ``<work>/build_summary.json``).

    Raises:
        FileNotFoundError: inputs or ``check_manifest`` are missing (nothing is written).
        ValueError: ``check_manifest`` is not a readable manifest (naming it; nothing is written).
        lerobot_io.OutputExistsError: ``output`` holds something else (see ``overwrite``).
        BuildError: shards failed (nothing merged; rerun to retry them) or demos failed with errors (the
            dataset is complete and its report lists them).
        pipeline_manifest.ManifestMismatch: ``check_manifest`` differs from the regeneration.
    """
    from tqdm import tqdm

    from vla4d_data import pipeline_manifest, pipeline_merge

    t0 = time.perf_counter()
    # Read first: it may be the file this run writes, and a missing one should fail before hours of work.
    expected = pipeline_manifest.read_manifest(cfg.check_manifest) if cfg.check_manifest is not None else None
    the_plan = plan(cfg)
    if not the_plan.shards:
        raise FileNotFoundError(f"no demos to render in {cfg.input} for the selected tasks")
    with work_lock(cfg.work):
        pipeline_merge.check_output(cfg, the_plan)
        already = pipeline_merge.is_built(cfg.output, the_plan)
        done: dict[str, dict[str, Any]] = {}
        failed: dict[str, str] = {}
        todo = []
        for s in the_plan.shards:
            marker = complete_marker(cfg.work, s)
            if marker is None and already:
                marker = read_marker(shard_root(cfg.work, s)) or {"id": s.id, "skipped_with_output": True}
            if marker is not None:
                done[s.id] = marker
            else:
                todo.append(s)
        skipped = len(done)
        num_demos = sum(len(s.demo_keys) for s in the_plan.shards)
        bar = tqdm(total=num_demos, initial=sum(len(s.demo_keys) for s in the_plan.shards if s.id in done),
                   desc=f"build ({cfg.engine}, {cfg.workers} workers)", unit="demo", disable=not cfg.progress)
        stats = {"frames": 0, "render_s": 0.0}

        def on_result(shard: Shard, marker: dict[str, Any] | None, error: str | None) -> None:
            if marker is not None:
                done[shard.id] = marker
                stats["frames"] += marker["frames_out"]
                stats["render_s"] += marker["render_s"]
            else:
                failed[shard.id] = error or "unknown error"
                logger.error("shard %s failed:\n%s", shard.id, error)
            bar.update(len(shard.demo_keys))
            bar.set_postfix(shards=f"{len(done)}/{len(the_plan.shards)}", failed=len(failed), frames=stats["frames"])

        try:
            if todo:
                from vla4d_data import pipeline_engines as eng

                (eng.run_ray if cfg.engine == "ray" else eng.run_local)(cfg, todo, on_result)
        finally:
            bar.close()
        render_wall = time.perf_counter() - t0
        summary: dict[str, Any] = {
            "shards": len(the_plan.shards), "shards_rendered": len(todo) - len(failed), "shards_skipped": skipped,
            "shards_failed": sorted(failed), "failures": failed, "engine": cfg.engine, "workers": cfg.workers,
            "frames_rendered": stats["frames"], "render_wall_s": round(render_wall, 2),
            "frames_per_s": round(stats["frames"] / render_wall, 3) if stats["frames"] else None,
        }
        if failed:
            _write_summary(cfg, summary, t0)
            raise BuildError(f"{len(failed)} of {len(the_plan.shards)} shards failed (nothing merged; rerun to"
                             f" retry them): {', '.join(sorted(failed)[:5])}", summary)
        summary["all_shards"] = shard_totals(done.values())
        if not already:
            t_merge = time.perf_counter()
            pipeline_merge.merge(cfg, the_plan)
            summary["merge_s"] = round(time.perf_counter() - t_merge, 2)
        summary["merged"] = not already
        report = json.loads((cfg.output / C.REPORT_FILE).read_text())
        summary |= {k: report[k] for k in ("episodes_in", "episodes_out", "frames_out", "errors")}
        summary["dropped"] = len(report["dropped"])
        entries = pipeline_manifest.task_entries(cfg.output, the_plan, done)
        if cfg.manifest_out is not None:
            pipeline_manifest.write(cfg, entries, cfg.manifest_out)
            summary["manifest"] = str(cfg.manifest_out)
        _write_summary(cfg, summary, t0)
        if expected is not None:
            pipeline_manifest.check(cfg, entries, expected, cfg.check_manifest)
            summary["manifest_check"] = "passed"
            summary["manifest_tasks_checked"] = len(entries)
            summary["manifest_tasks_outside_run"] = len(pipeline_manifest.outside_selection(cfg, expected))
            summary["manifest_tasks_partial"] = len(pipeline_manifest.partial_entries(cfg, expected))
        if report["errors"]:
            raise BuildError(f"{report['errors']} demos failed with errors (see {cfg.output / C.REPORT_FILE})",
                             summary)
        return summary


def shard_totals(markers) -> dict[str, Any]:
    """Measured cost of the whole build, summed over its shards' markers, whichever run rendered them.

    A build done in pieces (killed and resumed, or run a few shards per session) still gets the time of the
    full run: the sum of its shards' own wall and CPU times (``shards_timed`` says how many carried them).
    """
    timed = [m for m in markers if "wall_s" in m]
    return {
        "shards_timed": len(timed),
        "frames": sum(m["frames_out"] for m in timed),
        "wall_s": round(sum(m["wall_s"] for m in timed), 2),
        "cpu_s": round(sum(m.get("cpu_s", 0.0) for m in timed), 2),
        "shards_with_cpu_s": sum("cpu_s" in m for m in timed),
    }


def _write_summary(cfg: BuildConfig, summary: dict[str, Any], t0: float) -> None:
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    path = cfg.work / "build_summary.json"
    path.write_text(json.dumps(summary, indent=1) + "\n")


def format_summary(summary: dict[str, Any]) -> str:
    """One paragraph for the console."""
    fps = summary.get("frames_per_s")
    lines = [
        (f"shards: {summary['shards']} ({summary['shards_rendered']} rendered, {summary['shards_skipped']}"
         f" skipped, {len(summary['shards_failed'])} failed)"),
        f"frames rendered this run: {summary['frames_rendered']} in {summary['render_wall_s']} s"
        + (f" ({fps} frames/s, {summary['workers']} {summary['engine']} workers)" if fps else ""),
    ]
    tot = summary.get("all_shards")
    if tot and tot["shards_timed"]:
        lines.append(f"all {tot['shards_timed']} shards (this and earlier runs): {tot['frames']} frames,"
                     f" {tot['wall_s'] / 3600:.2f} h of shard wall time, {tot['cpu_s'] / 3600:.2f} CPU-hours"
                     + (f" ({tot['shards_with_cpu_s']} with CPU times)"
                        if tot["shards_with_cpu_s"] != tot["shards_timed"] else ""))
    if "episodes_out" in summary:
        lines.append(f"dataset: {summary['episodes_out']}/{summary['episodes_in']} episodes,"
                     f" {summary['frames_out']} frames, {summary['dropped']} demos dropped"
                     f" ({summary['errors']} errors)")
    lines.append(f"wall time: {summary['wall_s']} s")
    return "\n".join(lines)

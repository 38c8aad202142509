"""The full-scale render (``vla4d build``, ``make render``): sharded, resumable, merged into one dataset.

The work is cut into shards of ``shard_size`` demos of one task file; shard ids and their order are fixed by
(suite, task index, demo range), never by scheduling. Each shard is rendered by
:func:`vla4d_data.render.renderer.run`
into its own LeRobot dataset under ``<work>/shards/<id>`` (built in ``<id>.partial`` and renamed), and a
completion marker holding the shard's fingerprint (inputs, their content hashes, render options, versions)
is written into it last. A rerun skips shards whose marker matches and redoes the others, so a run killed
at any moment (``kill -9``) resumes where it stopped. Once every shard is complete they are merged, in shard
order, by LeRobot's own ``aggregate_datasets`` into ``<output>.partial``, which gets vla4d's re-indexed
sidecars, the merged run record and report, and a ``meta/vla4d/COMPLETE`` marker, and is then renamed to
``<output>`` (see :mod:`vla4d_data.build.merge`).

Determinism (measured, see the module tests): rendering the same demo twice gives byte-identical parquet and
mp4 files; SVT-AV1 (RGB) gives identical bytes for every encoder thread count, and x265 (depth) identical
coded frames but records its ``frame-threads`` option in an SEI string, so the encoder thread count is pinned
(``encoder_threads``). Timings are kept out of the dataset (they go into ``<work>/build_summary.json``), so
the output has the same bytes whatever the number of workers, the engine, or the interruptions.

Engines: local worker processes (spawned, each dies with the driver) or Ray (``engine="ray"``, an existing
cluster at ``address`` or a local instance with ``workers`` CPUs). With a multi-node cluster the work
folder must be on storage every node sees.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from vla4d_data import procs, sim
from vla4d_data import schema as C
from vla4d_data.build import engines as eng
from vla4d_data.build import manifest as pipeline_manifest
from vla4d_data.build import merge as pipeline_merge
from vla4d_data.build.plan import (
    BuildConfig,
    BuildError,
    Shard,
    complete_marker,
    plan,
    read_marker,
    selected_tasks,
    shard_root,
)

logger = logging.getLogger(__name__)


def status(cfg: BuildConfig) -> dict[str, Any]:
    """Where a build stands, without rendering: shards done per suite, their measured cost, the cost left.

    The cost left is the recorded control steps of the unfinished shards times the CPU seconds per step
    measured on the finished ones (this machine, these options; see :func:`estimate_cost_left`).
    """

    the_plan = plan(cfg, allow_missing=True)
    tasks = selected_tasks(cfg)
    rows: dict[str, dict[str, Any]] = {}
    for s in [x for x in sim.SUITES if x in cfg.suites]:
        rows[s] = {
            "tasks": sum(t.suite == s for t in tasks),
            "tasks_without_demos": sum(Path(p).parent.name == s for p in the_plan.missing),
            "files_short": sum(Path(p).parent.name == s for p in the_plan.short),
            "shards": 0,
            "shards_done": 0,
            "frames_done": 0,
            "steps_done": 0,
            "steps_left": 0,
            "cpu_s_done": 0.0,
            "wall_s_done": 0.0,
            "steps_timed": 0,
        }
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
    total = {
        k: sum(r[k] for r in rows.values())
        for k in next(iter(rows.values()))
        if k not in ("cpu_s_left_estimate", "cpu_s_per_step")
    }
    lefts = [r["cpu_s_left_estimate"] for r in rows.values()]
    total["cpu_s_left_estimate"] = None if None in lefts else round(sum(lefts), 1)
    complete = not the_plan.missing and pipeline_merge.is_built(cfg.output, the_plan)
    return {
        "work": str(cfg.work),
        "output_complete": complete,
        "cpu_s_per_step": per_step,
        "suites": rows,
        "total": total,
        "missing": the_plan.missing,
        "short": the_plan.short,
    }


def estimate_cost_left(rows: dict[str, dict[str, Any]]) -> float | None:
    """Fills each suite row's ``cpu_s_per_step`` and ``cpu_s_left_estimate``; returns the pooled CPU s per
    step.

    A suite's own measured cost per step is used once one of its shards is timed (suites differ:
    libero_object's scenes render ~1.6x faster than libero_spatial's); a suite with none uses the pooled cost
    of all timed shards. Both are None until some shard anywhere has a CPU time.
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

    head = (
        f"{'suite':16s} {'tasks':>5s} {'no demos':>8s} {'shards':>11s} {'frames':>8s} {'CPU-h done':>10s}"
        f" {'CPU-h left':>10s}"
    )
    lines = [f"build work folder {st['work']}", head]
    for name, r in [*st["suites"].items(), ("total", st["total"])]:
        lines.append(
            f"{name:16s} {r['tasks']:5d} {r['tasks_without_demos']:8d} "
            f"{r['shards_done']:5d}/{r['shards']:<5d}"
            f" {r['frames_done']:8d} {hours(r['cpu_s_done']):>10s} {hours(r['cpu_s_left_estimate']):>10s}"
        )
    if st["cpu_s_per_step"] is not None:
        own = ", ".join(
            f"{n} {r['cpu_s_per_step'] * 1000:.0f}" for n, r in st["suites"].items() if r["steps_timed"]
        )
        lines.append(
            f"measured: {st['cpu_s_per_step'] * 1000:.0f} ms CPU per recorded step over the finished shards"
            f" ({own}); 'left' = unfinished shards' steps x their suite's cost (the pooled one for a suite"
            " not timed yet; tasks without demo files not counted)"
        )
    if st["short"]:
        lines.append(
            f"{len(st['short'])} demo files hold fewer demos than requested (make demos is unfinished?)"
        )
    lines.append("output: " + ("complete" if st["output_complete"] else "not merged yet"))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------


@contextmanager
def work_lock(work: Path) -> Iterator[None]:
    """One build per work folder at a time (the lock dies with the process, even on ``kill -9``)."""
    try:
        with procs.file_lock(work / "LOCK", f"vla4d build in {work}", wait=False):
            yield
    except procs.LockHeld as e:
        raise RuntimeError(f"another build is running in {work}: {e}") from None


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
        bar = tqdm(
            total=num_demos,
            initial=sum(len(s.demo_keys) for s in the_plan.shards if s.id in done),
            desc=f"build ({cfg.engine}, {cfg.workers} workers)",
            unit="demo",
            disable=not cfg.progress,
        )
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
            bar.set_postfix(
                shards=f"{len(done)}/{len(the_plan.shards)}", failed=len(failed), frames=stats["frames"]
            )

        try:
            if todo:
                (eng.run_ray if cfg.engine == "ray" else eng.run_local)(cfg, todo, on_result)
        finally:
            bar.close()
        render_wall = time.perf_counter() - t0
        summary: dict[str, Any] = {
            "shards": len(the_plan.shards),
            "shards_rendered": len(todo) - len(failed),
            "shards_skipped": skipped,
            "shards_failed": sorted(failed),
            "failures": failed,
            "engine": cfg.engine,
            "workers": cfg.workers,
            "frames_rendered": stats["frames"],
            "render_wall_s": round(render_wall, 2),
            "frames_per_s": round(stats["frames"] / render_wall, 3) if stats["frames"] else None,
        }
        if failed:
            _write_summary(cfg, summary, t0)
            raise BuildError(
                f"{len(failed)} of {len(the_plan.shards)} shards failed (nothing merged; rerun to"
                f" retry them): {', '.join(sorted(failed)[:5])}",
                summary,
            )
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
            raise BuildError(
                f"{report['errors']} demos failed with errors (see {cfg.output / C.REPORT_FILE})", summary
            )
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
        (
            f"shards: {summary['shards']} ({summary['shards_rendered']} rendered, {summary['shards_skipped']}"
            f" skipped, {len(summary['shards_failed'])} failed)"
        ),
        f"frames rendered this run: {summary['frames_rendered']} in {summary['render_wall_s']} s"
        + (f" ({fps} frames/s, {summary['workers']} {summary['engine']} workers)" if fps else ""),
    ]
    tot = summary.get("all_shards")
    if tot and tot["shards_timed"]:
        lines.append(
            f"all {tot['shards_timed']} shards (this and earlier runs): {tot['frames']} frames,"
            f" {tot['wall_s'] / 3600:.2f} h of shard wall time, {tot['cpu_s'] / 3600:.2f} CPU-hours"
            + (
                f" ({tot['shards_with_cpu_s']} with CPU times)"
                if tot["shards_with_cpu_s"] != tot["shards_timed"]
                else ""
            )
        )
    if "episodes_out" in summary:
        lines.append(
            f"dataset: {summary['episodes_out']}/{summary['episodes_in']} episodes,"
            f" {summary['frames_out']} frames, {summary['dropped']} demos dropped"
            f" ({summary['errors']} errors)"
        )
    lines.append(f"wall time: {summary['wall_s']} s")
    return "\n".join(lines)

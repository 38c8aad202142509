"""Merging rendered shards into one LeRobot dataset with vla4d's sidecars (the last step of ``vla4d build``).

The LeRobot part is LeRobot's own ``aggregate_datasets``: it re-indexes episodes, frames and tasks, appends
each source's parquet rows, and concatenates the mp4 files by stream copy (PyAV's concat demuxer, no
re-encoding), so every episode keeps the packets it was encoded with. LeRobot does not know vla4d's files
under ``meta/vla4d/``: the per-episode sidecars are copied here under their merged indices, and the run
record (``run.json``) and report (``report.json``) are rebuilt from the shards'. Everything is written into
``<output>.partial``; ``meta/vla4d/COMPLETE`` is written last, then the folder is renamed to ``<output>``.
Nothing written here depends on timing or scheduling, so the merged bytes are the same for every run of the
same plan.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from pathlib import Path
from typing import Any

from vla4d_data import schema as C
from vla4d_data.build.plan import PIPELINE_VERSION, BuildConfig, Plan, read_marker, shard_root
from vla4d_data.provenance import sha256_json
from vla4d_data.render import lerobot_io
from vla4d_data.render.report import ERROR_KINDS

logger = logging.getLogger(__name__)

COMPLETE_FILE = f"{C.VLA4D_META_DIR}/COMPLETE"  # written last into the merged dataset, before the rename
BUILD_KIND = "vla4d build"
# Config fields that do not change the output's bytes: left out of run.json, so that e.g. the number of
# workers does not show in the dataset.
_RUNTIME_FIELDS = ("work_dir", "workers", "gl_threads", "engine", "address", "overwrite", "manifest_out",
                   "check_manifest", "scope", "progress")


class IncompleteDatasetError(RuntimeError):
    """A folder is not a complete ``vla4d build`` output (interrupted, or still being written)."""


def is_complete(root: str | Path) -> bool:
    """Whether ``root`` is a finished ``vla4d build`` output (its ``COMPLETE`` marker exists)."""
    return (Path(root) / COMPLETE_FILE).is_file()


def require_complete(root: str | Path) -> dict[str, Any]:
    """The COMPLETE marker of a build output.

    Raises:
        IncompleteDatasetError: the marker is missing (e.g. a ``.partial`` folder of a killed run).
    """
    path = Path(root) / COMPLETE_FILE
    if not path.is_file():
        raise IncompleteDatasetError(f"{root} is not a complete vla4d build ({COMPLETE_FILE} is missing)")
    return json.loads(path.read_text())


def build_fingerprint(plan: Plan) -> str:

    return sha256_json({"version": PIPELINE_VERSION, "plan": plan.fingerprint})


def is_built(output: Path, plan: Plan) -> bool:
    """The output is a complete build of exactly this plan (a rerun has nothing to do)."""
    return is_complete(output) and require_complete(output).get("fingerprint") == build_fingerprint(plan)


def check_output(cfg: BuildConfig, plan: Plan) -> None:
    """Refuses to replace what is not ours, or a different build without ``overwrite``.

    Raises:
        lerobot_io.OutputExistsError: as above.
    """
    out = cfg.output
    if not out.exists() or is_built(out, plan):
        return
    if out.is_file() or (any(out.iterdir()) and not (out / C.RUN_FILE).is_file()):
        raise lerobot_io.OutputExistsError(
            f"{out} exists and was not written by vla4d; choose another --output"
        )
    if not cfg.overwrite:
        raise lerobot_io.OutputExistsError(
            f"{out} holds a different dataset (other demos, options or versions); pass --overwrite to "
            "replace it"
            " or choose another --output"
        )


def merge(cfg: BuildConfig, plan: Plan) -> None:
    """Aggregates the complete shards of ``plan`` (in plan order) into ``cfg.output``, atomically.

    Raises:
        RuntimeError: no shard holds an episode.
    """

    build = lerobot_io.partial_path(cfg.output)
    if build.exists():
        logger.warning("removing %s left by an interrupted merge", build)
        shutil.rmtree(build)
    roots = [shard_root(cfg.work, s) for s in plan.shards]
    reports = [json.loads((r / C.REPORT_FILE).read_text()) for r in roots]
    filled = [
        (s, r) for s, r, rep in zip(plan.shards, roots, reports, strict=True) if rep["episodes_out"] > 0
    ]
    if not filled:
        raise RuntimeError(
            "no episode was rendered in any shard; nothing to merge (see the shard reports under"
            f" {cfg.work / 'shards'})"
        )
    for s, r in filled:
        if read_marker(r) is None:
            raise RuntimeError(f"shard {s.id} is not complete; cannot merge")
    build.parent.mkdir(parents=True, exist_ok=True)
    aggregate(cfg.repo_id, [r for _, r in filled], build, cfg.work / "merge")
    _sort_stats(build)
    report, shards_out = _merge_sidecars_and_reports(cfg, plan, roots, reports, build)
    run_record = {
        "kind": BUILD_KIND,
        # The output by its folder name only: the dataset may be moved, and its bytes should not say where.
        "config": {k: v for k, v in cfg.to_dict().items() if k not in _RUNTIME_FIELDS}
        | {"output": cfg.output.name},
        "versions": _shard_versions(filled[0][1]),
        "features": _jsonable(lerobot_io.features(cfg.render_config(cfg.output, ()))),
        "plan_fingerprint": plan.fingerprint,
        "files": sorted({s.file for s in plan.shards}),
        "shards": shards_out,
    }
    lerobot_io.write_json(build, C.RUN_FILE, run_record)
    lerobot_io.write_json(build, C.REPORT_FILE, report)
    marker = {
        "kind": BUILD_KIND,
        "fingerprint": build_fingerprint(plan),
        "shards": len(plan.shards),
        "episodes": report["episodes_out"],
        "frames": report["frames_out"],
    }
    _write_complete(build, marker)
    if cfg.output.exists():
        logger.warning("replacing %s (--overwrite)", cfg.output)
        shutil.rmtree(cfg.output)
    build.rename(cfg.output)


def group_size(roots: list[Path], video_files_size_in_mb: float | None = None) -> int:
    """How many sources :func:`aggregate` merges into each intermediate dataset.

    LeRobot's ``aggregate_datasets`` appends each source's mp4 to the current destination file by rewriting
    that file (a stream copy of everything in it) until it reaches the file size limit L (200 MB), so merging
    n sources of s MB per video stream rewrites ~L / 2 per append: quadratic in n while files fill. In two
    levels (groups of g, then the groups) the rewriting is ~(g / 2 + L / (2 g s)) x the data instead of ~L /
    (2 s) x, smallest at g = sqrt(L / s). Measured: ``benchmarks/merge.py`` (200 shards: 3.7x less CPU).
    """
    from lerobot.datasets.utils import DEFAULT_VIDEO_FILE_SIZE_IN_MB

    limit = video_files_size_in_mb or DEFAULT_VIDEO_FILE_SIZE_IN_MB
    n = len(roots)
    streams = [p for r in roots for p in (r / "videos").iterdir() if p.is_dir()]
    video_mb = sum(f.stat().st_size for d in streams for f in d.rglob("*.mp4")) / 1024**2
    per_stream = max(video_mb / max(len(streams), 1), 1e-3)  # mean MB of one source's stream
    return max(2, min(n, round(math.sqrt(limit / per_stream))))


def aggregate(
    repo_id: str,
    roots: list[Path],
    out: Path,
    scratch: Path,
    group: int | None = None,
    video_files_size_in_mb: float | None = None,
) -> None:
    """LeRobot's ``aggregate_datasets`` of ``roots`` (in order) into ``out``, in two levels when that is
    cheaper.

    Consecutive groups of :func:`group_size` sources are aggregated into ``scratch/group-*`` first, then the
    groups into ``out`` (removed afterwards). Episodes keep their order, rows and encoded packets (stream
    copies), so the dataset holds the same episodes as a one-level merge (equal
    :func:`vla4d_data.build.manifest.episode_hashes`); where LeRobot starts a new file at its size limit
    can differ (it appends whole sources), so the files are the same only while no file fills up. The grouping
    depends only on the sources, so the bytes are the same on every run. ``group`` overrides
    :func:`group_size`; ``video_files_size_in_mb`` LeRobot's file size limit (default 200 MB).
    """
    import av
    from lerobot.datasets.aggregate import aggregate_datasets

    def agg(sources: list[Path], dst: Path) -> None:
        # libav prints an INFO line per mp4 it finalises ("moving the moov atom", ~4 per source): hundreds
        # in a full merge, burying the progress bars. Warnings and errors still print; INFO is libav's
        # default.
        av.logging.set_libav_level(av.logging.WARNING)
        try:
            aggregate_datasets(
                repo_ids=[repo_id] * len(sources),
                aggr_repo_id=repo_id,
                roots=sources,
                aggr_root=dst,
                video_files_size_in_mb=video_files_size_in_mb,
            )
        finally:
            av.logging.set_libav_level(av.logging.INFO)

    g = group or (group_size(roots, video_files_size_in_mb) if len(roots) > 2 else len(roots))
    if g >= len(roots):
        agg(roots, out)
        return
    if scratch.exists():
        shutil.rmtree(scratch)  # left by an interrupted merge
    middle = []
    for k in range(0, len(roots), g):
        group = roots[k : k + g]
        if len(group) == 1:
            middle.append(group[0])
            continue
        middle.append(scratch / f"group-{k // g:04d}")
        agg(group, middle[-1])
    agg(middle, out)
    shutil.rmtree(scratch, ignore_errors=True)


def _sort_stats(root: Path) -> None:
    """Rewrites ``meta/stats.json`` with its features in sorted order, in LeRobot's own JSON format.

    LeRobot's ``aggregate_stats`` collects the feature keys in a ``set``, so their order in the file follows
    the merging process's string-hash seed (``PYTHONHASHSEED``): two merges of the same shards were measured
    to write the same values in different orders. The values are left as they are.
    """
    from lerobot.utils.io_utils import write_json

    path = root / "meta" / "stats.json"
    stats = json.loads(path.read_text())
    write_json({k: stats[k] for k in sorted(stats)}, path)


def _write_complete(build: Path, marker: dict[str, Any]) -> None:
    lerobot_io.write_json(build, COMPLETE_FILE, marker)


def _shard_versions(root: Path) -> dict[str, Any]:
    return json.loads((root / C.RUN_FILE).read_text())["versions"]


def _jsonable(x: Any) -> Any:
    return json.loads(json.dumps(x, default=list))


def _merge_sidecars_and_reports(
    cfg: BuildConfig, plan: Plan, roots: list[Path], reports: list[dict[str, Any]], build: Path
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Copies every shard's episode sidecars under their merged indices; returns (report, shard records)."""
    totals = dict.fromkeys(
        (
            "episodes_in",
            "episodes_out",
            "frames_out",
            "source_steps_in",
            "noops_removed",
            "actions_clipped",
            "invalid_actions_rejected",
            "replays_flagged",
        ),
        0,
    )
    dropped: list[dict[str, Any]] = [dict(d, shard=None) for d in plan.unreadable]
    episodes: list[dict[str, Any]] = []
    shards_out: list[dict[str, Any]] = []
    offset = 0
    for shard, root, rep in zip(plan.shards, roots, reports, strict=True):
        n = rep["episodes_out"]
        for k in totals:
            totals[k] += rep.get(k, 0)
        for i in range(n):
            _copy_sidecar(cfg, shard.id, root, i, build, offset + i)
        for e in rep["episodes"]:
            episodes.append({**e, "index": offset + e["index"], "shard": shard.id, "shard_index": e["index"]})
        dropped.extend({**d, "shard": shard.id} for d in rep["dropped"])
        shards_out.append(
            {
                **shard.to_dict(),
                "episodes": [offset, offset + n],
                "frames": rep["frames_out"],
                "dropped": [d["demo"] for d in rep["dropped"]],
            }
        )
        offset += n

    report = {
        **totals,
        "shards": len(plan.shards),
        "files": len({s.file for s in plan.shards}) + len(plan.unreadable),
        "errors": sum(d["kind"] in ERROR_KINDS for d in dropped),
        "dropped": dropped,
        "episodes": episodes,
    }
    return report, shards_out


def _copy_sidecar(cfg: BuildConfig, shard_id: str, src: Path, i: int, dst: Path, j: int) -> None:
    record, _, _ = lerobot_io.read_sidecar(src, i)
    model = (src / record[C.EP_MODEL_FILE]).read_bytes()  # gzip with mtime 0: copied byte for byte
    record[C.EP_MODEL_FILE] = C.EPISODE_MODEL_FILE.format(index=j)
    record[C.EP_RENDER_CONFIG] = dict(record[C.EP_RENDER_CONFIG], output=cfg.output.name)  # as in run.json
    record["shard"] = shard_id
    record["shard_episode_index"] = i
    (dst / C.EPISODE_META_FILE.format(index=j)).parent.mkdir(parents=True, exist_ok=True)
    (dst / record[C.EP_MODEL_FILE]).write_bytes(model)
    (dst / C.EPISODE_META_FILE.format(index=j)).write_text(json.dumps(record, indent=1) + "\n")

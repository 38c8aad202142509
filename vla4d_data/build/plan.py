"""The plan of ``vla4d build``: its config, the shards (fixed by suite, task index and demo range, never by
scheduling), their fingerprints and completion markers, and where a build stands (``--status``).

See :mod:`vla4d_data.build.pipeline` for how shards are rendered, resumed and merged.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vla4d_data import procs, sim
from vla4d_data import schema as C
from vla4d_data.provenance import package_versions, sha256_json
from vla4d_data.render import lerobot_io
from vla4d_data.render.config import RenderConfig, RenderOptions
from vla4d_data.sources.libero_hdf5 import DemoFormatError, demo_content_hash, open_demo_file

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


def _plain(value: Any) -> Any:
    """JSON-ready: paths as strings, tuples as lists."""
    return str(value) if isinstance(value, Path) else list(value) if isinstance(value, tuple) else value


@dataclass(frozen=True, kw_only=True)
class BuildConfig(RenderOptions):
    """What ``vla4d build`` renders (its :class:`RenderOptions`, shared with ``vla4d render``), how it is
    split, and where it goes."""

    input: Path = Path("data/demos")  # folder of LIBERO files <input>/<suite>/<task>_demo.hdf5
    output: Path = Path("data/vla4d_libero")  # merged dataset root (built in <output>.partial, then renamed)
    work_dir: Path | None = None  # shard datasets and markers; default <output>.work (kept for resumes)
    suites: tuple[str, ...] = sim.SUITES  # suites to render (always processed in sim.SUITES order)
    tasks: tuple[str, ...] = ()  # task indices or names within each suite; empty = all 10
    demos_per_task: int | None = None  # the first N demos of each file (natural order); None = all
    shard_size: int = 10  # demos per shard
    workers: int = 0  # rendering processes (about 2 GB of memory and one core each); 0 = one per CPU
    # Mesa llvmpipe rasteriser threads per rendering process (LP_NUM_THREADS; None: llvmpipe's default, one
    # per CPU). 1 with one process per core: the scenes are vertex-bound (single-threaded in llvmpipe), extra
    # rasteriser threads only contend (benchmarks/results/render.md, section 2). No effect on a GPU (EGL).
    gl_threads: int | None = 1
    engine: Engine = "local"  # "local": worker processes; "ray": Ray tasks
    address: str | None = None  # Ray cluster address (e.g. "auto"); None = a local instance of `workers` CPUs
    repo_id: str = "vla4d/libero"  # LeRobot repo id recorded in the dataset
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
        super().__post_init__()  # the render options
        for name, folder in (("output", self.output), ("work_dir", self.work)):
            if lerobot_io.within(self.input, folder):
                raise ValueError(f"{name} {folder} holds the input {self.input}; choose a {name} outside it "
                                 f"(a rebuild or --overwrite would delete the demos)")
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
            raise ValueError(
                f"encoder_threads must be >= 1 (pinned for determinism), got {self.encoder_threads}"
            )

    @property
    def work(self) -> Path:
        return (
            self.work_dir if self.work_dir is not None else self.output.with_name(self.output.name + ".work")
        )

    def render_config(
        self, output: Path, demo_keys: tuple[str, ...], source: Path | None = None
    ) -> RenderConfig:
        """The single-run render config of one shard."""
        return RenderConfig(
            inputs=(source or self.input,),
            output=output,
            repo_id=self.repo_id,
            overwrite=True,
            progress=False,
            demo_keys=demo_keys,
            **dataclasses.asdict(self.options()),
        )

    def render_options(self) -> dict[str, Any]:
        """The options that change rendered bytes (part of every shard's fingerprint)."""
        options = {
            "repo_id": self.repo_id,
            "cameras": list(self.cameras),
            "height": self.height,
            "width": self.width,
            "fps": self.fps,
            "replay": self.replay,
            "drop_noops": self.drop_noops,
            "depth": self.depth,
            "reflection": self.reflection,
            "encoder_threads": self.encoder_threads,
        }
        if self.depth:  # closed GOPs since the first full build (see lerobot_io.DEPTH_X265_PARAMS)
            options["depth_x265_params"] = lerobot_io.DEPTH_X265_PARAMS
        if self.max_state_error is not None:  # only when set: fingerprints and manifests of older runs hold
            options["max_state_error"] = self.max_state_error
        return options

    _ORDER = ("input", "output", "work_dir", "suites", "tasks", "demos_per_task", "shard_size", "workers",
              "gl_threads", "engine", "address", "repo_id", "cameras", "height", "width", "fps", "replay",
              "drop_noops", "max_state_error", "depth", "reflection", "encoder_threads", "overwrite",
              "manifest_out", "check_manifest", "scope", "progress")

    def to_dict(self) -> dict[str, Any]:
        out = self._ordered_dict(self._ORDER)
        return {k: _plain(v) for k, v in out.items()}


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
    missing: list[str] = field(
        default_factory=list
    )  # selected tasks without a demo file (plan(allow_missing))
    short: dict[str, int] = field(default_factory=dict)  # files holding fewer demos than demos_per_task

    @property
    def fingerprint(self) -> str:
        return sha256_json({"shards": [s.fingerprint for s in self.shards], "unreadable": self.unreadable})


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

    if not cfg.input.is_dir():
        raise FileNotFoundError(
            f"input folder {cfg.input} does not exist (run `make demos`, or pass --input)"
        )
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
            out.unreadable.append(
                {"file": str(path), "demo": None, "kind": "unreadable_file", "reason": exc.reason}
            )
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
            spec = {
                "version": PIPELINE_VERSION,
                "file": str(path),
                "keys": keys[start:stop],
                "hashes": hashes[start:stop],
                "options": options,
                "versions": versions,
            }
            out.shards.append(
                Shard(
                    id=sid,
                    suite=t.suite,
                    task_index=t.index,
                    task=t.name,
                    language=t.language,
                    file=str(path),
                    demo_keys=tuple(keys[start:stop]),
                    source_hashes=tuple(hashes[start:stop]),
                    fingerprint=sha256_json(spec),
                    source_steps=sum(steps[start:stop]),
                )
            )
    if out.short:
        logger.warning(
            "%d demo files hold fewer than %d demos (each renders what it has): %s",
            len(out.short),
            cfg.demos_per_task,
            ", ".join(f"{Path(p).name} ({n})" for p, n in list(out.short.items())[:5]),
        )
    return out


# -- markers of finished shards ----------------------------------------------------------------------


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

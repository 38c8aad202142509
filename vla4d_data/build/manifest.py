"""Per-task manifest of a ``vla4d build`` output: counts and content hashes, written and checked.

A task's ``content_hash`` is a SHA-256 over its episodes in dataset order; each episode contributes its
parquet rows (every column but the global ``index``, ``episode_index`` and ``task_index``, as little-endian
arrays with dtype and shape) and, per video key, the raw bytes of its encoded packets in demux order. The
packets are used rather than the mp4 files because LeRobot packs many episodes (of several tasks) into
one file, and rather than decoded frames because they are cheap to read and, with the pinned encoder
threads, deterministic (concatenation is a stream copy: an episode keeps its packets whatever the shard
size). ``source_hash`` covers the selected input demos (libero_hdf5 content hashes), so a diff says whether
the inputs or the rendering changed.

The hashes are exact, so they reproduce on the same kind of machine: ``platform`` records the CPU, numpy's
SIMD paths and OpenBLAS's kernel, because the physics of demo generation (robosuite's controller: numpy,
OpenBLAS) differs in the last bits between them (measured: OpenBLAS's Sandybridge kernels instead of Haswell
give other demos, the same lengths; across machines, frame counts after cleaning were seen to differ by a few
frames too), and with it everything rendered from those demos. A diff made on another platform says so. A
manifest made in pieces on several machines (``combine``), or rendered by workers on several (a Ray cluster, a
work folder resumed on another machine), records, per entry measured on another platform than the manifest's,
that entry's own ``platform`` (a list where one task's shards ran on several). A build records what its render
workers report, not the process that started them. A manifest entry may hold ``null`` for a field not measured
with the manifest's versions and encoding (see ``scope``): a check compares its other fields and counts it in
``manifest_tasks_partial``. The manifest's ``tasks`` block is also what ``vla4d validate --manifest`` reads
(``{task string: {"episodes", "frames"}}``).
"""

from __future__ import annotations

import bisect
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_data import schema as C
from vla4d_data import sim
from vla4d_data.build.plan import BuildConfig, Plan, selected_tasks
from vla4d_data.provenance import package_versions, platform_info

MANIFEST_VERSION = 1
GLOBAL_COLUMNS = frozenset({"index", "episode_index", "task_index"})  # change when other tasks are added
COMPARED = ("episodes", "frames", "demos_in", "dropped", "content_hash", "source_hash")


class ManifestMismatch(AssertionError):
    """The regeneration differs from a manifest. ``lines`` is the readable diff."""

    def __init__(self, path: Path, lines: list[str]) -> None:
        super().__init__(
            f"{len(lines)} difference(s) against {path}:\n" + "\n".join(f"  - {x}" for x in lines)
        )
        self.lines = lines


def _update(digest: Any, name: str, payload: bytes) -> None:
    for part in (name.encode(), payload):  # length-prefixed: no two field sequences hash alike
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part)


def _column_bytes(values: Any) -> tuple[str, bytes]:
    arr = np.asarray(values)
    if arr.dtype == object:  # list-valued cells (vectors): stack them
        arr = np.stack([np.asarray(v) for v in values])
    arr = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
    return f"{arr.dtype.str}{arr.shape}", arr.tobytes()


def _video_digests(root: Path, episodes, key: str, fps: float) -> dict[int, str]:
    """Per episode: SHA-256 over its packets of video ``key`` (assigned by presentation time)."""
    import av

    out: dict[int, Any] = {}
    half = 0.5 / fps  # packet times are frame starts; episode bounds may carry float noise
    groups = episodes.groupby([f"videos/{key}/chunk_index", f"videos/{key}/file_index"], sort=True)
    for (chunk, file), eps in groups:
        eps = eps.sort_values(f"videos/{key}/from_timestamp")
        starts = eps[f"videos/{key}/from_timestamp"].to_list()
        ends = eps[f"videos/{key}/to_timestamp"].to_list()
        ids = [int(e) for e in eps["episode_index"]]
        digests = {e: hashlib.sha256() for e in ids}
        path = root / f"videos/{key}/chunk-{int(chunk):03d}/file-{int(file):03d}.mp4"
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            for packet in container.demux(stream):
                if packet.pts is None or packet.size == 0:
                    continue  # the demuxer's flush packet
                t = float(packet.pts * packet.time_base)
                i = bisect.bisect_right(starts, t + half) - 1
                if i < 0 or t + half > ends[i]:
                    raise ValueError(f"{path}: packet at {t:.4f} s lies in no episode's time range")
                digests[ids[i]].update(bytes(packet))
        out.update({e: d.hexdigest() for e, d in digests.items()})
    return out


def episode_hashes(root: Path) -> dict[int, str]:
    """Per episode index: SHA-256 over its parquet rows (but the global columns) and its videos' packets.

    It does not depend on how LeRobot split the episodes into files, so two datasets that hold the same
    episodes in the same order have the same hashes (what the manifest's content hashes are made of). The
    chunk labels ``annotate chunk`` adds (``chunk.*``) are left out: a chunked copy hashes as the render it
    was made from.
    """
    import pandas as pd
    import pyarrow.parquet as pq

    info = json.loads((root / "meta" / "info.json").read_text())
    episodes = pd.concat(
        [pq.read_table(p).to_pandas() for p in sorted((root / "meta/episodes").glob("*/*.parquet"))]
    )
    episodes = episodes.sort_values("episode_index").reset_index(drop=True)
    video_keys = sorted(k for k, f in info["features"].items() if f["dtype"] == "video")
    videos = {k: _video_digests(root, episodes, k, info["fps"]) for k in video_keys}
    ep_hash: dict[int, str] = {}
    for path in sorted((root / "data").glob("*/*.parquet")):
        df = pq.read_table(path).to_pandas()
        cols = sorted(c for c in df.columns if c not in GLOBAL_COLUMNS and c not in C.CHUNK_KEYS)
        for ep, rows in df.groupby("episode_index", sort=True):
            d = hashlib.sha256()
            for c in cols:
                meta, payload = _column_bytes(
                    rows[c].to_list() if rows[c].dtype == object else rows[c].to_numpy()
                )
                _update(d, c + ".meta", meta.encode())
                _update(d, c, payload)
            for k in video_keys:
                _update(d, "video:" + k, videos[k][int(ep)].encode())
            ep_hash[int(ep)] = d.hexdigest()
    return ep_hash


def content_hashes(root: Path, report: dict[str, Any] | None = None) -> dict[str, str]:
    """Per task string: the manifest's ``content_hash`` of the vla4d dataset at ``root``, from the dataset
    alone
    (its episodes' hashes in dataset order, as listed by its report); what ``vla4d validate --manifest``
    compares, so a downloaded dataset can be checked against a checked-in manifest without re-rendering it."""
    ep_hash = episode_hashes(root)
    if report is None:
        report = json.loads((root / C.REPORT_FILE).read_text())
    per_task: dict[str, list[str]] = {}
    for e in report["episodes"]:
        per_task.setdefault(e["task"], []).append(ep_hash[e["index"]])
    return {task: hashlib.sha256("\n".join(h).encode()).hexdigest() for task, h in per_task.items()}


def task_entries(
    root: Path, plan: Plan, markers: dict[str, dict[str, Any]] | None = None
) -> dict[str, dict[str, Any]]:
    """Per task (keyed by its LeRobot task string, in plan order): counts, content hashes and the ``platform``
    its shards were rendered on.

    ``markers`` are the shards' completion markers by shard id: each names the platform of the worker that
    rendered it (a Ray worker on another machine, a shard rendered by an earlier run elsewhere into the same
    work folder, or a worker pinned where this process, having loaded numpy before vla4d_data, is not). A
    shard without one counts as rendered here. A task whose shards ran on several platforms gets the list of
    them.
    """
    report = json.loads((root / C.REPORT_FILE).read_text())
    hashes = content_hashes(root, report)
    entries: dict[str, dict[str, Any]] = {}
    local = None  # this process's platform, read once if a shard does not name its own
    for s in plan.shards:
        e = entries.setdefault(
            s.language,
            {
                "suite": s.suite,
                "task_index": s.task_index,
                "task": s.task,
                "episodes": 0,
                "frames": 0,
                "demos_in": 0,
                "dropped": 0,
                "_src": [],
                "_on": [],
            },
        )
        e["demos_in"] += len(s.demo_keys)
        e["_src"].extend(s.source_hashes)
        on = (markers or {}).get(s.id, {}).get("platform")
        if on is None:
            local = on = local or platform_info()
        e["_on"].append(on)
    for e in report["episodes"]:
        entry = entries[e["task"]]
        entry["episodes"] += 1
        entry["frames"] += e["frames"]
    by_shard = {s.id: s.language for s in plan.shards}
    for d in report["dropped"]:
        if d.get("shard") in by_shard:
            entries[by_shard[d["shard"]]]["dropped"] += 1
    empty = hashlib.sha256(b"").hexdigest()  # a task whose demos were all dropped
    for language, e in entries.items():
        e["content_hash"] = hashes.get(language, empty)
        e["source_hash"] = hashlib.sha256("\n".join(e.pop("_src")).encode()).hexdigest()
        on = _distinct(e.pop("_on"))
        e["platform"] = on[0] if len(on) == 1 else on
    return entries


def hoist_platform(entries: dict[str, dict[str, Any]]) -> tuple[Any, dict[str, dict[str, Any]]]:
    """The manifest's ``platform`` (the one most tasks were rendered on, the first of them on a tie; this
    process's
    where no entry names one) and the entries with their own ``platform`` only where it is another."""
    named = [e["platform"] for e in entries.values() if isinstance(e.get("platform"), dict)]
    top = max(_distinct(named), key=named.count) if named else platform_info()  # as recorded, key order too
    return top, {t: e if e.get("platform", top) != top else _without_platform(e) for t, e in entries.items()}


def _config(cfg: BuildConfig) -> dict[str, Any]:
    return {"demos_per_task": cfg.demos_per_task, **cfg.render_options()}


def default_scope(cfg: BuildConfig, entries: dict[str, dict[str, Any]]) -> str:
    n = cfg.demos_per_task if cfg.demos_per_task is not None else "all"
    return f"{len(entries)} task(s) x {n} demos per task from {cfg.input}"


def write(cfg: BuildConfig, entries: dict[str, dict[str, Any]], path: Path) -> Path:
    """Writes the manifest (deterministic JSON: the same build gives the same bytes)."""

    platform, tasks = hoist_platform(entries)
    payload = {
        "version": MANIFEST_VERSION,
        "scope": cfg.scope or default_scope(cfg, entries),
        "config": _config(cfg),
        "versions": package_versions(),
        "platform": platform,
        "totals": task_totals(tasks),
        "tasks": tasks,
    }
    return write_json(payload, path)


def write_json(payload: dict[str, Any], path: Path) -> Path:
    """Deterministic JSON (the same manifest gives the same bytes), replaced atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1) + "\n")
    tmp.replace(path)
    return path


def is_full(entry: dict[str, Any]) -> bool:
    """Whether a manifest entry holds every compared field (none left ``null``)."""
    return all(entry.get(k) is not None for k in COMPARED)


PLATFORM_DEPENDENT = ("frames", "content_hash", "source_hash")  # what other demos (another CPU) change


def entry_platform(manifest: dict[str, Any], entry: dict[str, Any]) -> Any:
    """The platform an entry was measured on: its own ``platform`` (a manifest combined from builds on several
    machines) or else the manifest's."""
    return entry.get("platform", manifest.get("platform"))


def _without_platform(entry: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in entry.items() if k != "platform"}


def _distinct(items: Any) -> list[Any]:
    """The items in first-seen order, each once (by ``==``: platforms are dicts, not hashable)."""
    out: list[Any] = []
    for x in items:
        if x not in out:
            out.append(x)
    return out


def task_totals(tasks: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The manifest's ``totals``: tasks, episodes and frames (``null`` when a task's frames are)."""
    frames = [e.get("frames") for e in tasks.values()]
    return {
        "tasks": len(tasks),
        "episodes": sum(e["episodes"] for e in tasks.values()),
        "frames": None if any(f is None for f in frames) else sum(frames),
    }


def read_manifest(path: Path) -> dict[str, Any]:
    """A manifest file as a dict, for every reader (``combine``, ``vla4d build --check-manifest``,
    ``validate``).

    Raises:
        FileNotFoundError: no such file (naming it).
        ValueError: naming the file: unreadable, not JSON, not a JSON object, or a ``tasks`` that is not an
        object.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: not a readable manifest (no such file)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a readable manifest ({exc})") from None
    try:
        m = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a readable manifest (invalid JSON: {exc})") from None
    if not isinstance(m, dict):
        bad = f"a JSON {type(m).__name__}, not an object"
    elif not isinstance(m.get("tasks", {}), dict):
        bad = f"'tasks' is a {type(m['tasks']).__name__}, not an object"
    else:
        return m
    raise ValueError(f"{path}: not a manifest ({bad})")


def combine(parts: list[Path], base: Path | None = None, scope: str | None = None) -> dict[str, Any]:
    """One manifest from the manifests of builds that rendered different tasks (e.g. one task at a time into
    the same work folder, over several sessions), optionally on top of an older ``base`` manifest.

    The parts must agree on ``config`` and ``versions`` (they describe one dataset made with one setup); a
    task in several parts must have the same entry in each. They may come from several machines (builds over
    several sessions): the combined manifest's ``platform`` is the base's (else the first part's), and an
    entry measured on another platform keeps that one as its own ``platform`` (:func:`entry_platform`), so a
    check knows where each hash was made. The base's entries for tasks that no part covers are kept; when the
    base was made with other versions, their platform-dependent fields (``frames`` and the hashes) become
    ``null``, since nothing with these versions measured them (a check then compares the rest, see
    :func:`partial_entries`). Tasks
    come
    out in suite and task order.

    Raises:
        ValueError: naming the file and field, for a part or base that does not fit.
    """

    if not parts:
        raise ValueError("no manifests to combine")
    loaded = []
    for path in parts:
        m = read_manifest(path)
        missing = [k for k in ("config", "versions", "platform", "tasks") if k not in m]
        if missing:
            raise ValueError(f"{path}: not a vla4d build manifest (missing {', '.join(missing)})")
        loaded.append((Path(path), m))
    first_path, first = loaded[0]
    for path, m in loaded[1:]:
        for key in ("config", "versions"):
            if m[key] != first[key]:
                verb = "differ" if key == "versions" else "differs"
                raise ValueError(
                    f"{path}: its {key} {verb} from {first_path}'s ({m[key]} vs {first[key]}): "
                    "a combined manifest describes one dataset made with one setup"
                )
    b = read_manifest(base) if base is not None else None
    if b is not None and b.get("config") != first["config"]:
        raise ValueError(
            f"{base}: its config differs from {first_path}'s ({b.get('config')} vs "
            f"{first['config']}): its entries describe another dataset"
        )
    same_versions = b is not None and b.get("versions") == first["versions"]
    platform = b["platform"] if same_versions and "platform" in b else first["platform"]

    def placed(m: dict[str, Any], entry: dict[str, Any]) -> dict[str, Any]:
        """The entry with its own ``platform`` where it was measured on another than the combined
        manifest's."""
        where, entry = entry_platform(m, entry), _without_platform(entry)
        return entry if where == platform else {**entry, "platform": where}

    tasks: dict[str, dict[str, Any]] = {}
    origin: dict[str, Path] = {}
    for path, m in loaded:
        for task, entry in m["tasks"].items():
            entry = placed(m, entry)
            if task in tasks and tasks[task] != entry:
                raise ValueError(f"{path}: task '{task}' has another entry in {origin[task]}")
            tasks[task], origin[task] = entry, path
    kept = nulled = 0
    if b is not None:
        for task, entry in b.get("tasks", {}).items():
            if task in tasks:
                continue
            kept += 1
            if same_versions:
                entry = placed(b, entry)
            else:  # nothing of it was measured with these versions: where it was measured no longer matters
                entry = _without_platform(entry)
                if any(entry.get(k) is not None for k in PLATFORM_DEPENDENT):
                    entry, nulled = {**entry, **dict.fromkeys(PLATFORM_DEPENDENT)}, nulled + 1
            tasks[task] = entry
    order = sorted(
        tasks,
        key=lambda t: (
            sim.SUITES.index(tasks[t]["suite"]) if tasks[t]["suite"] in sim.SUITES else len(sim.SUITES),
            tasks[t]["suite"],
            tasks[t]["task_index"],
        ),
    )
    tasks = {t: tasks[t] for t in order}
    full = sum(map(is_full, tasks.values()))
    elsewhere = sum("platform" in e for e in tasks.values())
    auto = (
        f"combined (vla4d manifest combine) from {len(parts)} build manifest(s): {full} of {len(tasks)} tasks"
        " with every field, measured on the recorded platform"
        + (f" ({elsewhere} on the one in their entry)" if elsewhere else "")
    )
    if base is not None:
        auto += f"; {kept} kept from {Path(base).name}" + (
            f", {nulled} of them with frames and hashes null (made with other versions)" if nulled else ""
        )
    return {
        "version": MANIFEST_VERSION,
        "scope": scope or auto,
        "config": first["config"],
        "versions": first["versions"],
        "platform": platform,
        "totals": task_totals(tasks),
        "tasks": tasks,
    }


def outside_selection(cfg: BuildConfig, expected: dict[str, Any]) -> list[str]:
    """The manifest's tasks that this run does not select (``--suite`` / ``--task``): a subset regeneration is
    checked against the tasks it covers, not failed for the ones it was not asked to render."""

    selected = {(t.suite, t.index) for t in selected_tasks(cfg)}
    return [
        task
        for task, w in expected.get("tasks", {}).items()
        if (w.get("suite"), w.get("task_index")) not in selected
    ]


def partial_entries(cfg: BuildConfig, expected: dict[str, Any]) -> list[str]:
    """The manifest's tasks in this run's selection whose entry lacks a field (compared on the rest)."""
    skipped = set(outside_selection(cfg, expected))
    return [t for t, w in expected.get("tasks", {}).items() if t not in skipped and not is_full(w)]


def diff(cfg: BuildConfig, entries: dict[str, dict[str, Any]], expected: dict[str, Any]) -> list[str]:
    """Readable differences between a regeneration and a manifest (empty: they agree).

    Only the manifest's tasks that the run selects are compared (see :func:`outside_selection`); a selected
    task missing from the regeneration, or a regenerated one missing from the manifest, is a difference.
    """

    lines = []
    want_cfg, have_cfg = expected.get("config", {}), _config(cfg)
    for k in sorted(set(want_cfg) | set(have_cfg)):
        if want_cfg.get(k) != have_cfg.get(k):
            lines.append(f"config.{k}: manifest {want_cfg.get(k)!r}, regenerated {have_cfg.get(k)!r}")
    skipped = set(outside_selection(cfg, expected))
    want = {t: w for t, w in expected.get("tasks", {}).items() if t not in skipped}
    made_on = []  # (the manifest's platform, the regeneration's) of the entries that differ
    for task in [*want, *(t for t in entries if t not in want)]:
        w, h = want.get(task), entries.get(task)
        label = f"{(w or h)['suite']}/{(w or h)['task_index']} '{task}'"
        if h is None:
            lines.append(f"{label}: in the manifest, not in the regeneration")
            continue
        if w is None:
            lines.append(f"{label}: regenerated, not in the manifest")
            continue
        for k in COMPARED:
            if w.get(k) is None:  # not measured on the manifest's platform: see partial_entries()
                continue
            if w.get(k) != h.get(k):
                lines.append(
                    f"{label}: {k} manifest {w.get(k)!r}, regenerated {h.get(k)!r}"
                    + (" (the input demos differ)" if k == "source_hash" else "")
                )
                made_on.append((entry_platform(expected, w), h.get("platform")))
    if lines and expected.get("versions") != package_versions():
        lines.append(f"note: versions differ: manifest {expected.get('versions')}, here {package_versions()}")
    local = platform_info() if any(h is None for _, h in made_on) else None
    moved = [(there, local if h is None else h) for there, h in made_on]
    moved = [(there, h) for there, h in moved if there != h]
    elsewhere, here = _distinct(p[0] for p in moved), _distinct(p[1] for p in moved)
    if elsewhere:
        lines.append(
            f"note: the manifest was made on another platform ({'; '.join(map(str, elsewhere))}; here "
            f"{'; '.join(map(str, here))}) for the differing entries: demos generated there may differ in "
            "the last bits (and their frame counts by a few), and so does what is rendered from them "
            "(README, 'Reproducing the manifest')"
        )
    return lines


def check(cfg: BuildConfig, entries: dict[str, dict[str, Any]], expected: dict[str, Any], path: Path) -> None:
    """Raises :class:`ManifestMismatch` with the readable diff when the regeneration differs."""
    lines = diff(cfg, entries, expected)
    if lines:
        raise ManifestMismatch(path, lines)

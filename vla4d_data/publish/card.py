"""The dataset card (``README.md`` on the hub) of a vla4d dataset, written from the dataset's own provenance.

Sources, all read from the dataset folder: ``meta/info.json`` (LeRobot: fps, counts, features), and vla4d's
sidecars when present: ``meta/vla4d/run.json`` (render config, versions, inputs), ``report.json`` (cleaning
counts), ``episodes/*.json`` (source demo and its content hash per episode) and ``annotation.json`` (chunk
labels). The convention of every key comes from the comments and docstrings of ``vla4d_data/constants.py``
and ``annotate/keys.py`` (parsed, so the card follows those files when they change).

Nothing here talks to a hub; in particular ``RepoCard.validate`` is never called (it posts to the public hub
whatever ``HF_ENDPOINT`` says).
"""

from __future__ import annotations

import ast
import hashlib
import io
import json
import re
import tokenize
from pathlib import Path
from typing import Any

from vla4d_data import schema as C

ANNOTATION_FILE = (
    f"{C.VLA4D_META_DIR}/annotation.json"  # vla4d_data.schema.ANNOTATION_FILE (annotate is optional)
)
MAX_ROWS = 50  # longest table of episodes / files written into the card; the rest is counted

LEROBOT_KEYS = {  # LeRobot's bookkeeping columns (lerobot/datasets/utils.py DEFAULT_FEATURES)
    "frame_index": "index of the frame within its episode (0, 1, ...)",
    "episode_index": "index of the episode",
    "index": "global index of the frame in the dataset",
    "task_index": "index into meta/tasks.parquet (the task string = language instruction)",
}


def _read_json(root: Path, rel: str) -> dict[str, Any] | None:
    path = root / rel
    return json.loads(path.read_text()) if path.is_file() else None


def _module_comments(path: Path, namespace: dict[str, Any]) -> dict[str, str]:
    """``{value: comment}`` (and ``{NAME: comment}``) for the module-level str/int constants of a module.

    The comment is the one trailing the assignment, else the block of comment lines right above it.
    """
    source = path.read_text()
    lines = source.splitlines()
    trailing = {
        tok.start[0]: tok.string.lstrip("#").strip()
        for tok in tokenize.generate_tokens(io.StringIO(source).readline)
        if tok.type == tokenize.COMMENT and lines[tok.start[0] - 1].lstrip()[:1] != "#"
    }
    out: dict[str, str] = {}
    for node in ast.parse(source).body:
        if not (isinstance(node, ast.Assign | ast.AnnAssign)):
            continue
        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
        names = [
            t.id for t in targets if isinstance(t, ast.Name) and isinstance(namespace.get(t.id), str | int)
        ]
        if not names:
            continue
        text = trailing.get(node.end_lineno)
        if text is None:
            above, i = [], node.lineno - 2
            while i >= 0 and lines[i].lstrip().startswith("#"):
                above.insert(0, lines[i].lstrip().lstrip("#").strip())
                i -= 1
            text = " ".join(above) if above and not above[0].startswith("--") else None
        if text:
            for name in names:
                out[name] = out[str(namespace[name])] = text
    return out


def key_conventions() -> dict[str, str]:
    """Convention text per dataset key (and per constant name), parsed from the schema module's comments."""
    source = Path(C.__file__)
    conv = _module_comments(source, vars(C))
    comments = "\n".join(line[2:] for line in source.read_text().splitlines() if line.startswith("# "))
    for key, text in re.findall(
        r"^\* ``([a-z_.]+)`` (.+?)(?=^\*|^\S|\Z)", comments, flags=re.MULTILINE | re.DOTALL
    ):
        conv[key] = " ".join(text.split())
    return conv


def convention(key: str, conv: dict[str, str]) -> str:
    """Unit / convention of one feature key (per-camera keys are matched by prefix and suffix)."""
    if key in conv:
        return conv[key]
    if key in LEROBOT_KEYS:
        return LEROBOT_KEYS[key]
    for prefix in (C.OBS_IMAGES, C.OBS_DEPTH):
        if key.startswith(prefix + "."):
            return f"camera `{key[len(prefix) + 1 :]}`: " + conv.get(prefix, "").removeprefix(
                '+ ".<camera>": '
            )
    if key.startswith(C.OBS_CAMERA + ".") and key.endswith((".intrinsics", ".extrinsics")):
        cam = key[len(C.OBS_CAMERA) + 1 :].rsplit(".", 1)[0]
        which = "INTRINSICS_DIM" if key.endswith(".intrinsics") else "EXTRINSICS_DIM"
        return f"camera `{cam}`, per frame: " + conv.get(which, "")
    return ""


def _cell(value: Any) -> str:
    text = value if isinstance(value, str) else json.dumps(value, default=str)
    return text.replace("|", "\\|").replace("\n", " ")


def _table(header: tuple[str, ...], rows: list[tuple]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _features_section(info: dict[str, Any]) -> str:
    conv = key_conventions()
    rows = []
    for key, ft in info.get("features", {}).items():
        dtype = ft.get("dtype", "")
        extra = ft.get("info") or {}
        if dtype == "video":
            codec = extra.get("video.codec")
            dtype = (
                "video"
                + (f" ({codec})" if codec else "")
                + (", depth map" if extra.get("is_depth_map") else "")
            )
        names = ft.get("names")
        names = ", ".join(names) if isinstance(names, list) and len(names) <= 16 else ""
        rows.append((f"`{key}`", dtype, tuple(ft.get("shape", ())), names, convention(key, conv)))
    return "## Features\n\n" + _table(("key", "dtype", "shape", "names", "unit / convention"), rows)


def _conventions_section() -> str:
    doc = (C.__doc__ or "").split("\n\n", 1)
    body = doc[1].strip() if len(doc) > 1 else ""
    return "## Conventions\n\n" + body.replace("``", "`") + "\n" if body else ""


def _summary_section(info: dict[str, Any], repo_id: str) -> str:
    rows = [
        (k, info.get(k))
        for k in (
            "codebase_version",
            "robot_type",
            "fps",
            "total_episodes",
            "total_frames",
            "total_tasks",
            "chunks_size",
            "data_path",
            "video_path",
        )
        if k in info
    ]
    return (
        f"## Summary\n\n{_table(('field', 'value'), rows)}\n"
        "Load it with LeRobot:\n\n```python\nfrom lerobot.datasets.lerobot_dataset import LeRobotDataset\n\n"
        f'ds = LeRobotDataset("{repo_id}")\n```\n'
    )


POINTS_SNIPPET = """\
import numpy as np

item = ds[0]
cam = "{camera}"
depth = item[f"observation.depth.{{cam}}"].numpy()[0] / 1000.0  # (H, W) metres (LeRobot returns mm)
K = item[f"observation.camera.{{cam}}.intrinsics"].numpy().astype(np.float64).reshape(3, 3)
T = item[f"observation.camera.{{cam}}.extrinsics"].numpy().astype(np.float64).reshape(4, 4)
u, v = np.meshgrid(np.arange(depth.shape[1]) + {ou}, np.arange(depth.shape[0]) + {ov})
xyz = np.stack([(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth], axis=-1)
points = xyz @ T[:3, :3].T + T[:3, 3]  # (H, W, 3) world frame, metres
colors = item[f"observation.images.{{cam}}"].numpy().transpose(1, 2, 0)  # (H, W, 3) RGB in [0, 1]
"""


def _points_section(root: Path, info: dict[str, Any]) -> str:
    """A recipe with numpy alone (no vla4d) for a frame's world point cloud, when the dataset has a camera
    with
    depth and both matrices; the depth sample offset is the one its first episode's provenance records."""
    feats = info.get("features", {})
    cams = [
        c
        for c in C.camera_names(feats, C.OBS_DEPTH)
        if C.intrinsics_key(c) in feats and C.extrinsics_key(c) in feats
    ]
    if not cams:
        return ""
    ou, ov = (_read_json(root, C.EPISODE_META_FILE.format(index=0)) or {}).get(
        "depth_sample_offset", (0.5, 0.5)
    )
    code = POINTS_SNIPPET.format(camera=cams[0], ou=ou, ov=ov)
    return (
        "### A frame as a world point cloud\n\n"
        "Depth in metres, `K` and the camera-to-world pose `T` of the same frame give each pixel's world "
        "point. "
        f"A depth pixel (u, v) was sampled at (u + {ou}, v + {ov}) (the renderer's MSAA depth resolve; the "
        "pixel "
        "centre puts the table top ~1-2 mm off):\n\n"
        f"<!-- card-snippet: points -->\n```python\n{code}```\n"
    )


def _provenance_section(run: dict[str, Any] | None, report: dict[str, Any] | None) -> str:
    if run is None and report is None:
        return "## Provenance\n\nNo `meta/vla4d/run.json`: this dataset was not written by `vla4d render`.\n"
    out = "## Provenance\n\n"
    if run is not None:
        config = run.get("config") or {}
        if config:
            out += (
                f"Render config (`{C.RUN_FILE}`):\n\n"
                + _table(("field", "value"), sorted(config.items()))
                + "\n"
            )
        versions = run.get("versions") or {}
        if versions:
            out += "Versions:\n\n" + _table(("package", "version"), sorted(versions.items())) + "\n"
        files = run.get("files") or []
        if files:
            out += f"Source demo files ({len(files)}):\n\n" + "".join(f"- `{f}`\n" for f in files[:MAX_ROWS])
            out += f"- ... {len(files) - MAX_ROWS} more\n\n" if len(files) > MAX_ROWS else "\n"
    if report is not None:
        names = (
            "episodes_in",
            "episodes_out",
            "frames_out",
            "source_steps_in",
            "noops_removed",
            "actions_clipped",
            "invalid_actions_rejected",
            "replays_flagged",
            "errors",
            "wall_s",
        )
        counts = [(k, report[k]) for k in names if k in report]
        kinds: dict[str, int] = {}
        for d in report.get("dropped") or []:
            kinds[d.get("kind", "?")] = kinds.get(d.get("kind", "?"), 0) + 1
        counts += [(f"dropped: {k}", n) for k, n in sorted(kinds.items())]
        out += f"Cleaning report (`{C.REPORT_FILE}`):\n\n" + _table(("count", "value"), counts) + "\n"
    return out


def _episodes_section(root: Path) -> str:
    files = sorted((root / C.EPISODE_META_DIR).glob("episode_*.json"))
    if not files:
        return ""
    rows, digest, labelled = [], hashlib.sha256(), 0
    for f in files:
        rec = json.loads(f.read_text())
        labelled += rec.get(C.EP_ACTION_SOURCE) == "expert_actions"
        index = int(f.stem.split("_")[-1])
        h = rec.get(C.EP_SOURCE_HASH, "")
        digest.update(
            f"{index}\t{rec.get(C.EP_SOURCE_FILE, '')}\t{rec.get(C.EP_SOURCE_DEMO, '')}\t{h}\n".encode()
        )
        if len(rows) < MAX_ROWS:
            rows.append(
                (index, Path(str(rec.get(C.EP_SOURCE_FILE, ""))).name, rec.get(C.EP_SOURCE_DEMO, ""), h)
            )
    out = (
        f"## Source demos\n\n{len(files)} episode sidecars (`{C.EPISODE_META_DIR}/`); manifest digest "
        f"(sha256 over index, file, demo, content hash lines): `{digest.hexdigest()}`\n\n"
    )
    if labelled:
        out += (
            f"**Noise-injected demos:** in {labelled} of the {len(files)} episodes the `{C.ACTION}` "
            "column is the expert's own commands (the source demo's `expert_actions`, the labels), not the "
            "actions that were executed (the source's `actions`, the expert's command plus injected noise): "
            f"replaying the `{C.ACTION}` column open loop does not retrace those episodes' frames.\n\n"
        )
    out += _table(("episode", "source file", "demo", "source content hash"), rows)
    return out + (f"\n... {len(files) - MAX_ROWS} more episodes\n" if len(files) > MAX_ROWS else "")


def _annotation_section(ann: dict[str, Any] | None) -> str:
    if ann is None:
        return ""
    rows = [(k, v) for k, v in ann.items() if k != "previous_annotation"]
    return f"## Chunk labels\n\nFrom `{ANNOTATION_FILE}`:\n\n" + _table(("field", "value"), rows)


def front_matter(license: str, pretty_name: str) -> str:
    """The card's YAML header, like LeRobot's own card (configs point the dataset viewer at
    data/*/*.parquet)."""
    from huggingface_hub import DatasetCardData

    data = DatasetCardData(
        license=license,
        task_categories=["robotics"],
        tags=["LeRobot", "LIBERO", "vla4d"],
        pretty_name=pretty_name,
        configs=[{"config_name": "default", "data_files": "data/*/*.parquet"}],
    )
    return f"---\n{data.to_yaml()}\n---\n"


def build_card(root: str | Path, repo_id: str, license: str = "apache-2.0") -> str:
    """The README.md text of the dataset at ``root``, to be published as ``repo_id``.

    Raises:
        FileNotFoundError: ``root`` holds no ``meta/info.json`` (not a LeRobot dataset).
    """
    root = Path(root)
    info = _read_json(root, "meta/info.json")
    if info is None:
        raise FileNotFoundError(f"{root} is not a LeRobot dataset: meta/info.json is missing")
    run, report = _read_json(root, C.RUN_FILE), _read_json(root, C.REPORT_FILE)
    body = [
        (
            f"# {repo_id}\n\nLIBERO demonstrations re-rendered by vla4d (VLA-4D): multi-view RGB-D video "
            "with "
            "per-frame camera matrices, stored as a LeRobot "
            f"{info.get('codebase_version', '')} dataset: {info.get('total_episodes')} episodes, "
            f"{info.get('total_frames')} frames at {info.get('fps')} fps, {info.get('total_tasks')} tasks.\n"
        ),
        _summary_section(info, repo_id),
        _points_section(root, info),
        _features_section(info),
        _conventions_section(),
        _provenance_section(run, report),
        _episodes_section(root),
        _annotation_section(_read_json(root, ANNOTATION_FILE)),
    ]
    return front_matter(license, repo_id.split("/")[-1]) + "\n" + "\n".join(s for s in body if s)

"""The checks of ``vla4d validate`` that need whole episodes and the dataset's provenance: the chunk table
against the per-frame chunk labels, and the cameras against each episode's recorded model (focal length from
the model camera's fovy; a camera fixed in the world keeps one pose). No simulator: the data alone proves
these."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from vla4d_data import schema as C
from vla4d_data.render.lerobot_io import read_sidecar
from vla4d_data.schema import CHUNK_START
from vla4d_data.sim import CAMERA_ALIASES


class _Report(Protocol):  # validate's problem list
    def add(
        self, where: str, episode: int | None, key: str | None, message: str, check: str = ""
    ) -> None: ...


def stack_rows(col) -> np.ndarray:
    """A column of per-row vectors as one (rows, n) float64 array."""
    return np.stack([np.asarray(v, dtype=np.float64) for v in col])


@dataclass
class Seen:
    """What the per-frame checks saw, per episode, for the checks that need a whole episode."""

    starts: dict[int, list[int]] = field(default_factory=dict)  # chunk start frames
    lengths: dict[int, int] = field(default_factory=dict)  # frames
    K0: dict[tuple[int, str], np.ndarray] = field(default_factory=dict)  # (episode, camera) -> first K
    pose_drift: dict[tuple[int, str], float] = field(default_factory=dict)  # max |T - T_first| in the episode


def collect(df, info: dict, seen: Seen) -> None:
    for ep, g in df.groupby("episode_index", sort=True):
        g = g.sort_values("frame_index")
        ep = int(ep)
        seen.lengths[ep] = seen.lengths.get(ep, 0) + len(g)
        if CHUNK_START in g:
            first = int(g["frame_index"].iloc[0])
            starts = first + np.flatnonzero(g[CHUNK_START].to_numpy().astype(bool))
            seen.starts.setdefault(ep, []).extend(int(x) for x in starts)
        for cam in C.camera_names(info["features"]):
            if C.intrinsics_key(cam) in g:
                seen.K0.setdefault((ep, cam), stack_rows(g[C.intrinsics_key(cam)])[0].reshape(3, 3))
            if C.extrinsics_key(cam) in g:
                T = stack_rows(g[C.extrinsics_key(cam)]).astype(np.float64)
                drift = float(np.abs(T - T[0]).max()) if len(T) else 0.0
                seen.pose_drift[(ep, cam)] = max(seen.pose_drift.get((ep, cam), 0.0), drift)


def check_chunk_table(root: Path, fps: float, seen: Seen, rep: _Report) -> None:
    """The chunk-level samples (``meta/vla4d/chunks.parquet``) against the per-frame labels they summarise:
    the same starts, lengths, and dt = length / fps in the table's column and in its action's last entry."""
    path = root / C.CHUNKS_FILE
    if not path.is_file():
        if seen.starts:
            rep.add(C.CHUNKS_FILE, None, None, "the frames carry chunk labels but the chunk table is missing")
        return
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path).to_pandas()
    except Exception as err:  # noqa: BLE001 - an unreadable table is the finding
        rep.add(C.CHUNKS_FILE, None, None, f"cannot be read ({type(err).__name__}: {err})")
        return
    for ep, g in table.groupby("episode_index", sort=True):
        ep = int(ep)
        g = g.sort_values("chunk_index")
        want = sorted(seen.starts.get(ep, []))
        got = [int(x) for x in g["start"]]
        if got != want:
            rep.add(C.CHUNKS_FILE, ep, "start", f"chunk starts {got[:8]}... differ from the frames' "
                    f"{CHUNK_START} labels {want[:8]}...", "chunk table")
            continue
        lengths = np.diff([*want, seen.lengths.get(ep, 0)])
        checks = (("length", g["length"].to_numpy(), lengths),
                  ("dt", g["dt"].to_numpy(dtype=np.float64), lengths / fps),
                  ("action", np.array([a[-1] for a in g["action"]], np.float64), lengths / fps))
        for col, have, expect in checks:
            bad = np.flatnonzero(np.abs(have - expect) > 1e-4)
            if len(bad):
                i = bad[0]
                rep.add(C.CHUNKS_FILE, ep, col, f"chunk {i}: {col} {have[i]:.4f} but the frames' labels give "
                        f"{expect[i]:.4f} ({len(bad)} chunks wrong)", "chunk table")
    missing = sorted(set(seen.starts) - {int(e) for e in table["episode_index"]})
    if missing:
        rep.add(C.CHUNKS_FILE, missing[0], None, f"no chunks for {len(missing)} labelled episode(s)",
                "chunk table")


def _model_cameras(xml: str) -> dict[str, tuple[float, bool]]:
    """Camera name -> (fovy in degrees, fixed: a child of the worldbody) from an MJCF model (MuJoCo's default
    fovy, 45 degrees, where none is given)."""
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    world = root.find("worldbody")
    fixed = {c.get("name") for c in world.findall("camera")} if world is not None else set()
    return {c.get("name"): (float(c.get("fovy", 45.0)), c.get("name") in fixed) for c in root.iter("camera")}


def check_cameras_against_models(root: Path, info: dict, seen: Seen, rep: _Report) -> None:
    """What the data alone proves about the cameras, from each episode's recorded model (its provenance
    sidecar): K's focal length is 0.5 H / tan(fovy / 2) for the model camera's fovy, and a camera fixed in
    the world (agentview) keeps one pose over the episode."""
    feats = info["features"]
    for ep in sorted(seen.lengths):
        try:
            _, _, xml = read_sidecar(root, ep)
            cams = _model_cameras(xml)
        except (OSError, KeyError, ValueError) as err:  # no sidecar: not a vla4d render (or checked above)
            if (root / C.EPISODE_META_DIR).is_dir():
                rep.add(C.EPISODE_META_FILE.format(index=ep), ep, C.EP_MODEL_FILE,
                        f"recorded model unreadable ({type(err).__name__}: {err})", "model")
            continue
        for cam in C.camera_names(feats):
            name = CAMERA_ALIASES.get(cam, cam)
            if name not in cams:
                rep.add(C.EPISODE_META_FILE.format(index=ep), ep, cam,
                        f"the recorded model has no camera {name}", "model")
                continue
            fovy, fixed = cams[name]
            h = feats[C.image_key(cam)]["shape"][0]
            f = 0.5 * h / np.tan(np.radians(fovy) / 2)
            K = seen.K0.get((ep, cam))
            if K is not None and abs(float(K[0, 0]) - f) > 1e-3 * f:
                rep.add("data", ep, C.intrinsics_key(cam), f"focal length {float(K[0, 0]):.2f} px, but the "
                        f"recorded camera {name} (fovy {fovy:g} deg, {h} px high) gives {f:.2f} px",
                        "K model")
            drift = seen.pose_drift.get((ep, cam), 0.0)
            if fixed and drift > 1e-5:
                rep.add("data", ep, C.extrinsics_key(cam), f"camera {name} is fixed in the world but its "
                        f"pose changes over the episode (up to {drift:.3g})", "fixed pose")

"""``vla4d export --layout lerobot-libero``: a vla4d dataset in the layout of LeRobot's LIBERO env and of the
HuggingFaceVLA/libero dataset, so that a policy trained on it is evaluated correctly by
``lerobot-eval --env.type=libero``.

What LeRobot's LIBERO env produces (``lerobot/envs/libero.py`` and ``LiberoProcessorStep`` in
``lerobot/processor/env_processor.py``, lerobot 0.6.1) and what the export writes:

* cameras ``observation.images.image`` (agentview) and ``observation.images.image2`` (wrist), robosuite's raw
  arrays flipped in both height and width (rotated 180 degrees). vla4d's frames are the raw arrays flipped in
  height only (upright), so the export flips each frame in width (a mirror image of vla4d's);
* ``observation.state`` (8,): eef position (3), the eef quaternion as axis-angle (3, LeRobot's own conversion:
  angle 2 acos(w) of the stored x y z w quaternion, no sign change), gripper finger qpos (2);
* ``action`` (7,): unchanged (the commands are in the robot's frame, not the image's).

The 4D extras stay under vla4d's keys (``observation.depth.agentview``, ``observation.camera.agentview.*``,
... : LeRobot's statistics take any key holding "image" for a picture), exact for the stored (mirrored)
orientation: depth flipped like the RGB; extrinsics unchanged (the camera did not move); intrinsics
``K' = F K`` with ``F = [[-1, 0, W], [0, 1, 0], [0, 0, 1]]`` (``fx' = -fx``, ``cx' = W - cx``: a mirrored
image is the original's projection with the column axis reversed, ``u' = W - u`` in continuous pixel
coordinates; a negative fx rather than a mirrored camera pose, so that the pose stays a rotation),
and the depth's MSAA sample offset moves to ``(1 - 0.375, 0.875)`` within each pixel
(:data:`DEPTH_SAMPLE_OFFSET`): ``sim.backproject(depth', K', T, offset=DEPTH_SAMPLE_OFFSET)`` gives the same
world points as the source frame (tested). The chunk labels and the per-episode sidecars (provenance, the
source state and model) are copied; ``meta/vla4d/export.json`` records the source and these rules.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_data import schema as C
from vla4d_data.provenance import package_versions
from vla4d_data.render import lerobot_io
from vla4d_data.sim.camera import DEPTH_SAMPLE_OFFSET as SOURCE_SAMPLE_OFFSET

LAYOUT = "lerobot-libero"
CAMERAS = {"agentview": "image", "wrist": "image2"}  # vla4d alias -> LeRobot LIBERO name
STATE_NAMES = ("eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
               "gripper_q0", "gripper_q1")
DEPTH_SAMPLE_OFFSET = (1.0 - SOURCE_SAMPLE_OFFSET[0], SOURCE_SAMPLE_OFFSET[1])
EXPORT_FILE = f"{C.VLA4D_META_DIR}/export.json"


class ExportError(ValueError):
    """The source cannot be exported (not a vla4d dataset, a camera missing, ...); names the file and key."""


@dataclass(frozen=True)
class ExportSummary:
    output: Path
    episodes: int
    frames: int


def flip_intrinsics(K: np.ndarray, width: int) -> np.ndarray:
    """(..., 3, 3) K of an image -> K of the same image flipped in width (``fx' = -fx``, ``cx' = W - cx``)."""
    F = np.array([[-1.0, 0.0, float(width)], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    return F @ np.asarray(K, dtype=np.float64)


def lerobot_state(state9: np.ndarray) -> np.ndarray:
    """(N, 9) vla4d states (eef pos, quaternion x y z w, fingers) -> (N, 8) LeRobot LIBERO states, with
    LeRobot's own quaternion to axis-angle conversion (the very function its LIBERO env processor runs)."""
    import torch
    from lerobot.processor.env_processor import LiberoProcessorStep

    s = torch.as_tensor(np.asarray(state9, dtype=np.float32))
    axis_angle = LiberoProcessorStep()._quat2axisangle(s[:, 3:7])
    return torch.cat([s[:, 0:3], axis_angle, s[:, 7:9]], dim=-1).numpy().astype(np.float32)


def _features(info: dict[str, Any], cams: list[str]) -> dict[str, dict[str, Any]]:
    src = info["features"]
    feats: dict[str, dict[str, Any]] = {}
    for cam in cams:
        name = CAMERAS[cam]
        feats[C.image_key(name)] = {k: src[C.image_key(cam)][k] for k in ("dtype", "shape", "names")}
        if C.depth_key(cam) in src:
            feats[C.depth_key(cam)] = {
                **{k: src[C.depth_key(cam)][k] for k in ("dtype", "shape", "names")},
                "info": {"is_depth_map": True},
            }
        feats[C.intrinsics_key(cam)] = {"dtype": "float32", "shape": (C.INTRINSICS_DIM,), "names": None}
        feats[C.extrinsics_key(cam)] = {"dtype": "float32", "shape": (C.EXTRINSICS_DIM,), "names": None}
    feats[C.OBS_STATE] = {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)}
    for key in (C.OBS_JOINT_POS, C.OBS_SIM_TIME, C.ACTION, *C.CHUNK_KEYS):
        if key in src:
            feats[key] = {k: src[key][k] for k in ("dtype", "shape", "names")}
    for ft in feats.values():
        ft["shape"] = tuple(ft["shape"])
    return feats


def _frames(fr: dict[str, Any], cams: list[str], feats: dict, width: int):
    n = fr[C.TIMESTAMP].shape[0]
    state8 = lerobot_state(fr[C.OBS_STATE].numpy())
    per_cam = {}
    for cam in cams:
        rgb = fr[C.image_key(cam)]
        rgb = rgb.permute(0, 2, 3, 1).numpy()[:, :, ::-1]  # (N, H, W, 3) uint8, flipped in width
        depth = fr[C.depth_key(cam)].float().permute(0, 2, 3, 1).numpy()[:, :, ::-1] if C.depth_key(
            cam
        ) in fr else None
        K = flip_intrinsics(fr[C.intrinsics_key(cam)].numpy().reshape(n, 3, 3), width).reshape(n, 9)
        per_cam[cam] = (np.ascontiguousarray(rgb), depth, K, fr[C.extrinsics_key(cam)].numpy())
    for j in range(n):
        frame: dict[str, Any] = {C.TASK: fr[C.TASK]}
        for cam, (rgb, depth, K, T) in per_cam.items():
            frame[C.image_key(CAMERAS[cam])] = rgb[j]
            if depth is not None:
                frame[C.depth_key(cam)] = np.ascontiguousarray(depth[j], dtype=np.float32)
            frame[C.intrinsics_key(cam)] = K[j].astype(np.float32)
            frame[C.extrinsics_key(cam)] = T[j].astype(np.float32)
        frame[C.OBS_STATE] = state8[j]
        for key in (C.OBS_JOINT_POS, C.OBS_SIM_TIME, C.ACTION, *C.CHUNK_KEYS):
            if key in feats:
                v = fr[key][j].numpy()
                frame[key] = v.reshape(feats[key]["shape"]).astype(feats[key]["dtype"])
        yield frame


def export(
    source: str | Path,
    output: str | Path,
    repo_id: str = "vla4d/libero_lerobot",
    overwrite: bool = False,
    progress: bool = True,
) -> ExportSummary:
    """Writes the vla4d dataset at ``source`` in LeRobot's LIBERO layout at ``output`` (see module doc).

    Built in ``<output>.partial`` and renamed when complete, as every vla4d writer does.

    Raises:
        ExportError: ``source`` is not a vla4d dataset with the agentview and wrist views.
        lerobot_io.OutputExistsError: ``output`` holds something not to replace.
    """
    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    source, output = Path(source), Path(output)
    info_path = source / "meta" / "info.json"
    if not info_path.is_file() or not (source / C.RUN_FILE).is_file():
        raise ExportError(f"{source}: not a vla4d dataset ({info_path} or {C.RUN_FILE} missing)")
    info = json.loads(info_path.read_text())
    cams = [c for c in CAMERAS if C.image_key(c) in info["features"]]
    missing = [C.image_key(c) for c in CAMERAS if c not in cams]
    if missing:
        raise ExportError(f"{info_path}: the {LAYOUT} layout needs both views; missing {', '.join(missing)}")
    for key in (C.OBS_STATE, C.ACTION):
        if key not in info["features"]:
            raise ExportError(f"{info_path}: missing feature {key}")
    if lerobot_io.within(output, source) or lerobot_io.within(source, output):
        raise lerobot_io.OutputExistsError(f"output {output} and source {source} overlap; choose another")
    if output.exists():
        if not overwrite or not (output / EXPORT_FILE).is_file():
            raise lerobot_io.OutputExistsError(
                f"output {output} exists; choose a new --out"
                + ("" if not overwrite else f" (it is not a {LAYOUT} export: not replaced)")
            )
        shutil.rmtree(output)
    build = lerobot_io.partial_path(output)
    if build.exists():
        shutil.rmtree(build)
    build.parent.mkdir(parents=True, exist_ok=True)
    width = int(info["features"][C.image_key(cams[0])]["shape"][1])
    feats = _features(info, cams)
    src = LeRobotDataset("vla4d/source", root=source, depth_output_unit="m", return_uint8=True)
    ds = LeRobotDataset.create(
        repo_id=repo_id,
        fps=info["fps"],
        features=feats,
        root=build,
        robot_type=info.get("robot_type") or C.ROBOT_TYPE,
        use_videos=True,
        depth_encoder=DepthEncoderConfig(extra_options={"x265-params": lerobot_io.DEPTH_X265_PARAMS}),
        encoder_threads=1,
    )
    n_eps, frames = src.meta.total_episodes, 0
    for e in tqdm(range(n_eps), desc=f"export {LAYOUT}", unit="episode", disable=not progress):
        fr = lerobot_io.read_episode(src, e)
        for frame in _frames(fr, cams, feats, width):
            ds.add_frame(frame)
            frames += 1
        ds.save_episode()
        if (source / C.EPISODE_META_FILE.format(index=e)).is_file():
            record, init_state, xml = lerobot_io.read_sidecar(source, e)
            lerobot_io.write_sidecar(build, e, record, init_state, xml)
    ds.finalize()
    for rel in (C.RUN_FILE, C.REPORT_FILE, C.ANNOTATION_FILE, C.CHUNKS_FILE):
        if (source / rel).is_file():
            (build / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source / rel, build / rel)
    lerobot_io.write_json(
        build,
        EXPORT_FILE,
        {
            "layout": LAYOUT,
            "source": str(source),
            "source_fingerprint": lerobot_io.dataset_fingerprint(source),
            "cameras": {C.image_key(c): C.image_key(CAMERAS[c]) for c in cams},
            "image_transform": "flip_width (vla4d upright -> robosuite raw rotated 180 degrees)",
            "intrinsics_transform": "K' = [[-1, 0, W], [0, 1, 0], [0, 0, 1]] K",
            "extrinsics_transform": "unchanged",
            "depth_sample_offset": list(DEPTH_SAMPLE_OFFSET),
            "state": list(STATE_NAMES),
            "state_rule": "lerobot.processor.env_processor.LiberoProcessorStep._quat2axisangle",
            "versions": package_versions(),
        },
    )
    build.rename(output)
    return ExportSummary(output, n_eps, frames)

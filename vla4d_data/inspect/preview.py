"""``vla4d preview``: look at one episode of a dataset before training on it.

Writes ``episode_<N>.mp4`` (every camera's RGB beside its colour-mapped depth, one row per camera) and
``episode_<N>.png`` (a contact sheet: frames sampled over the episode, the 3D end-effector path, its per-axis
plot, and chunk boundaries when the dataset carries ``annotate chunk`` labels) and, when the dataset has
depth and camera matrices, ``episode_<N>_points.png``: every view's depth back-projected into one world frame
at a few times, coloured by its RGB, with each view's median distance to the first view's points (the "gap":
4.2 mm median,
6.6 mm at the 90th percentile over 150 random frames of libero_spatial + libero_object with the stored
matrices, ``benchmarks/view_gap.py``; up to ~3 cm on frames where the wrist camera sees mostly what the
agentview cannot, such as the inside of the basket it is over; centimetres on every frame when a camera's pose
is off across the surfaces it sees).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vla4d_data import schema as C
from vla4d_data.render.lerobot_io import read_episode
from vla4d_data.schema import CHUNK_START as CHUNK_START_KEY
from vla4d_data.sim import backproject


@dataclass(frozen=True)
class PreviewConfig:
    """What ``vla4d preview`` draws."""

    dataset: Path  # root of a local LeRobot dataset
    episode: int  # episode index
    out: Path  # output folder
    fps: int | None = None  # video frame rate; default: the dataset's
    sheet_frames: int = 6  # frames sampled for the contact sheet
    point_frames: int = 3  # frames of the point-cloud figure

    def __post_init__(self) -> None:
        if self.episode < 0:
            raise ValueError(f"episode must be >= 0, got {self.episode}")
        if self.sheet_frames < 1:
            raise ValueError(f"sheet_frames must be >= 1, got {self.sheet_frames}")


def _depth_colour(depth_m: np.ndarray, lo: float, hi: float) -> np.ndarray:
    import cv2

    norm = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.applyColorMap(((1 - norm) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]


def camera_matrices(item: dict, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """A LeRobot frame's intrinsics K (3, 3) and camera-to-world pose (4, 4) of ``camera``, as float64."""
    K = item[C.intrinsics_key(camera)].numpy().astype(np.float64).reshape(3, 3)
    return K, item[C.extrinsics_key(camera)].numpy().astype(np.float64).reshape(4, 4)


def load_episode(root: Path, episode: int) -> dict:
    """Decodes one episode through LeRobot: per-camera RGB (T,H,W,3) uint8, depth (T,H,W) metres, arrays."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not (root / "meta" / "info.json").exists():
        raise FileNotFoundError(f"{root}: not a LeRobot dataset (meta/info.json is missing)")
    meta = LeRobotDatasetMetadata(repo_id=f"local/{root.name}", root=root)
    if episode not in set(meta.episodes["episode_index"]):
        raise ValueError(f"{root}: no episode {episode} (the dataset has {meta.total_episodes} episodes)")
    ds = LeRobotDataset(repo_id=f"local/{root.name}", root=root, depth_output_unit="m", return_uint8=True)
    fr = read_episode(ds, episode)  # each video decoded in one pass (the values ds[i] gives, tested)
    cams = C.camera_names(ds.meta.video_keys)
    out: dict = {
        "rgb": {},
        "depth": {c: [] for c in cams},
        "K": {c: [] for c in cams},
        "T": {c: [] for c in cams},
        "task": fr[C.TASK],
        "fps": ds.meta.fps,
    }
    for c in cams:
        out["rgb"][c] = list(fr[C.image_key(c)].permute(0, 2, 3, 1).numpy())  # (H, W, 3) uint8 per frame
        if C.depth_key(c) in fr:
            out["depth"][c] = list(fr[C.depth_key(c)].numpy()[:, 0])
        if C.intrinsics_key(c) in fr and C.extrinsics_key(c) in fr:
            out["K"][c] = list(fr[C.intrinsics_key(c)].numpy().astype(np.float64).reshape(-1, 3, 3))
            out["T"][c] = list(fr[C.extrinsics_key(c)].numpy().astype(np.float64).reshape(-1, 4, 4))
    out["state"] = fr[C.OBS_STATE].numpy()  # (T, 9)
    out["action"] = fr[C.ACTION].numpy()  # (T, 7)
    out["chunk_start"] = [bool(x) for x in fr[CHUNK_START_KEY]] if CHUNK_START_KEY in fr else []
    return out


def _depth_ranges(ep: dict) -> dict[str, tuple[float, float]]:
    """Per-camera colour range (1st-99th percentile over the episode): wrist and agentview differ 10x."""
    return {c: tuple(np.percentile(np.stack(d), [1, 99])) for c, d in ep["depth"].items() if d}


def _frame(ep: dict, t: int, ranges: dict[str, tuple[float, float]]) -> np.ndarray:
    rows = []
    for cam, frames in ep["rgb"].items():
        row = [frames[t]]
        if ep["depth"][cam]:
            row.append(_depth_colour(ep["depth"][cam][t], *ranges[cam]))
        rows.append(np.concatenate(row, axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    return np.concatenate(rows, axis=0)


def write_mp4(frames, path: Path, fps: float) -> Path:
    """Encodes RGB frames (an iterable of (H, W, 3) uint8) as H.264 MP4; odd sizes are padded to even."""
    import av

    with av.open(str(path), mode="w") as container:
        stream = None
        for img in frames:
            if stream is None:
                h, w = img.shape[0] + img.shape[0] % 2, img.shape[1] + img.shape[1] % 2  # yuv420p: even sizes
                stream = container.add_stream("libx264", rate=round(fps))
                stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                stream.options = {"crf": "18"}
            img = np.pad(img, ((0, h - img.shape[0]), (0, w - img.shape[1]), (0, 0)))
            for packet in stream.encode(
                av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            ):
                container.mux(packet)
        if stream is None:
            raise ValueError(f"{path}: no frames to write")
        for packet in stream.encode():
            container.mux(packet)
    return path


def write_video(ep: dict, path: Path, fps: int) -> Path:
    ranges = _depth_ranges(ep)
    return write_mp4((_frame(ep, t, ranges) for t in range(len(ep["state"]))), path, fps)


def write_sheet(ep: dict, path: Path, k: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = ep["state"][:, :3]
    n = len(pos)
    fps = ep["fps"]
    t = np.arange(n) / fps
    starts = np.flatnonzero(ep["chunk_start"]) if ep["chunk_start"] else np.array([], dtype=int)
    ranges = _depth_ranges(ep)
    picks = np.linspace(0, n - 1, min(k, n)).round().astype(int)
    fig = plt.figure(figsize=(3 * len(picks), 9), constrained_layout=True)
    grid = fig.add_gridspec(3, len(picks))
    for j, ti in enumerate(picks):
        ax = fig.add_subplot(grid[0, j])
        ax.imshow(_frame(ep, ti, ranges))
        ax.set_title(f"t = {ti / fps:.2f} s (frame {ti})", fontsize=9)
        ax.axis("off")
    ax3 = fig.add_subplot(grid[1:, : max(1, len(picks) // 2)], projection="3d")
    chunk_id = np.cumsum(np.isin(np.arange(n), starts)) if len(starts) else np.zeros(n)
    ax3.scatter(
        pos[:, 0],
        pos[:, 1],
        pos[:, 2],
        c=chunk_id if len(starts) else t,
        cmap="tab20" if len(starts) else "viridis",
        s=8,
    )
    ax3.plot(pos[:, 0], pos[:, 1], pos[:, 2], color="0.6", lw=0.8)
    ax3.set_xlabel("x (m)"), ax3.set_ylabel("y (m)"), ax3.set_zlabel("z (m)")
    ax3.set_title("end-effector path" + (" (colour = chunk)" if len(starts) else " (colour = time)"))
    ax = fig.add_subplot(grid[1, max(1, len(picks) // 2) :])
    for i, name in enumerate("xyz"):
        ax.plot(t, (pos[:, i] - pos[0, i]) * 100, label=f"eef {name}")
    for s in starts:
        ax.axvline(s / fps, color="k", lw=0.5, alpha=0.4)
    (
        ax.set_ylabel("displacement from start (cm)"),
        ax.legend(fontsize=8),
        ax.set_title(f"{len(starts)} chunks" if len(starts) else ""),
    )
    ax = fig.add_subplot(grid[2, max(1, len(picks) // 2) :])
    for i, name in enumerate(C.ACTION_NAMES):
        ax.plot(t, ep["action"][:, i], label=name, lw=1)
    for s in starts:
        ax.axvline(s / fps, color="k", lw=0.5, alpha=0.4)
    ax.set_xlabel("time (s)"), ax.set_ylabel("action"), ax.legend(fontsize=7, ncol=4)
    fig.suptitle(str(ep["task"]))
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def point_cameras(ep: dict) -> list[str]:
    """The cameras with depth and matrices on every frame (the ones a point cloud can be made of)."""
    n = len(ep["state"])
    return [c for c in ep["rgb"] if len(ep["depth"][c]) == len(ep["K"][c]) == len(ep["T"][c]) == n]


def frame_points(ep: dict, t: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per camera, frame ``t``'s back-projected depth pixels as world points (H, W, 3) in metres and their RGB
    colours (H, W, 3) uint8."""

    return {
        c: (backproject(ep["depth"][c][t], ep["K"][c][t], ep["T"][c][t]), ep["rgb"][c][t])
        for c in point_cameras(ep)
    }


def view_agreement(points: dict[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, float]:
    """For every view but the first, the median distance (m) from its points (any shape (..., 3); the colours
    are not used) to the nearest point of the first view: about the pixel spacing (a few mm at 128 px) when
    both views' matrices are right, far more when one is off across the surfaces it sees (a pose error that
    slides a view along the table top hides in it). Parts that only one view sees (occluded table, the inside
    of a basket) raise it on the frames where they fill the view (module docstring)."""
    from scipy.spatial import cKDTree

    cams = list(points)
    if len(cams) < 2:
        return {}
    tree = cKDTree(points[cams[0]][0].reshape(-1, 3))
    return {c: float(np.median(tree.query(points[c][0].reshape(-1, 3))[0])) for c in cams[1:]}


def write_points(ep: dict, path: Path, k: int) -> Path | None:
    """The point-cloud figure (module docstring); None when the dataset has no depth with camera matrices."""
    cams = point_cameras(ep)
    if not cams:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = ep["state"][:, :3]
    n, fps = len(pos), ep["fps"]
    picks = np.linspace(0, n - 1, min(k, n)).round().astype(int)
    lo = np.array([*(pos[:, :2].min(0) - 0.35), pos[:, 2].min() - 0.15])  # the workspace around the eef path
    hi = np.array([*(pos[:, :2].max(0) + 0.35), pos[:, 2].max() + 0.2])
    markers = dict(zip(cams, "o^sv", strict=False))
    fig = plt.figure(figsize=(5 * len(picks), 5.4), constrained_layout=True)
    for j, t in enumerate(picks):
        pts = frame_points(ep, int(t))
        agree = view_agreement(pts)
        ax = fig.add_subplot(1, len(picks), j + 1, projection="3d", computed_zorder=False)
        for c, (grid, colours) in pts.items():  # every 2nd pixel along each axis is plenty for the eye
            p, rgb = grid[::2, ::2].reshape(-1, 3), colours[::2, ::2].reshape(-1, 3)
            keep = np.all((p >= lo) & (p <= hi), axis=1)
            ax.scatter(
                *p[keep].T, c=rgb[keep] / 255.0, s=1.5, marker=markers.get(c, "o"), depthshade=False, label=c
            )
        ax.plot(*pos.T, color="red", lw=0.8, alpha=0.6)
        ax.scatter(
            *pos[t],
            color="red",
            s=120,
            marker="*",
            edgecolors="k",
            linewidths=0.5,
            label="end effector (path)",
        )
        ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(hi - lo)
        ax.view_init(elev=30, azim=-150)
        (
            ax.set_xlabel("x (m)", fontsize=8),
            ax.set_ylabel("y (m)", fontsize=8),
            ax.set_zlabel("z (m)", fontsize=8),
        )
        gap = ", ".join(f"{c} to {cams[0]}: {d * 1000:.1f} mm" for c, d in agree.items())
        ax.set_title(f"t = {t / fps:.2f} s (frame {t})" + (f"\nmedian gap {gap}" if gap else ""), fontsize=9)
        if j == 0:
            for handle in ax.legend(fontsize=7, loc="upper left").legend_handles:
                handle.set_sizes([30])
    fig.suptitle(f"{ep['task']}: {' + '.join(cams)} depth in the world frame")
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def run(cfg: PreviewConfig) -> dict[str, Path]:
    """Writes the episode's MP4, contact-sheet PNG and (with depth) point-cloud PNG; returns their paths."""
    ep = load_episode(cfg.dataset, cfg.episode)
    cfg.out.mkdir(parents=True, exist_ok=True)
    paths = {
        "video": write_video(ep, cfg.out / f"episode_{cfg.episode}.mp4", cfg.fps or ep["fps"]),
        "sheet": write_sheet(ep, cfg.out / f"episode_{cfg.episode}.png", cfg.sheet_frames),
    }
    points = write_points(ep, cfg.out / f"episode_{cfg.episode}_points.png", cfg.point_frames)
    if points is not None:
        paths["points"] = points
    return paths

"""Wall time of `annotate chunk` on a dataset the size of the full one (40 tasks x 50 episodes).

Rendering the full dataset takes CPU-hours, so this builds its stand-in: a real LeRobot v3.0 dataset with the
vla4d schema's tabular features (action, state, joints, sim time, both cameras' matrices) and, per task, 50
episodes whose actions are the task's real scripted-expert demos (cycled), so episode lengths and chunking
work are the real ones. Videos are the one thing left out: `annotate chunk` copies them byte for byte
(never re-encodes), so their cost is measured separately as a copy of as many bytes as the full dataset's
videos would hold (bytes per frame of a rendered reference dataset x frames).

    .venv/bin/python benchmarks/annotate_dataset.py --demos data/demos_exec --reference
    data/vla4d_libero_quick

Prints the table; writes benchmarks/results/annotate_dataset.{json,md}.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from annotate.run import ChunkRunConfig, run_chunk
from vla4d_data import schema as C
from vla4d_data.render import lerobot_io
from vla4d_data.render.actions import noop_mask
from vla4d_data.render.config import RenderConfig
from vla4d_data.sources.libero_hdf5 import open_demo_file


def tabular_features() -> dict:
    cfg = RenderConfig(inputs=(Path("."),), output=Path("unused"))
    return {k: v for k, v in lerobot_io.features(cfg).items() if v["dtype"] != "video"}


def task_demos(demos: Path) -> list[tuple[str, list[np.ndarray]]]:
    """(instruction, kept actions of each demo) per task file under ``demos`` (no-ops removed, as
    rendered)."""
    out = []
    for f in sorted(demos.rglob("*_demo.hdf5")):
        with open_demo_file(f) as df:
            acts = [np.asarray(d.actions)[~noop_mask(d.actions)] for d in (df[k] for k in df.demo_keys)]
            out.append((df.language_instruction, acts))
    return out


def build(root: Path, tasks: list[tuple[str, list[np.ndarray]]], per_task: int) -> tuple[int, int]:
    """Writes the stand-in dataset at ``root`` (reused when it is already complete)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    want = len(tasks) * per_task
    info = root / "meta" / "info.json"
    if info.exists():
        meta = json.loads(info.read_text())
        if meta["total_episodes"] == want:
            return meta["total_episodes"], meta["total_frames"]
        shutil.rmtree(root)
    feats = tabular_features()
    ds = LeRobotDataset.create(
        repo_id="bench/annotate_full",
        fps=20,
        features=feats,
        root=root,
        robot_type=C.ROBOT_TYPE,
        use_videos=False,
    )
    # the cameras' matrix columns only give the parquet files their real width: identity values
    matrices = {
        k: np.eye(3 if k.endswith(".intrinsics") else 4, dtype=np.float32).reshape(-1)
        for k in feats
        if k.endswith((".intrinsics", ".extrinsics"))
    }
    with tqdm(total=want, desc="build stand-in", unit="ep") as bar:
        for text, demos in tasks:
            for e in range(per_task):
                acts = demos[e % len(demos)].astype(np.float32)
                for t, a in enumerate(acts):
                    frame = {
                        C.TASK: text,
                        C.ACTION: a,
                        C.OBS_STATE: np.zeros(C.STATE_DIM, np.float32),
                        C.OBS_JOINT_POS: np.zeros(7, np.float32),
                        C.OBS_SIM_TIME: np.array([t / 20.0]),
                        **matrices,
                    }
                    ds.add_frame(frame)
                ds.save_episode()
                bar.update(1)
    ds.finalize()
    meta = json.loads(info.read_text())
    return meta["total_episodes"], meta["total_frames"]


def time_copy(nbytes: int, work: Path, repeats: int) -> list[float]:
    src, dst = work / "videos_standin.bin", work / "videos_copy.bin"
    if not src.exists() or src.stat().st_size != nbytes:
        with open(src, "wb") as f:
            chunk = os.urandom(1 << 20)
            f.writelines(chunk for _ in range(nbytes >> 20))
            f.write(chunk[: nbytes & ((1 << 20) - 1)])
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        shutil.copyfile(src, dst)
        times.append(time.perf_counter() - t0)
        dst.unlink()
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=Path, default=Path("data/demos_exec"))
    ap.add_argument(
        "--reference",
        type=Path,
        default=Path("data/vla4d_libero_quick"),
        help="a rendered vla4d dataset: its video bytes per frame scale the copy measurement",
    )
    ap.add_argument("--per-task", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", type=Path, default=Path("/tmp/vla4d_annotate_bench"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/annotate_dataset.json"))
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    tasks = task_demos(args.demos)
    if not tasks:
        raise SystemExit(f"no *_demo.hdf5 under {args.demos}: run `vla4d demos generate` first")
    root = args.work / "standin"
    episodes, frames = build(root, tasks, args.per_task)
    chunk_s, chunks = [], None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        summary = run_chunk(
            ChunkRunConfig(dataset=root, out=args.work / "chunked", overwrite=True, progress=False)
        )
        chunk_s.append(time.perf_counter() - t0)
        chunks = summary.chunks
    ref_info = json.loads((args.reference / "meta" / "info.json").read_text())
    ref_bytes = sum(p.stat().st_size for p in (args.reference / "videos").rglob("*") if p.is_file())
    per_frame = ref_bytes / ref_info["total_frames"]
    video_bytes = int(per_frame * frames)
    copy_s = time_copy(video_bytes, args.work, args.repeats)
    result = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "tasks": len(tasks),
        "episodes": episodes,
        "frames": frames,
        "chunks": chunks,
        "annotate_chunk_s": [round(x, 3) for x in chunk_s],
        "annotate_chunk_median_s": round(statistics.median(chunk_s), 3),
        "reference": str(args.reference),
        "video_bytes_per_frame": round(per_frame, 1),
        "video_bytes": video_bytes,
        "video_copy_s": [round(x, 3) for x in copy_s],
        "video_copy_median_s": round(statistics.median(copy_s), 3),
    }
    result["total_median_s"] = round(result["annotate_chunk_median_s"] + result["video_copy_median_s"], 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    md = (
        f"# `annotate chunk` at full-dataset size\n\n`{result['command']}`\n\n"
        f"| tasks | episodes | frames | chunks | annotate chunk (tables), median of {args.repeats} | "
        f"video copy ({video_bytes / 1e9:.2f} GB) | total |\n|---|---|---|---|---|---|---|\n"
        f"| {len(tasks)} | {episodes} | {frames} | {chunks} | {result['annotate_chunk_median_s']} s | "
        f"{result['video_copy_median_s']} s | {result['total_median_s']} s |\n"
    )
    args.out.with_suffix(".md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

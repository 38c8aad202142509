"""Reading a vla4d dataset back for training: frame by frame (``LeRobotDataset[i]``) vs a whole episode at
once
(``vla4d_data.render.lerobot_io.read_episode``), and the model's feature-cache rate that follows.

Each ``LeRobotDataset[i]`` seeks each of the frame's four videos (two RGB, two depth) back to a keyframe and
decodes forward to its frame; ``read_episode`` decodes each video once over the episode, with the same values
(checked here on every frame read, and in ``tests/test_model.py``). The two run on the same episodes,
alternated in ``--rounds`` rounds so that both see the same machine load; the medians and their ratio are
printed from the one run. The ``cache_*`` columns add the model's per-view preprocessing
(``vla4d_model.features.view_inputs``):
``cache_by_episode`` is ``vla4d_model.data.EpisodeFeatures``, what a ``vla4d-model train`` cache build runs
per process; ``cache_frame_by_frame`` the same from ``LeRobotDataset[i]`` reads (how the cache was built
before).

    .venv/bin/python benchmarks/decode.py data/vla4d_libero_spatial_task0_chunked --episodes 0 1 2 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, help="a vla4d LeRobot dataset (chunked, for the cache column)")
    ap.add_argument("--episodes", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None, help="write the result here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from vla4d_data import schema as C
    from vla4d_data.render.lerobot_io import read_episode
    from vla4d_model.config import ModelConfig
    from vla4d_model.data import EpisodeFeatures
    from vla4d_model.features import view_inputs

    ds = LeRobotDataset("vla4d/bench", root=args.dataset, depth_output_unit="m", return_uint8=True)
    ranges = [
        (int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"]))
        for e in args.episodes
    ]
    frames = sum(hi - lo for lo, hi in ranges)
    cfg = ModelConfig()
    feats = EpisodeFeatures(args.dataset, cfg, list(args.episodes))

    def preprocess(item: dict) -> None:
        for cam in cfg.cameras:
            view_inputs(
                item[C.image_key(cam)].permute(1, 2, 0).numpy(),
                item[C.depth_key(cam)][0].numpy(),
                item[C.intrinsics_key(cam)].numpy(),
                item[C.extrinsics_key(cam)].numpy(),
                cfg.image_size,
                cfg.grid,
            )

    times: dict[str, list[float]] = {
        "frame_by_frame": [],
        "read_episode": [],
        "cache_frame_by_frame": [],
        "cache_by_episode": [],
    }
    for r in range(args.rounds):
        t = time.perf_counter()
        items = [[ds[i] for i in range(lo, hi)] for lo, hi in ranges]
        times["frame_by_frame"].append(time.perf_counter() - t)
        t = time.perf_counter()
        whole = [read_episode(ds, e) for e in args.episodes]
        times["read_episode"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for lo, hi in ranges:
            for i in range(lo, hi):
                preprocess(ds[i])
        times["cache_frame_by_frame"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for i in range(len(args.episodes)):
            feats[i]
        times["cache_by_episode"].append(time.perf_counter() - t)
        if r == 0:  # the same values, frame for frame
            for per_frame, ep in zip(items, whole, strict=True):
                for j, item in enumerate(per_frame):
                    assert all(torch.equal(ep[k][j], v) for k, v in item.items() if k != C.TASK), j
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.2f} s" for k, v in times.items()), flush=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    result = {
        "dataset": str(args.dataset),
        "episodes": args.episodes,
        "frames": frames,
        "rounds": args.rounds,
        "cpus": os.cpu_count(),
        "median_s": {k: round(v, 3) for k, v in med.items()},
        "frames_per_s": {k: round(frames / v, 1) for k, v in med.items()},
        "read_episode_speedup": round(med["frame_by_frame"] / med["read_episode"], 2),
        "cache_speedup": round(med["cache_frame_by_frame"] / med["cache_by_episode"], 2),
    }
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()

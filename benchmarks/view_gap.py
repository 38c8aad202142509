"""How well a dataset's views agree in 3D: per sampled frame, the median distance from the wrist camera's
back-projected depth pixels to the nearest agentview point (``vla4d_data.inspect.preview.view_agreement``,
the "gap" that ``vla4d preview`` prints on its point-cloud figure), from the stored dataset alone.

With right camera matrices the gap is about the agentview's point spacing (a few mm at 128 px); frames where
the wrist camera sees mostly what the agentview cannot (the inside of a basket it hovers over) raise it; a
camera pose off across the surfaces it sees raises it on every frame. Prints the quantiles over ``--frames``
random frames (seeded) and the worst frames (episode, frame, task) to look at.

    .venv/bin/python benchmarks/view_gap.py data/vla4d_libero_20tasks --frames 150 \\
        --json benchmarks/results/view_gap.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, help="a vla4d LeRobot dataset with agentview and wrist depth")
    ap.add_argument("--frames", type=int, default=150, help="random frames to sample")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reference", default="agentview", help="the view the others are measured against")
    ap.add_argument("--json", type=Path, default=None, help="write the result here")
    args = ap.parse_args()
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    from vla4d_data import schema as C
    from vla4d_data.inspect.preview import camera_matrices, view_agreement
    from vla4d_data.sim import backproject

    ds = LeRobotDataset(f"local/{args.dataset.name}", root=args.dataset, depth_output_unit="m")
    cams = C.camera_names(ds.meta.video_keys, C.OBS_DEPTH)
    if args.reference not in cams or len(cams) < 2:
        raise SystemExit(f"{args.dataset}: needs depth of {args.reference!r} and another view (has {cams})")
    cams = [args.reference] + [c for c in cams if c != args.reference]
    idx = np.sort(np.random.default_rng(args.seed).choice(len(ds), min(args.frames, len(ds)), replace=False))
    rows = []
    for i in tqdm(idx, desc="frames"):
        item = ds[int(i)]
        pts = {
            c: (backproject(item[C.depth_key(c)].numpy()[0], *camera_matrices(item, c)), None) for c in cams
        }
        rows.append(
            {
                "index": int(i),
                "episode": int(item["episode_index"]),
                "frame": int(item["frame_index"]),
                "task": item["task"],
                "gap_mm": {c: d * 1000 for c, d in view_agreement(pts).items()},
            }
        )
    out = {
        "dataset": str(args.dataset),
        "frames": len(rows),
        "seed": args.seed,
        "reference": args.reference,
        "quantiles_mm": {},
        "worst": {},
    }
    for c in cams[1:]:
        gaps = np.array([r["gap_mm"][c] for r in rows])
        out["quantiles_mm"][c] = {
            f"p{q}": round(float(np.percentile(gaps, q)), 2) for q in (0, 10, 50, 90, 99, 100)
        }
        out["worst"][c] = [
            {k: r[k] for k in ("episode", "frame", "task")} | {"gap_mm": round(r["gap_mm"][c], 1)}
            for r in sorted(rows, key=lambda r: -r["gap_mm"][c])[:3]
        ]
        print(
            f"{c} to {args.reference}, median gap per frame over {len(rows)} frames (mm):",
            ", ".join(f"{k} {v}" for k, v in out["quantiles_mm"][c].items()),
        )
        for w in out["worst"][c]:
            print(f"  worst: episode {w['episode']} frame {w['frame']} ({w['task']}): {w['gap_mm']} mm")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()

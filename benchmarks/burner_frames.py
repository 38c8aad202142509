"""Does a rendered dataset show the stove's burner when, and only when, the stove is on? Read from its frames.

For every episode of a LeRobot dataset written by ``vla4d build``, counts the burner's pixels (the flame
site's dull magenta-red as rendered at 128 px: R > 80, R - G > 35, B > G + 3) in each frame of one camera;
the flame counts as shown from ``--min-px`` such pixels (a few stray pixels of other objects pass the colour
rule). Per episode: the count at the first and the last frame and the first frame where the flame shows. A
PNG shows the counts over time and the first and last frame of one episode. For libero_goal task 7 ("turn on
the stove") the flame must be absent at frame 0 and shown once the knob is turned, in every episode (the arm,
still at the knob, can hide it from agentview in the last frames).

    .venv/bin/python benchmarks/burner_frames.py data/vla4d_stove_libero_goal \
        --json benchmarks/results/burner_frames_goal7.json --png benchmarks/results/burner_frames_goal7.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from vla4d_data.inspect.preview import load_episode


def burner_pixels(rgb: np.ndarray) -> np.ndarray:
    """(T, H, W, 3) uint8 -> (T,) count of flame-red pixels per frame."""
    r, g, b = (rgb[..., i].astype(np.int16) for i in range(3))
    return ((r > 80) & (r - g > 35) & (b > g + 3)).sum(axis=(1, 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--camera", default="agentview")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--png", type=Path)
    ap.add_argument("--min-px", type=int, default=10, help="pixels from which the flame counts as shown")
    ap.add_argument("--show", type=int, default=0, help="episode whose first and last frame the PNG shows")
    args = ap.parse_args()

    info = json.loads((args.dataset / "meta" / "info.json").read_text())
    rows, curves, shown = [], [], None
    for e in tqdm(range(info["total_episodes"]), desc="episodes", unit="ep"):
        ep = load_episode(args.dataset, e)
        rgb = np.stack(ep["rgb"][args.camera])
        n = burner_pixels(rgb)
        on = np.flatnonzero(n >= args.min_px)
        rows.append(
            {
                "episode": e,
                "task": ep["task"],
                "frames": len(n),
                "burner_px_first": int(n[0]),
                "burner_px_last": int(n[-1]),
                "first_frame_shown": int(on[0]) if len(on) else None,
                "shown_after_first_appearance": float((n[on[0]:] >= args.min_px).mean()) if len(on) else None,
            }
        )
        curves.append(n)
        if e == args.show:
            shown = (rgb[0], rgb[-1], ep["task"])
    k = args.min_px
    off_then_on = sum(r["burner_px_first"] < k and r["first_frame_shown"] is not None for r in rows)
    summary = {
        "command": "benchmarks/burner_frames.py " + str(args.dataset),
        "camera": args.camera,
        "episodes": len(rows),
        "absent_at_start_then_shown": off_then_on,
        "shown_in_last_frame": sum(r["burner_px_last"] >= k for r in rows),
        "min_px": k,
        "present_at_start": sum(r["burner_px_first"] >= k for r in rows),
        "never_shown": sum(r["first_frame_shown"] is None for r in rows),
        "per_task": {
            t: {
                "episodes": len(g),
                "shown_at_frame_0": sum(r["burner_px_first"] >= k for r in g),
                "shown_in_last_frame": sum(r["burner_px_last"] >= k for r in g),
                "never_shown": sum(r["first_frame_shown"] is None for r in g),
                "median_first_frame_shown": float(
                    np.median([f for r in g if (f := r["first_frame_shown"]) is not None] or [-1])
                ),
            }
            for t in sorted({r["task"] for r in rows})
            for g in [[r for r in rows if r["task"] == t]]
        },
        "episodes_detail": rows,
    }
    print(
        f"{args.dataset}: {off_then_on}/{len(rows)} episodes without the flame at frame 0 and with it later, "
        f"{summary['shown_in_last_frame']} in the last frame; "
        f"{summary['present_at_start']} with it at frame 0, {summary['never_shown']} never show it"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1) + "\n")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 3, figsize=(13, 3.8), gridspec_kw={"width_ratios": [2, 1, 1]})
        for n in curves:
            ax[0].plot(np.arange(len(n)), n, lw=0.8, alpha=0.6)
        ax[0].set_xlabel("frame")
        ax[0].axhline(k, color="k", lw=0.8, ls="--")
        ax[0].set_ylabel(f"burner pixels ({args.camera})")
        ax[0].set_title(f"{len(rows)} episodes: {off_then_on} off at frame 0, then shown")
        if shown is not None:
            first, last, task = shown
            for a, img, t in ((ax[1], first, "first frame"), (ax[2], last, "last frame")):
                a.imshow(img)
                a.set_title(f"episode {args.show} ({task[:28]}), {t}", fontsize=8)
                a.axis("off")
        fig.suptitle(" | ".join(sorted({r["task"] for r in rows})))
        fig.tight_layout()
        args.png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.png, dpi=90)


if __name__ == "__main__":
    main()

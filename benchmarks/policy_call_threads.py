"""Median time of one policy call (observe + act on two 128 px views) with 1 and 2 torch threads, each in its
own process, alternated (these machines are noisy: read the ratio of medians measured side by side).

    .venv/bin/python benchmarks/policy_call_threads.py data/sel6k/noprop \\
        --json benchmarks/results/policy_call_threads.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = r"""
import sys, time, numpy as np, torch
torch.set_num_threads(int(sys.argv[2]))
from vla4d_model.evaluate import load_policy
pol = load_policy(sys.argv[1])
rng = np.random.default_rng(0)
class F: pass
frames = {}
for cam in pol.cfg.cameras:
    f = F(); f.rgb = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
    f.depth = rng.uniform(0.5, 2, (128, 128)).astype(np.float32)
    f.K = np.array([[100, 0, 64], [0, 100, 64], [0, 0, 1.0]]); f.T_world_cam = np.eye(4); frames[cam] = f
state = np.array([0, 0, 1, 1, 0, 0, 0, 0.02, -0.02], np.float32)
ts = []
for _ in range(40):
    t = time.perf_counter(); pol.reset(); pol.observe(frames, 0.0); pol.act(state, "pick up the black bowl")
    ts.append(time.perf_counter() - t)
    time.sleep(0.02)  # the physics and rendering between two calls
print(1000 * float(np.median(ts)))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    ms: dict[int, list[float]] = {1: [], 2: []}
    for _ in range(args.rounds):
        for threads in (1, 2):
            out = subprocess.run([sys.executable, "-c", CHILD, str(args.checkpoint), str(threads)],
                                 check=True, capture_output=True, text=True).stdout
            ms[threads].append(round(float(out.strip().splitlines()[-1]), 2))
    med = {t: sorted(v)[len(v) // 2] for t, v in ms.items()}
    result = {"command": "benchmarks/policy_call_threads.py", "checkpoint": str(args.checkpoint),
              "ms_per_call": ms, "median_ms": med, "ratio_2_over_1": round(med[2] / med[1], 2)}
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()

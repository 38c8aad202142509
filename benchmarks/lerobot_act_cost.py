"""What a LeRobot ACT baseline costs to train on this CPU, beside the compact VLA-4D on the same data:
CPU seconds per training sample of `lerobot-train --policy.type=act` (no pretrained backbone) at a few sizes,
and of `vla4d-model train` at its default, measured in one run, so both see the same machine load.

Each ACT size trains ``--steps`` steps at ``--batch-size`` with LeRobot's own trainer on a vla4d dataset as
written (`vla4d lerobot-features` gives its inputs; depth is not fed to the backbone); the CPU time of the
process (user + system; one thread, as training runs here: idle OpenMP threads would spin and count) over
the samples it trained is the cost, less a one-step run's (imports, model build, dataset open). ACT decodes
its video frames per sample (LeRobot's loader), the VLA-4D reads its feature cache (built once, not counted):
each as its trainer runs. The hours a baseline needs then follow from the samples it should see: ACT's own
recipe is 100k steps x batch 8 (800k samples).

    .venv/bin/python benchmarks/lerobot_act_cost.py data/vla4d_libero_quick_chunked --steps 12 \\
        --json benchmarks/results/lerobot_act_cost.json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# (label, dim_model, encoder layers, decoder layers, chunk): LeRobot's default, and smaller ones
SIZES = [("act_default", 512, 4, 1, 100), ("act_256", 256, 2, 1, 20), ("act_128", 128, 1, 1, 20)]
RECIPE_SAMPLES = 100_000 * 8  # ACT's usual training: 100k steps at batch 8


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(cmd: list[str]) -> tuple[float, float, str]:
    cpu0, t0 = _child_cpu(), time.perf_counter()
    # one thread each: torch's idle OpenMP threads spin, which would count as CPU time of both
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode:
        raise SystemExit(f"{cmd[0]} failed:\n{proc.stderr[-3000:]}")
    return _child_cpu() - cpu0, time.perf_counter() - t0, proc.stdout + proc.stderr


def act_cost(dataset: Path, size: tuple, steps: int, batch: int, work: Path) -> dict:
    venv = Path(sys.executable).parent
    label, dim, enc, dec, chunk = size
    feats = subprocess.run([str(venv / "vla4d"), "lerobot-features", str(dataset)], capture_output=True,
                           text=True, check=True).stdout.strip()
    out: dict = {"label": label, "dim_model": dim, "encoder_layers": enc, "decoder_layers": dec,
                 "chunk": chunk}
    cpus = []
    for n in (1, steps + 1):  # the difference removes start-up (imports, model build, dataset open)
        cmd = [str(venv / "lerobot-train"), f"--dataset.root={dataset}", "--dataset.repo_id=vla4d/cost",
               "--policy.type=act", "--policy.device=cpu", "--policy.pretrained_backbone_weights=null",
               "--policy.push_to_hub=false", f"--policy.dim_model={dim}",
               f"--policy.dim_feedforward={4 * dim}",
               f"--policy.n_encoder_layers={enc}", f"--policy.n_decoder_layers={dec}",
               f"--policy.chunk_size={chunk}", f"--policy.n_action_steps={chunk}",
               f"--policy.input_features={feats}", f"--steps={n}", f"--batch_size={batch}", "--num_workers=0",
               "--save_freq=1000000", "--log_freq=1", f"--output_dir={work / f'{label}_{n}'}",
               "--wandb.enable=false"]
        cpu, _, log = _run(cmd)
        cpus.append(cpu)
        params = re.search(r"num_learnable_params=(\d+)", log)
        out["parameters"] = int(params.group(1)) if params else None
    out["cpu_s_per_sample"] = round((cpus[1] - cpus[0]) / (steps * batch), 4)
    return out


def vla4d_cost(dataset: Path, steps: int, batch: int, work: Path) -> dict:
    venv = Path(sys.executable).parent
    cpus = []
    for n in (1, steps + 1):
        cmd = [str(venv / "vla4d-model"), "train", str(dataset), "--out", str(work / f"vla4d_{n}"), "--steps",
               str(n), "--batch-size", str(batch), "--cache", str(work / "cache"), "--save-every", "0",
               "--threads", "1"]
        cpu, _, _ = _run(cmd)
        cpus.append(cpu)
    return {"label": "vla4d_default", "cpu_s_per_sample": round((cpus[1] - cpus[0]) / (steps * batch), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset", type=Path, help="a chunked vla4d dataset")
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--frames", type=int, default=67_802, help="the suite's frames, for epochs per hour")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        vla4d_cost(args.dataset, 1, args.batch_size, work)  # builds the feature cache, not timed
        rows.append(vla4d_cost(args.dataset, args.steps, args.batch_size, work))
        for size in SIZES:
            rows.append(act_cost(args.dataset, size, args.steps, args.batch_size, work))
    for r in rows:
        per = r["cpu_s_per_sample"]
        r["samples_per_cpu_hour"] = round(3600 / per) if per > 0 else None
        r["epochs_per_cpu_hour"] = round(3600 / per / args.frames, 3) if per > 0 else None
        r["cpu_hours_for_act_recipe"] = round(RECIPE_SAMPLES * per / 3600, 1)
    head = "| model | parameters | CPU s / sample | samples / CPU-h | epochs / CPU-h | CPU-h, 800k samples |"
    lines = [head, "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r.get('parameters') or ''} | {r['cpu_s_per_sample']} | "
                     f"{r['samples_per_cpu_hour']} | {r['epochs_per_cpu_hour']} | "
                     f"{r['cpu_hours_for_act_recipe']} |")
    print("\n".join(lines))
    if args.json:
        args.json.write_text(json.dumps({"steps": args.steps, "batch_size": args.batch_size, "rows": rows},
                                        indent=1) + "\n")


if __name__ == "__main__":
    main()

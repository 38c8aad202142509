"""Training throughput of the chosen model config against the first model's defaults, and where the time of a
closed-loop evaluation episode goes (physics, rendering, policy inference), measured side by side in one run.

Training: each config trains ``--steps`` steps on the same chunked dataset (its feature cache built first, not
timed), alternated over ``--rounds`` rounds so that both see the same machine load; the medians of samples/s
and their ratio are printed. Evaluation (with ``--checkpoint``): ``--episodes`` closed-loop episodes of that
policy on the suite's task 0, per episode the seconds spent in physics (reset, settling, control steps,
success checks), rendering and inference (``vla4d_model.evaluate.Episode``), medians over the episodes. With
``--eval-log``: the same split over a finished evaluation's ``episodes.jsonl`` (e.g. the committed 500),
solved and failed episodes apart, with the per-call and per-step costs.

    .venv/bin/python benchmarks/train_throughput.py data/vla4d_libero_spatial_t0_chunked --steps 40 \\
        --rounds 3 --checkpoint data/policy_t0 --episodes 3 --json benchmarks/results/train_throughput.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from dataclasses import replace
from pathlib import Path

import torch

from vla4d_model.config import LEGACY, ModelConfig
from vla4d_model.train import TrainConfig, train

OLD_DEFAULT = ModelConfig(**LEGACY)  # the first model: clipped-mean points, no identity, raw proprio
CHOSEN = ModelConfig()


def _train_rate(dataset: Path, model: ModelConfig, augment: int, threads: int, steps: int, batch: int,
                work: Path, caches: Path) -> float:
    cfg = TrainConfig(dataset=dataset, out=work / "out", model=model, steps=steps, batch_size=batch,
                      augment_shift=augment, threads=threads, save_every=0, progress=False,
                      cache=caches / f"cache-{model.point_pool}")
    return float(train(cfg)["samples_per_s"])


def eval_log_split(path: Path) -> dict:
    """Medians of an evaluation log's per-episode time split (solved / failed / all episodes), and the median
    cost of one policy call's rendering and inference and of one control step's physics."""
    eps = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    keys = ("wall_s", "physics_s", "render_s", "inference_s", "steps", "queries")
    groups = {"solved": [e for e in eps if e["success"]], "failed": [e for e in eps if not e["success"]],
              "all": eps}
    median = {g: {"episodes": len(v), **{k: round(statistics.median(e[k] for e in v), 3) for k in keys}}
              for g, v in groups.items() if v}
    per = {"render_ms_per_call": statistics.median(1000 * e["render_s"] / e["queries"] for e in eps),
           "inference_ms_per_call": statistics.median(1000 * e["inference_s"] / e["queries"] for e in eps),
           "physics_ms_per_step": statistics.median(1000 * e["physics_s"] / e["steps"] for e in eps)}
    return {"median_s": median, "per_unit": {k: round(v, 2) for k, v in per.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, help="a chunked vla4d dataset")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--checkpoint", type=Path, default=None, help="a policy to time closed-loop episodes of")
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--eval-log", type=Path, default=None,
                    help="a finished evaluation's episodes.jsonl: report its time split too")
    ap.add_argument("--cache-dir", type=Path, default=None, help="keep the feature caches here (reused)")
    ap.add_argument("--chosen-threads", type=int, default=0,
                    help="also time the chosen config at this many torch threads (the published training's "
                         "--threads 2); 0: one thread only")
    args = ap.parse_args()
    torch.set_num_threads(1)
    runs = {"old_default": (OLD_DEFAULT, 0, 1), "chosen": (CHOSEN, 4, 1)}
    if args.chosen_threads > 1:
        runs[f"chosen_{args.chosen_threads}_threads"] = (CHOSEN, 4, args.chosen_threads)
    rates: dict[str, list[float]] = {k: [] for k in runs}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for name, (model, augment, threads) in runs.items():
                work = Path(tmp) / f"{name}-{r}"
                caches = args.cache_dir or Path(tmp)
                rate = _train_rate(args.dataset, model, augment, threads, args.steps, args.batch_size, work,
                                   caches)
                rates[name].append(rate)
                print(f"round {r}: {name} {rates[name][-1]:.1f} samples/s", flush=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    out = {"dataset": str(args.dataset), "steps": args.steps, "batch_size": args.batch_size,
           "rounds": args.rounds, "samples_per_s": rates, "median_samples_per_s": med,
           "chosen_over_old": round(med["chosen"] / med["old_default"], 3),
           **{f"{k}_over_old": round(med[k] / med["old_default"], 3) for k in med if k.endswith("_threads")}}
    print(f"training: chosen {med['chosen']:.1f} vs old default {med['old_default']:.1f} samples/s "
          f"({out['chosen_over_old']}x), medians of {args.rounds}")
    if args.checkpoint is not None:
        from vla4d_model.evaluate import EvalConfig, evaluate

        cfg = EvalConfig(checkpoint=args.checkpoint, suite=args.suite, tasks=(0,), episodes=args.episodes,
                         progress=False)
        eps = evaluate(replace(cfg))["episodes"]
        split = {k: statistics.median(e[k] for e in eps) for k in ("wall_s", "physics_s", "render_s",
                                                                    "inference_s")}
        steps = statistics.median(e["steps"] for e in eps)
        out["eval_episode_median_s"] = split
        out["eval_episode_median_steps"] = steps
        print(f"evaluation episode (median of {len(eps)}, {steps:.0f} steps): wall {split['wall_s']:.1f} s = "
              f"physics {split['physics_s']:.1f} + render {split['render_s']:.1f} + inference "
              f"{split['inference_s']:.1f} s")
    if args.eval_log is not None:
        out["eval_log"] = {"path": str(args.eval_log), **eval_log_split(args.eval_log)}
        for outcome, split in out["eval_log"]["median_s"].items():
            print(f"{args.eval_log} {outcome} ({split['episodes']} episodes): wall {split['wall_s']:.1f} s = "
                  f"physics {split['physics_s']:.1f} + render {split['render_s']:.1f} + inference "
                  f"{split['inference_s']:.2f} s")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()

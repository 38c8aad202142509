"""``vla4d-model``: train the compact VLA-4D on a chunked dataset, evaluate it in closed loop in LIBERO, and
compare
evaluations (ablations)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

app = typer.Typer(
    help="vla4d-model: the compact VLA-4D (train on a chunked vla4d dataset, evaluate in LIBERO).",
    no_args_is_help=True,
)
console = Console(soft_wrap=True)  # paths and tables stay on one line


@app.command()
def train(
    dataset: Annotated[Path, typer.Argument(help="Chunked vla4d dataset (annotate chunk output)")],
    out: Annotated[Path, typer.Option(help="Checkpoint folder")] = Path("out/vla4d_policy"),
    steps: Annotated[int, typer.Option(help="Optimiser steps")] = 2000,
    batch_size: Annotated[int, typer.Option(help="Samples per step")] = 32,
    lr: Annotated[float, typer.Option(help="Peak learning rate (AdamW, cosine)")] = 3e-4,
    seed: Annotated[int, typer.Option(help="Seed of initialisation and sampling")] = 0,
    val_episodes: Annotated[int, typer.Option(help="Hold out N episodes for validation")] = 0,
    val_pick: Annotated[
        str, typer.Option(help="last (the last N) or spread (evenly spaced over the dataset)")
    ] = "last",
    image_size: Annotated[int, typer.Option(help="Encoder input size (px)")] = 64,
    width: Annotated[int, typer.Option(help="Token width")] = 128,
    layers: Annotated[int, typer.Option(help="Transformer layers")] = 4,
    history: Annotated[int, typer.Option(help="Frames per sample (1 = image, >1 = video)")] = 1,
    fusion: Annotated[
        str, typer.Option(help="attention | concat | weight | none (no 4D cues)")
    ] = "attention",
    spatial: Annotated[bool, typer.Option(help="Spatial embedding psi(p3D)")] = True,
    temporal: Annotated[bool, typer.Option(help="Temporal embedding psi(t)")] = True,
    proprio: Annotated[bool, typer.Option(help="Proprioception token (off: see README, reliance)")] = False,
    use_dt: Annotated[bool, typer.Option(help="Predict the action duration dt")] = True,
    dt_label: Annotated[
        str, typer.Option(help="time_left (in the frame's chunk) or dt (the chunk's)")
    ] = "time_left",
    cache: Annotated[
        Path | None, typer.Option(help="Feature cache (default <dataset>.cache-<size>px)")
    ] = None,
    threads: Annotated[int | None, typer.Option(help="torch CPU threads")] = None,
    cache_workers: Annotated[
        int, typer.Option(help="Processes decoding the dataset into the feature cache")
    ] = 0,
    save_every: Annotated[
        int, typer.Option(help="Steps between resumable states (OUT/train_state.pt; 0: none)")
    ] = 500,
    patch: Annotated[int, typer.Option(help="Patch side, encoder px ((size/patch)^2 tokens a view)")] = 16,
    point_pool: Annotated[
        str, typer.Option(help="A patch's 3D point: workspace_mean (in-workspace pixels) or clip_mean")
    ] = "workspace_mean",
    point_sub: Annotated[
        int, typer.Option(help="3D points per token side (S > 1: a token reads its S x S sub-patches')")
    ] = 1,
    fusion_identity: Annotated[bool, typer.Option(help="Fusion keys/values carry patch identity")] = True,
    proprio_norm: Annotated[bool, typer.Option(help="Standardise proprioception")] = True,
    augment_shift: Annotated[int, typer.Option(help="Random image shift, pixels (0: none)")] = 4,
    action_horizon: Annotated[
        int, typer.Option(help="Commands per policy call (1: the chunk's command held for dt; H>1: chunk)")
    ] = 1,
    time_origin: Annotated[
        str, typer.Option(help="Frame times from the episode start (episode) or the current frame (now)")
    ] = "episode",
) -> None:
    """Train on a chunked dataset; writes model.safetensors, policy.json, train_log.json and loss.png.

    A killed run started again with the same options continues from its last saved state."""
    from vla4d_model.config import ModelConfig  # lazy: fast CLI start
    from vla4d_model.data import DatasetError  # lazy: fast CLI start
    from vla4d_model.train import TrainConfig  # lazy: fast CLI start
    from vla4d_model.train import train as run  # lazy: fast CLI start

    try:
        model = ModelConfig(
            image_size=image_size,
            patch=patch,
            point_pool=point_pool,
            point_sub=point_sub,
            fusion_identity=fusion_identity,
            proprio_norm=proprio_norm,
            width=width,
            layers=layers,
            history=history,
            fusion=fusion,
            spatial=spatial,
            temporal=temporal,
            proprio=proprio,
            use_dt=use_dt,
            dt_label=dt_label,
            action_horizon=action_horizon,
            time_origin=time_origin,
        )
        summary = run(
            TrainConfig(
                dataset=dataset,
                out=out,
                model=model,
                cache=cache,
                steps=steps,
                batch_size=batch_size,
                lr=lr,
                seed=seed,
                val_episodes=val_episodes,
                val_pick=val_pick,
                threads=threads,
                save_every=save_every,
                cache_workers=cache_workers,
                augment_shift=augment_shift,
            )
        )
    except (ValueError, TypeError, DatasetError, FileNotFoundError) as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=2) from None
    console.print(json.dumps(summary, indent=1), markup=False, highlight=False)
    console.print(
        f"[green]{out}[/green]: policy saved (loss {summary['first_loss']} -> {summary['final_loss']};"
        f" curve in {out / 'loss.png'})",
        highlight=False,
    )


@app.command("eval")
def evaluate(
    checkpoint: Annotated[
        Path, typer.Argument(help="vla4d-model train --out, or a LeRobot pretrained_model/ folder")
    ],
    suite: Annotated[str, typer.Option(help="LIBERO suite")] = "libero_spatial",
    task: Annotated[list[int] | None, typer.Option(help="Task indices (repeatable); default all 10")] = None,
    episodes: Annotated[int, typer.Option(help="Episodes per task (benchmark init states 0..N-1)")] = 10,
    max_steps: Annotated[int | None, typer.Option(help="Override the suite's step limit")] = None,
    max_hold: Annotated[int, typer.Option(help="Most control steps one action is held")] = 20,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Write results.{json,md,png} and the resume log episodes.jsonl "
            "here (a rerun into it resumes)"
        ),
    ] = None,
    video: Annotated[int, typer.Option(help="Per task, write the first N episodes as MP4 to OUT/videos")] = 0,
    workers: Annotated[
        int, typer.Option(help="Processes running episodes (0: one per CPU); results do not depend on it")
    ] = 1,
    layout_seed: Annotated[
        int | None,
        typer.Option(
            help="Validate on vla4d's own held-out layouts from this base seed (not 0, the demos') instead "
            "of the benchmark's init states: model selection without the test"
        ),
    ] = None,
    layout_scale: Annotated[
        float,
        typer.Option(
            help="With --layout-seed: widen the BDDL regions the layouts are sampled in (1.75: spread as the "
            "benchmark's init states, benchmarks/layout_spread.py)"
        ),
    ] = 1.0,
) -> None:
    """Closed-loop evaluation in LIBERO: success rate and completion time per task."""
    from vla4d_data import sim  # lazy: fast CLI start
    from vla4d_model.evaluate import EvalConfig  # lazy: fast CLI start
    from vla4d_model.evaluate import evaluate as run  # lazy: fast CLI start
    from vla4d_model.results import format_markdown  # lazy: fast CLI start

    try:
        result = run(
            EvalConfig(
                checkpoint=checkpoint,
                suite=suite,
                tasks=tuple(task or ()),
                episodes=episodes,
                max_steps=max_steps,
                max_hold=max_hold,
                out=out,
                video=video,
                workers=workers,
                layout_seed=layout_seed,
                layout_scale=layout_scale,
            )
        )
    except (ValueError, FileNotFoundError, IndexError, sim.SimError) as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=2) from None
    typer.echo(format_markdown(result))


@app.command("compare")
def compare_runs(
    runs: Annotated[
        list[Path],
        typer.Argument(
            help="Evaluation folders (vla4d-model eval --out) of the same "
            "episodes; the first is the reference"
        ),
    ],
    out: Annotated[Path | None, typer.Option(help="Write compare.{json,md,png} here")] = None,
) -> None:
    """Ablation table: success rates side by side, and an exact McNemar test of each run against the first on
    the episodes they share (same task and init state)."""
    from vla4d_model.compare import CompareError, compare, format_markdown, write  # lazy: fast CLI start

    try:
        result = compare(runs)
    except CompareError as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=2) from None
    typer.echo(format_markdown(result))
    if out is not None:
        console.print(
            f"[green]{write(result, out)}[/green]: compare.json, compare.md, compare.png", highlight=False
        )


@app.command()
def reliance(
    checkpoint: Annotated[Path, typer.Argument(help="vla4d policy folder (policy.json + model.safetensors)")],
    dataset: Annotated[Path, typer.Argument(help="Chunked vla4d dataset it was trained on (or another)")],
    samples: Annotated[int, typer.Option(help="Frames sampled (seeded)")] = 512,
    seed: Annotated[int, typer.Option(help="Seed of the sample and of the shuffles")] = 0,
    cache: Annotated[
        Path | None, typer.Option(help="Feature cache (default <dataset>.cache-<size>px)")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Write reliance.{json,md} here")] = None,
) -> None:
    """Which inputs the policy's actions depend on: each input (images, 3D points, times, proprioception,
    instruction) shuffled across a sample of frames, and how far the predicted actions move, beside the
    model's own error (permutation importance)."""
    from vla4d_model.reliance import format_markdown, input_reliance, write

    try:
        result = input_reliance(checkpoint, dataset, samples, seed, cache)
    except (FileNotFoundError, ValueError) as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=2) from None
    typer.echo(format_markdown(result))
    if out is not None:
        write(result, out)
        console.print(f"[green]{out}[/green]: reliance.json, reliance.md", highlight=False)


@app.command()
def grid(
    spec: Annotated[Path, typer.Argument(help="Grid JSON (benchmarks/grids/*.json)")],
    out: Annotated[Path, typer.Option(help="Folder of the rows' policies and evaluations")] = Path(
        "data/grid"
    ),
    tables_out: Annotated[
        Path | None, typer.Option(help="Write tables.{md,json} here (e.g. benchmarks/results/policy)")
    ] = None,
    row: Annotated[list[str] | None, typer.Option(help="Run only these rows (repeatable)")] = None,
    plan: Annotated[bool, typer.Option(help="Only show which rows are done and what they cost")] = False,
) -> None:
    """The ablation grid: each row trains and evaluates (skipping what is done; a killed run resumes), then
    the tables with paired tests against each table's first row."""
    from vla4d_model import grid as grid_mod  # lazy: fast CLI start
    from vla4d_model.compare import CompareError  # lazy: fast CLI start
    from vla4d_model.data import DatasetError  # lazy: fast CLI start

    try:
        g = grid_mod.load(spec)
        if plan:
            for r in grid_mod.plan(g, out):
                console.print(json.dumps(r), markup=False, highlight=False)
            return
        for name, rec in grid_mod.run(g, out, rows=row).items():
            console.print(f"{name}: {json.dumps(rec)}", markup=False, highlight=False)
        if tables_out is not None:
            console.print(f"[green]{grid_mod.tables(g, out, tables_out)}[/green]: tables.md, tables.json")
    except (ValueError, FileNotFoundError, DatasetError, CompareError) as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=2) from None


# train options that do not change the weights, left out of a rebuilt command (threads is kept: the speed)
_NOT_TRAJECTORY = ("dataset", "out", "cache", "cache_workers", "save_every")


def train_command(provenance: dict, dataset: str, out: str) -> list[str]:
    """The ``vla4d-model train`` argv that trains a checkpoint again, from its policy.json provenance: every
    option whose recorded value is not this command's default. Raises ValueError for a recorded setting the
    command has no option for (it could not be reproduced from the command line)."""
    import inspect
    from dataclasses import fields

    from vla4d_model.config import ModelConfig  # lazy: fast CLI start
    from vla4d_model.train import TrainConfig  # lazy: fast CLI start

    params = inspect.signature(train).parameters
    options = {n: p.default for n, p in params.items() if n not in _NOT_TRAJECTORY}
    recorded = dict(provenance.get("train_config") or {})
    model = dict((provenance.get("train_key") or {}).get("model") or {})
    if "cameras" in model:
        model["cameras"] = tuple(model["cameras"])
    argv = ["vla4d-model", "train", dataset, "--out", out]
    for cls, values, scope in ((TrainConfig, recorded, "train_config"), (ModelConfig, model, "model")):
        base = cls(dataset=".", out=".") if cls is TrainConfig else cls()
        for f in fields(cls):
            if f.name in _NOT_TRAJECTORY or f.name in ("model", "progress") or f.name not in values:
                continue
            value = values[f.name]
            if f.name not in options:
                if value != getattr(base, f.name):
                    raise ValueError(f"{scope}.{f.name} = {value!r}: vla4d-model train has no option for it")
                continue
            if value == options[f.name]:
                continue
            flag = f.name.replace("_", "-")
            if isinstance(value, bool):
                argv.append(f"--{flag}" if value else f"--no-{flag}")
            else:
                argv += [f"--{flag}", str(value)]
    return argv


@app.command()
def publish(
    policy: Annotated[Path, typer.Argument(help="vla4d-model train --out folder")],
    eval_dir: Annotated[Path, typer.Option("--eval", help="Its finished vla4d-model eval --out folder")],
    name: Annotated[str, typer.Option(help="Published name, e.g. vla4d_libero_spatial")],
    results_name: Annotated[
        str | None, typer.Option(help="Results folder name (default: NAME), e.g. libero_spatial")
    ] = None,
    models: Annotated[Path, typer.Option(help="Checkpoint folder's parent")] = Path("models"),
    results: Annotated[Path, typer.Option(help="Results folder's parent")] = Path(
        "benchmarks/results/policy"
    ),
) -> None:
    """Checkpoint + model card into MODELS/NAME, evaluation + training log + exact commands into
    RESULTS/RESULTS_NAME (refuses an evaluation of another checkpoint, or an incomplete one)."""
    from vla4d_model.publish import PublishError
    from vla4d_model.publish import publish as run  # lazy: fast CLI start

    try:
        facts = run(policy, eval_dir, models / name, results / (results_name or name), name, train_command)
    except (PublishError, ValueError, FileNotFoundError) as err:
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=2) from None
    console.print(json.dumps(facts, indent=1), markup=False, highlight=False)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()

"""The ``annotate`` command line: chunk, review, apply, stats. Thin: builds a config, calls `annotate.run`.

Usage::

    annotate chunk DATASET --out OUT [--method trend|awe|keyframe] [method options] [--overwrite]
    annotate review OUT --out REVIEW_DIR [--episode N ...]      # episode_<N>.png + episode_<N>_chunks.csv
    annotate apply OUT REVIEW_DIR_OR_FILES... --out EDITED      # validated edits -> relabelled copy
    annotate stats OUT [--json stats.json] [--hist dt.png]

Labels and sidecars are described in `vla4d_data.schema`; user errors print one line and exit with code 2.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from annotate.chunking.methods import DEFAULT_METHOD, METHODS, ChunkConfig

app = typer.Typer(
    help="annotate: dt-labelled action chunks on LeRobot datasets (VLA-4D), with human review.",
    no_args_is_help=True,
)
console = Console()

# Errors a user can fix (bad input, bad edit, existing output): printed as one line, exit code 2.
USER_ERRORS = (ValueError, KeyError, TypeError, FileNotFoundError, FileExistsError)


def _fail(err: Exception) -> None:
    msg = err.args[0] if isinstance(err, KeyError) and err.args else err
    console.print(f"[red]error:[/red] {msg}", markup=True, highlight=False)
    raise typer.Exit(code=2)


def method_config(method: str, options: dict[str, object]) -> ChunkConfig:
    """The method's config with the given options (None = not given) replacing its defaults.

    Raises:
        ValueError: An option that belongs to another method, or an invalid value (from the config's checks).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    given = {k: v for k, v in options.items() if v is not None}
    lo, hi = given.pop("speed_low", None), given.pop("speed_high", None)
    cls = METHODS[method]
    default = cls()
    if lo is not None or hi is not None:
        if method != "trend":
            raise ValueError(f"--speed-low/--speed-high are options of method 'trend', not {method!r}")
        d_lo, d_hi = default.speed_ratio
        given["speed_ratio"] = (d_lo if lo is None else lo, d_hi if hi is None else hi)
    fields = {f.name for f in dataclasses.fields(cls)}
    wrong = sorted(k for k in given if k not in fields)
    if wrong:
        owners = {
            k: [m for m, c in METHODS.items() if k in {f.name for f in dataclasses.fields(c)}] for k in wrong
        }
        opts = ", ".join(f"--{k.replace('_', '-')} ({'/'.join(owners[k])})" for k in wrong)
        raise ValueError(f"options not used by method {method!r}: {opts}")
    return dataclasses.replace(default, **given)


@app.command()
def chunk(
    dataset: Annotated[Path, typer.Argument(help="Input LeRobot dataset root (never modified).")],
    out: Annotated[Path, typer.Option(help="Output dataset root (a new annotated copy).")],
    method: Annotated[str, typer.Option(help=f"Chunking method: {', '.join(METHODS)}.")] = DEFAULT_METHOD,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out folder.")] = False,
    # trend
    angle_deg: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="max translation angle (deg).")
    ] = None,
    rot_angle_deg: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="max rotation angle (deg).")
    ] = None,
    speed_low: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="lower speed ratio bound.")
    ] = None,
    speed_high: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="upper speed ratio bound.")
    ] = None,
    check_rot_speed: Annotated[
        bool | None,
        typer.Option(
            "--check-rot-speed/--no-check-rot-speed",
            rich_help_panel="trend options",
            help="speed band on rotation.",
        ),
    ] = None,
    trans_eps: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="still translation norm.")
    ] = None,
    rot_eps: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="still rotation norm.")
    ] = None,
    max_duration_s: Annotated[
        float | None, typer.Option(rich_help_panel="trend options", help="longest chunk (s).")
    ] = None,
    max_len: Annotated[
        int | None,
        typer.Option(rich_help_panel="trend options", help="longest chunk (steps), overrides seconds."),
    ] = None,
    # awe
    budget: Annotated[
        float | None, typer.Option(rich_help_panel="awe options", help="error budget (m).")
    ] = None,
    rot_weight: Annotated[
        float | None, typer.Option(rich_help_panel="awe options", help="metres per radian of rotation error.")
    ] = None,
    greedy: Annotated[
        bool | None,
        typer.Option("--greedy/--no-greedy", rich_help_panel="awe options", help="greedy variant."),
    ] = None,
    # keyframe
    vel_threshold: Annotated[
        float | None, typer.Option(rich_help_panel="keyframe options", help="stopped joint speed (rad/s).")
    ] = None,
    cooldown: Annotated[
        int | None, typer.Option(rich_help_panel="keyframe options", help="frames between stop keyframes.")
    ] = None,
    gripper_before: Annotated[
        int | None, typer.Option(rich_help_panel="keyframe options", help="steady-gripper frames before.")
    ] = None,
    gripper_after: Annotated[
        int | None, typer.Option(rich_help_panel="keyframe options", help="steady-gripper frames after.")
    ] = None,
) -> None:
    """Merge consistent-trend action steps into chunks and write a dt-labelled copy of DATASET."""
    args = dict(locals())  # the method options, before any other local exists
    opts = {k: v for k, v in args.items() if k not in {"dataset", "out", "method", "overwrite"}}
    from annotate.run import ChunkRunConfig, run_chunk  # lazy: fast CLI start

    try:
        cfg = ChunkRunConfig(dataset, out, method, method_config(method, opts), overwrite)
        summary = run_chunk(cfg)
    except USER_ERRORS as err:
        _fail(err)
    console.print(f"chunk ({method}): {summary.line()}", highlight=False)


@app.command()
def review(
    dataset: Annotated[Path, typer.Argument(help="Annotated LeRobot dataset root.")],
    out: Annotated[Path, typer.Option(help="Folder for episode_<N>.png and episode_<N>_chunks.csv.")],
    episode: Annotated[
        list[int] | None, typer.Option(help="Episode to review (repeatable); default all.")
    ] = None,
    plots: Annotated[bool, typer.Option(help="Write the PNGs.")] = True,
) -> None:
    """Write a plot and an editable chunk file per episode; edit the files, then run `annotate apply`."""
    from annotate.run import ReviewConfig, run_review  # lazy: fast CLI start

    try:
        written = run_review(ReviewConfig(dataset, out, tuple(episode or ()), plots))
    except USER_ERRORS as err:
        _fail(err)
    console.print(f"review: wrote {len(written)} files to {Path(out).resolve()}", highlight=False)


@app.command()
def apply(
    dataset: Annotated[Path, typer.Argument(help="Annotated LeRobot dataset root (never modified).")],
    edits: Annotated[list[Path], typer.Argument(help="Edited episode_<N>_chunks.csv files or folders.")],
    out: Annotated[Path, typer.Option(help="Output dataset root (a new annotated copy).")],
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out folder.")] = False,
) -> None:
    """Apply a person's chunk edits (validated) and write a relabelled copy with edited_by_hand: true."""
    from annotate.run import ApplyConfig, run_apply  # lazy: fast CLI start

    try:
        summary = run_apply(ApplyConfig(dataset, tuple(edits), out, overwrite))
    except USER_ERRORS as err:
        _fail(err)
    console.print(f"apply: {summary.line()}", highlight=False)


@app.command()
def stats(
    dataset: Annotated[Path, typer.Argument(help="Annotated LeRobot dataset root.")],
    json_path: Annotated[Path | None, typer.Option("--json", help="Also write the numbers as JSON.")] = None,
    hist: Annotated[Path | None, typer.Option(help="Also write a dt histogram PNG.")] = None,
) -> None:
    """Compression, dt distribution and constant-action deviation, per task and overall."""
    from annotate.run import StatsConfig, run_stats  # lazy: fast CLI start
    from annotate.stats import stats_table  # lazy: fast CLI start

    try:
        result = run_stats(StatsConfig(dataset, json_path, hist))
    except USER_ERRORS as err:
        _fail(err)
    console.print(stats_table(result))

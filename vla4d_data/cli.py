"""The ``vla4d`` command line. Commands are thin: they build a config and call a plain function."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from vla4d_data import sim
from vla4d_data.schema import CONTROL_FREQ_HZ
from vla4d_data.sim import catalog as tasks_manifest

app = typer.Typer(help="vla4d: spatiotemporal robot-learning data from LIBERO.", no_args_is_help=True)
console = Console()

# Render options shared by `vla4d render` and `vla4d build` (one definition, one help text).
CameraOpt = Annotated[list[str] | None, typer.Option(help="Cameras (repeatable); default agentview, wrist")]
HeightOpt = Annotated[int, typer.Option(help="Image height (px)")]
WidthOpt = Annotated[int, typer.Option(help="Image width (px)")]
FpsOpt = Annotated[
    int,
    typer.Option(help="Frame rate: divides 20 Hz; above 20 (25 50 100 125 250 500) needs --replay actions"),
]
ReplayOpt = Annotated[str, typer.Option(help="'states' (exact) or 'actions' (re-simulate, keep successes)")]
DropNoopsOpt = Annotated[bool, typer.Option(help="Drop OpenVLA no-op steps")]
DepthOpt = Annotated[bool, typer.Option(help="Also write metric depth videos")]
MaxStateErrorOpt = Annotated[
    float | None,
    typer.Option(
        help="--replay actions: drop demos whose state error exceeds this (default: keep, flag above 0.01)"
    ),
]
ReflectionOpt = Annotated[
    bool,
    typer.Option(
        help="Mirror reflections (off: ~2x faster in scenes with a stove, whose base mirrors the scene; "
             "depth same)"
    ),
]


# What `render` and `build` report as one error line: bad options, missing inputs, an output that holds
# something else (OutputExistsError), a read-only or full disk (OSError), the simulation stack.
RENDER_ERRORS = (ValueError, NotImplementedError, OSError, sim.SimError)


def _fail(err: Exception) -> None:
    from vla4d_data.publish.hub import redact  # lazy: fast CLI start

    console.print(f"[red]error:[/red] {escape(redact(str(err)))}", highlight=False)
    raise typer.Exit(code=2)


@app.command()
def tasks(
    suite: Annotated[list[str] | None, typer.Option(help="Only these suites (repeatable).")] = None,
    write: Annotated[Path | None, typer.Option(help="Write the manifest JSON to this path.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List the 40 tasks (suite, index, name, instruction, scene, init states, state dim, step limit)."""
    try:
        suites = tuple(suite) if suite else sim.SUITES
        for s in suites:
            sim.check_suite(s)
        rows = tasks_manifest.build_rows(suites)
    except sim.SimError as err:
        _fail(err)
    if write:
        path = tasks_manifest.write(rows, write)
        console.print(f"wrote {len(rows)} tasks to {path}")
        return
    if as_json:
        typer.echo(tasks_manifest.to_json(rows), nl=False)
        return
    table = Table(title=f"{len(rows)} LIBERO tasks")
    for col in ("suite", "#", "instruction", "scene", "init", "dim", "limit"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r.suite,
            str(r.index),
            r.language,
            r.scene,
            str(r.init_states),
            str(r.state_dim),
            str(r.step_limit),
        )
    console.print(table)


def depth_to_colour(depth: np.ndarray) -> np.ndarray:
    """Colour-maps metric depth (H, W) to RGB uint8 (near = warm), scaled to the 1st-99th percentile."""
    import cv2

    lo, hi = np.percentile(depth, [1, 99])
    norm = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    bgr = cv2.applyColorMap(((1 - norm) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    return bgr[..., ::-1].copy()


def run_snapshot(suite: str, task: str, out: Path, cfg: sim.SimConfig, init_state: int = 0) -> dict:
    """Renders ``init_state`` of a task from every configured camera into PNGs; returns the summary."""
    from PIL import Image

    spec = sim.get_task(suite, task)
    out.mkdir(parents=True, exist_ok=True)
    with sim.LiberoSim(spec, cfg) as env:
        env.set_init_state(init_state)
        frames = env.render()
    summary: dict = {
        "suite": spec.suite,
        "task": spec.name,
        "language": spec.language,
        "init_state": init_state,
        "image_convention": sim.IMAGE_CONVENTION,
        "depth_sample_offset": sim.DEPTH_SAMPLE_OFFSET,
        "cameras": {},
        "versions": sim.versions(),
    }
    for cam, f in frames.items():
        Image.fromarray(f.rgb).save(out / f"{cam}_rgb.png")
        entry = {"rgb": f"{cam}_rgb.png", "K": f.K.tolist(), "T_world_cam": f.T_world_cam.tolist()}
        if f.depth is not None:
            Image.fromarray(depth_to_colour(f.depth)).save(out / f"{cam}_depth.png")
            entry |= {
                "depth": f"{cam}_depth.png",
                "depth_min_m": float(f.depth.min()),
                "depth_max_m": float(f.depth.max()),
            }
        summary["cameras"][cam] = entry
    (out / "snapshot.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


@app.command()
def snapshot(
    suite: Annotated[str, typer.Argument(help="libero_spatial, libero_object, libero_goal or libero_10")],
    task: Annotated[str, typer.Argument(help="Task index (0-9) or full task name")],
    out: Annotated[Path, typer.Option(help="Output folder")] = Path("out/snapshot"),
    camera: CameraOpt = None,
    height: HeightOpt = 128,
    width: WidthOpt = 128,
    init_state: Annotated[int, typer.Option(help="Benchmark init state to show")] = 0,
) -> None:
    """Write both views and a colour-mapped depth image of a task's init state as PNG."""
    try:
        cfg = sim.SimConfig(
            cameras=tuple(camera) if camera else sim.DEFAULT_CAMERAS, height=height, width=width
        )
        summary = run_snapshot(suite, task, out, cfg, init_state)
    except (sim.SimError, ValueError, IndexError) as err:
        _fail(err)
    console.print(f'[bold]{summary["task"]}[/bold]  "{summary["language"]}"')
    for cam, e in summary["cameras"].items():
        console.print(
            f"  {cam}: {out / e['rgb']}  {out / e.get('depth', '')}  "
            f"depth {e.get('depth_min_m', 0):.3f}-{e.get('depth_max_m', 0):.3f} m"
        )


demos_app = typer.Typer(help="Scripted-expert demonstrations in LIBERO's HDF5 format.", no_args_is_help=True)
app.add_typer(demos_app, name="demos")


@demos_app.command("generate")
def demos_generate(
    out: Annotated[Path, typer.Option(help="Output folder (<out>/<suite>/<task>_demo.hdf5)")] = Path(
        "data/demos"
    ),
    suite: Annotated[list[str] | None, typer.Option(help="Suites (repeatable); default all four")] = None,
    task: Annotated[
        list[str] | None, typer.Option(help="Task indices or names (repeatable); default all")
    ] = None,
    num: Annotated[int, typer.Option(help="Kept (successful) demos per task")] = 50,
    seed: Annotated[int, typer.Option(help="Base seed")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes (0 = one per core)")] = 0,
    max_attempts: Annotated[int | None, typer.Option(help="Attempts per task (default 2*num+10)")] = None,
    layout_scale: Annotated[
        float,
        typer.Option(
            help="Widen the BDDL regions the initial layouts are sampled in, about their centres (1.75: "
            "spread as LIBERO's benchmark init states, measured by benchmarks/layout_spread.py)"
        ),
    ] = 1.0,
    action_noise: Annotated[
        float,
        typer.Option(
            help="Inject noise into the executed actions (DART: Gaussian std in action units, held 10 "
            "steps); the expert's own commands are recorded as expert_actions, the labels the renderer writes"
        ),
    ] = 0.0,
    place_drop: Annotated[
        float,
        typer.Option(
            help="Height (m) above its support's top at which the expert releases a placed object (0.01 "
            "drops a bowl onto a plate's rim height, where it slides 1-2 cm off-centre; 0 sets it down)"
        ),
    ] = 0.01,
    max_steps: Annotated[
        int | None,
        typer.Option(help="Steps per demo (default: the suite's evaluation limit; noise-injected demos "
                     "are longer: 300 for libero_spatial at --action-noise 0.2)"),
    ] = None,
) -> None:
    """Generate demos with the scripted expert, in parallel, resumably; prints and writes a per-task
    report."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from vla4d_data.sources import demos  # lazy: fast CLI start

    try:
        cfg = demos.DemosConfig(
            out=out,
            suites=tuple(suite) if suite else sim.SUITES,
            tasks=tuple(task) if task else (),
            num=num,
            seed=seed,
            workers=workers,
            max_attempts=max_attempts,
            layout_scale=layout_scale,
            action_noise=action_noise,
            place_drop=place_drop,
            max_steps=max_steps,
        )
        demos.select_tasks(cfg)
    except (ValueError, sim.SimError) as err:
        _fail(err)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console) as progress:
        bars = {}

        def on_event(kind: str, payload: dict) -> None:
            if kind == "start":
                bars["tasks"] = progress.add_task(
                    "tasks", total=payload["tasks"], completed=payload["skipped"]
                )
                bars["attempts"] = progress.add_task("attempts (kept)", total=payload["attempts_upper"])
            elif kind == "attempt" and payload["success"]:
                progress.advance(bars["attempts"])
            elif kind == "done":
                progress.advance(bars["tasks"])

        summary = demos.run(cfg, on_event=on_event)
    table = Table(title=f"demos in {out}  (report: {out / 'report.json'})")
    for col in ("suite", "#", "task", "attempts", "ok", "rate", "mean len", "max len"):
        table.add_column(col)
    for r in summary["tasks"]:
        lens = r["lengths"] or [0]
        table.add_row(
            r["suite"],
            str(r["index"]),
            r["task"][:48],
            str(r["attempts"]),
            str(r["successes"]),
            f"{r['success_rate']:.0%}",
            f"{sum(lens) / len(lens):.0f}",
            str(max(lens)),
        )
    console.print(table)
    for s, v in summary["suites"].items():
        console.print(
            f"{s}: success {v['success_rate']:.1%} over {v['attempts']} attempts, "
            f"length mean {v['mean_length']} max {v['max_length']}"
        )
    if not summary["complete"]:
        console.print(f"[red]incomplete tasks (rerun to retry):[/red] {', '.join(summary['incomplete'])}")
        raise typer.Exit(code=1)


@app.command()
def validate(
    dataset: Annotated[Path, typer.Argument(help="Local LeRobot dataset root")],
    manifest: Annotated[
        Path | None, typer.Option(help="JSON of expected per-task episode/frame counts")
    ] = None,
    sample_frames: Annotated[int, typer.Option(help="Frames decoded per episode (0 = skip decoding)")] = 3,
    decode_all: Annotated[bool, typer.Option(help="Decode every frame of every video once")] = True,
    held_tasks_only: Annotated[
        bool,
        typer.Option(
            help="Compare only the manifest's tasks that the dataset holds (checking one suite or a few "
                 "tasks)"
        ),
    ] = False,
) -> None:
    """Check schema, units, counts, videos, camera matrices, timestamps and dt labels; exit 1 on problems."""
    from vla4d_data.inspect import validate as val  # lazy: fast CLI start

    try:
        cfg = val.ValidateConfig(
            dataset=dataset, manifest=manifest, sample_frames=sample_frames, held_tasks_only=held_tasks_only,
            decode_all=decode_all,
        )
    except ValueError as err:  # bad options (negative --sample-frames, --held-tasks-only without --manifest)
        _fail(err)
    problems = val.run(cfg)
    if not problems:
        console.print(f"[green]{dataset}: valid[/green]{val.held_tasks_note(cfg)}")
        return
    console.print(f"[red]{dataset}: {len(problems)} problem(s)[/red]")
    for p in problems:
        console.print(f"  - {p}", markup=False, highlight=False)
    raise typer.Exit(code=1)


@app.command()
def export(
    dataset: Annotated[Path, typer.Argument(help="vla4d dataset (a render, build or annotate chunk output)")],
    out: Annotated[Path, typer.Option(help="Output dataset folder (must not exist)")],
    layout: Annotated[
        str, typer.Option(help="lerobot-libero: LeRobot's LIBERO layout (image/image2, 180 deg, 8-D state)")
    ] = "lerobot-libero",
    repo_id: Annotated[str, typer.Option(help="repo_id of the new dataset")] = "vla4d/libero_lerobot",
    overwrite: Annotated[bool, typer.Option(help="Replace an earlier export at --out")] = False,
) -> None:
    """Write the dataset in another layout, 4D extras (depth, K, extrinsics, dt labels) kept exact for it."""
    from vla4d_data.interop import libero_layout  # lazy: fast CLI start
    from vla4d_data.render.lerobot_io import OutputExistsError  # lazy: fast CLI start

    if layout != libero_layout.LAYOUT:
        _fail(ValueError(f"unknown layout {layout!r}; available: {libero_layout.LAYOUT}"))
    try:
        summary = libero_layout.export(dataset, out, repo_id=repo_id, overwrite=overwrite)
    except (libero_layout.ExportError, OutputExistsError, OSError) as err:
        _fail(err)
    console.print(
        f"[green]{summary.output}[/green]: {summary.episodes} episodes, {summary.frames} frames in the"
        f" {layout} layout",
        highlight=False,
    )


@app.command(
    "lerobot-eval", context_settings={"allow_extra_args": True, "ignore_unknown_options": True}
)
def lerobot_eval(ctx: typer.Context) -> None:
    """LeRobot's lerobot-eval (e.g. --env.type=libero --policy.path=...), offline: LIBERO's config and assets
    prepared as for vla4d's own environments; every argument is passed on unchanged."""
    from vla4d_data.interop import lerobot_eval as lerobot_eval_mod  # lazy: fast CLI start

    lerobot_eval_mod.run(list(ctx.args))


@app.command("lerobot-features")
def lerobot_features(
    dataset: Annotated[Path, typer.Argument(help="vla4d dataset")],
) -> None:
    """Print the JSON for lerobot-train's --policy.input_features: the RGB views and observation.state
    (LeRobot would otherwise feed the depth videos to RGB backbones)."""
    from vla4d_data.interop import policy_input_features  # lazy: fast CLI start

    try:
        feats = policy_input_features(dataset)
    except (FileNotFoundError, ValueError) as err:
        _fail(err)
    print(json.dumps(feats))


@app.command()
def preview(
    dataset: Annotated[Path, typer.Argument(help="Local LeRobot dataset root")],
    episode: Annotated[int, typer.Option(help="Episode index")] = 0,
    out: Annotated[Path, typer.Option(help="Output folder")] = Path("out/preview"),
) -> None:
    """Write an MP4 of every view beside its depth, a PNG contact sheet with the end-effector path and, with
    depth,
    a PNG of the views' depth back-projected into the world frame."""
    from vla4d_data.inspect import preview as pv  # lazy: fast CLI start

    try:
        paths = pv.run(pv.PreviewConfig(dataset=dataset, episode=episode, out=out))
    except (ValueError, FileNotFoundError) as err:
        _fail(err)
    console.print("wrote " + ", ".join(str(p) for p in paths.values()))


@app.command()
def push(
    dataset: Annotated[Path, typer.Argument(help="Local LeRobot dataset root (holds meta/info.json)")],
    repo_id: Annotated[str, typer.Argument(help="Dataset repo on the hub, namespace/name")],
    endpoint: Annotated[
        str | None, typer.Option(help="Hub URL (default $HF_ENDPOINT, else huggingface.co)")
    ] = None,
    revision: Annotated[
        str | None, typer.Option(help="Branch to push to (created if missing); default main")
    ] = None,
    private: Annotated[bool, typer.Option(help="Create the repo private")] = False,
    license: Annotated[str, typer.Option(help="License id for the dataset card")] = "apache-2.0",
    tag: Annotated[
        bool, typer.Option(help="Tag the commit with the LeRobot codebase version (main only)")
    ] = True,
    retries: Annotated[int, typer.Option(help="Attempts per hub step on connection errors / 5xx")] = 4,
    files_per_commit: Annotated[
        int,
        typer.Option(
            help="Files per commit (the Hub wants < 100); meta/info.json and the card go in the last one"
        ),
    ] = 75,
) -> None:
    """Publish a dataset (and its generated card) to a Hugging Face Hub. Token: $HF_TOKEN or `hf auth login`.
    A push that stopped part way is resumed by running it again."""
    from vla4d_data.publish import hub  # lazy: fast CLI start

    try:
        cfg = hub.PushConfig(
            dataset=dataset,
            repo_id=repo_id,
            endpoint=endpoint,
            revision=revision,
            private=private,
            license=license,
            tag_version=tag,
            retries=retries,
            files_per_commit=files_per_commit,
        )
        r = hub.push(cfg)
    except (hub.HubError, ValueError, OSError) as err:
        _fail(err)
    console.print(
        f"pushed {r.files} files ({r.changed_bytes} bytes changed, {len(r.deleted)} deleted) to {r.url}"
        f" @ {r.revision} in {r.commits} commit(s), head {r.commit}" + (f", tag {r.tag}" if r.tag else ""),
        markup=False,
        highlight=False,
    )


@app.command()
def pull(
    repo_id: Annotated[str, typer.Argument(help="Dataset repo on the hub, namespace/name")],
    out: Annotated[Path, typer.Option(help="Folder to download into (new, or an earlier pull to resume)")],
    endpoint: Annotated[
        str | None, typer.Option(help="Hub URL (default $HF_ENDPOINT, else huggingface.co)")
    ] = None,
    revision: Annotated[str | None, typer.Option(help="Branch, tag or commit; default main")] = None,
    retries: Annotated[int, typer.Option(help="Attempts per hub step on connection errors / 5xx")] = 4,
) -> None:
    """Download a dataset from a Hugging Face Hub and verify every file's hash against the hub's."""
    from vla4d_data.publish import hub  # lazy: fast CLI start

    try:
        r = hub.pull(
            hub.PullConfig(repo_id=repo_id, out=out, endpoint=endpoint, revision=revision, retries=retries)
        )
    except (hub.HubError, ValueError, OSError) as err:
        _fail(err)
    console.print(
        f"pulled {r.files} files ({r.bytes} bytes, hashes verified) of {r.repo_id} @ {r.revision}"
        f" (commit {r.commit}) into {r.out}",
        markup=False,
        highlight=False,
    )
    if r.behind_tag:
        console.print(f"warning: {r.behind_tag}", markup=False, highlight=False)
    if r.extra_files:
        console.print(
            f"note: {len(r.extra_files)} local files are not in this commit (left by an earlier pull)",
            markup=False,
            highlight=False,
        )


def _render_options(
    camera, height, width, fps, replay, drop_noops, max_state_error, depth, reflection
) -> dict:
    """The RenderOptions fields `render` and `build` share, as RenderConfig / BuildConfig keyword arguments
    (both check them once, in RenderOptions)."""
    return {
        "cameras": tuple(camera) if camera else sim.DEFAULT_CAMERAS, "height": height, "width": width,
        "fps": fps, "replay": replay, "drop_noops": drop_noops, "max_state_error": max_state_error,
        "depth": depth, "reflection": reflection,
    }


@app.command()
def render(
    inputs: Annotated[list[Path], typer.Argument(help="LIBERO *_demo.hdf5 files or folders holding them")],
    output: Annotated[Path, typer.Option(help="Dataset root to create (must not hold another dataset)")],
    repo_id: Annotated[
        str, typer.Option(help="LeRobot repo id recorded in the dataset")
    ] = "vla4d/libero_rendered",
    camera: CameraOpt = None,
    height: HeightOpt = 128,
    width: WidthOpt = 128,
    fps: FpsOpt = CONTROL_FREQ_HZ,
    replay: ReplayOpt = "states",
    drop_noops: DropNoopsOpt = True,
    max_state_error: MaxStateErrorOpt = None,
    depth: DepthOpt = True,
    reflection: ReflectionOpt = True,
    max_demos: Annotated[int | None, typer.Option(help="Render at most this many demos")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace a dataset vla4d wrote at --output")] = False,
) -> None:
    """Re-render LIBERO demos at a fixed frequency into one LeRobot v3.0 dataset (RGB, depth, cameras)."""
    from vla4d_data.render import renderer as rd  # lazy: fast CLI start
    from vla4d_data.render.config import RenderConfig  # lazy: fast CLI start

    try:
        cfg = RenderConfig(
            inputs=tuple(inputs),
            output=output,
            repo_id=repo_id,
            max_demos=max_demos,
            overwrite=overwrite,
            **_render_options(
                camera, height, width, fps, replay, drop_noops, max_state_error, depth, reflection
            ),
        )
        report = rd.run(cfg)
    except RENDER_ERRORS as err:
        _fail(err)
    except rd.RenderError as err:
        console.print(f"[yellow]{err.report.summary()}[/yellow]", highlight=False)
        for d in err.report.dropped:
            console.print(
                f"  dropped {d['file']} {d['demo'] or ''} ({d['kind']}): {d['reason']}", markup=False
            )
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=1) from None
    console.print(f"[green]{output}[/green]: {report.summary()}", highlight=False)
    for d in report.dropped:
        console.print(f"  dropped {d['file']} {d['demo'] or ''} ({d['kind']}): {d['reason']}", markup=False)


@app.command()
def build(
    input: Annotated[Path, typer.Option(help="Folder of LIBERO files <suite>/<task>_demo.hdf5")] = Path(
        "data/demos"
    ),
    output: Annotated[Path, typer.Option(help="Merged dataset root (built in <output>.partial)")] = Path(
        "data/vla4d_libero"
    ),
    work_dir: Annotated[Path | None, typer.Option(help="Shards and markers (default <output>.work)")] = None,
    suite: Annotated[list[str] | None, typer.Option(help="Suites (repeatable); default all four")] = None,
    task: Annotated[
        list[str] | None, typer.Option(help="Task indices or names (repeatable); default all")
    ] = None,
    demos_per_task: Annotated[
        int | None, typer.Option(help="First N demos of each file; default all")
    ] = None,
    shard_size: Annotated[int, typer.Option(help="Demos per shard")] = 10,
    workers: Annotated[
        int, typer.Option(help="Rendering processes (~2 GB and one core each); 0 = one per CPU")
    ] = 0,
    gl_threads: Annotated[
        int,
        typer.Option(
            help="llvmpipe rasteriser threads per process (LP_NUM_THREADS; 0 = llvmpipe's default, one per "
                 "CPU)"
        ),
    ] = 1,
    engine: Annotated[str, typer.Option(help="'local' (processes) or 'ray'")] = "local",
    address: Annotated[
        str | None, typer.Option(help="Ray cluster address (default: a local instance)")
    ] = None,
    repo_id: Annotated[str, typer.Option(help="LeRobot repo id recorded in the dataset")] = "vla4d/libero",
    camera: CameraOpt = None,
    height: HeightOpt = 128,
    width: WidthOpt = 128,
    fps: FpsOpt = CONTROL_FREQ_HZ,
    replay: ReplayOpt = "states",
    drop_noops: DropNoopsOpt = True,
    max_state_error: MaxStateErrorOpt = None,
    depth: DepthOpt = True,
    reflection: ReflectionOpt = True,
    encoder_threads: Annotated[
        int, typer.Option(help="Threads per video encoder (pinned: byte-identical output)")
    ] = 1,
    overwrite: Annotated[
        bool, typer.Option(help="Replace a different dataset vla4d built at --output")
    ] = False,
    manifest_out: Annotated[
        Path | None,
        typer.Option(
            help="Write the per-task manifest here [default: <output>.manifest.json, none with "
                 "--check-manifest]"
        ),
    ] = None,
    check_manifest: Annotated[
        Path | None, typer.Option(help="Fail with a diff if the result differs from it")
    ] = None,
    scope: Annotated[str | None, typer.Option(help="What this run covers, stored in the manifest")] = None,
    status: Annotated[
        bool,
        typer.Option(
            "--status",
            help="Render nothing: show shards done per suite, their measured cost and the cost left",
        ),
    ] = False,
) -> None:
    """Render LIBERO demos in resumable shards (local processes or Ray) and merge them into one LeRobot
    dataset.

    A killed run resumes with only its unfinished shards; the result has the same bytes for any number of
    workers. Writes a per-task manifest (counts, content hashes); --check-manifest compares against a
    checked-in one.
    """
    from vla4d_data.build import pipeline as pl  # lazy: fast CLI start
    from vla4d_data.build import plan as build_plan  # lazy: fast CLI start
    from vla4d_data.build.manifest import ManifestMismatch  # lazy: fast CLI start

    if manifest_out is None and check_manifest is None:
        # Beside the output, never the checked-in manifests/dataset.json (only `make render` writes that
        # one): a subset build must not replace the full run's manifest.
        manifest_out = output.with_name(output.name + ".manifest.json")
    try:
        cfg = build_plan.BuildConfig(
            input=input,
            output=output,
            work_dir=work_dir,
            suites=tuple(suite) if suite else sim.SUITES,
            tasks=tuple(task or ()),
            demos_per_task=demos_per_task,
            shard_size=shard_size,
            workers=workers,
            gl_threads=gl_threads or None,
            engine=engine,
            address=address,
            repo_id=repo_id,
            **_render_options(
                camera, height, width, fps, replay, drop_noops, max_state_error, depth, reflection
            ),
            encoder_threads=encoder_threads,
            overwrite=overwrite,
            manifest_out=manifest_out,
            check_manifest=check_manifest,
            scope=scope,
        )
        if status:
            console.print(pl.format_status(pl.status(cfg)), markup=False, highlight=False)
            return
        summary = pl.run(cfg)
    except RENDER_ERRORS as err:
        _fail(err)
    except build_plan.BuildError as err:
        console.print(pl.format_summary(err.summary), markup=False, highlight=False)
        for sid, tb in err.summary.get("failures", {}).items():
            console.print(
                f"shard {sid} failed: {tb.splitlines()[-1] if tb else ''}", markup=False, highlight=False
            )
        console.print(f"[red]error:[/red] {err}", highlight=False)
        raise typer.Exit(code=1) from None
    except ManifestMismatch as err:
        console.print(f"[red]manifest check failed:[/red] {err}", highlight=False)
        raise typer.Exit(code=1) from None
    console.print(pl.format_summary(summary), markup=False, highlight=False)
    console.print(
        f"[green]{output}[/green]: complete"
        + (f"; manifest {summary['manifest']}" if "manifest" in summary else "")
        + _manifest_check_line(summary),
        highlight=False,
    )


manifest_app = typer.Typer(help="Per-task manifests of `vla4d build` outputs.", no_args_is_help=True)
app.add_typer(manifest_app, name="manifest")


@manifest_app.command("combine")
def manifest_combine(
    parts: Annotated[list[Path], typer.Argument(help="Manifests of builds of different tasks (vla4d build)")],
    out: Annotated[Path, typer.Option(help="Write the combined manifest here")],
    base: Annotated[
        Path | None,
        typer.Option(
            help="An older manifest whose entries are kept for the tasks no part covers (frames and hashes "
                 "set to "
            "null when it was made with other versions)"
        ),
    ] = None,
    scope: Annotated[
        str | None, typer.Option(help="What the combined manifest covers (default: a summary)")
    ] = None,
) -> None:
    """One manifest from the builds of a dataset made in pieces (e.g. task by task into one --work-dir).

    The parts must share config and versions; an entry measured on another machine than the combined
    manifest's platform (the base's, else the first part's) records its own. `make render` writes the whole
    manifest itself; this is for the checked-in manifest while a full build is still under way, or for
    datasets built as pieces.
    """
    from vla4d_data.build import manifest as pm  # lazy: fast CLI start

    try:
        combined = pm.combine(parts, base=base, scope=scope)
    except (ValueError, FileNotFoundError) as err:
        _fail(err)
    pm.write_json(combined, out)
    full = sum(map(pm.is_full, combined["tasks"].values()))
    t = combined["totals"]
    console.print(
        f"[green]{out}[/green]: {t['tasks']} tasks ({full} with every field), {t['episodes']} episodes, "
        + (f"{t['frames']} frames" if t["frames"] is not None else "frames not known for every task"),
        highlight=False,
    )


def _manifest_check_line(summary: dict) -> str:
    if summary.get("manifest_check") != "passed":
        return ""
    outside = summary.get("manifest_tasks_outside_run", 0)
    partial = summary.get("manifest_tasks_partial", 0)
    return (
        f", manifest check passed ({summary['manifest_tasks_checked']} task(s) compared"
        + (f"; {partial} of them with fields missing in the manifest: the rest compared" if partial else "")
        + (f"; {outside} task(s) of the manifest not in this run's selection)" if outside else ")")
    )


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    main()

"""Re-render LIBERO demonstrations at a fixed frequency into one LeRobot v3.0 dataset (``vla4d render``).

Each demo is restored from its own ``model_xml`` and ``states`` (LIBERO's benchmark init files do not
match the demos) and rendered from the restored state at every kept step, which is exact: the frame, the
proprioception and the camera matrices all describe the recorded state (robosuite's ``env.step``
observations lag by a physics substep). See :class:`~vla4d_data.render.config.RenderConfig` for the modes.

In ``actions`` mode every recorded action is executed (so the per-step state error against the recording
is measured at every step) and the no-op frames are dropped afterwards; OpenVLA instead skipped executing
the no-ops, which changes the physics it replays.

Cleaning (no-op removal, failed replays, rejected demos) is counted in the run report
(``meta/vla4d/report.json``); every dropped demo is listed with its reason.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_data import schema as C
from vla4d_data import sim
from vla4d_data.render import lerobot_io
from vla4d_data.render.actions import compose_actions, plan_frames, plan_substep_frames
from vla4d_data.render.config import RenderConfig
from vla4d_data.render.episode import CameraTrack, RenderedEpisode
from vla4d_data.render.report import RunReport
from vla4d_data.sources.libero_hdf5 import Demo, DemoFile, DemoFormatError, demo_content_hash, open_demo_file

logger = logging.getLogger(__name__)

LIBERO_STATE_ERROR_WARN = 0.01  # LIBERO's replay script warns above this state-error norm

# Failures of one demo that must not stop the others. Anything else (TypeError, AttributeError: bugs, or
# failures writing the dataset) propagates.
_DEMO_ERRORS = (DemoFormatError, sim.SimError, ValueError, OSError)


class RenderError(RuntimeError):
    """The run finished but some demos failed (see the report), or nothing could be rendered.

    Attributes:
        report: the run's :class:`RunReport` (also written into the dataset).
    """

    def __init__(self, message: str, report: RunReport) -> None:
        super().__init__(message)
        self.report = report


class DemoDropped(Exception):
    """A demo is removed from the output, for a reason that goes in the report."""

    def __init__(self, kind: str, reason: str, **details: Any) -> None:
        super().__init__(reason)
        self.kind = kind
        self.reason = reason
        self.details = details


def restore(env: sim.LiberoSim, demo: Demo) -> None:
    """Rebuilds the scene from the demo's own model and restores ``states[0]``."""
    env.reset_from_xml(demo.model_xml, demo.states[0])


def replay_actions(
    env: sim.LiberoSim, demo: Demo, capture: dict[int, list[int]] | None = None
) -> tuple[np.ndarray, np.ndarray, bool, dict[tuple[int, int], np.ndarray]]:
    """Re-simulates a demo's actions from ``states[0]`` (physics only, no rendering).

    ``capture`` maps a control step t to physics substeps r (1 .. 24) whose states to keep as well.

    Returns:
        (states (T, D) before each action, state error (T - 1,) against the recorded states, success,
        {(t, r): state r substeps into step t}).
    """
    restore(env, demo)
    T = demo.num_samples
    capture = capture or {}
    states = np.empty_like(np.asarray(demo.states, dtype=np.float64))
    err = np.empty(T - 1)
    sub: dict[tuple[int, int], np.ndarray] = {}
    for t in range(T):
        states[t] = env.get_state()
        if t > 0:
            err[t - 1] = np.linalg.norm(states[t] - demo.states[t])  # LIBERO's replay-check metric
        if capture.get(t):
            for r, st in env.step_capture(demo.actions[t], capture[t]).items():
                sub[(t, r)] = st
        else:
            env.step(demo.actions[t])
    return states, err, env.check_success(), sub


def _max_error(state_error: np.ndarray) -> float:
    """Largest per-step replay state error (0 for a one-step demo, which has no step to compare)."""
    return float(state_error.max()) if state_error.size else 0.0


def render_demo(env: sim.LiberoSim, demo: Demo, cfg: RenderConfig) -> RenderedEpisode:
    """Renders one demo at ``cfg.fps`` with ``cfg.replay``; ``env`` must be built for the demo's task.

    Raises:
        DemoDropped: all steps are no-ops, too few frames for depth video, or (actions mode) the replay does
        not
            end in success.
        ValueError / sim.SimError: the demo does not fit the scene (wrong state size, broken model).
    """
    # The action column, its no-ops and its composition come from the demo's labels (``Demo.labels``: the
    # expert's own commands in noise-injected demos, else the executed actions); physics replays the executed.
    substeps = None
    if cfg.substeps_per_frame is not None:  # above the control rate: frames at physics substeps
        splan = plan_substep_frames(
            demo.labels, cfg.substeps_per_frame, env.substeps_per_control, cfg.drop_noops
        )
        frame_steps, substeps, num_noops = splan.steps, splan.substeps, splan.num_noops
        action, clipped = np.asarray(demo.labels, dtype=np.float32)[frame_steps], 0  # the action in force
    else:
        plan = plan_frames(demo.labels, cfg.stride, cfg.drop_noops)
        frame_steps, num_noops = plan.steps, plan.num_noops
        action, clipped = compose_actions(demo.labels, plan.windows)
    if len(frame_steps) == 0:
        raise DemoDropped("all_noops", f"all {demo.num_samples} steps are no-ops")
    if cfg.depth and len(frame_steps) < lerobot_io.MIN_DEPTH_FRAMES:
        raise DemoDropped(
            "too_short",
            f"{len(frame_steps)} frame(s) after cleaning at {cfg.fps} fps: LeRobot's depth "
            f"video needs at least {lerobot_io.MIN_DEPTH_FRAMES} per episode",
        )
    state_error, success = None, None
    if cfg.replay == "actions":
        capture: dict[int, list[int]] = {}
        if substeps is not None:
            for t, r in zip(frame_steps.tolist(), substeps.tolist(), strict=True):
                if r:
                    capture.setdefault(t, []).append(r)
        states, state_error, success, sub_states = replay_actions(env, demo, capture)
        worst = _max_error(state_error)
        if not success:
            raise DemoDropped(
                "replay_failed",
                f"action replay did not end in task success (max state error {worst:.4g})",
                max_state_error=worst,
            )
        if cfg.max_state_error is not None and worst > cfg.max_state_error:
            step = int(np.argmax(state_error > cfg.max_state_error)) + 1  # the first step past it
            raise DemoDropped(
                "replay_diverged",
                f"action replay diverged: state error {state_error[step - 1]:.4g} at step {step} > "
                f"max_state_error {cfg.max_state_error:g} (max {worst:.4g})",
                max_state_error=worst,
                step=step,
            )
    else:
        states, sub_states = np.asarray(demo.states), {}
        restore(env, demo)
    if substeps is None:
        frame_states = [states[s] for s in frame_steps]
    else:
        frame_states = [
            states[t] if r == 0 else sub_states[(t, r)]
            for t, r in zip(frame_steps.tolist(), substeps.tolist(), strict=True)
        ]
    F = len(frame_steps)
    rgb: dict[str, list] = {c: [] for c in cfg.cameras}
    depth: dict[str, list] = {c: [] for c in cfg.cameras}
    Ks: dict[str, list] = {c: [] for c in cfg.cameras}
    Ts: dict[str, list] = {c: [] for c in cfg.cameras}
    state = np.empty((F, C.STATE_DIM))
    joints = np.empty((F, 7))
    sim_time = np.empty(F)
    for j, st in enumerate(frame_states):
        env.set_state(st)
        for cam, f in env.render(cfg.cameras).items():
            rgb[cam].append(f.rgb)
            depth[cam].append(f.depth)
            Ks[cam].append(f.K)
            Ts[cam].append(f.T_world_cam)
        p = env.proprio()
        state[j] = p.state()
        joints[j] = p.joint_pos
        sim_time[j] = env.data.time
    views = {
        c: CameraTrack(
            rgb=np.stack(rgb[c]),
            depth=np.stack(depth[c]) if cfg.depth else None,
            K=np.stack(Ks[c]),
            T_world_cam=np.stack(Ts[c]),
        )
        for c in cfg.cameras
    }
    return RenderedEpisode(
        views=views,
        state=state,
        joint_pos=joints,
        sim_time=sim_time,
        action=action,
        source_steps=frame_steps,
        num_noops=num_noops,
        num_clipped=clipped,
        init_state=np.asarray(demo.states[0]),
        model_xml=demo.model_xml,
        state_error=state_error,
        replay_success=success,
        source_substeps=substeps,
    )


# --------------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------------


def find_demo_files(inputs: tuple[Path, ...]) -> list[Path]:
    """Expands folders into their ``*.hdf5`` files (sorted); every named file must exist.

    Raises:
        FileNotFoundError: an input does not exist, or a folder holds no ``.hdf5`` file.
    """
    files: list[Path] = []
    for p in inputs:
        if p.is_dir():
            found = sorted(p.rglob("*.hdf5"))
            if not found:
                raise FileNotFoundError(f"input folder {p} holds no *.hdf5 demo files")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"input {p} does not exist (pass LIBERO *_demo.hdf5 files or folders)")
    seen: set[Path] = set()
    return [f for f in files if not (f.resolve() in seen or seen.add(f.resolve()))]


def task_for(demo_file: DemoFile) -> sim.TaskSpec:
    """The LIBERO task a demo file was recorded in, from its BDDL file name (suite folder + file name).

    Raises:
        sim.SimError: no task, or several, match.
    """
    name = Path(demo_file.bddl_file_name)
    matches = [t for t in sim.list_tasks() if Path(t.bddl_file).name == name.name]
    if len(matches) > 1:
        matches = [t for t in matches if t.suite == name.parent.name]
    if len(matches) != 1:
        what = "no" if not matches else f"{len(matches)}"
        raise sim.SimError(f"{what} LIBERO task matches bddl_file_name {str(name)!r} of {demo_file.path}")
    return matches[0]


# --------------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------------


def _demo_results(path: Path, report: RunReport) -> Iterator[tuple[DemoFile, str, Demo | DemoFormatError]]:
    try:
        demo_file = open_demo_file(path)
    except DemoFormatError as exc:
        report.drop(path, None, "unreadable_file", f"{_describe(exc.key)}: {exc.reason}")
        return
    with demo_file:
        report.episodes_in += len(demo_file)
        for key, result in demo_file.iter_results():
            yield demo_file, key, result


def _drop_bad_demo(report: RunReport, path: Path, key: str, exc: DemoFormatError) -> None:
    # values a recording should not hold (NaN, out of range) are cleaned away; a broken file is an error
    kind = "invalid_actions" if exc.key == "actions" and exc.values else "corrupt_demo"
    report.drop(path, key, kind, f"{_describe(exc.key)}: {exc.reason}")


def _describe(key: str | None) -> str:
    return "demo" if key is None else key


def _provenance(cfg: RenderConfig, path: Path, demo: Demo, ep: RenderedEpisode, versions: dict) -> dict:
    record: dict[str, Any] = {
        C.EP_SOURCE_FILE: str(path),
        C.EP_SOURCE_DEMO: demo.key,
        C.EP_SOURCE_HASH: demo_content_hash(demo),
        C.EP_SOURCE_STEPS: ep.source_steps.tolist(),
        "source_num_steps": demo.num_samples,
        "num_noops": ep.num_noops,
        "image_convention": C.IMAGE_CONVENTION,
        "depth_sample_offset": list(sim.DEPTH_SAMPLE_OFFSET),
        "visual_states": sim.VISUAL_STATE_RULE,  # each frame's site visibility set from its own state
        C.EP_VERSIONS: versions,
        C.EP_RENDER_CONFIG: cfg.to_dict(),
    }
    if demo.expert_actions is not None:
        record[C.EP_ACTION_SOURCE] = "expert_actions"  # the labels (Demo.labels), not the executed actions
    if ep.source_substeps is not None:
        record[C.EP_SOURCE_SUBSTEPS] = ep.source_substeps.tolist()
    if ep.state_error is not None:
        record["replay_state_error"] = ep.state_error.tolist()
        record["replay_success"] = ep.replay_success
    return record


def run(cfg: RenderConfig, *, encoder_threads: int | None = None) -> RunReport:
    """Renders every demo of ``cfg.inputs`` into one LeRobot dataset at ``cfg.output``.

    Bad demos are dropped with their reason (the report lists each); the others still render.
    ``encoder_threads`` is passed to LeRobot's video encoders (see :func:`lerobot_io.create_dataset`).

    Returns:
        The run report (also written to ``<output>/meta/vla4d/report.json``).

    Raises:
        FileNotFoundError: an input is missing (before anything is written).
        lerobot_io.OutputExistsError: the output already holds something else.
        sim.SimError: the simulator cannot be built (no GL, unknown camera): nothing is renamed into place.
        RenderError: after writing the dataset and its report, if any demo failed with an error (not a
            cleaning drop), or if no episode could be rendered.
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    files = find_demo_files(cfg.inputs)
    build = lerobot_io.prepare_output(cfg)
    report = RunReport(files=[str(f) for f in files])
    ds = lerobot_io.create_dataset(cfg, build, encoder_threads)
    sim_cfg = sim.SimConfig(
        cameras=cfg.cameras, height=cfg.height, width=cfg.width, depth=cfg.depth, reflection=cfg.reflection
    )
    versions = sim.versions()
    bar = tqdm(total=None, desc="render", unit="demo", disable=not cfg.progress)
    env: sim.LiberoSim | None = None
    try:
        for path in files:
            if cfg.max_demos is not None and report.episodes_out >= cfg.max_demos:
                break
            task: sim.TaskSpec | None = None
            for demo_file, key, result in _demo_results(path, report):
                if cfg.demo_keys is not None and key not in cfg.demo_keys:
                    report.episodes_in -= 1
                    continue
                if cfg.max_demos is not None and report.episodes_out >= cfg.max_demos:
                    break
                bar.update(1)
                if isinstance(result, DemoFormatError):
                    _drop_bad_demo(report, path, key, result)
                    continue
                report.source_steps_in += result.num_samples
                if task is None:
                    try:
                        task = task_for(demo_file)
                    except sim.SimError as exc:
                        report.drop(path, key, "unknown_task", str(exc))
                        continue
                if env is None or env.task != task:
                    # Not caught: a failed build (no GL, unknown camera) is not about one demo and would fail
                    # every demo the same way.
                    if env is not None:
                        env.close()
                    env = None
                    env = sim.LiberoSim(task, sim_cfg)
                try:
                    t_r = time.perf_counter()
                    ep = render_demo(env, result, cfg)
                    report.render_s += time.perf_counter() - t_r
                except DemoDropped as drop:
                    report.drop(path, key, drop.kind, drop.reason, **drop.details)
                    continue
                except _DEMO_ERRORS as exc:
                    report.drop(path, key, "sim_error", f"{type(exc).__name__}: {exc}")
                    continue
                t_w = time.perf_counter()
                index = lerobot_io.write_episode(
                    ds, ep, cfg, demo_file.language_instruction, _provenance(cfg, path, result, ep, versions)
                )
                report.write_s += time.perf_counter() - t_w
                report.episodes_out += 1
                report.frames_out += ep.num_frames
                report.noops_removed += ep.num_noops
                report.actions_clipped += ep.num_clipped
                entry = {
                    "index": index,
                    "file": str(path),
                    "demo": key,
                    "frames": ep.num_frames,
                    "noops": ep.num_noops,
                    "task": demo_file.language_instruction,
                }
                if ep.state_error is not None:
                    entry["max_state_error"] = _max_error(ep.state_error)
                    entry["flagged"] = entry["max_state_error"] > LIBERO_STATE_ERROR_WARN
                    report.replays_flagged += int(entry["flagged"])
                    if entry["flagged"]:
                        logger.warning(
                            "%s %s: kept, but its action replay drifted (max state error %.4g > %g)",
                            path,
                            key,
                            entry["max_state_error"],
                            LIBERO_STATE_ERROR_WARN,
                        )
                report.episodes.append(entry)
                bar.set_postfix(
                    episodes=report.episodes_out, frames=report.frames_out, dropped=len(report.dropped)
                )
    finally:
        bar.close()
        if env is not None:
            env.close()
    ds.finalize()
    report.wall_s = time.perf_counter() - t0
    lerobot_io.write_json(
        build,
        C.RUN_FILE,
        {
            "config": cfg.to_dict(),
            "versions": versions,
            "files": report.files,
            "features": lerobot_io.features(cfg),
        },
    )
    lerobot_io.write_json(build, C.REPORT_FILE, report.to_dict())
    build.rename(cfg.output)
    logger.info("render: %s", report.summary())
    if report.errors:
        raise RenderError(
            f"{len(report.errors)} demos failed (see {cfg.output / C.REPORT_FILE}): "
            + "; ".join(f"{d['file']}:{d['demo']}: {d['reason']}" for d in report.errors[:5]),
            report,
        )
    if report.episodes_out == 0:
        raise RenderError(f"no episode was rendered (see {cfg.output / C.REPORT_FILE})", report)
    return report

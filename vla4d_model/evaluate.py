"""Closed-loop evaluation of a policy in the real LIBERO environments: success rate and completion time.

LIBERO's protocol (``docs/methods.md``): per task, episodes start from the benchmark's fixed init states
(after a reset seeded by the init state, so that the fixtures the init states do not hold are placed the same
in every run: :data:`EVAL_SEED`); ~10 no-op steps let the objects settle; then the policy runs up to the
suite's step limit (spatial 220, object 280, goal 300, libero_10 520 control steps at 20 Hz) and an episode
succeeds when ``check_success()`` holds after any step. Completion time (CT) is the simulated time from the
policy's first step to success.

The policy is asked for an action, holds its command for the predicted duration dt (rounded to control
steps, at least one, at most ``max_hold`` steps; one step when the model has no dt), checking success after
every step, then observes again. A policy with an action horizon H > 1 executes its H predicted commands in
order for dt (at most H steps; all H when it has no dt): see :func:`plan_hold`. Rendering happens only when
the policy observes (every step for a model with frame history, and for episodes recorded as video), at the
training dataset's resolution.

With ``out``, every finished episode is appended to ``episodes.jsonl`` at once, so a long evaluation that is
killed resumes where it stopped (episodes are deterministic: a resumed run reports what an uninterrupted one
does). ``eval_run.json`` records what the episodes were run with (the checkpoint's hash, suite, step limit,
hold limit); an ``out`` folder that holds another run's episodes is refused rather than mixed in.

Every episode also records how far it got toward the goal's placements (:class:`PlacementTracker`), so that
a summary can tell a missed grasp from a timeout with the bowl over the plate.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vla4d_data import procs, sim
from vla4d_data.inspect.preview import write_mp4
from vla4d_data.render.lerobot_io import write_json
from vla4d_data.schema import CONTROL_FREQ_HZ
from vla4d_model.config import ACTION_CONVENTION, differing_keys
from vla4d_model.lerobot_policy import LeRobotPolicy, is_lerobot_checkpoint
from vla4d_model.placements import PlacementTracker
from vla4d_model.policy import Policy
from vla4d_model.results import format_markdown, plot, summarize

FPS = float(CONTROL_FREQ_HZ)
SETTLE_STEPS = 10
NOOP = np.array([0, 0, 0, 0, 0, 0, -1.0])
# LIBERO's init states hold the joints (qpos), not the fixtures: a stove or cabinet without a joint is
# placed by the reset's random sampler (a few mm of jitter) and set_init_state leaves it there. Unseeded, an
# episode's scene would depend on how many resets its process ran before (the worker count, a resume). Each
# episode's reset is seeded EVAL_SEED + its init state: lerobot-eval's default (seed 1000; episode k of a
# task on one env is init state k), so both harnesses build the same scene.
EVAL_SEED = 1000
DEMO_BASE_SEED = 0  # `make demos` (vla4d_data.sources.demos.DemoConfig.seed): evaluation never starts there


@dataclass(frozen=True)
class EvalConfig:
    checkpoint: Path
    suite: str = "libero_spatial"
    tasks: tuple[int, ...] = ()  # task indices; empty = all 10 of the suite
    episodes: int = 10  # per task: benchmark init states 0..episodes-1 (LIBERO has 50 per task)
    max_steps: int | None = None  # override the suite's step limit (e.g. for a quick check)
    max_hold: int = 20  # most control steps one action is held
    out: Path | None = None  # write results.json/.md/.png and episodes.jsonl (the resume log) here
    video: int = 0
    workers: int = 1  # processes running episodes (0: one per CPU)
    progress: bool = True
    # None: the benchmark's init states (the test). An int S: held-out layouts of vla4d's own, seeded from
    # base seed S as the demos are from theirs (`make demos` uses 0), for model selection without the test.
    layout_seed: int | None = None
    # own layouts only: their BDDL regions widened about their centres (prepare_layout's region_scale; 1.75 =
    # the benchmark init states' spread), to compare policies on layouts spread as the test's are
    layout_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.video < 0:
            raise ValueError(f"video must be >= 0, got {self.video}")
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
        if self.video and self.out is None:
            raise ValueError("video needs an out folder to write the MP4s to")
        if self.layout_seed is not None and self.layout_seed == DEMO_BASE_SEED:
            raise ValueError(f"layout_seed {self.layout_seed} is the demos' base seed: those layouts are the "
                             "training data; give another")
        if not self.layout_scale > 0:
            raise ValueError(f"layout_scale must be > 0, got {self.layout_scale}")
        if self.layout_scale != 1.0 and self.layout_seed is None:
            raise ValueError("layout_scale widens vla4d's own layouts: give a layout_seed too (the "
                             "benchmark's init states are fixed)")


@dataclass
class Episode:
    task: int
    init_state: int
    success: bool
    steps: int  # control steps the policy ran (to success, or the limit)
    completion_time_s: float | None  # simulated seconds to success
    queries: int  # policy calls
    wall_s: float
    # where the wall time went (timings, like wall_s: not part of the outcome)
    physics_s: float | None = None  # reset, settling, control steps, success checks
    render_s: float | None = None  # the cameras' renders
    inference_s: float | None = None  # the policy: preprocessing of observations and the network
    # how far the episode got toward each placement of the goal (``placements.PlacementTracker``; None in logs
    # from before it was recorded): read from the simulator for failure analysis, never shown to the policy
    placements: list[dict[str, Any]] | None = None

TIMING_FIELDS = ("wall_s", "physics_s", "render_s", "inference_s")


def _video_frame(frames: dict[str, sim.CameraFrame], caption: str) -> np.ndarray:
    import cv2

    img = np.concatenate([f.rgb for f in frames.values()], axis=1)
    bar = np.zeros((16, img.shape[1], 3), np.uint8)
    cv2.putText(bar, caption, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([img, bar], axis=0)


def plan_hold(dt: float, horizon: int, max_hold: int, use_dt: bool) -> int:
    """Control steps one policy call runs: dt rounded to steps, at least 1 and at most ``max_hold`` (and, for
    an action chunk of ``horizon`` > 1 commands, at most the chunk). Without dt: one step, or the whole
    chunk."""
    if not use_dt:
        return 1 if horizon == 1 else min(horizon, max_hold)
    cap = max_hold if horizon == 1 else min(horizon, max_hold)
    return int(np.clip(round(dt * FPS), 1, cap))


def start_episode(
    env: sim.LiberoSim, init: int, layout_seed: int | None = None, layout_scale: float = 1.0
) -> None:
    """The protocol's episode start: a reset seeded by the init state (see ``EVAL_SEED``), benchmark init
    state ``init``, ``SETTLE_STEPS`` no-op steps, then a forward so that poses are those of the state reached
    (as training frames were rendered: set_state + forward).

    With ``layout_seed`` S, episode ``init`` starts instead from a layout of vla4d's own, made as the demos'
    are (``prepare_layout``: seeded reset, perturbation within the BDDL regions, settling; then the model
    rebuilt from its own XML), from the seed the demos' attempt ``init`` would have with base seed S, in
    regions widened ``layout_scale`` times."""
    if layout_seed is not None:
        from vla4d_data.sources.demos import attempt_seed
        from vla4d_data.sources.expert.layout import prepare_layout
        from vla4d_data.sources.expert.rollout import PERTURB_SUITES

        seed = attempt_seed(layout_seed, env.task.suite, env.task.index, init)
        rng = np.random.default_rng([seed, 0x5EED])
        prepare_layout(env, seed, rng, perturb=env.task.suite in PERTURB_SUITES, region_scale=layout_scale)
        env.reset_from_xml(env.model_xml(), env.get_state())
        env.forward()
        return
    env.reset(seed=EVAL_SEED + init)
    env.set_init_state(init)
    env.forward()
    for _ in range(SETTLE_STEPS):
        env.step(NOOP)
    env.forward()


def run_episode(
    env: sim.LiberoSim,
    policy: Policy,
    task: sim.TaskSpec,
    init: int,
    limit: int,
    max_hold: int,
    video: list[np.ndarray] | None = None,
    layout_seed: int | None = None,
    layout_scale: float = 1.0,
) -> Episode:
    """One closed-loop episode from benchmark init state ``init``. With ``video`` (a list), a frame is
    appended
    per control step; recording reuses those renders for the policy and does not change what it observes."""
    t0 = time.perf_counter()
    spent = {"physics": 0.0, "render": 0.0, "inference": 0.0}

    def timed(part: str, fn, *args):
        t = time.perf_counter()
        out = fn(*args)
        spent[part] += time.perf_counter() - t
        return out

    timed("physics", start_episode, env, init, layout_seed, layout_scale)
    tracker = PlacementTracker(env)
    policy.reset()
    every_step = policy.cfg.history > 1
    steps = queries = 0
    success = False
    observed_at = -1
    now: dict[str, sim.CameraFrame] | None = None  # the renders of the current state, if made

    def look(caption: str) -> dict[str, sim.CameraFrame]:
        frames = timed("render", env.render)
        if video is not None:
            video.append(
                _video_frame(frames, f"task {task.index} init {init}  t={steps / FPS:.2f} s  {caption}")
            )
        return frames

    def step(cmd: np.ndarray) -> bool:
        env.step(cmd)
        done = env.check_success()  # as LIBERO's own env.step computes it
        env.forward()  # then the current poses for proprioception and cameras (physics unchanged)
        tracker.update()
        return done

    if video is not None:
        now = look("start")
    while steps < limit and not success:
        if observed_at != steps:
            timed("inference", policy.observe, now if now is not None else look(""), steps / FPS)
            observed_at = steps
        cmds, dt = timed("inference", policy.act, env.proprio().state().astype(np.float32), task.language)
        queries += 1
        hold = plan_hold(dt, len(cmds), max_hold, policy.cfg.use_dt)
        for k in range(min(hold, limit - steps)):
            success = timed("physics", step, cmds[min(k, len(cmds) - 1)])
            steps += 1
            now = None
            if video is not None:
                now = look(f"hold {k + 1}/{hold}" + ("  SUCCESS" if success else ""))
            if success:
                break
            if every_step and steps < limit:
                timed("inference", policy.observe, now if now is not None else look(""), steps / FPS)
                observed_at = steps
    return Episode(
        task.index,
        init,
        success,
        steps,
        round(steps / FPS, 3) if success else None,
        queries,
        round(time.perf_counter() - t0, 2),
        *(round(spent[k], 3) for k in ("physics", "render", "inference")),
        placements=tracker.summary(),
    )


EPISODES_FILE = "episodes.jsonl"
RUN_FILE = "eval_run.json"


def checkpoint_sha256(checkpoint: Path) -> str:
    """The hash of what a checkpoint computes: its config (vla4d's policy.json, a LeRobot checkpoint's
    config.json) and its weights."""
    h = hashlib.sha256()
    config = "config.json" if is_lerobot_checkpoint(checkpoint) else "policy.json"
    for name in (config, "model.safetensors"):
        h.update((Path(checkpoint) / name).read_bytes())
    return h.hexdigest()


def run_key(cfg: EvalConfig, sha256: str | None = None) -> dict[str, Any]:
    """What an episode's outcome depends on, besides its task and init state (the resume log's identity);
    ``sha256``: the checkpoint's hash when known (its files need not be at hand)."""
    return {
        "checkpoint_sha256": sha256 or checkpoint_sha256(cfg.checkpoint),
        "suite": cfg.suite,
        "max_steps": cfg.max_steps,
        "max_hold": cfg.max_hold,
        "settle_steps": SETTLE_STEPS,
        "reset_seed": f"{EVAL_SEED} + init state",
        "starts": _starts(cfg),
    }


def _starts(cfg: EvalConfig) -> str:
    if cfg.layout_seed is None:
        return "benchmark init states"
    wide = f", regions x{cfg.layout_scale:g}" if cfg.layout_scale != 1.0 else ""
    return f"layouts seed {cfg.layout_seed}{wide}"


def load_done(out: Path, key: dict[str, Any]) -> dict[tuple[int, int], Episode]:
    """Episodes already run into ``out`` with the same run key; refuses a folder that holds another run's."""
    run_file, log = out / RUN_FILE, out / EPISODES_FILE
    if run_file.exists():
        old = json.loads(run_file.read_text())
        diff = differing_keys(key, old)
        if diff:
            raise ValueError(
                f"{out}: holds the episodes of another evaluation ({run_file}: {', '.join(diff)} "
                f"differ); give another --out or delete that folder"
            )
    elif log.exists():
        raise ValueError(f"{log}: episodes without {RUN_FILE}; give another --out or delete that folder")
    done: dict[tuple[int, int], Episode] = {}
    if log.exists():
        lines = log.read_text().splitlines(keepends=True)
        good, episodes = _parse_log(lines)
        done = {(ep.task, ep.init_state): ep for ep in episodes}
        if len(good) != len(lines):
            log.write_text("".join(good))
    return done


def _parse_log(lines: list[str]) -> tuple[list[str], list[Episode]]:
    """An episode log's lines up to the first torn one, newline-terminated, and their episodes."""
    good, episodes = [], []
    for line in lines:
        try:
            ep = Episode(**json.loads(line))
        except (json.JSONDecodeError, TypeError):
            break  # a line torn by a kill mid-write: it and anything after it are rerun
        good.append(line if line.endswith("\n") else line + "\n")
        episodes.append(ep)
    return good, episodes


def logged_episodes(log: Path) -> list[Episode]:
    """The episodes of an evaluation's ``episodes.jsonl`` as a resume reads them (up to a torn last line)."""
    return _parse_log(log.read_text().splitlines(keepends=True))[1]


def _append(log: Path, ep: Episode) -> None:
    with log.open("a") as fh:
        fh.write(json.dumps(asdict(ep)) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def check_executable(policy: Policy, checkpoint: Path) -> None:
    """Refuses a policy whose commands this evaluation would execute wrongly: one trained on a dataset of
    another frame rate (its commands are deltas per frame of that rate) or another action convention."""
    fps = policy.provenance.get("dataset_fps")
    if fps is not None and float(fps) != FPS:
        raise ValueError(f"{checkpoint}: trained on a {fps:g} fps dataset, but evaluation executes one "
                         f"command per {FPS:g} Hz control step; train on a {FPS:g} fps dataset "
                         f"(vla4d build --fps {FPS:g})")
    convention = policy.provenance.get("action_convention")
    if convention is not None and convention != ACTION_CONVENTION:
        raise ValueError(f"{checkpoint}: its actions follow {convention!r}; this evaluation executes "
                         f"{ACTION_CONVENTION!r}")


def load_policy(checkpoint: Path) -> Policy | LeRobotPolicy:
    """A vla4d checkpoint (``policy.json``) or a LeRobot one (``config.json``, a ``pretrained_model/``)."""
    return LeRobotPolicy(checkpoint) if is_lerobot_checkpoint(checkpoint) else Policy.load(checkpoint)


class Runner:
    """Runs episodes of one checkpoint, keeping the environment of the last task it ran (one per process)."""

    def __init__(
        self,
        checkpoint: Path,
        suite: str,
        max_steps: int | None,
        max_hold: int,
        layout_seed: int | None = None,
        layout_scale: float = 1.0,
    ) -> None:
        self.policy = load_policy(checkpoint)
        self.layout_seed, self.layout_scale = layout_seed, layout_scale
        self.size = self.policy.provenance.get("observation_size", [128, 128])
        # rendered as the training frames were (a policy.json from before this field: LIBERO's look, on)
        self.reflection = bool(self.policy.provenance.get("render_reflection", True))
        self.suite, self.max_steps, self.max_hold = suite, max_steps, max_hold
        self.env: sim.LiberoSim | None = None
        self.task: sim.TaskSpec | None = None

    def run(self, task_index: int, init: int, video_dir: Path | None = None) -> Episode:
        """One episode; with ``video_dir``, also its MP4 (``task<T>_init<I>_<success|failure>.mp4``)."""
        if self.task is None or self.task.index != task_index:
            self.close()
            self.task = sim.get_task(self.suite, task_index)
            self.env = sim.LiberoSim(
                self.task,
                sim.SimConfig(
                    cameras=self.policy.cfg.cameras,
                    height=self.size[0],
                    width=self.size[1],
                    reflection=self.reflection,
                ),
            )
        video: list[np.ndarray] | None = [] if video_dir is not None else None
        ep = run_episode(
            self.env,
            self.policy,
            self.task,
            init,
            self.max_steps or self.task.step_limit,
            self.max_hold,
            video,
            self.layout_seed,
            self.layout_scale,
        )
        if video_dir is not None:
            video_dir.mkdir(parents=True, exist_ok=True)
            write_mp4(
                video,
                video_dir / f"task{task_index}_init{init}_{'success' if ep.success else 'failure'}.mp4",
                FPS,
            )
        return ep

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
        self.env = self.task = None


_RUNNER: Runner | None = None  # a pool worker's runner


def _init_worker(parent: int, args: tuple) -> None:
    import torch

    procs.die_with_parent(parent)
    procs.set_gl_threads(1)  # one llvmpipe thread per process, as vla4d build's workers
    torch.set_num_threads(1)
    global _RUNNER
    _RUNNER = Runner(*args)


def _run_in_worker(task_index: int, init: int, video_dir: Path | None) -> Episode:
    assert _RUNNER is not None
    return _RUNNER.run(task_index, init, video_dir)


def episode_order(tasks: list[int], episodes: int) -> list[tuple[int, int]]:
    """The order episodes run in: init state by init state, every task at each, so that an evaluation stopped
    part way (a session's end, a kill) has covered all tasks evenly and its running rate is not one task's."""
    return [(t, i) for i in range(episodes) for t in tasks]


def evaluate(cfg: EvalConfig) -> dict[str, Any]:
    """Runs the closed-loop evaluation; returns (and with ``out`` writes) the per-episode results and summary.

    Episodes run in ``workers`` processes (1: in this process); each is deterministic, so the results do not
    depend on the worker count or on resuming."""
    from tqdm import tqdm

    tasks = [sim.get_task(cfg.suite, t) for t in (cfg.tasks or range(10))]
    policy = load_policy(cfg.checkpoint)  # fails here, before any environment
    if isinstance(policy, Policy):
        check_executable(policy, cfg.checkpoint)
    done: dict[tuple[int, int], Episode] = {}
    if cfg.out is not None:
        key = run_key(cfg)
        done = load_done(cfg.out, key)
        cfg.out.mkdir(parents=True, exist_ok=True)
        write_json(cfg.out, RUN_FILE, key)  # atomic: a torn record would block every resume
    wanted = [(t.index, i) for t in tasks for i in range(cfg.episodes)]
    results = {k: done[k] for k in wanted if k in done}
    todo = [k for k in episode_order([t.index for t in tasks], cfg.episodes) if k not in done]
    videos = cfg.out / "videos" if cfg.out is not None else None
    bar = tqdm(total=len(wanted), initial=len(results), desc=f"eval {cfg.suite}", disable=not cfg.progress)

    def finished(k: tuple[int, int], ep: Episode) -> None:
        results[k] = ep
        if cfg.out is not None:
            _append(cfg.out / EPISODES_FILE, ep)
        bar.set_postfix(
            success=f"{sum(e.success for e in results.values())}/{len(results)}",
            resumed=len(wanted) - len(todo),
        )
        bar.update(1)

    args = (cfg.checkpoint, cfg.suite, cfg.max_steps, cfg.max_hold, cfg.layout_seed, cfg.layout_scale)
    workers = min(cfg.workers or procs.cpu_count(), max(len(todo), 1))
    if workers <= 1:
        import torch

        # One torch thread, as each worker process runs: the same float kernels whatever the worker count, and
        # faster (1.7x, benchmarks/policy_call_threads.py: a 1M-parameter network gains nothing from more
        # threads, and spinning ones slow the renderer).
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        runner = Runner(*args)
        try:
            for t, i in todo:
                finished((t, i), runner.run(t, i, videos if i < cfg.video else None))
        finally:
            runner.close()
            torch.set_num_threads(threads)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context("spawn"),
            initializer=_init_worker,
            initargs=(os.getpid(), args),
        ) as pool:
            futures = {
                pool.submit(_run_in_worker, t, i, videos if i < cfg.video else None): (t, i) for t, i in todo
            }
            try:
                for fut in as_completed(futures):
                    finished(futures[fut], fut.result())
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    bar.close()
    episodes = [results[k] for k in wanted]
    result = {
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()},
        "summary": summarize(episodes),
        "episodes": [asdict(e) for e in episodes],
    }
    if cfg.out is not None:
        (cfg.out / "results.json").write_text(json.dumps(result, indent=1) + "\n")
        (cfg.out / "results.md").write_text(format_markdown(result))
        plot(result, cfg.out / "results.png")
    return result

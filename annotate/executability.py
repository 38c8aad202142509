"""Executability of action chunks: does holding each chunk's mean action reproduce the demonstration?

A measurement, not one of the pure chunking algorithms: it drives the simulator (through the
`vla4d_data.sim` boundary). For one LIBERO-format demo (actions (T, 7), states (T, D), model XML):

1. Replay the recorded states (set_state per step) to read the recorded end-effector path and the
   joint velocities the chunking methods need.
2. Drop no-op steps with OpenVLA's rule, as the renderer does (`vla4d_data.render.actions.noop_mask`);
   the chunking runs on the K kept steps at 20 Hz (fps 20: one kept step per frame).
3. For each method, chunk the kept steps, then restore states[0] from the demo's own model and execute
   open loop, for every chunk, its single constant command (`annotate.chunk_actions`: mean spatial delta
   of the chunk's kept steps, the chunk's gripper command) for the chunk's step count.
4. Baselines that separate chunking error from replay drift: "recorded" executes all T recorded actions
   as they are, "kept" executes the K kept actions one by one (no-op removal without chunking).

Metrics per execution: task success, end-effector path error against the recorded path (Euclidean, mm)
at corresponding steps (executed step i <-> recorded step kept[i]; for "recorded", step t <-> t), number
of chunks, frames per chunk, mean dt.

Success is LIBERO's evaluation rule: `check_success()` after every step, success if it holds at any step
of the plan or of up to `hold_steps` extra steps that hold the pose (zero spatial delta, last gripper
command). The extra steps are there because a plan without no-ops has K < T steps: the recorded demo
spent the no-op steps letting the gripper close or objects settle, and evaluation would give a policy
that time too (LIBERO's step limits are ~1.5-2x a demo's length). `success_in_plan` reports the strict
count (no extra steps).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from annotate.chunking.labels import chunk_actions, chunk_lengths
from annotate.chunking.methods import METHODS, ChunkConfig, compute_starts
from vla4d_data import sim
from vla4d_data.render.actions import noop_mask
from vla4d_data.schema import CONTROL_FREQ_HZ

FPS = float(CONTROL_FREQ_HZ)  # with no-ops removed, each kept step is one frame
BASELINES: tuple[str, ...] = ("recorded", "kept")


@dataclass(frozen=True)
class Variant:
    """One chunking method with its settings, under a label for tables (e.g. "trend[angle=15]")."""

    label: str  # name in tables and JSON
    method: str  # a key of annotate.METHODS
    config: ChunkConfig | None = None  # None: the method's defaults

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        if self.label in BASELINES:
            raise ValueError(f"label {self.label!r} is reserved for a baseline; pick another")
        want = METHODS[self.method]
        if self.config is not None and not isinstance(self.config, want):
            raise TypeError(f"{self.label}: method {self.method!r} takes a {want.__name__}")


@dataclass(frozen=True)
class ExecConfig:
    """How executions are run and scored."""

    hold_steps: int = 20  # extra pose-holding steps after a plan in which success may still occur
    drop_noops: bool = True  # apply OpenVLA's no-op rule before chunking (as the renderer does)

    def __post_init__(self) -> None:
        if self.hold_steps < 0:
            raise ValueError(f"hold_steps must be >= 0, got {self.hold_steps}")


@dataclass(frozen=True)
class RecordedPath:
    """What the recorded states say, per recorded step t (the state before action t)."""

    eef_pos: np.ndarray  # (T, 3) metres, world frame
    eef_quat: np.ndarray  # (T, 4) (x, y, z, w)
    joint_vel: np.ndarray  # (T, 7) rad/s
    kept: np.ndarray  # (K,) int64 indices of the steps the no-op rule keeps


@dataclass(frozen=True)
class Plan:
    """An open-loop action sequence and the recorded steps its executed steps are compared with."""

    label: str
    actions: np.ndarray  # (N, 7) one command per control step
    ref_steps: np.ndarray  # (N,) recorded step index matched to executed step i (state before each)
    lengths: np.ndarray  # (n_chunks,) steps per chunk (all ones for the baselines)


@dataclass
class Execution:
    """The scored outcome of one plan."""

    label: str
    steps: int  # control steps in the plan (without hold steps)
    success: bool  # check_success held at some step of the plan or of the hold steps
    success_in_plan: bool  # ... within the plan's own steps
    success_step: int | None  # 1-based step count at the first success (plan steps, then hold steps)
    path_err_mean_mm: float  # mean ||executed - recorded|| eef position over the plan's steps
    path_err_max_mm: float
    final_err_mm: float  # error at the plan's last step
    max_err_step: int  # executed step index where the error peaks (where a method goes wrong)
    n_chunks: int
    frames_per_chunk: float
    mean_dt: float  # seconds per chunk (frames / 20 Hz)
    extra: dict = field(default_factory=dict)


def recorded_path(
    env: sim.LiberoSim, states: np.ndarray, actions: np.ndarray, cfg: ExecConfig
) -> RecordedPath:
    """Reads eef pose and joint velocities at every recorded state (set_state, no physics step)."""
    T = len(states)
    pos, quat, vel = np.empty((T, 3)), np.empty((T, 4)), np.empty((T, 7))
    for t in range(T):
        env.set_state(states[t])
        p = env.proprio()
        pos[t], quat[t], vel[t] = p.eef_pos, p.eef_quat, p.joint_vel
    drop = noop_mask(actions) if cfg.drop_noops else np.zeros(T, dtype=bool)
    kept = np.flatnonzero(~drop).astype(np.int64)
    if kept.size == 0:
        raise ValueError(f"all {T} steps are no-ops: nothing to chunk")
    return RecordedPath(pos, quat, vel, kept)


def baseline_plans(actions: np.ndarray, rec: RecordedPath) -> list[Plan]:
    """The "recorded" (all T actions) and "kept" (K kept actions, unchunked) plans."""
    T, K = len(actions), len(rec.kept)
    return [
        Plan("recorded", np.asarray(actions, dtype=np.float64), np.arange(T), np.ones(T, dtype=np.int64)),
        Plan("kept", np.asarray(actions, dtype=np.float64)[rec.kept], rec.kept, np.ones(K, dtype=np.int64)),
    ]


def chunk_plan(variant: Variant, actions: np.ndarray, rec: RecordedPath) -> Plan:
    """Chunks the kept steps with `variant` and expands each chunk into its constant command."""
    k = rec.kept
    a = np.asarray(actions, dtype=np.float64)[k]  # (K, 7)
    starts = compute_starts(
        variant.method,
        a,
        FPS,
        eef_pos=rec.eef_pos[k],
        eef_quat=rec.eef_quat[k],
        joint_vel=rec.joint_vel[k],
        config=variant.config,
    )
    chunks = chunk_actions(a, starts, FPS)  # (n_chunks, 8): mean dx dtheta, grip, dt
    lengths = chunk_lengths(starts, len(a))
    held = np.repeat(chunks[:, :7], lengths, axis=0)  # (K, 7)
    return Plan(variant.label, held, k, lengths)


def execute(
    env: sim.LiberoSim, model_xml: str, state0: np.ndarray, plan: Plan, rec: RecordedPath, cfg: ExecConfig
) -> Execution:
    """Restores states[0] from the demo's model, runs `plan` open loop, scores it against `rec`."""
    # reset_from_xml also zeroes robosuite's gripper command level, as when the demo was recorded (the
    # expert and vla4d_data.sources.scripted record in the model rebuilt from its XML), so "recorded" is
    # exact.
    env.reset_from_xml(model_xml, state0)
    N = len(plan.actions)
    pos = np.empty((N, 3))
    first: int | None = None
    for i, a in enumerate(plan.actions):
        env.forward()  # poses of this state, as set_state gave them for the recorded path
        pos[i] = env.proprio().eef_pos  # state before executed step i, like rec.eef_pos[ref_steps[i]]
        env.step(a)
        if first is None and env.check_success():
            first = i + 1
    in_plan = first is not None
    hold = np.zeros(7)
    hold[6] = plan.actions[-1, 6]
    for h in range(cfg.hold_steps):
        if first is not None:
            break
        env.step(hold)
        if env.check_success():
            first = N + h + 1
    err = np.linalg.norm(pos - rec.eef_pos[plan.ref_steps], axis=1) * 1000.0  # (N,) mm
    return Execution(
        label=plan.label,
        steps=N,
        success=first is not None,
        success_in_plan=in_plan,
        success_step=first,
        path_err_mean_mm=float(err.mean()),
        path_err_max_mm=float(err.max()),
        final_err_mm=float(err[-1]),
        max_err_step=int(err.argmax()),
        n_chunks=len(plan.lengths),
        frames_per_chunk=float(plan.lengths.mean()),
        mean_dt=float(plan.lengths.mean() / FPS),
    )


def measure_demo(
    env: sim.LiberoSim,
    actions: np.ndarray,
    states: np.ndarray,
    model_xml: str,
    variants: list[Variant],
    cfg: ExecConfig | None = None,
    baselines: tuple[str, ...] = BASELINES,
) -> list[Execution]:
    """Scores the baselines and every variant on one demo; `env` must be built for the demo's task.

    Args:
        env: A physics-only `LiberoSim` of the demo's task.
        actions: (T, 7) recorded actions.
        states: (T, D) recorded states, states[t] before actions[t].
        model_xml: The demo's MJCF (its `model_file`).
        variants: Chunking methods to score.
        cfg: Execution settings; defaults to `ExecConfig()`.
        baselines: Which of `BASELINES` to run too.

    Returns:
        One `Execution` per baseline (in `baselines` order), then per variant.
    """
    cfg = ExecConfig() if cfg is None else cfg
    actions = np.asarray(actions, dtype=np.float64)
    states = np.asarray(states, dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != 7 or len(actions) != len(states):
        raise ValueError(f"actions {actions.shape} and states {states.shape} must be (T, 7) and (T, D)")
    unknown = set(baselines) - set(BASELINES)
    if unknown:
        raise ValueError(f"unknown baselines {sorted(unknown)}; valid: {', '.join(BASELINES)}")
    rec = recorded_path(env, states, actions, cfg)
    plans = [p for p in baseline_plans(actions, rec) if p.label in baselines]
    plans += [chunk_plan(v, actions, rec) for v in variants]
    out: list[Execution] = []
    done: dict[tuple, Execution] = {}
    for p in plans:
        # Identical plans execute identically (the run is deterministic): e.g. "kept" is "recorded" when a
        # demo has no no-ops, and sweep variants often reproduce the default's partition.
        key = (p.actions.tobytes(), p.ref_steps.tobytes())
        if key in done:
            ex = replace(done[key], label=p.label, extra=dict(done[key].extra, same_as=done[key].label))
        else:
            ex = execute(env, model_xml, states[0], p, rec, cfg)
            ex.extra = {"T": len(actions), "K": len(rec.kept)}
            done[key] = ex
        out.append(ex)
    return out


__all__ = [
    "BASELINES",
    "ExecConfig",
    "Execution",
    "Plan",
    "RecordedPath",
    "Variant",
    "baseline_plans",
    "chunk_plan",
    "execute",
    "measure_demo",
    "recorded_path",
]

"""``rollout(env, seed)``: one scripted demonstration in a LiberoSim (physics only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import primitives as P
from .goals import plan_from_goal
from .layout import NOOP, prepare_layout
from .planner import run_step

# Demo length budget per suite: the evaluation step limits (sim.STEP_LIMITS); human demos peak at
# 193 / 254 / 270 / 505 steps.
DEFAULT_MAX_STEPS = {"libero_spatial": 220, "libero_object": 280, "libero_goal": 300, "libero_10": 520}
PERTURB_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


@dataclass(frozen=True)
class ExpertResult:
    actions: np.ndarray  # (T, 7) float64
    states: np.ndarray  # (T, D) float64, states[t] before actions[t]
    success: bool
    model_xml: str
    init_layout_info: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    expert_actions: np.ndarray | None = None  # (T, 7) the expert's commands, with noise injection only

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def rollout(
    env,
    seed: int,
    max_steps: int | None = None,
    layout_scale: float = 1.0,
    action_noise: float = 0.0,
    place_drop: float = P.DEFAULT_PLACE_DROP,
) -> ExpertResult:
    """Produces one demo: seeded (perturbed, settled) layout, then the scripted expert until success.
    ``layout_scale`` widens the regions the layout is sampled in (``prepare_layout``'s ``region_scale``);
    ``action_noise`` > 0 injects noise into the executed actions (``primitives.Context``) from its own seeded
    generator, so the layout and the expert's other draws are those of the noiseless demo with the seed.
    ``place_drop``: how far above its support a placed object is released (``primitives.Context``)."""
    suite = env.task.suite
    max_steps = int(max_steps or DEFAULT_MAX_STEPS.get(suite, 300))
    rng = np.random.default_rng([int(seed), 0x5EED])
    layout = prepare_layout(env, seed, rng, perturb=suite in PERTURB_SUITES, region_scale=layout_scale)
    model_xml = env.model_xml()
    # Record in the model rebuilt from its own XML, exactly as a replay restores it (the saved MJCF does not
    # round-trip the BDDL-built model bit for bit, and reset_from_xml zeroes robosuite's gripper command
    # level): an open-loop replay from model_xml + states[0] then reproduces the demo.
    env.reset_from_xml(model_xml, env.get_state())
    ctx = P.Context(env=env, rng=rng, max_steps=max_steps, action_noise=float(action_noise),
                    noise_rng=np.random.default_rng([int(seed), 0xDA27]), place_drop=float(place_drop))
    ctx.speed_scale = float(rng.uniform(0.9, 1.1))
    steps = plan_from_goal(env.goal(), env)
    ctx.plan = list(steps)
    info: dict = {"plan": [s.describe() for s in steps], "speed_scale": round(ctx.speed_scale, 3)}
    reason = "plan_finished"
    try:
        for st in steps:
            run_step(ctx, st)
        # plan done: wait a little for the scene to settle into the goal
        for _ in range(15):
            ctx.step(NOOP)
    except P.EpisodeDone as e:
        reason = e.reason
    except P.PrimitiveFailed as e:
        reason = f"failed: {e}"
    success = env.check_success()
    info.update(stop_reason=reason, phases=ctx.phases, t_success=ctx.t_success, steps=ctx.t)
    if not success:
        info["failure"] = reason if reason != "success" else "success lost"
    T = ctx.t
    D = env.state_dim
    return ExpertResult(
        actions=np.asarray(ctx.actions, dtype=np.float64).reshape(T, 7),
        states=np.asarray(ctx.states, dtype=np.float64).reshape(T, D),
        success=bool(success),
        model_xml=model_xml,
        init_layout_info=layout,
        info=info,
        expert_actions=np.asarray(ctx.expert_actions, np.float64).reshape(T, 7) if ctx.action_noise else None,
    )

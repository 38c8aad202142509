"""Pose servo: turns a target gripper pose into bounded, smooth OSC_POSE delta actions.

robosuite 1.4's default OSC_POSE config maps an action of 1.0 to a 0.05 m position delta and a 0.5 rad
rotation delta (axis-angle, world frame) per 20 Hz control step (``output_max`` = [0.05]*3 + [0.5]*3).
The OSC tracks that delta as a stiff spring, so a held action ``a`` moves the hand by about
``OSC_GAIN * a * 0.05`` m per step in steady state (measured: a = 0.4 -> 5.2 mm/step, i.e. ~0.26).

The servo asks for a hand velocity toward the target that is capped (``vmax``, m/step), slows down before
the target (``sqrt(2 decel d)``) and is proportional near it, converts it to an action, and limits the
step-to-step change of the action (``max_delta``): bounded velocity and acceleration, no jumps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .geometry import mat_to_axisangle

POS_SCALE = 0.05  # metres per unit action (robosuite OSC_POSE output_max)
ROT_SCALE = 0.5  # radians per unit action
OSC_GAIN = 0.26  # steady-state fraction of the commanded delta realised per step (measured)


@dataclass
class ServoLimits:
    vmax: float = 0.011  # m/step (0.22 m/s)
    decel: float = 0.0012  # m/step^2
    kp: float = 0.35  # 1/step: proportional part near the target
    rot_vmax: float = 0.06  # rad/step
    kr: float = 0.35
    max_delta: float = 0.12  # cap on |a_t - a_{t-1}| per dimension (dims 0-5), in action units


@dataclass
class PoseServo:
    limits: ServoLimits = field(default_factory=ServoLimits)
    prev: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def reset(self) -> None:
        self.prev = np.zeros(6)

    def action(
        self,
        pos: np.ndarray,
        R: np.ndarray,
        target_pos: np.ndarray,
        target_R: np.ndarray,
        gripper: float,
        vmax: float | None = None,
    ) -> np.ndarray:
        lim = self.limits
        vmax = lim.vmax if vmax is None else vmax
        err = np.asarray(target_pos, dtype=np.float64) - pos
        dist = float(np.linalg.norm(err))
        v = np.zeros(3)
        if dist > 1e-6:
            speed = min(vmax, lim.kp * dist, np.sqrt(2.0 * lim.decel * dist))
            v = err / dist * speed
        rot_err = mat_to_axisangle(np.asarray(target_R) @ np.asarray(R).T)
        ang = float(np.linalg.norm(rot_err))
        w = np.zeros(3)
        if ang > 1e-6:
            w = rot_err / ang * min(lim.rot_vmax, lim.kr * ang)
        a = np.concatenate([v / (OSC_GAIN * POS_SCALE), w / (OSC_GAIN * ROT_SCALE)])
        a = np.clip(a, -1.0, 1.0)
        a = self.prev + np.clip(a - self.prev, -lim.max_delta, lim.max_delta)
        self.prev = a
        return np.concatenate([a, [float(np.clip(gripper, -1.0, 1.0))]])

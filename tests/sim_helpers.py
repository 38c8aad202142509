"""Test helpers that record tiny real demos in the simulator (no scripted expert needed)."""

from __future__ import annotations

import numpy as np

from vla4d_data import sim
from vla4d_data.sources import scripted
from vla4d_data.sources.scripted import write_demo_file

__all__ = ["record_states", "smooth_actions", "write_demo_file"]


def smooth_actions(num_steps: int = 30) -> np.ndarray:
    """A smooth motion with still steps: 3 at the start, 3 mid-way, and a still gripper close at step 18."""
    acts = np.zeros((num_steps, 7))
    acts[:, 6] = -1.0
    for t in range(3, 15):
        ph = np.pi * (t - 3) / 12
        acts[t, :6] = [0.3 * np.sin(ph), 0.2 * np.sin(2 * ph), -0.25, 0.0, 0.0, 0.1 * np.sin(ph)]
    acts[18:, 6] = 1.0
    for t in range(20, num_steps):
        ph = np.pi * (t - 20) / (num_steps - 20)
        acts[t, :6] = [-0.2 * np.sin(ph), 0.0, 0.3 * np.sin(ph), 0.05, 0.0, 0.0]
    return acts


def record_states(task: sim.TaskSpec, actions: np.ndarray, seed: int) -> tuple[np.ndarray, str]:
    """One seeded episode of ``actions``: (states before each action, model XML); see
    vla4d_data.sources.scripted."""
    return scripted.record_states(task, actions, [seed])[0]

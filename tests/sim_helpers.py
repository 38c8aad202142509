"""Test helpers that record tiny real demos in the simulator (no scripted expert needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vla4d_data import sim
from vla4d_data.libero_hdf5 import DemoWriter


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
    """Runs ``actions`` from a seeded reset; returns the states before each action and the model XML.

    The episode runs in the model rebuilt from its own saved XML, as a replay will run it: the saved MJCF
    does not round-trip the BDDL-built model exactly (gripper finger state drifts ~0.05 in the first steps).
    """
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        env.reset(seed=seed)
        xml = env.model_xml()
        env.reset_from_xml(xml, env.get_state())
        states = []
        for a in actions:
            states.append(env.get_state())
            env.step(a)
    return np.array(states), xml


def write_demo_file(path: Path, task: sim.TaskSpec, demos: list[tuple[np.ndarray, np.ndarray, str]]) -> Path:
    """Writes (actions, states, xml) demos as a LIBERO-format HDF5 file for ``task``."""
    pi = {"problem_name": task.scene, "domain_name": "robosuite", "language_instruction": task.language}
    with DemoWriter(path, problem_info=pi, bddl_file_name=task.bddl_file, bddl_content=task.bddl_path.read_text(),
                    env_args={"env_name": task.scene}) as w:
        for actions, states, xml in demos:
            w.add_demo(actions, states, xml)
    return path

"""Record a fixed action sequence as LIBERO-format demos (tests, benchmarks, quick experiments).

Not the scripted expert (``vla4d_data.sources.expert``): this replays given actions blindly from seeded
resets.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from vla4d_data import sim
from vla4d_data.sources.libero_hdf5 import DemoWriter


def record_states(
    task: sim.TaskSpec, actions: np.ndarray, seeds: Iterable[int]
) -> list[tuple[np.ndarray, str]]:
    """Runs ``actions`` from a seeded reset per seed; returns (states before each action, model XML) per seed.

    Each episode runs in the model rebuilt from its own saved XML, as a replay restores it: the saved MJCF
    does not round-trip the BDDL-built model exactly, and ``reset_from_xml`` also zeroes robosuite's gripper
    level.
    """
    out = []
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        for seed in seeds:
            env.reset(seed=seed)
            xml = env.model_xml()
            env.reset_from_xml(xml, env.get_state())
            states = []
            for a in actions:
                states.append(env.get_state())
                env.step(a)
            out.append((np.array(states), xml))
    return out


def write_demo_file(
    path: Path, task: sim.TaskSpec, demos: Iterable[tuple[np.ndarray, np.ndarray, str]]
) -> Path:
    """Writes (actions, states, model_xml) demos as a LIBERO-format HDF5 file for ``task``."""
    pi = {"problem_name": task.scene, "domain_name": "robosuite", "language_instruction": task.language}
    with DemoWriter(
        path,
        problem_info=pi,
        bddl_file_name=task.bddl_file,
        bddl_content=task.bddl_path.read_text(),
        env_args={"env_name": task.scene},
    ) as w:
        for actions, states, xml in demos:
            w.add_demo(actions, states, xml)
    return path

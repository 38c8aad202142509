"""Shared fixtures. Simulator-backed fixtures are module-scoped: building a LIBERO env costs seconds."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (a failure reproduces; CI does not flake).
settings.register_profile("vla4d", derandomize=True, database=None)
settings.load_profile("vla4d")

# Keep the test run's LIBERO config / caches out of the user's VLA4D_HOME but reuse them across modules.
os.environ.setdefault("VLA4D_HOME", str(Path(__file__).resolve().parents[1] / ".vla4d"))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def python() -> str:
    return sys.executable


@pytest.fixture(scope="session")
def chunked(tmp_path_factory):
    """Two short recorded demos of libero_spatial task 0, rendered (2 views, RGB + depth) and chunked (the
    model's and the LeRobot interop tests' dataset)."""
    from annotate.run import ChunkRunConfig, run_chunk
    from vla4d_data import sim
    from vla4d_data.render import renderer as render
    from vla4d_data.sources.scripted import write_demo_file

    root = tmp_path_factory.mktemp("model")
    task = sim.get_task("libero_spatial", 0)
    recorded = []
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        env.reset(seed=0)
        xml = env.model_xml()
        env.reset_from_xml(xml, env.get_state())
        start = env.get_state()
        for seed, n in ((1, 14), (2, 12)):
            env.set_state(start)
            t = np.arange(n)[:, None]
            acts = np.zeros((n, 7))
            acts[:, :3] = 0.4 * np.sin(t / 4 + seed + np.array([0.0, 1.0, 2.0]))
            acts[:, 6] = np.where(t[:, 0] < n // 2, -1.0, 1.0)
            states = []
            for a in acts:
                states.append(env.get_state())
                env.step(a)
            recorded.append((acts, np.array(states), xml))
    demo = root / "demos" / "libero_spatial" / f"{task.name}_demo.hdf5"
    demo.parent.mkdir(parents=True)
    write_demo_file(demo, task, recorded)
    rendered = root / "rendered"
    render.run(render.RenderConfig(inputs=(demo,), output=rendered, progress=False))
    out = root / "chunked"
    run_chunk(ChunkRunConfig(dataset=rendered, out=out, progress=False))
    return out

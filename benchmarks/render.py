"""Frames/s per process of the render stage, two views RGB + depth, against a floor and the naive path.

One "frame" = both cameras (agentview + wrist), RGB and depth, at one control step. Measured, in one run
and one process, on the same scripted libero_spatial demo:

* floor: a bare MuJoCo loop (``mjv_updateScene`` + ``mjr_render`` + one ``mjr_readPixels`` of RGB and
  depth per camera) on the same model with the same scene flags (LIBERO's 4x MSAA, table reflection),
  after ``mj_forward`` of each recorded state: what rendering these scenes costs at all;
* naive: LIBERO's own observation path, ``env.step(action)`` of an ``OffScreenRenderEnv`` with
  ``camera_depths=True``: physics plus robosuite's rendering of both views (the usual way to re-render);
* ours/render: ``render.render_demo`` (restore + set_state + render + proprio + camera matrices);
* ours/run: ``render.run`` end to end, LeRobot writing included (image staging, AV1 + HEVC encoding,
  parquet, stats), which is the number to plan a dataset with.

LIBERO is reached only through ``vla4d_data.sim`` (``sim._libero()`` for the naive path's env class).

Run: .venv/bin/python benchmarks/render.py [--frames 20] [--sizes 128 256]

Measured 2026-12-12 on the 2-core shared dev machine (Mesa llvmpipe via EGL, load average 3-8, so wall
numbers are noisy; CPU seconds are the stable measure). Frames per CPU second, 20-step demo:
floor 4.18 / 3.80, naive 3.94 / 3.61, ours 4.27 / 3.82 at 128 / 256 px: ours = floor (the same GL calls,
identical pictures), naive is ~6-8% slower (physics and robosuite's obs dict on top of the same renders).
render.run on a 150-step demo: 2.99 (128) and 2.49 (256) frames per CPU second end to end (1.7 per wall s),
LeRobot writing 28 / 62 ms per frame, restore from model_xml 1.7-2.7 s CPU per demo.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Self

import numpy as np

from vla4d_data import sim
from vla4d_data.libero_hdf5 import DemoWriter, open_demo_file
from vla4d_data.render import render_demo, restore, run
from vla4d_data.render_config import RenderConfig

TASK = ("libero_spatial", 0)
CAMERAS = ("agentview", "robot0_eye_in_hand")
REPEATS = 2  # best of: the machines are shared, the minimum is the least disturbed pass


def scripted_demo(path: Path, steps: int, seed: int = 0) -> None:
    """A smooth scripted motion recorded in the physics-only sim, written as a LIBERO demo file."""
    task = sim.get_task(*TASK)
    t = np.arange(steps)
    actions = np.zeros((steps, 7))
    actions[:, 0] = 0.3 * np.sin(2 * np.pi * t / steps)
    actions[:, 1] = 0.2 * np.sin(4 * np.pi * t / steps)
    actions[:, 2] = -0.1
    actions[:, 6] = np.where(t < steps // 2, -1.0, 1.0)
    with sim.LiberoSim(task, sim.SimConfig(render=False)) as env:
        env.reset(seed=seed)
        xml = env.model_xml()
        env.reset_from_xml(xml, env.get_state())
        states = []
        for a in actions:
            states.append(env.get_state())
            env.step(a)
    pi = {"problem_name": task.scene, "domain_name": "robosuite", "language_instruction": task.language}
    with DemoWriter(
        path,
        problem_info=pi,
        bddl_file_name=str(task.bddl_path),
        bddl_content=task.bddl_path.read_text(),
        env_args={"env_name": task.scene},
    ) as w:
        w.add_demo(actions, np.array(states), xml)


class Clock:
    """Wall and CPU seconds (all threads of this process: llvmpipe and the encoders are threads)."""

    def __enter__(self) -> Self:
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0


Cost = tuple[float, float]  # (wall s, CPU s) per frame


def best(costs: list[Cost]) -> Cost:
    """The least disturbed pass: min of each (the machines are shared)."""
    return min(c[0] for c in costs), min(c[1] for c in costs)


def floor(demo, size: int) -> tuple[Cost, np.ndarray]:
    """Per-frame cost of a bare MuJoCo render loop over the demo's states, and its last image."""
    import mujoco

    with sim.LiberoSim(sim.get_task(*TASK), sim.SimConfig(render=False)) as env:
        env.reset_from_xml(demo.model_xml, demo.states[0])
        m, d = env.model, env.data
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, size)
        m.vis.global_.offheight = max(m.vis.global_.offheight, size)
        gl = mujoco.GLContext(size, size)
        gl.make_current()
        con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        scn = mujoco.MjvScene(m, maxgeom=1000)  # robosuite's MjRenderContext uses the same
        cam, opt, pert = mujoco.MjvCamera(), mujoco.MjvOption(), mujoco.MjvPerturb()
        cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        opt.geomgroup[0] = 0  # as robosuite's offscreen context: collision meshes hidden, visual meshes shown
        opt.geomgroup[1] = 1
        ids = [m.camera(c).id for c in CAMERAS]
        rect = mujoco.MjrRect(0, 0, size, size)
        rgb = np.empty((size, size, 3), np.uint8)
        depth = np.empty((size, size), np.float32)
        costs = []
        for _ in range(REPEATS + 1):  # pass 0 warms up (first draw after the mesh upload)
            with Clock() as c:
                for s in demo.states:
                    env.set_state(s)  # set_state_from_flattened + mj_forward
                    for i in ids:
                        cam.fixedcamid = i
                        mujoco.mjv_updateScene(m, d, opt, pert, cam, mujoco.mjtCatBit.mjCAT_ALL, scn)
                        mujoco.mjr_render(rect, scn, con)
                        mujoco.mjr_readPixels(rgb, depth, rect, con)
            costs.append((c.wall / len(demo.states), c.cpu / len(demo.states)))
        con.free()
        gl.free()
    return best(costs[1:]), rgb[::-1].copy()  # the last camera's last frame, upright


def naive(demo, size: int) -> Cost:
    """Per-frame cost of LIBERO's env.step observation path (physics + robosuite rendering)."""
    _, _, OffScreenRenderEnv, _ = sim._libero()
    task = sim.get_task(*TASK)
    env = OffScreenRenderEnv(
        bddl_file_name=str(task.bddl_path),
        camera_names=list(CAMERAS),
        camera_heights=size,
        camera_widths=size,
        camera_depths=True,
    )
    try:
        env.reset()
        env.reset_from_xml_string(demo.model_xml)
        env.sim.reset()
        env.sim.set_state_from_flattened(demo.states[0])
        env.sim.forward()
        costs = []
        for _ in range(REPEATS + 1):  # each pass goes on from where the last ended: same cost per step
            with Clock() as c:
                for a in demo.actions:
                    obs, *_ = env.step(a)
            costs.append((c.wall / len(demo.actions), c.cpu / len(demo.actions)))
        assert obs[f"{CAMERAS[0]}_depth"].shape[:2] == (size, size)
    finally:
        env.close()
    return best(costs[1:])


def ours_render(demo, size: int, workdir: Path) -> tuple[Cost, Cost, np.ndarray]:
    """(per-frame cost excluding the restore, cost of one restore, last wrist image) of render_demo."""
    cfg = RenderConfig(
        inputs=(workdir,),
        output=workdir / "unused",
        height=size,
        width=size,
        drop_noops=False,
        progress=False,
    )
    with sim.LiberoSim(sim.get_task(*TASK), sim.SimConfig(height=size, width=size)) as env:
        render_demo(env, demo, cfg)  # warm-up
        frames, restores = [], []
        for _ in range(REPEATS):
            with Clock() as r:
                restore(env, demo)  # what render_demo does first: rebuild the scene from the demo's model_xml
            with Clock() as c:
                ep = render_demo(env, demo, cfg)
            restores.append((r.wall, r.cpu))
            frames.append(((c.wall - r.wall) / ep.num_frames, (c.cpu - r.cpu) / ep.num_frames))
    return best(frames), best(restores), ep.views["wrist"].rgb[-1]


def ours_run(path: Path, size: int, workdir: Path) -> tuple[Cost, float]:
    """(per-frame cost of render.run end to end, LeRobot write wall s per frame)."""
    cfg = RenderConfig(
        inputs=(path,),
        output=workdir / f"ds{size}",
        height=size,
        width=size,
        drop_noops=False,
        progress=False,
        repo_id="bench/render",
    )
    with Clock() as c:
        r = run(cfg)
    return (c.wall / r.frames_out, c.cpu / r.frames_out), r.write_s / r.frames_out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=20, help="control steps of the scripted demo")
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    args = ap.parse_args()
    sim.select_gl_backend()  # before anything imports mujoco: its GLContext backend is fixed at import
    with tempfile.TemporaryDirectory(prefix="vla4d_bench_") as tmp:
        work = Path(tmp)
        path = work / "bench_demo.hdf5"
        scripted_demo(path, args.frames)
        with open_demo_file(path) as f:
            demo = f["demo_0"]
        rows = []
        load0 = os.getloadavg()[0]
        same = {}
        for size in args.sizes:
            fl, fl_img = floor(demo, size)
            ou, rs, ou_img = ours_render(demo, size, work)
            same[size] = round(float(np.abs(fl_img.astype(int) - ou_img).mean()), 3)
            rows.append((size, fl, naive(demo, size), ou, rs, *ours_run(path, size, work)))
    print(
        f"\n2 views RGB + depth, {args.frames}-step libero_spatial demo, MUJOCO_GL={sim.versions()['MUJOCO_GL']}, "
        f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    print(
        f"mean |floor - ours| of the last wrist image, per size (0 = the same picture): {same}\n"
        "floor = bare MuJoCo loop; naive = LIBERO env.step observations; ours = render_demo per frame (restore"
        " excluded); run = render.run end to end (env build + restore + render + LeRobot write, short demo)"
    )
    for i, unit in enumerate(("wall", "CPU")):
        print(f"\nframes per {unit} second (per process)")
        print(
            f"{'size':>5} {'floor':>7} {'naive':>7} {'ours':>7} {'run':>7} | ours/floor ours/naive run/floor"
            f" | restore s" + (" | write ms/frame" if i == 0 else "")
        )
        for size, fl, nv, ou, rs, rn, write in rows:
            line = (
                f"{size:>5} {1 / fl[i]:7.2f} {1 / nv[i]:7.2f} {1 / ou[i]:7.2f} {1 / rn[i]:7.2f} | "
                f"{fl[i] / ou[i]:10.2f} {nv[i] / ou[i]:10.2f} {fl[i] / rn[i]:9.2f} | {rs[i]:9.2f}"
            )
            print(line + (f" | {write * 1e3:14.0f}" if i == 0 else ""))


if __name__ == "__main__":
    main()

"""Frames/s of the render stage, two views RGB + depth: floor / naive / ours, the fast option, GL threads.

One "frame" = both cameras (agentview + wrist), RGB and depth, at one control step. Sections (``--bench``):

``frames`` (default; the original table), in one run and one process, on the same scripted libero_spatial
demo, best of 2:

* floor: a bare MuJoCo loop (``mjv_updateScene`` + ``mjr_render`` + one ``mjr_readPixels`` of RGB and
  depth per camera) on the same model with the same scene flags (LIBERO's 4x MSAA, reflections),
  after ``mj_forward`` of each recorded state: what rendering these scenes costs at all;
* naive: LIBERO's own observation path, ``env.step(action)`` of an ``OffScreenRenderEnv`` with
  ``camera_depths=True``: physics plus robosuite's rendering of both views (the usual way to re-render);
* ours/render: ``render.render_demo`` (restore + set_state + render + proprio + camera matrices);
* ours/run: ``render.run`` end to end, LeRobot writing included (image staging, AV1 + HEVC encoding,
  parquet, stats), which is the number to plan a dataset with.

``reflection``: the fast option (``RenderConfig/SimConfig(reflection=False)``: MuJoCo's mjRND_REFLECTION off)
against the default on one sim and the same states, passes interleaved, medians; speed-up and image
difference (mean / fraction / max RGB, depth).

``threads``: total frames per wall second of 1 or 2 rendering processes (demos dealt round robin, a
barrier before rendering) for each Mesa llvmpipe rasteriser thread count ``LP_NUM_THREADS`` (``--lp``).

``task``: a whole task's demos (``--task-demos``, per-demo resets included), ``render.run`` against LIBERO's
naive replay (``env.reset()`` + ``reset_from_xml_string`` + first state per demo, ``env.step`` with camera
observations), total wall and CPU, each pass from scratch; ``--task-fast`` adds ``reflection=False``.

LIBERO is reached only through ``vla4d_data.sim`` (``sim.libero_modules()`` for the naive path's env class).

``cull``: where a frame's time goes, per camera (CPU ms of update + render + readback) with the reflection on
and off, and whether view-frustum culling (hiding geoms outside the camera's view before ``mjr_render``) pays:
culled ignoring mirrors, and culled keeping every geom whose mirror image may be seen (needed for
bit-identical pictures with reflections on).

Run: .venv/bin/python benchmarks/render.py [--bench frames reflection threads task cull] [--frames 20]
     [--sizes 128 256] [--repeats 3] [--json benchmarks/results/render.json]

Measured on the 2-core shared dev machine (Mesa llvmpipe via EGL, load average 3-10, so wall numbers are
noisy; CPU seconds are the stable measure). Exact commands and all passes: benchmarks/results/render.md
and render.json.

frames (2026-12-12), frames per CPU second, 20-step demo: floor 4.18 / 3.80, naive 3.94 / 3.61, ours
4.27 / 3.82 at 128 / 256 px: ours = floor (the same GL calls, identical pictures), naive is ~6-8% slower
(physics and robosuite's obs dict on top of the same renders). render.run on a 150-step demo: 2.99 (128)
and 2.49 (256) frames per CPU second end to end (1.7 per wall s), LeRobot writing 28 / 62 ms per frame,
restore from model_xml 1.7-2.7 s CPU per demo.

reflection (medians of 3): off renders 7.69 vs 4.12 frames per CPU s at 128 px (1.87x; wall 1.89x) and
6.22 vs 3.60 at 256 (1.73x; wall 1.80x); 0.8% of RGB pixels change (mean |diff| 0.57 of 255, max 133:
the mirror images in bowls, plates, cabinet, knobs, table legs), depth bit-identical.

threads (48 frames at 128 px, restores included, median of 2 rounds): frames/s wall LP_NUM_THREADS x
processes: 1x1 1.12, 1x2 1.16, 2x1 0.83 (llvmpipe's default here), 2x2 1.09; CPU per frame equal for 1
and 2 threads. No clear winner between 1 and 2 threads with 2 processes, so the LP_NUM_THREADS default is
left to Mesa; 2 worker processes are recommended (+31-40%).

task (5 demos x 20 steps at 128 px, median of 2): naive 56.3 s CPU / 90.1 s wall, render.run 43.2 / 53.3
(naive / ours = 1.30x CPU, 1.69x wall), render.run with reflection=False 31.9 / 37.1 (1.77x CPU, 2.43x
wall): one scene rebuild per demo instead of naive's two, no physics.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Self

import numpy as np

from vla4d_data import sim
from vla4d_data.render.config import RenderConfig
from vla4d_data.render.renderer import render_demo, restore, run
from vla4d_data.sources.libero_hdf5 import open_demo_file
from vla4d_data.sources.scripted import record_states, write_demo_file

TASK = ("libero_spatial", 0)
CAMERAS = ("agentview", "robot0_eye_in_hand")
REPEATS = 2  # best of: the machines are shared, the minimum is the least disturbed pass


def scripted_demo(path: Path, steps: int, seed: int = 0) -> None:
    """A smooth scripted motion recorded in the physics-only sim, written as a LIBERO demo file."""
    scripted_demos(path, steps, [seed])


def scripted_demos(path: Path, steps: int, seeds: list[int]) -> None:
    """One scripted demo per seed (each its own layout and model_xml, as real demos) in one LIBERO file."""
    task = sim.get_task(*TASK)
    t = np.arange(steps)
    actions = np.zeros((steps, 7))
    actions[:, 0] = 0.3 * np.sin(2 * np.pi * t / steps)
    actions[:, 1] = 0.2 * np.sin(4 * np.pi * t / steps)
    actions[:, 2] = -0.1
    actions[:, 6] = np.where(t < steps // 2, -1.0, 1.0)
    recorded = record_states(task, actions, seeds)
    write_demo_file(path, task, [(actions, states, xml) for states, xml in recorded])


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
    _, _, OffScreenRenderEnv, _ = sim.libero_modules()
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


def med(costs: list[Cost]) -> Cost:
    """Median wall and CPU over repeats (the new sections: a typical pass, not the luckiest)."""
    return statistics.median(c[0] for c in costs), statistics.median(c[1] for c in costs)


def load() -> float:
    return round(os.getloadavg()[0], 2)


# --------------------------------------------------------------------------------------------------
# 1. reflection off: speed-up and image difference
# --------------------------------------------------------------------------------------------------


def image_diff(on: list[dict], off: list[dict]) -> dict[str, float]:
    """RGB and depth differences of two renders of the same frames (lists of sim.render() dicts)."""
    rgb_on = np.stack([f[c].rgb for f in on for c in f]).astype(np.int16)
    rgb_off = np.stack([f[c].rgb for f in off for c in f]).astype(np.int16)
    d = np.abs(rgb_on - rgb_off)
    depth_on = np.stack([f[c].depth for f in on for c in f])
    dz = np.abs(depth_on - np.stack([f[c].depth for f in off for c in f]))
    return {
        "rgb_mean_abs": round(float(d.mean()), 3),  # over all pixels and channels, 0-255
        "rgb_frac_pixels_changed": round(float(np.any(d > 0, axis=-1).mean()), 4),
        "rgb_frac_pixels_changed_gt8": round(float(np.any(d > 8, axis=-1).mean()), 4),
        "rgb_max_abs": int(d.max()),
        "depth_max_abs_m": float(dz.max()),
        "depth_frac_gt_1mm": float((dz > 1e-3).mean()),
    }


def reflection_bench(demo, size: int, repeats: int) -> dict[str, Any]:
    """Per-frame cost (set_state + render of both views, RGB + depth) with the reflection on and off.

    One sim, its config switched between passes (so both see the same model), passes interleaved
    on/off/on/off so that the machine's load hits both alike; medians over ``repeats`` passes each.
    """
    cfg = sim.SimConfig(cameras=CAMERAS, height=size, width=size)
    with sim.LiberoSim(sim.get_task(*TASK), cfg) as env:
        env.reset_from_xml(demo.model_xml, demo.states[0])
        costs: dict[bool, list[Cost]] = {True: [], False: []}
        frames: dict[bool, list] = {}
        for rep in range(repeats + 1):  # pass 0 warms both up
            for refl in (True, False):
                env.config = dataclasses.replace(cfg, reflection=refl)
                out = []
                with Clock() as c:
                    for st in demo.states:
                        env.set_state(st)
                        out.append(env.render())
                if rep:
                    costs[refl].append((c.wall / len(demo.states), c.cpu / len(demo.states)))
                frames[refl] = out
    on, off = med(costs[True]), med(costs[False])
    return {
        "size": size,
        "frames": len(demo.states),
        "repeats": repeats,
        "on_fps_wall": round(1 / on[0], 3),
        "on_fps_cpu": round(1 / on[1], 3),
        "off_fps_wall": round(1 / off[0], 3),
        "off_fps_cpu": round(1 / off[1], 3),
        "speedup_wall": round(on[0] / off[0], 3),
        "speedup_cpu": round(on[1] / off[1], 3),
        "passes_cpu_s_per_frame": {
            "on": [round(c[1], 4) for c in costs[True]],
            "off": [round(c[1], 4) for c in costs[False]],
        },
        **image_diff(frames[True], frames[False]),
    }


# --------------------------------------------------------------------------------------------------
# 2. LP_NUM_THREADS x rendering processes
# --------------------------------------------------------------------------------------------------


def worker(spec: dict) -> None:
    """One rendering process of the threads benchmark: build, wait for the others, render its demos."""
    cfg = RenderConfig(
        inputs=(Path(spec["file"]),),
        output=Path(spec["dir"]) / "unused",
        height=spec["size"],
        width=spec["size"],
        drop_noops=False,
        progress=False,
    )
    env = sim.LiberoSim(sim.get_task(*TASK), sim.SimConfig(height=spec["size"], width=spec["size"]))
    with open_demo_file(spec["file"]) as f:
        demos = [f[k] for k in spec["keys"]]
        Path(spec["dir"], f"ready{spec['rank']}").touch()
        while not Path(spec["dir"], "go").exists():  # start rendering together
            time.sleep(0.02)
        t0, c0 = time.time(), time.process_time()
        frames = sum(render_demo(env, d, cfg).num_frames for d in demos)  # restore from model_xml included
        t1, c1 = time.time(), time.process_time()
    env.close()
    Path(spec["out"]).write_text(json.dumps({"frames": frames, "t0": t0, "t1": t1, "cpu": c1 - c0}))


def threads_run(
    path: Path, keys: list[str], size: int, procs: int, lp: int, workdir: Path
) -> dict[str, float]:
    """Total frames per wall second of ``procs`` processes (demos dealt round robin), LP_NUM_THREADS=lp."""
    run_dir = Path(tempfile.mkdtemp(dir=workdir))
    env = dict(os.environ, LP_NUM_THREADS=str(lp))
    children = []
    for r in range(procs):
        spec = {
            "file": str(path),
            "keys": keys[r::procs],
            "size": size,
            "dir": str(run_dir),
            "rank": r,
            "out": str(run_dir / f"out{r}.json"),
        }
        children.append(subprocess.Popen([sys.executable, __file__, "--worker", json.dumps(spec)], env=env))
    while not all((run_dir / f"ready{r}").exists() for r in range(procs)):
        if any(ch.poll() not in (None, 0) for ch in children):
            raise RuntimeError(f"a threads-benchmark worker failed (LP_NUM_THREADS={lp}, {procs} processes)")
        time.sleep(0.05)
    (run_dir / "go").touch()
    for ch in children:
        if ch.wait() != 0:
            raise RuntimeError(f"a threads-benchmark worker failed (LP_NUM_THREADS={lp}, {procs} processes)")
    outs = [json.loads((run_dir / f"out{r}.json").read_text()) for r in range(procs)]
    frames = sum(o["frames"] for o in outs)
    wall = max(o["t1"] for o in outs) - min(o["t0"] for o in outs)
    cpu = sum(o["cpu"] for o in outs)
    return {
        "frames": frames,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "fps_wall": frames / wall,
        "fps_cpu": frames / cpu,
    }


def threads_bench(
    path: Path, keys: list[str], size: int, repeats: int, lps: list[int], procs: list[int], workdir: Path
) -> dict[str, Any]:
    """Every (LP_NUM_THREADS, processes) pair, ``repeats`` rounds of all pairs in turn; medians."""
    grid = [(lp, p) for lp in lps for p in procs]
    runs: dict[tuple[int, int], list[dict]] = {g: [] for g in grid}
    loads = [load()]
    for _ in range(repeats):
        for lp, p in grid:
            runs[(lp, p)].append(threads_run(path, keys, size, p, lp, workdir))
            print(
                f"  LP_NUM_THREADS={lp} processes={p}: {runs[(lp, p)][-1]['fps_wall']:.2f} frames/s wall",
                flush=True,
            )
        loads.append(load())
    base = statistics.median(r["fps_wall"] for r in runs[(lps[-1], 1)])
    table = []
    for lp, p in grid:
        fw = statistics.median(r["fps_wall"] for r in runs[(lp, p)])
        table.append(
            {
                "lp_num_threads": lp,
                "processes": p,
                "fps_wall": round(fw, 3),
                "fps_cpu": round(statistics.median(r["fps_cpu"] for r in runs[(lp, p)]), 3),
                "vs_default_1proc": round(fw / base, 3),
                "passes_fps_wall": [round(r["fps_wall"], 3) for r in runs[(lp, p)]],
            }
        )
    return {
        "size": size,
        "demos": len(keys),
        "frames_per_round": runs[grid[0]][0]["frames"],
        "repeats": repeats,
        "load_average": loads,
        "table": table,
    }


# --------------------------------------------------------------------------------------------------
# 3. a whole task's demos: render.run vs LIBERO's naive replay
# --------------------------------------------------------------------------------------------------


def naive_task(path: Path, size: int) -> dict[str, float]:
    """LIBERO's replay path over every demo of a file: env built once, then per demo env.reset(),
    reset_from_xml_string(model_xml), set the first state, env.step each action with camera observations."""
    _, _, OffScreenRenderEnv, _ = sim.libero_modules()
    task = sim.get_task(*TASK)
    frames = 0
    with open_demo_file(path) as f, Clock() as c:
        env = OffScreenRenderEnv(
            bddl_file_name=str(task.bddl_path),
            camera_names=list(CAMERAS),
            camera_heights=size,
            camera_widths=size,
            camera_depths=True,
        )
        try:
            for demo in f.iter_demos():
                env.reset()
                env.reset_from_xml_string(demo.model_xml)
                env.sim.reset()
                env.sim.set_state_from_flattened(demo.states[0])
                env.sim.forward()
                for a in demo.actions:
                    obs, *_ = env.step(a)
                    frames += 1
            assert obs[f"{CAMERAS[0]}_depth"].shape[:2] == (size, size)
        finally:
            env.close()
    return {"frames": frames, "wall_s": c.wall, "cpu_s": c.cpu}


def ours_task(path: Path, size: int, workdir: Path, reflection: bool = True) -> dict[str, float]:
    """render.run end to end over the same file (env build, restores, render, LeRobot writing, finalize)."""
    out = Path(tempfile.mkdtemp(dir=workdir)) / "ds"
    cfg = RenderConfig(
        inputs=(path,),
        output=out,
        height=size,
        width=size,
        drop_noops=False,
        progress=False,
        repo_id="bench/render",
        reflection=reflection,
    )
    with Clock() as c:
        r = run(cfg)
    return {
        "frames": r.frames_out,
        "wall_s": c.wall,
        "cpu_s": c.cpu,
        "render_s": r.render_s,
        "write_s": r.write_s,
    }


def task_bench(
    path: Path, demos: int, steps: int, size: int, repeats: int, workdir: Path, fast: bool
) -> dict[str, Any]:
    """Alternating naive / ours (/ ours with reflection off) passes over the file; medians and ratios."""
    runs: dict[str, list[dict]] = {"naive": [], "ours": []} | ({"ours_fast": []} if fast else {})
    loads = [load()]
    for _ in range(repeats):
        runs["naive"].append(naive_task(path, size))
        runs["ours"].append(ours_task(path, size, workdir))
        if fast:
            runs["ours_fast"].append(ours_task(path, size, workdir, reflection=False))
        print(
            "  "
            + ", ".join(
                f"{k} {v[-1]['wall_s']:.1f} s wall / {v[-1]['cpu_s']:.1f} s CPU" for k, v in runs.items()
            ),
            flush=True,
        )
        loads.append(load())
    res: dict[str, Any] = {
        "size": size,
        "demos": demos,
        "steps_per_demo": steps,
        "repeats": repeats,
        "load_average": loads,
    }
    for k, v in runs.items():
        res[k] = {m: round(statistics.median(r[m] for r in v), 2) for m in v[0]}
        res[k]["passes_wall_s"] = [round(r["wall_s"], 2) for r in v]
        res[k]["passes_cpu_s"] = [round(r["cpu_s"], 2) for r in v]
    for k in runs:
        if k != "naive":
            res[f"naive_over_{k}_wall"] = round(res["naive"]["wall_s"] / res[k]["wall_s"], 3)
            res[f"naive_over_{k}_cpu"] = round(res["naive"]["cpu_s"] / res[k]["cpu_s"], 3)
    return res


# --------------------------------------------------------------------------------------------------
# 4. Per-camera cost and frustum culling (tried; not adopted)
# --------------------------------------------------------------------------------------------------


def _cull(m, d, scn, cid: int, aspect: float, mirrors: bool) -> int:
    """Hides (type mjGEOM_NONE) every model geom whose bounding sphere (+5% + 1 cm) is outside the camera's
    view frustum and, with ``mirrors``, whose mirror image in each reflective plane/box top (what MuJoCo draws
    for mjRND_REFLECTION) is outside it too. Returns how many were hidden."""
    import mujoco

    pos, rot = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
    th = np.tan(np.deg2rad(m.cam_fovy[cid]) / 2)
    tw = th * aspect
    planes = []
    for i in range(scn.ngeom) if mirrors else ():
        g = scn.geoms[i]
        if g.reflectance > 0 and g.type in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX):
            n = np.array(g.mat).reshape(3, 3)[:, 2]
            planes.append(
                (n, np.array(g.pos) + (n * g.size[2] if g.type == mujoco.mjtGeom.mjGEOM_BOX else 0))
            )

    def inside(c: np.ndarray, r: float) -> bool:
        p = rot.T @ (c - pos)
        z = -p[2]
        return (
            z >= -r
            and (abs(p[0]) - tw * z) / np.hypot(1, tw) <= r
            and (abs(p[1]) - th * z) / np.hypot(1, th) <= r
        )

    hidden = 0
    for i in range(scn.ngeom):
        g = scn.geoms[i]
        if g.objtype != mujoco.mjtObj.mjOBJ_GEOM or g.modelrbound <= 0:  # decor, planes (unbounded)
            continue
        c, r = np.array(g.pos), g.modelrbound * 1.05 + 0.01
        if inside(c, r) or any(inside(c - 2 * np.dot(c - p0, n) * n, r) for n, p0 in planes):
            continue
        g.type = mujoco.mjtGeom.mjGEOM_NONE
        hidden += 1
    return hidden


def cull_bench(demo, size: int, repeats: int) -> dict[str, Any]:
    """CPU ms per camera render (update + render + RGB/depth readback) with the reflection on and off: all
    geoms, frustum-culled ignoring mirrors, frustum-culled with mirror images kept; and whether each culled
    picture is bit-identical to the full one."""
    import mujoco

    with sim.LiberoSim(sim.get_task(*TASK), sim.SimConfig(cameras=CAMERAS, height=size, width=size)) as env:
        env.reset_from_xml(demo.model_xml, demo.states[0])
        env.render()  # builds robosuite's offscreen context (LIBERO's flags, 4x MSAA)
        ctx = env._sim._render_context_offscreen
        m, d, scn, con = env.model, env.data, ctx.scn, ctx.con
        rect = mujoco.MjrRect(0, 0, size, size)
        modes = ("all", "culled", "culled_mirror_aware")
        rows = []
        for refl in (True, False):
            scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(refl)
            for cam in CAMERAS:
                cid = m.camera(cam).id
                ctx.cam.type, ctx.cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, cid
                cpu = {k: [] for k in modes}
                exact = {k: True for k in modes[1:]}
                hidden = {k: [] for k in modes[1:]}
                for rep in range(repeats + 1):  # pass 0 warms up
                    for st in demo.states:
                        env.set_state(st)
                        pics = {}
                        for mode in modes:
                            rgb, depth = (
                                np.empty((size, size, 3), np.uint8),
                                np.empty((size, size), np.float32),
                            )
                            c0 = time.process_time()
                            mujoco.mjv_updateScene(
                                m, d, ctx.vopt, ctx.pert, ctx.cam, mujoco.mjtCatBit.mjCAT_ALL, scn
                            )
                            if mode != "all":
                                hidden[mode].append(_cull(m, d, scn, cid, 1.0, mirrors=mode != "culled"))
                            mujoco.mjr_render(rect, scn, con)
                            mujoco.mjr_readPixels(rgb, depth, rect, con)
                            if rep:
                                cpu[mode].append(time.process_time() - c0)
                            pics[mode] = (rgb, depth)
                        for mode in modes[1:]:
                            exact[mode] &= all(np.array_equal(a, b) for a, b in zip(pics["all"], pics[mode]))
                ms = {k: round(1e3 * statistics.median(v), 1) for k, v in cpu.items()}
                rows.append(
                    {
                        "reflection": refl,
                        "camera": cam,
                        "cpu_ms_median": ms,
                        "speedup": {k: round(ms["all"] / ms[k], 3) for k in modes[1:]},
                        "bit_identical": exact,
                        "geoms": scn.ngeom,
                        "hidden_median": {k: statistics.median(v) for k, v in hidden.items()},
                    }
                )
        scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 1
    return {"size": size, "frames": len(demo.states), "repeats": repeats, "rows": rows}


def save(path: Path | None, key: str, value: Any, command: str) -> None:
    """Merges one section into the results JSON (sections are measured by separate commands)."""
    if path is None:
        return
    data = json.loads(path.read_text()) if path.exists() else {}
    data[key] = {
        "command": command,
        "measured": time.strftime("%Y-%m-%d %H:%M"),
        "cpus": os.cpu_count(),
        "MUJOCO_GL": sim.versions()["MUJOCO_GL"],
        "LP_NUM_THREADS_env": os.environ.get("LP_NUM_THREADS"),
        "result": value,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1) + "\n")


def frames_main(args, work: Path) -> None:
    """The original section: floor / naive / ours / run frames per second on one scripted demo."""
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
        f"\n2 views RGB + depth, {args.frames}-step libero_spatial demo, "
        f"MUJOCO_GL={sim.versions()['MUJOCO_GL']}, "
        f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )
    print(
        f"mean |floor - ours| of the last wrist image, per size (0 = the same picture): {same}\n"
        "floor = bare MuJoCo loop; naive = LIBERO env.step observations; ours = render_demo per frame "
        "(restore"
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--bench",
        nargs="+",
        default=["frames"],
        choices=["frames", "reflection", "threads", "task", "cull"],
        help="sections to run (default: frames, the original table)",
    )
    ap.add_argument(
        "--frames", type=int, default=20, help="control steps of the scripted demo (frames, reflection)"
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256])
    ap.add_argument("--repeats", type=int, default=3, help="passes per configuration (new sections: medians)")
    ap.add_argument(
        "--threads-demos", type=int, default=4, help="threads: demos in the set (dealt to processes)"
    )
    ap.add_argument("--threads-steps", type=int, default=15, help="threads: steps per demo")
    ap.add_argument("--lp", type=int, nargs="+", default=[1, 2], help="threads: LP_NUM_THREADS values")
    ap.add_argument("--procs", type=int, nargs="+", default=[1, 2], help="threads: process counts")
    ap.add_argument("--task-demos", type=int, default=5, help="task: demos of the task")
    ap.add_argument("--task-steps", type=int, default=30, help="task: steps per demo")
    ap.add_argument("--task-fast", action="store_true", help="task: also render.run with reflection=False")
    ap.add_argument("--json", type=Path, default=None, help="merge the new sections' results into this file")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(json.loads(args.worker))
        return
    sim.select_gl_backend()  # before anything imports mujoco: its GLContext backend is fixed at import
    command = " ".join([".venv/bin/python", "benchmarks/render.py", *sys.argv[1:]])
    with tempfile.TemporaryDirectory(prefix="vla4d_bench_") as tmp:
        work = Path(tmp)
        if "frames" in args.bench:
            frames_main(args, work)
        if "reflection" in args.bench:
            path = work / "refl_demo.hdf5"
            scripted_demo(path, args.frames)
            with open_demo_file(path) as f:
                demo = f["demo_0"]
            l0 = load()
            rows = [reflection_bench(demo, size, args.repeats) for size in args.sizes]
            res = {"load_average": [l0, load()], "rows": rows}
            print(
                f"\nreflection on vs off: 2 views RGB + depth, {args.frames}-step demo, medians of "
                f"{args.repeats}"
                f" passes, load average {l0} -> {load()}"
            )
            print(
                f"{'size':>5} {'on f/CPUs':>10} {'off f/CPUs':>11} {'x CPU':>6} {'on f/s':>7} {'off f/s':>8}"
                f" {'x wall':>7} | {'RGB mean|d|':>11} {'px changed':>10} {'>8':>6} {'max':>4} | depth max m"
            )
            for r in rows:
                print(
                    f"{r['size']:>5} {r['on_fps_cpu']:10.2f} {r['off_fps_cpu']:11.2f} {r['speedup_cpu']:6.2f}"
                    f" {r['on_fps_wall']:7.2f} {r['off_fps_wall']:8.2f} {r['speedup_wall']:7.2f} |"
                    f" {r['rgb_mean_abs']:11.3f} {r['rgb_frac_pixels_changed']:10.4f}"
                    f" {r['rgb_frac_pixels_changed_gt8']:6.4f} {r['rgb_max_abs']:4d} | "
                    f"{r['depth_max_abs_m']:.3g}"
                )
            save(args.json, "reflection", res, command)
        if "threads" in args.bench:
            path = work / "threads_demos.hdf5"
            scripted_demos(path, args.threads_steps, list(range(args.threads_demos)))
            keys = [f"demo_{k}" for k in range(args.threads_demos)]
            size = args.sizes[0]
            print(
                f"\nLP_NUM_THREADS x processes, {args.threads_demos} demos x {args.threads_steps} steps at "
                f"{size} px"
            )
            res = threads_bench(path, keys, size, args.repeats, args.lp, args.procs, work)
            print(
                f"{'LP_NUM_THREADS':>14} {'processes':>9} {'frames/s wall':>13} {'frames/CPU s':>12} "
                f"{'vs 1 proc':>9}"
            )
            for r in res["table"]:
                print(
                    f"{r['lp_num_threads']:>14} {r['processes']:>9} {r['fps_wall']:13.2f} "
                    f"{r['fps_cpu']:12.2f}"
                    f" {r['vs_default_1proc']:9.2f}"
                )
            save(args.json, "threads", res, command)
        if "task" in args.bench:
            path = work / "task_demos.hdf5"
            scripted_demos(path, args.task_steps, list(range(args.task_demos)))
            size = args.sizes[0]
            print(
                f"\none task, {args.task_demos} demos x {args.task_steps} steps at {size} px: naive vs "
                "render.run"
            )
            res = task_bench(path, args.task_demos, args.task_steps, size, args.repeats, work, args.task_fast)
            for k in ("naive", "ours", "ours_fast"):
                if k in res:
                    print(
                        f"{k:>10}: {res[k]['wall_s']:7.1f} s wall {res[k]['cpu_s']:7.1f} s CPU"
                        f" ({res[k]['frames'] / res[k]['cpu_s']:.2f} frames/CPU s)"
                    )
            print({k: v for k, v in res.items() if k.startswith("naive_over")})
            save(args.json, "task", res, command)
        if "cull" in args.bench:
            path = work / "cull_demo.hdf5"
            scripted_demo(path, args.frames)
            with open_demo_file(path) as f:
                demo = f["demo_0"]
            res = {
                "load_average": [load()],
                "sizes": [cull_bench(demo, size, args.repeats) for size in args.sizes],
            }
            res["load_average"].append(load())
            print(
                f"\nper camera render, CPU ms (median), {args.frames}-step demo: all geoms / frustum-culled /"
                " culled keeping mirror images; speed-up; bit-identical to all geoms"
            )
            for sz in res["sizes"]:
                for r in sz["rows"]:
                    ms, sp, ex = r["cpu_ms_median"], r["speedup"], r["bit_identical"]
                    print(
                        f"{sz['size']:>4} px refl={int(r['reflection'])} {r['camera']:>18}: {ms['all']:6.1f}"
                        f" / {ms['culled']:6.1f} ({sp['culled']:.2f}x, exact {ex['culled']}) /"
                        f" {ms['culled_mirror_aware']:6.1f} ({sp['culled_mirror_aware']:.2f}x,"
                        f" exact {ex['culled_mirror_aware']}); hidden {r['hidden_median']} of {r['geoms']}"
                    )
            save(args.json, "cull", res, command)


if __name__ == "__main__":
    main()

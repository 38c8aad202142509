"""Why some LIBERO scenes render ~2x slower than others: MuJoCo's mirror pass.

With the reflection flag on (LIBERO's default and ours), MuJoCo draws the whole scene once more, mirrored in
the top of the plane and box geoms whose material has reflectance > 0; reflective meshes (bowls, plates) get
no mirror image and cost no extra pass. In LIBERO, the only such geoms are the flat stove's base (two box
geoms, ``flat_stove_1_base`` and ``flat_stove_1_base_vis``, one extra pass between them), present in every
libero_spatial and libero_goal scene and in libero_10 tasks 2 and 8; libero_object has none. This script
lists, per task, the reflective planes and boxes and measures the CPU time of one
``LiberoSim.render()`` (the dataset's views, RGB + depth) with reflections as they are, with those geoms'
reflectance set to 0, and with the reflection flag off (``--no-reflection``); medians of ``--n`` renders, the
three alternated, in one run.

    LP_NUM_THREADS=1 .venv/bin/python benchmarks/reflection.py --tasks libero_spatial:0 libero_object:0 \\
        libero_goal:0 libero_10:0 libero_10:2 --json benchmarks/results/reflection.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np

from vla4d_data import sim


def mirror_geoms(m: mujoco.MjModel) -> list[int]:
    """Geoms MuJoCo draws a mirrored scene pass for: planes and boxes with a reflective material."""
    refl = (m.geom_matid >= 0) & (m.mat_reflectance[np.maximum(m.geom_matid, 0)] > 0)
    return [
        int(i)
        for i in np.flatnonzero(
            refl & np.isin(m.geom_type, [mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX])
        )
    ]


def measure(spec: str, n: int, size: int) -> dict:
    """One task: its mirror geoms and the median render CPU time of each setting (alternated)."""
    suite, index = spec.split(":")
    with sim.LiberoSim(sim.get_task(suite, int(index)), sim.SimConfig(height=size, width=size)) as env:
        env.reset(seed=0)
        m = env.model
        geoms = mirror_geoms(m)
        saved = m.mat_reflectance.copy()
        times: dict[str, list[float]] = {"as_is": [], "mirror_geoms_off": [], "flag_off": []}
        env.render()  # warm-up
        for _ in range(n):
            for setting, ms in times.items():
                m.mat_reflectance[:] = saved
                if setting == "mirror_geoms_off":
                    m.mat_reflectance[m.geom_matid[geoms]] = 0.0
                env.config = replace(env.config, reflection=setting != "flag_off")  # render() applies it
                t = time.process_time()
                env.render()
                ms.append(1000 * (time.process_time() - t))
        m.mat_reflectance[:] = saved
        names = sorted({mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or str(g) for g in geoms})
    med = {k: round(statistics.median(v), 1) for k, v in times.items()}
    return {
        "task": spec,
        "mirror_geoms": names,
        "render_cpu_ms": med,
        "as_is_over_mirror_off": round(med["as_is"] / med["mirror_geoms_off"], 2),
        "as_is_over_flag_off": round(med["as_is"] / med["flag_off"], 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--tasks",
        nargs="+",
        default=["libero_spatial:0", "libero_object:0", "libero_goal:0", "libero_10:0", "libero_10:2"],
        help="suite:index",
    )
    ap.add_argument("--n", type=int, default=15, help="renders per setting")
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    for spec in args.tasks:
        rows.append(measure(spec, args.n, args.size))
        print(json.dumps(rows[-1]), flush=True)
    if args.json:
        args.json.write_text(json.dumps({"size": args.size, "n": args.n, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()

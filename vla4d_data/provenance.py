"""Provenance shared by every stage: versions that decide output bytes, the machine facts exact hashes depend
on,
and a stable hash of JSON payloads."""

from __future__ import annotations

import ctypes
import hashlib
import json
import platform
from pathlib import Path
from typing import Any

import numpy

import vla4d_data
from vla4d_data import sim


def sha256_json(payload: Any) -> str:
    """sha256 of a JSON payload with sorted keys (equal dicts built in another order hash alike)."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def package_versions() -> dict[str, str]:
    """Versions that decide rendered bytes (sim.versions() without the GL backend: EGL and OSMesa agree)."""
    return {k: v for k, v in sim.versions().items() if k != "MUJOCO_GL"}


def platform_info() -> dict[str, Any]:
    """The machine facts that the exact hashes depend on (see the module docstring)."""
    cpu = vla4d_data.cpu_info()["model"] or platform.processor()
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

        simd = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    except ImportError:  # another numpy layout: leave it out rather than guess
        simd = None
    core = None
    for lib in sorted((Path(numpy.__file__).parent.parent / "numpy.libs").glob("*openblas*")):
        fn = getattr(ctypes.CDLL(str(lib)), "scipy_openblas_get_corename64_", None)
        if fn is not None:
            fn.restype = ctypes.c_char_p
            core = fn().decode()
    return {"machine": platform.machine(), "cpu": cpu, "numpy_simd": simd, "openblas_core": core}

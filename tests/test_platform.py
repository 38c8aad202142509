"""The numeric-kernel pin of ``vla4d_data`` (same OpenBLAS/numpy kernels on AVX2 and AVX-512 machines) and the
platform record of manifests, which must tell what actually ran."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from vla4d_data import has_avx2_fma

RECORD = ("import os, json, vla4d_data; from vla4d_data.build.manifest import platform_info; "
          "print(json.dumps({**platform_info(), 'env': os.environ.get('OPENBLAS_CORETYPE')}))")


def _record(**env: str) -> dict:
    clean = {
        k: v for k, v in os.environ.items() if k not in ("OPENBLAS_CORETYPE", "NPY_DISABLE_CPU_FEATURES")
    }
    out = subprocess.run(
        [sys.executable, "-W", "error", "-c", RECORD],
        env={**clean, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


@pytest.mark.skipif(not has_avx2_fma(), reason="the pin applies to x86-64 CPUs with AVX2 and FMA")
def test_importing_vla4d_data_pins_openblas_and_numpy_kernels():
    rec = _record()
    assert (
        rec["env"] == "Haswell"
    )  # set for the workers it spawns, too (this machine may pick Haswell anyway)
    assert rec["openblas_core"] == "Haswell"
    assert rec["numpy_simd"] is not None and "AVX2" in rec["numpy_simd"]
    assert not any(f.startswith("AVX512") for f in rec["numpy_simd"])


@pytest.mark.skipif(not has_avx2_fma(), reason="Sandybridge kernels need AVX")
def test_a_kernel_the_user_chose_wins_and_is_recorded():
    rec = _record(OPENBLAS_CORETYPE="Sandybridge")
    assert (rec["env"], rec["openblas_core"]) == ("Sandybridge", "Sandybridge")

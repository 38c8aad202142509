"""vla4d_data: LIBERO demonstrations in, spatiotemporal LeRobot datasets out."""

import os as _os
import platform as _platform


def cpu_info() -> dict[str, object]:
    """This CPU's model name and feature flags from ``/proc/cpuinfo`` (empty where there is none)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = f.read().splitlines()
    except OSError:
        lines = []

    def field(name: str) -> str:
        return next((line.split(":", 1)[1].strip() for line in lines if line.startswith(name)), "")

    return {"model": field("model name"), "flags": frozenset(field("flags").split())}


def has_avx2_fma() -> bool:
    """An x86-64 CPU with AVX2 and FMA: the ones whose numeric kernels :func:`_pin_numeric_kernels` pins."""
    return _platform.machine() in ("x86_64", "AMD64") and {"avx2", "fma"} <= cpu_info()["flags"]


def _pin_numeric_kernels() -> None:
    """The same floating-point kernels on every x86-64 machine with AVX2, so that demos can hash alike across
    them
    (checked on two: libero_goal task 0's 50 demos, and the dataset rendered from them, hash alike on an AMD
    EPYC with AVX2 and an Intel Xeon with AVX-512).

    robosuite's controller runs on numpy and OpenBLAS, which pick kernels by CPU at load time; another kernel
    gives other demos in the last bits (measured: OpenBLAS's Sandybridge kernels instead of Haswell change the
    demo hashes, not their lengths). OpenBLAS is pinned to its Haswell kernels (what AVX2 machines such as
    this project's take by themselves) and numpy's AVX-512 paths are switched off. Only environment defaults,
    read when numpy loads: a variable the user set wins, and a process that loaded numpy before importing
    vla4d_data keeps its kernels (its spawned workers get the pin). ``pipeline_manifest.platform_info``
    records what ran.
    """
    if has_avx2_fma():  # Haswell kernels need both; older CPUs keep their own
        _os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")
        # numpy 2.2's dispatched AVX-512 targets (naming one it does not dispatch is an ImportWarning)
        _os.environ.setdefault(
            "NPY_DISABLE_CPU_FEATURES",
            "AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL",
        )


_pin_numeric_kernels()

"""Process helpers shared by the process pools of ``vla4d demos generate`` and ``vla4d build``."""

from __future__ import annotations

import os
import signal


def die_with_parent(parent: int) -> None:
    """Makes this (worker) process receive SIGKILL when its parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``).

    Call it first thing in a pool initializer with the driver's pid, so a killed driver (``kill -9``, a closed
    terminal) leaves no orphan still running or writing while its rerun starts. Elsewhere than Linux it does
    nothing: orphans finish their current task.
    """
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


def cpu_count() -> int:
    """CPUs this process may run on (its affinity mask: what a container or ``taskset`` allows), at least
    1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def set_gl_threads(threads: int | None) -> None:
    """Sets Mesa llvmpipe's rasteriser threads (``LP_NUM_THREADS``) for GL contexts this process creates
    later.

    Call it before the process's first GL context (llvmpipe reads it once). ``None`` leaves the environment
    (llvmpipe's default is one thread per CPU). Without llvmpipe (a GPU through EGL) it changes nothing.
    """
    if threads is not None:
        os.environ["LP_NUM_THREADS"] = str(threads)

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

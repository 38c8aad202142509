"""Process helpers shared by the process pools of ``vla4d demos generate``, ``vla4d build`` and the model's
feature cache."""

from __future__ import annotations

import fcntl
import os
import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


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


class LockHeld(RuntimeError):
    """Another process holds the lock file (raised by :func:`file_lock` when not waiting)."""


@contextmanager
def file_lock(path: Path, what: str, wait: bool) -> Iterator[bool]:
    """Holds an exclusive ``flock`` on ``path`` (created) for the block; it dies with the process, even on
    ``kill -9``, so a crashed holder never blocks a rerun. The holder's pid is written into the file, so the
    message of the one that finds it taken can name it.

    Yields whether this process had to wait (the caller may find the work done meanwhile).

    Raises:
        LockHeld: ``wait`` is false and another process holds it (naming ``what``, the file and its holder).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        waited = False
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            who = fh.read().strip() or "another process"
            if not wait:
                raise LockHeld(f"{what}: already running ({who} holds {path})") from None
            print(f"{what}: {who} holds {path}; waiting for it", file=sys.stderr, flush=True)
            fcntl.flock(fh, fcntl.LOCK_EX)
            waited = True
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}\n")
        fh.flush()
        yield waited

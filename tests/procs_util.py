"""Process-tree helpers for tests that kill a driver and check its workers (Linux /proc)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path


def worker_platform() -> dict:
    """The ``platform_info()`` a spawned worker records: a fresh process with this one's environment that
    imports
    vla4d_data first (kernel-pinned, where a test process that loaded numpy before may not be)."""
    record = (
        "import json, vla4d_data; from vla4d_data.build.manifest import platform_info as p; "
        "print(json.dumps(p()))"
    )
    return json.loads(
        subprocess.run([sys.executable, "-c", record], capture_output=True, text=True, check=True).stdout
    )


def children(pid: int) -> set[int]:
    """Direct children of ``pid`` (all its threads' children), empty when it is gone."""
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie waiting to be reaped counts as dead)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_dead(pids, timeout: float = 60.0) -> set[int]:
    """Waits up to ``timeout`` seconds for every pid to end; returns those still alive."""
    deadline = time.monotonic() + timeout
    left = {p for p in pids if alive(p)}
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = {p for p in left if alive(p)}
    return left


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of ``pid`` so far (0 when it is gone)."""
    import os

    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


def pool_workers(pids) -> set[int]:
    """The multiprocessing pool workers among ``pids`` (not its resource tracker)."""
    out = set()
    for pid in pids:
        try:
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                out.add(pid)
        except OSError:
            pass
    return out or set(pids)

"""Engines of ``vla4d build``: run shards (:func:`vla4d_data.build.pipeline.render_shard`) and report each
result.

Both call ``on_result(shard, marker, None)`` for a finished shard and ``on_result(shard, None, error text)``
for a failed one, in completion order; the build's output does not depend on that order.
"""

from __future__ import annotations

import os
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from vla4d_data import procs
from vla4d_data.build.plan import BuildConfig, Shard
from vla4d_data.build.shards import render_shard

OnResult = Callable[[Shard, dict[str, Any] | None, str | None], None]  # (shard, marker, error text)


def _init_worker(parent: int, log_dir: Path | None) -> None:
    """Worker initializer: dies with the driver, and writes its output to a log file.

    SIGKILL on the driver's death (Linux ``prctl(PR_SET_PDEATHSIG)``), so a killed run leaves no orphan
    writing into the work folder while its rerun starts. stdout/stderr (x265's and LeRobot's chatter, which
    would break the progress bar) go to ``<work>/logs/worker-<pid>.log``; failures still reach the driver with
    their traceback.
    """
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(log_dir / f"worker-{os.getpid()}.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
    procs.die_with_parent(parent)


def run_local(cfg: BuildConfig, shards: list[Shard], on_result: OnResult) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # MuJoCo/GL state is not fork-safe
    with ProcessPoolExecutor(
        max_workers=min(cfg.workers, len(shards)),
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(os.getpid(), cfg.work / "logs"),
    ) as pool:
        futures = {pool.submit(render_shard, cfg, s): s for s in shards}
        try:
            for fut in as_completed(futures):
                exc = fut.exception()
                if exc is None:
                    on_result(futures[fut], fut.result(), None)
                else:
                    on_result(futures[fut], None, "".join(traceback.format_exception(exc)).strip())
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def run_ray(cfg: BuildConfig, shards: list[Shard], on_result: OnResult) -> None:
    import ray

    started = not ray.is_initialized()
    if started and cfg.address:
        ray.init(address=cfg.address, log_to_driver=False)
    elif started:
        # A small object store: shards return a marker dict only, and the machine is shared.
        ray.init(
            num_cpus=cfg.workers,
            include_dashboard=False,
            log_to_driver=False,
            object_store_memory=256 * 1024**2,
        )
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(render_shard)
        refs = {task.remote(cfg, s): s for s in shards}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                try:
                    on_result(refs[ref], ray.get(ref), None)
                except ray.exceptions.RayError as err:
                    on_result(refs[ref], None, str(err))
    finally:
        if started:
            ray.shutdown()

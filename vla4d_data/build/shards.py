"""One shard of ``vla4d build``, rendered in a worker process or a Ray task."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from vla4d_data import procs
from vla4d_data.build.plan import SHARD_MARKER, BuildConfig, Shard, shard_root
from vla4d_data.provenance import platform_info
from vla4d_data.render import renderer as render
from vla4d_data.render.lerobot_io import partial_path


def render_shard(cfg: BuildConfig, shard: Shard) -> dict[str, Any]:
    """Renders one shard into ``<work>/shards/<id>`` and writes its completion marker last; returns the
    marker.

    Demo drops and demo errors are recorded in the shard's report (the marker repeats its counts); anything
    else (a bug, a crash, a full disk) propagates and leaves no marker, so the shard is redone on a rerun.
    """

    procs.set_gl_threads(cfg.gl_threads)  # before this worker's first GL context
    cpu0 = time.process_time()  # all of this process's threads (the video encoders' included)
    root = shard_root(cfg.work, shard)
    for stale in (root, partial_path(root)):
        if stale.exists():
            shutil.rmtree(stale)  # left by an interrupted run or rendered with other options
    root.parent.mkdir(parents=True, exist_ok=True)
    rcfg = cfg.render_config(root, shard.demo_keys, Path(shard.file))
    try:
        report = render.run(rcfg, encoder_threads=cfg.encoder_threads)
    except render.RenderError as err:  # demo errors or nothing rendered: the dataset and report are written
        report = err.report
    rep = report.to_dict()
    marker = {
        "id": shard.id,
        "fingerprint": shard.fingerprint,
        "episodes_in": rep["episodes_in"],
        "episodes_out": rep["episodes_out"],
        "frames_out": rep["frames_out"],
        "dropped": len(rep["dropped"]),
        "errors": rep["errors"],
        "render_s": rep["render_s"],
        "write_s": rep["write_s"],
        "wall_s": rep["wall_s"],
        "cpu_s": round(time.process_time() - cpu0, 2),
        "gl_threads": os.environ.get("LP_NUM_THREADS"),  # what the times above were measured with
        "pid": os.getpid(),
        "platform": platform_info(),  # this worker's (the manifest records where its shards were rendered)
    }
    tmp = root / (SHARD_MARKER + ".tmp")
    tmp.write_text(json.dumps(marker, indent=1) + "\n")
    tmp.replace(root / SHARD_MARKER)
    return marker

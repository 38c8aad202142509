"""Cost of the last step of ``vla4d build``: merging shards, one level vs two levels
(``pipeline_merge.aggregate``).

LeRobot's ``aggregate_datasets`` appends each source's mp4 to the destination file by rewriting that file, so
a one-level merge of many shards is quadratic while the 200 MB files fill; the build merges in two levels
(groups of ``group_size`` shards, then the groups). This script merges the same N sources both ways in one run
and prints CPU and wall times and their ratio, and checks that the two outputs hold the same episodes (rows
and video packets, ``pipeline_manifest.episode_hashes``) and whether their files are also byte-identical.

The sources are finished shards of a build's work folder, repeated in order up to N (the full build has 200
shards of 10 demos). Example (shards of the full build's libero_spatial tasks, copied away from a running
build):

    .venv/bin/python benchmarks/merge.py --shards 'data/vla4d_libero.work/shards/libero_spatial-0[0-3]-*' --n
    200
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from vla4d_data.build import manifest as pipeline_manifest
from vla4d_data.build import merge as pipeline_merge


def _digests(root: Path, parts: tuple[str, ...]) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for part in parts
        for p in sorted((root / part).rglob("*"))
        if p.is_file()
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shards", required=True, help="glob of shard folders (finished LeRobot shard datasets)")
    ap.add_argument("--n", type=int, default=200, help="sources to merge (the shards repeated in order)")
    ap.add_argument("--repo-id", default="vla4d/libero")
    ap.add_argument("--tmp", type=Path, default=None, help="scratch folder (default: a temporary one)")
    ap.add_argument("--json", type=Path, default=None, help="append the result here")
    args = ap.parse_args()
    shards = [Path(p) for p in sorted(glob.glob(args.shards))]
    if not shards:
        raise SystemExit(f"no shard matches {args.shards}")
    roots = [shards[i % len(shards)] for i in range(args.n)]
    g = pipeline_merge.group_size(roots)
    tmp = Path(tempfile.mkdtemp(prefix="vla4d-merge-", dir=args.tmp))
    result: dict = {
        "sources": args.n,
        "distinct_shards": len(shards),
        "group_size": g,
        "cpus": os.cpu_count(),
    }
    try:
        for name, group in (("one_level", args.n), ("two_level", g)):
            out = tmp / name
            t, c = time.perf_counter(), time.process_time()
            pipeline_merge.aggregate(args.repo_id, roots, out, tmp / f"scratch-{name}", group=group)
            result[name] = {
                "wall_s": round(time.perf_counter() - t, 1),
                "cpu_s": round(time.process_time() - c, 1),
            }
            print(name, result[name], flush=True)
        same = _digests(tmp / "one_level", ("data", "videos")) == _digests(
            tmp / "two_level", ("data", "videos")
        )
        result["data_and_video_files_identical"] = same
        result["episodes_identical"] = pipeline_manifest.episode_hashes(
            tmp / "one_level"
        ) == pipeline_manifest.episode_hashes(tmp / "two_level")
        result["cpu_ratio"] = round(result["one_level"]["cpu_s"] / result["two_level"]["cpu_s"], 2)
        result["wall_ratio"] = round(result["one_level"]["wall_s"] / result["two_level"]["wall_s"], 2)
        result["load_average"] = round(os.getloadavg()[0], 1)
        result["measured"] = time.strftime("%Y-%m-%d %H:%M")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result, indent=1))
    if args.json is not None:
        data = json.loads(args.json.read_text()) if args.json.is_file() else []
        args.json.write_text(json.dumps([*data, result], indent=1) + "\n")


if __name__ == "__main__":
    main()

"""A whole dataset through ``vla4d push`` and ``vla4d pull``, against the local Hub stand-in
(``tests/hub_server.py``,
the same one the tests use; the public hub cannot be reached from here): how many files and commits a real
dataset needs, the wall time of each step on this machine, and that the pulled copy is byte-identical and
opens with ``LeRobotDataset``. The stand-in keeps its repos under ``--work`` (about the dataset's size again,
twice with the pull; removed at the end unless ``--keep``).

    .venv/bin/python benchmarks/hub_push.py data/vla4d_libero_20tasks --json benchmarks/results/hub_push.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, help="a local LeRobot dataset written by vla4d")
    ap.add_argument("--files-per-commit", type=int, default=75)
    ap.add_argument("--work", type=Path, default=None, help="folder for the stand-in's repos and the pull")
    ap.add_argument("--keep", action="store_true", help="keep --work afterwards")
    ap.add_argument("--json", type=Path, default=None, help="write the result here")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="vla4d-hub-", dir=args.work))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from hub_server import HubServer

    with HubServer(work / "hub") as server:
        # huggingface_hub reads these at import: set before it is imported (no patching of the library)
        os.environ.update(
            {
                "HF_ENDPOINT": server.endpoint,
                "HF_TOKEN": server.token,
                "HF_HUB_DISABLE_XET": "1",
                "HF_HOME": str(work / "hf_home"),
                "HF_HUB_DISABLE_TELEMETRY": "1",
                "HF_HUB_DISABLE_PROGRESS_BARS": "1",
            }
        )
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        from vla4d_data.publish import hub

        repo_id = f"bench/{args.dataset.name}"
        t0 = time.perf_counter()
        pushed = hub.push(
            hub.PushConfig(dataset=args.dataset, repo_id=repo_id, files_per_commit=args.files_per_commit)
        )
        push_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        again = hub.push(
            hub.PushConfig(dataset=args.dataset, repo_id=repo_id, files_per_commit=args.files_per_commit)
        )
        repush_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        pulled = hub.pull(hub.PullConfig(repo_id=repo_id, out=work / "pulled"))
        pull_s = time.perf_counter() - t0
        ds = LeRobotDataset(repo_id, root=work / "pulled")
        local = LeRobotDataset(repo_id, root=args.dataset)
        same = (ds.meta.total_episodes, ds.meta.total_frames) == (
            local.meta.total_episodes,
            local.meta.total_frames,
        )
        size = sum(p.stat().st_size for p in args.dataset.rglob("*") if p.is_file())
        out = {
            "dataset": str(args.dataset),
            "files": pushed.files,
            "bytes": size,
            "files_per_commit": args.files_per_commit,
            "commits": pushed.commits,
            "push_s": round(push_s, 1),
            "repush_unchanged": {
                "commits": again.commits,
                "s": round(repush_s, 1),
                "same_head": again.commit == pushed.commit,
            },
            "pull": {"files": pulled.files, "bytes": pulled.bytes, "s": round(pull_s, 1)},
            "pulled_opens_with_same_counts": same,
            "episodes": ds.meta.total_episodes,
            "frames": ds.meta.total_frames,
            "tag": pushed.tag,
        }
    print(
        f"push: {out['files']} files ({size / 1e6:.1f} MB) in {pushed.commits} commits of <= "
        f"{args.files_per_commit},"
        f" {out['push_s']} s; unchanged re-push: {again.commits} commits, {out['repush_unchanged']['s']} s;"
        f" pull + verify: {pulled.files} files, {out['pull']['s']} s; LeRobotDataset of the pull:"
        f" {ds.meta.total_episodes} episodes, {ds.meta.total_frames} frames "
        f"({'same' if same else 'DIFFERENT'})"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    if not args.keep:
        shutil.rmtree(work)
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()

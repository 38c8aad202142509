"""vla4d push / pull against the local Hub stand-in (tests/hub_server.py): round trip, card, retries, resume,
errors, and the token never showing up in any output.

Nothing here leaves 127.0.0.1: HF_ENDPOINT and huggingface_hub's import-time constants point at the stand-in,
HF_HOME is a tmp dir (the user's cache and token are never read), Xet is off.
"""

from __future__ import annotations

import json
import logging
import shutil
import socket
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from vla4d_data import schema as C
from vla4d_data.cli import app
from vla4d_data.publish import card, hub

sys.path.insert(0, str(Path(__file__).parent))
from hub_server import HubServer, closed_port

FPS, EPISODES, FRAMES = 10, 2, 10
FAST = {"retries": 3, "backoff_s": 0.01}  # our retry loop, without the waits


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    # page_size=4: every tree listing of the tiny dataset spans several pages (exercises the Link header)
    with HubServer(tmp_path_factory.mktemp("hub"), page_size=4) as srv:
        yield srv


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """2 episodes x 10 frames, float features only (no video), plus vla4d's provenance sidecars."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("ds") / "tiny"
    feats = {C.OBS_STATE: {"dtype": "float32", "shape": (C.STATE_DIM,), "names": list(C.STATE_NAMES)},
             C.ACTION: {"dtype": "float32", "shape": (C.ACTION_DIM,), "names": list(C.ACTION_NAMES)}}
    ds = LeRobotDataset.create(repo_id="vla4d/tiny", fps=FPS, features=feats, root=root, use_videos=False,
                               robot_type=C.ROBOT_TYPE)
    rng = np.random.default_rng(0)
    for _ in range(EPISODES):
        for _ in range(FRAMES):
            ds.add_frame(
                {
                    C.OBS_STATE: rng.standard_normal(C.STATE_DIM).astype(np.float32),
                    C.ACTION: rng.uniform(-1, 1, C.ACTION_DIM).astype(np.float32),
                    C.TASK: "pick up the bowl",
                }
            )
        ds.save_episode()
    ds.finalize()
    run = {
        "config": {"fps": FPS, "cameras": ["agentview"], "replay": "states"},
        "versions": {"mujoco": "3.3.2", "lerobot": "0.6.1"},
        "files": ["libero_spatial/task_demo.hdf5"],
    }
    report = {
        "episodes_in": 3,
        "episodes_out": 2,
        "frames_out": 20,
        "noops_removed": 5,
        "dropped": [{"file": "x", "demo": "demo_2", "kind": "replay_failed", "reason": "drift"}],
    }
    (root / C.VLA4D_META_DIR).mkdir(parents=True)
    (root / C.RUN_FILE).write_text(json.dumps(run))
    (root / C.REPORT_FILE).write_text(json.dumps(report))
    (root / C.EPISODE_META_DIR).mkdir()
    for i in range(EPISODES):
        rec = {
            C.EP_SOURCE_FILE: "libero_spatial/task_demo.hdf5",
            C.EP_SOURCE_DEMO: f"demo_{i}",
            C.EP_SOURCE_HASH: f"{i:064x}",
        }
        (root / C.EPISODE_META_FILE.format(index=i)).write_text(json.dumps(rec))
    return root


@pytest.fixture(autouse=True)
def hf_env(tmp_path, monkeypatch, server):
    """Points huggingface_hub at the stand-in, with a tmp HF_HOME and the stand-in's token in HF_TOKEN."""
    import huggingface_hub.constants as hc
    import huggingface_hub.utils._http as hh

    home = tmp_path / "hf_home"
    for k, v in {
        "HF_HOME": str(home),
        "HF_ENDPOINT": server.endpoint,
        "HF_HUB_DISABLE_XET": "1",
        "HF_HUB_OFFLINE": "0",
        "HF_HUB_DISABLE_TELEMETRY": "1",
        "HF_HUB_DISABLE_PROGRESS_BARS": "1",
        "HF_TOKEN": server.token,
    }.items():
        monkeypatch.setenv(k, v)
    monkeypatch.delenv("HUGGING_FACE_HUB_TOKEN", raising=False)
    # huggingface_hub reads these once, at import time: the env vars alone would not reach it. ENDPOINT and
    # the URL template built from it must change together (hf_hub_url swaps the prefix only if they agree).
    for name, value in {
        "ENDPOINT": server.endpoint,
        "HF_HUB_DISABLE_XET": True,
        "HF_HUB_OFFLINE": False,
        "HUGGINGFACE_CO_URL_TEMPLATE": server.endpoint + "/{repo_id}/resolve/{revision}/{filename}",
        "HF_HUB_DISABLE_TELEMETRY": True,
        "HF_HOME": str(home),
        "HF_HUB_CACHE": str(home / "hub"),
        "HF_TOKEN_PATH": str(home / "token"),
        "HF_STORED_TOKENS_PATH": str(home / "stored_tokens"),
    }.items():
        monkeypatch.setattr(hc, name, value)
    # huggingface_hub's own backoff sleeps 1-8 s between retries; the retry logic still runs, without the
    # wait.
    monkeypatch.setattr(hh, "time", SimpleNamespace(sleep=lambda s: None))
    monkeypatch.setattr(hub, "time", SimpleNamespace(sleep=lambda s: None))  # ours too (CLI runs use 2 s)
    # Guard: no name lookup (hence no connection) for anything but the loopback interface.
    real_getaddrinfo = socket.getaddrinfo

    def loopback_only(host, *args, **kwargs):
        if host not in ("127.0.0.1", "localhost", b"127.0.0.1"):
            raise OSError(f"test guard: refusing to resolve {host!r}; tests only talk to 127.0.0.1")
        return real_getaddrinfo(host, *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", loopback_only)
    yield
    server.faults.clear()


def _hub_files(server: HubServer, repo_id: str, rev: str = "main") -> dict[str, bytes]:
    with server.state.lock:
        files = sorted(server.repo(repo_id).resolve(rev).files)
    return {p: server.read(repo_id, p, rev) for p in files}


def _push(dataset: Path, repo_id: str, **kw) -> hub.PushResult:
    return hub.push(hub.PushConfig(dataset=dataset, repo_id=repo_id, **(FAST | kw)))


def _pull(repo_id: str, out: Path, **kw) -> hub.PullResult:
    return hub.pull(hub.PullConfig(repo_id=repo_id, out=out, **(FAST | kw)))


# -- the card ----------------------------------------------------------------------------------------------


def test_card_from_provenance(dataset):
    text = card.build_card(dataset, "me/tiny")
    _, front, body = text.split("---\n", 2)
    meta = yaml.safe_load(front)
    assert meta["license"] == "apache-2.0" and meta["task_categories"] == ["robotics"]
    assert {"LeRobot", "LIBERO", "vla4d"} <= set(meta["tags"])
    assert meta["configs"] == [{"config_name": "default", "data_files": "data/*/*.parquet"}]
    assert f"{EPISODES} episodes, {EPISODES * FRAMES} frames at {FPS} fps" in body
    # every feature of info.json has a row with dtype, shape and the convention from constants.py
    info = json.loads((dataset / "meta" / "info.json").read_text())
    rows = {line.split(" | ")[0].strip("| `"): line for line in body.splitlines() if line.startswith("| `")}
    assert set(info["features"]) <= set(rows)
    assert "float32 | [9] | eef_x" in rows[C.OBS_STATE] and "eef quat (4, x y z w)" in rows[C.OBS_STATE]
    assert "gripper -1 open/+1 close" in rows[C.ACTION]
    assert "frame_index / fps, seconds" in rows[C.TIMESTAMP]
    # provenance: render config, versions, cleaning counts, source demo hashes
    assert "| replay | states |" in body and "| mujoco | 3.3.2 |" in body
    assert "| episodes_out | 2 |" in body and "| dropped: replay_failed | 1 |" in body
    assert f"{1:064x}" in body and "manifest digest" in body
    assert "upright" in body  # the conventions section (constants.py's module docstring)
    assert "world point cloud" not in body  # that recipe needs depth and camera matrices (tested on a render)
    assert "Noise-injected" not in body  # the action column is the executed actions


def test_card_says_when_the_action_column_is_the_experts_labels_not_the_executed_actions(dataset, tmp_path):
    """Episodes rendered from noise-injected demos (their sidecar's ``action_source``): the card says their
    action column is the expert's commands, which an open-loop replay does not retrace."""
    copy = tmp_path / "noisy"
    shutil.copytree(dataset, copy)
    sidecar = min((copy / C.EPISODE_META_DIR).glob("episode_*.json"))
    sidecar.write_text(json.dumps({**json.loads(sidecar.read_text()), C.EP_ACTION_SOURCE: "expert_actions"}))
    body = card.build_card(copy, "me/tiny")
    assert f"in 1 of the {EPISODES} episodes the `action` column is the expert's own commands" in body


def test_card_convention_of_camera_keys():
    conv = card.key_conventions()
    assert "upright" in card.convention(C.image_key("agentview"), conv)
    assert "depth" in card.convention(C.depth_key("wrist"), conv)
    assert "OpenCV" in card.convention(C.extrinsics_key("wrist"), conv)
    assert "pixels" in card.convention(C.intrinsics_key("agentview"), conv)


# -- push and pull -----------------------------------------------------------------------------------------


def test_push_pull_round_trip(dataset, server, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    r = _push(dataset, "me/roundtrip")
    assert r.tag == "v3.0" and server.repo("me/roundtrip").tags["v3.0"] == r.commit
    on_hub = _hub_files(server, "me/roundtrip")
    assert set(on_hub) == set(hub.local_files(dataset)) | {"README.md", ".gitattributes"}
    for rel in hub.local_files(dataset):
        assert on_hub[rel] == (dataset / rel).read_bytes(), rel
    readme = on_hub["README.md"].decode()
    assert f"{EPISODES} episodes, {EPISODES * FRAMES} frames" in readme and "| total_frames | 20 |" in readme
    assert server.count("tree") > 1  # several pages were fetched

    # an unchanged dataset pushes nothing new and lands on the same commit
    puts = server.count("lfs_put")
    again = _push(dataset, "me/roundtrip")
    assert again.commit == r.commit and again.changed_bytes == 0 and server.count("lfs_put") == puts

    p = _pull("me/roundtrip", tmp_path / "pulled")
    assert p.commit == r.commit and p.files == len(on_hub) and not p.extra_files
    for rel, data in on_hub.items():
        assert (tmp_path / "pulled" / rel).read_bytes() == data, rel
    ds = LeRobotDataset("me/roundtrip", root=tmp_path / "pulled")
    orig = LeRobotDataset("vla4d/tiny", root=dataset)
    assert len(ds) == EPISODES * FRAMES and ds.meta.total_episodes == EPISODES
    for i in (0, 13):
        assert np.array_equal(ds[i][C.OBS_STATE].numpy(), orig[i][C.OBS_STATE].numpy())
    # pulling again into the same folder resumes / re-verifies without downloading again
    gets = server.count("resolve")
    assert _pull("me/roundtrip", tmp_path / "pulled").commit == r.commit
    assert server.count("resolve") == gets


def test_push_mirrors_deletions_and_branches(dataset, server, tmp_path):
    local = tmp_path / "ds"
    shutil.copytree(dataset, local)
    extra = local / C.VLA4D_META_DIR / "extra.json"
    extra.write_text("{}\n")
    _push(local, "me/mirror")
    assert "meta/vla4d/extra.json" in _hub_files(server, "me/mirror")
    extra.unlink()
    r = _push(local, "me/mirror")
    assert r.deleted == ["meta/vla4d/extra.json"] and "meta/vla4d/extra.json" not in _hub_files(
        server, "me/mirror"
    )

    dev = _push(local, "me/mirror", revision="dev")
    assert dev.tag is None and server.repo("me/mirror").branches["dev"] == dev.commit
    assert server.repo("me/mirror").tags["v3.0"] == r.commit  # the version tag stays on main
    assert _pull("me/mirror", tmp_path / "dev", revision="dev").commit == dev.commit


def test_commit_batches_put_info_json_and_the_card_last():
    from huggingface_hub import CommitOperationAdd, CommitOperationDelete

    def add(p):
        return CommitOperationAdd(path_in_repo=p, path_or_fileobj=b"x")

    adds = [add("meta/info.json"), *(add(f"data/f{i}.parquet") for i in range(5)), add("README.md")]
    dels = [CommitOperationDelete(path_in_repo="videos/old.mp4")]
    paths = [[op.path_in_repo for op in b] for b in hub.commit_batches(adds, dels, 3)]
    assert paths == [
        ["data/f0.parquet", "data/f1.parquet", "data/f2.parquet"],
        ["data/f3.parquet", "data/f4.parquet", "videos/old.mp4"],
        ["meta/info.json", "README.md"],
    ]
    assert [len(b) for b in hub.commit_batches(adds, dels, 8)] == [8]  # small: one commit, final files in it
    assert [len(b) for b in hub.commit_batches(adds[1:3], [], 3)] == [2]  # info.json unchanged: not committed
    assert hub.commit_batches([], [], 3) == []


def test_push_in_several_commits_is_only_complete_at_the_end_and_resumes(dataset, server, tmp_path):
    repo_id, files = "me/batched", len(hub.local_files(dataset)) + 1  # + README.md
    ok = server.count("commit", 200)
    server.faults.drop_after("commit", 2)  # the connection dies on every commit after the second
    with pytest.raises(hub.HubError, match="commit 3 of"):
        _push(dataset, repo_id, files_per_commit=2)
    repo = server.repo(repo_id)
    assert server.count("commit", 200) - ok == 2
    head = repo.resolve("main").files
    assert (
        len(head) == 1 + 4 and "meta/info.json" not in head and "README.md" not in head
    )  # .gitattributes + 4
    assert "v3.0" not in repo.tags  # what LeRobot loads never points at a partial push
    with pytest.raises(hub.HubError, match="holds no meta/info.json.*stopped part way"):
        _pull(repo_id, tmp_path / "partial")
    assert not (tmp_path / "partial").exists()

    server.faults.clear()
    r = _push(dataset, repo_id, files_per_commit=2)
    rest = files - 4 - 2  # not committed yet, besides info.json and the card (which then go alone, last)
    assert r.commits == server.count("commit", 200) - ok - 2 == -(-rest // 2) + 1
    last = repo.resolve("main")
    assert {"meta/info.json", "README.md"} <= set(last.files) - set(repo.commits[last.parent].files)
    assert repo.tags["v3.0"] == r.commit == last.oid and r.files == files
    for rel in hub.local_files(dataset):
        assert server.read(repo_id, rel) == (dataset / rel).read_bytes(), rel
    assert _push(dataset, repo_id, files_per_commit=2).commits == 0  # nothing left to send
    assert _pull(repo_id, tmp_path / "whole").behind_tag is None


def test_pull_warns_when_main_is_past_the_version_tag(dataset, server, tmp_path):
    """An update that stopped between commits: main holds new files, the v3.0 tag the last complete push."""
    local = tmp_path / "ds"
    shutil.copytree(dataset, local)
    first = _push(local, "me/update")
    (local / C.VLA4D_META_DIR / "extra.json").write_text("{}\n")
    _push(local, "me/update", tag_version=False)  # as if stopped before the tag moved
    r = _pull("me/update", tmp_path / "main")
    assert r.behind_tag and "v3.0" in r.behind_tag and first.commit in r.behind_tag
    assert _pull("me/update", tmp_path / "tagged", revision="v3.0").commit == first.commit


def test_cli_push_pull_with_hf_endpoint(dataset, server, tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["push", str(dataset), "me/cli"])  # endpoint from HF_ENDPOINT
    assert res.exit_code == 0, res.output
    assert "pushed" in res.output and server.endpoint in res.output and server.token not in res.output
    res = runner.invoke(app, ["pull", "me/cli", "--out", str(tmp_path / "pulled")])
    assert res.exit_code == 0, res.output
    assert "hashes verified" in res.output and server.token not in res.output
    assert (tmp_path / "pulled" / "meta" / "info.json").read_bytes() == (
        dataset / "meta" / "info.json"
    ).read_bytes()


# -- transient failures, resume ------------------------------------------------------------------------------


def test_retries_after_injected_500s(dataset, server, tmp_path):
    server.faults.fail("preupload", 2)  # huggingface_hub's own backoff retries this one
    server.faults.fail("commit", 2)  # ours does this one (huggingface_hub does not retry commits)
    server.faults.fail("create", 1, mode="drop")
    r = _push(dataset, "me/flaky")
    assert server.count("commit", 500) == 2 and server.count("preupload", 500) == 2
    assert r.commit == server.repo("me/flaky").branches["main"]

    server.faults.fail("info", 2)
    server.faults.fail("tree", 1, mode="drop")
    assert _pull("me/flaky", tmp_path / "pulled").commit == r.commit


def test_persistent_500_fails_and_says_so(dataset, server):
    server.faults.fail("commit", 10)
    with pytest.raises(hub.HubError, match=r"commit failed on .*after 3 attempts.*500"):
        _push(dataset, "me/down")
    assert server.repo("me/down").resolve("main").files.keys() == {".gitattributes"}


def test_interrupted_push_fails_then_resumes(dataset, server):
    puts = server.count("lfs_put", 200)
    server.faults.drop_after("lfs_put", 1)  # the connection dies after the first LFS upload
    res = CliRunner().invoke(app, ["push", str(dataset), "me/resume", "--retries", "2"])
    assert res.exit_code != 0 and "pushed" not in res.output
    assert "run the same command again" in res.output
    assert server.repo("me/resume").resolve("main").files.keys() == {".gitattributes"}  # nothing committed
    done = server.count("lfs_put", 200)
    assert done == puts + 1

    server.faults.clear()
    r = _push(dataset, "me/resume")
    lfs = [p for p, e in server.repo("me/resume").resolve(r.commit).files.items() if e.lfs]
    assert server.count("lfs_put", 200) - done == len(lfs) - 1  # the uploaded object was not sent again
    for rel in hub.local_files(dataset):
        assert server.read("me/resume", rel) == (dataset / rel).read_bytes()


def test_pull_detects_corrupted_download(dataset, server, tmp_path):
    _push(dataset, "me/corrupt")
    with server.state.lock:
        entry = server.repo("me/corrupt").resolve("main").files["meta/info.json"]
    obj = server.state.objects / entry.sha256
    good = obj.read_bytes()
    obj.write_bytes(good.replace(b'"fps": 10', b'"fps": 99'))  # same size, other content
    try:
        with pytest.raises(hub.HubVerifyError, match="meta/info.json"):
            _pull("me/corrupt", tmp_path / "pulled")
        assert not (tmp_path / "pulled" / "meta" / "info.json").exists()  # removed, so a new pull fetches it
    finally:
        obj.write_bytes(good)
    assert _pull("me/corrupt", tmp_path / "pulled").files > 0


# -- clear errors, and the token never shows ----------------------------------------------------------------


@pytest.mark.parametrize("repo_id", ["bad id", "a/b/c", "no-namespace", "x/y.git"])
def test_bad_repo_id(dataset, repo_id):
    with pytest.raises(ValueError, match="bad repo id"):
        hub.PushConfig(dataset=dataset, repo_id=repo_id)
    res = CliRunner().invoke(app, ["pull", repo_id, "--out", "unused"])
    assert res.exit_code == 2 and "bad repo id" in res.output


def test_unreachable_endpoint(dataset, tmp_path):
    url = f"http://127.0.0.1:{closed_port()}"
    with pytest.raises(
        hub.HubUnreachableError, match=f"cannot reach the hub endpoint {url} after 3 attempts"
    ):
        _push(dataset, "me/nowhere", endpoint=url)
    with pytest.raises(hub.HubUnreachableError, match=url):
        _pull("me/nowhere", tmp_path / "p", endpoint=url)
    res = CliRunner().invoke(app, ["push", str(dataset), "me/nowhere", "--endpoint", url, "--retries", "1"])
    assert res.exit_code == 2 and url in res.output


def test_missing_token(dataset, monkeypatch):
    monkeypatch.delenv("HF_TOKEN")
    with pytest.raises(hub.HubAuthError, match=r"no Hugging Face token.*HF_TOKEN.*hf auth login"):
        _push(dataset, "me/notoken")
    res = CliRunner().invoke(app, ["push", str(dataset), "me/notoken"])
    assert res.exit_code == 2 and "HF_TOKEN" in res.output


def test_private_repo_needs_token_to_pull(dataset, server, tmp_path, monkeypatch):
    _push(dataset, "me/private", private=True)
    monkeypatch.delenv("HF_TOKEN")
    with pytest.raises(hub.HubNotFoundError, match=r"me/private not found.*no token was sent.*HF_TOKEN"):
        _pull("me/private", tmp_path / "p")


def test_token_never_in_output(dataset, server, tmp_path, monkeypatch, caplog, capfd):
    caplog.set_level(logging.DEBUG)
    runner = CliRunner()
    outputs = []
    server.faults.fail("commit", 1)
    server.faults.fail("preupload", 1, mode="drop")
    outputs.append(runner.invoke(app, ["push", str(dataset), "me/secret"]).output)
    server.faults.fail("commit", 10)
    outputs.append(runner.invoke(app, ["push", str(dataset), "me/secret2", "--retries", "2"]).output)
    outputs.append(runner.invoke(app, ["pull", "me/secret", "--out", str(tmp_path / "p")]).output)
    outputs.append(
        runner.invoke(
            app,
            [
                "push",
                str(dataset),
                "me/x",
                "--endpoint",
                f"http://127.0.0.1:{closed_port()}",
                "--retries",
                "1",
            ],
        ).output
    )
    wrong = "hf_wrong_token_also_secret"
    monkeypatch.setenv("HF_TOKEN", wrong)
    res = runner.invoke(app, ["push", str(dataset), "me/secret"])
    assert res.exit_code == 2 and "refused the token (HTTP 401)" in res.output
    outputs.append(res.output)
    captured = capfd.readouterr()
    text = "\n".join(outputs) + caplog.text + captured.out + captured.err
    assert "pushed" in outputs[0] and "pulled" in outputs[2]  # the successful ones did run
    assert server.token not in text and wrong not in text
    assert repr(hub.PushConfig(dataset=dataset, repo_id="me/x", token=server.token)).count(server.token) == 0


def test_card_includes_chunk_labels(dataset, tmp_path):
    local = tmp_path / "ds"
    shutil.copytree(dataset, local)
    ann = {"method": "trend", "params": {"eps": 0.01}, "fps": FPS, "num_episodes": 2, "num_samples": 7}
    (local / card.ANNOTATION_FILE).write_text(json.dumps(ann))
    body = card.build_card(local, "me/tiny")
    assert "## Chunk labels" in body and "| method | trend |" in body and "| num_samples | 7 |" in body


def test_stand_in_resolve_headers_and_ranges(dataset, server):
    """The resolve contract huggingface_hub relies on (file_download.get_hf_file_metadata / http_get)."""
    import httpx

    r = _push(dataset, "me/resolve")
    base = f"{server.endpoint}/datasets/me/resolve/resolve/main"
    head = httpx.head(f"{base}/data/chunk-000/file-000.parquet")  # LFS file, public repo: no token needed
    data = (dataset / "data/chunk-000/file-000.parquet").read_bytes()
    assert head.status_code == 200 and head.headers["X-Repo-Commit"] == r.commit
    assert head.headers["X-Linked-Etag"].strip('"') == hub.sha256_file(
        dataset / "data/chunk-000/file-000.parquet"
    )
    assert int(head.headers["X-Linked-Size"]) == len(data) == int(head.headers["Content-Length"])
    part = httpx.get(f"{base}/data/chunk-000/file-000.parquet", headers={"Range": "bytes=10-19"})
    assert part.status_code == 206 and part.content == data[10:20]
    assert part.headers["Content-Range"] == f"bytes 10-19/{len(data)}"
    info = httpx.head(f"{base}/meta/info.json")
    assert info.headers["ETag"].strip('"') == hub.git_blob_sha1(dataset / "meta/info.json")
    assert "X-Linked-Etag" not in info.headers
    missing = httpx.head(f"{base}/nope.txt")
    assert missing.status_code == 404 and missing.headers["X-Error-Code"] == "EntryNotFound"
    denied = httpx.post(f"{server.endpoint}/api/repos/create", json={"name": "x", "organization": "me"})
    assert denied.status_code == 401


def test_credentials_in_the_endpoint_url_are_never_echoed(dataset, tmp_path, caplog, capfd):
    """`--endpoint http://user:TOKEN@host` (a token pasted into the URL): every error printed names the host
    with its credentials replaced, for an unreachable push and a pull (also a token-only userinfo)."""
    caplog.set_level(logging.DEBUG)
    runner = CliRunner()
    secret = "hf_token_inside_the_url"
    outputs = []
    for userinfo in (f"user:{secret}", secret):
        url = f"http://{userinfo}@127.0.0.1:{closed_port()}"
        push = runner.invoke(app, ["push", str(dataset), "me/x", "--endpoint", url, "--retries", "1"])
        pull_args = ["pull", "me/x", "--out", str(tmp_path / "p"), "--endpoint", url, "--retries", "1"]
        pull = runner.invoke(app, pull_args)
        assert push.exit_code == 2 and pull.exit_code == 2, (push.output, pull.output)
        assert "http://***@127.0.0.1" in push.output and "http://***@127.0.0.1" in pull.output
        outputs += [push.output, pull.output]
    captured = capfd.readouterr()
    assert secret not in "\n".join(outputs) + caplog.text + captured.out + captured.err
    assert hub.redact("see https://a:b@hub.example/x and http://plain.host/y") == (
        "see https://***@hub.example/x and http://plain.host/y"
    )

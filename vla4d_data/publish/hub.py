"""Publishing a vla4d dataset to a Hugging Face Hub and fetching it back, through huggingface_hub's own API.

``push`` commits every file of the dataset folder that the hub does not already hold with the same content,
plus the dataset card (``README.md``, see :mod:`vla4d_data.publish.card`), removes files under ``data/``,
``meta/``, ``videos/`` that the hub has and the folder no longer has, checks the hub's file hashes against the
local ones, then tags the final commit with the LeRobot codebase version (``v3.0``), as
``LeRobotDataset.push_to_hub`` does (LeRobot picks the revision to load from that tag). It does not call
``push_to_hub`` itself: that makes
two
commits and writes LeRobot's generic card. The Hub asks for commits of fewer than ~100 files (larger ones time
out; its ``upload_large_folder`` commits 75 regular files at a time), and the full dataset has ~4,000 (two
provenance files per episode), so the files go in commits of at most ``files_per_commit``, with
``meta/info.json`` and the card in the last one: while a first push is under way the repo holds no
``meta/info.json`` (nothing loads it as a dataset), and the version tag that LeRobot loads only moves once
every commit has landed and been verified. A push that stopped between commits is resumed by running it again:
the files already committed are skipped.

``pull`` resolves the revision to a commit, downloads that commit with ``snapshot_download`` and checks every
file against the hub's tree listing: sha256 for LFS files, the git blob sha1 for the others. A commit without
``meta/info.json`` is refused before anything is downloaded, and pulling the default branch when it is not
where the codebase-version tag points (an update that stopped part way) gives a warning.

Both go wherever ``endpoint`` (or ``HF_ENDPOINT``) points, with a token from ``token``, ``HF_TOKEN`` or
``hf auth login`` (``huggingface_hub.get_token``); the token is never printed or logged. Connection errors
and 5xx answers are retried ``retries`` times with exponential backoff (on top of huggingface_hub's own
retries of some requests). A push that was interrupted can be run again: committed files are skipped, and LFS
objects already on the hub are not uploaded again (the LFS batch answer omits them).
Endpoints without Xet storage (anything but huggingface.co) need ``HF_HUB_DISABLE_XET=1``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vla4d_data.publish import card

if TYPE_CHECKING:
    from huggingface_hub import HfApi

logger = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "https://huggingface.co"
MIRRORED_DIRS = (
    "data/",
    "meta/",
    "videos/",
)  # on the hub, files here that the local folder lacks are deleted
SKIPPED = ("images/", ".cache/", ".git/", ".huggingface/")  # LeRobot's frame staging, hub download metadata
_READS = ("resolve revision", "list the hub's files", "download")
TOKEN_HELP = (
    "set the HF_TOKEN environment variable, or run `hf auth login` (it stores the token in "
    "$HF_HOME/token, by default ~/.cache/huggingface/token)"
)


_URL_CREDENTIALS = re.compile(r"(?i)\b([a-z][a-z0-9+.-]*://)[^/\s@]+@")


def redact(text: str) -> str:
    """``text`` with the credentials of every URL in it replaced (``http://user:TOKEN@host`` ->
    ``http://***@host``), so that no message or log line echoes a token passed inside ``--endpoint``."""
    return _URL_CREDENTIALS.sub(r"\1***@", str(text))


class HubError(RuntimeError):
    """A push or pull that did not complete; the message says what to change (URL credentials redacted)."""

    def __init__(self, message: str) -> None:
        super().__init__(redact(message))


class HubAuthError(HubError):
    """No token, or the endpoint refused it."""


class HubUnreachableError(HubError):
    """The endpoint could not be reached (after the retries)."""


class HubNotFoundError(HubError):
    """The repo or revision does not exist there (or is private and the token may not read it)."""


class HubVerifyError(HubError):
    """Files on one side do not match the other side's hashes."""


@dataclass(frozen=True, kw_only=True)
class HubTarget:
    """Where a dataset goes to / comes from, and how hard to try."""

    repo_id: str  # "namespace/name" of the dataset repo
    endpoint: str | None = None  # hub URL; None = $HF_ENDPOINT, else https://huggingface.co
    revision: str | None = None  # branch to push to / branch, tag or commit to pull; None = "main"
    token: str | None = field(default=None, repr=False)  # None = $HF_TOKEN or the `hf auth login` token
    retries: int = 4  # attempts of each hub step on connection errors and 5xx answers
    backoff_s: float = 2.0  # wait before the 2nd attempt, doubled after each failure

    def __post_init__(self) -> None:
        from huggingface_hub.utils import HFValidationError, validate_repo_id

        try:
            validate_repo_id(self.repo_id)
        except HFValidationError as err:
            raise ValueError(f"bad repo id {self.repo_id!r}: {err}") from None
        if "/" not in self.repo_id:
            raise ValueError(
                f"bad repo id {self.repo_id!r}: use namespace/name, e.g. my-user/libero_spatial_vla4d"
            )
        if self.retries < 1:
            raise ValueError(f"retries must be >= 1 (1 = no retry), got {self.retries}")
        if self.backoff_s < 0:
            raise ValueError(f"backoff_s must be >= 0, got {self.backoff_s}")

    @property
    def url(self) -> str:
        """The endpoint actually used."""
        return (self.endpoint or os.environ.get("HF_ENDPOINT") or DEFAULT_ENDPOINT).rstrip("/")

    @property
    def rev(self) -> str:
        return self.revision or "main"


@dataclass(frozen=True, kw_only=True)
class PushConfig(HubTarget):
    """Push a local LeRobot dataset folder to ``repo_id``."""

    dataset: Path  # dataset root (holds meta/info.json)
    private: bool = False  # create the repo private (an existing repo keeps its visibility)
    license: str = "apache-2.0"  # SPDX-style id for the card's front matter
    tag_version: bool = True  # tag the commit with info.json's codebase_version (only when pushing to main)
    commit_message: str | None = None  # None = "Upload <name> (<episodes> episodes, <frames> frames)"
    files_per_commit: int = 75  # files added or deleted per commit (the Hub's upload_large_folder: 75)

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "dataset", Path(self.dataset))
        if self.files_per_commit < 2:
            raise ValueError(
                f"files_per_commit must be >= 2 (meta/info.json and the card go together), "
                f"got {self.files_per_commit}"
            )
        if not (self.dataset / "meta" / "info.json").is_file():
            raise FileNotFoundError(
                f"{self.dataset} is not a LeRobot dataset (no meta/info.json); pass the folder"
                " that `vla4d render` wrote"
            )


@dataclass(frozen=True, kw_only=True)
class PullConfig(HubTarget):
    """Download ``repo_id`` at ``revision`` into ``out`` and verify it."""

    out: Path  # folder to create (or a folder that an earlier pull of this repo wrote, to resume it)
    workers: int = 4  # parallel file downloads

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "out", Path(self.out))
        if self.out.is_file():
            raise FileExistsError(f"--out {self.out} is a file; pass a folder")
        if (
            self.out.is_dir()
            and any(self.out.iterdir())
            and not (self.out / ".cache" / "huggingface").is_dir()
        ):
            raise FileExistsError(
                f"--out {self.out} is not empty and was not written by a pull; choose a new folder"
            )
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")


@dataclass
class PushResult:
    repo_id: str
    endpoint: str
    revision: str
    commit: str  # oid of the commit that holds the dataset (the last one of this push)
    url: str
    files: int  # files of the dataset on the hub (dataset folder + README.md)
    changed_bytes: int  # size of the files whose content on the hub changed with this push
    deleted: list[str]
    tag: str | None
    commits: int = 0  # commits this push made (0: the hub already held exactly this dataset)


@dataclass
class PullResult:
    repo_id: str
    endpoint: str
    revision: str
    commit: str
    out: Path
    files: int
    bytes: int
    extra_files: list[str]  # local files the commit does not have (left by an earlier pull of another commit)
    behind_tag: str | None = None


@dataclass(frozen=True)
class RemoteFile:
    size: int
    blob_id: str  # git blob sha1 (for LFS files: of the pointer)
    lfs_sha256: str | None


# --------------------------------------------------------------------------------------------------------
# hashes
# --------------------------------------------------------------------------------------------------------


def git_blob_sha1(path: Path) -> str:
    """Git's blob id of a file (what the hub reports for a non-LFS file)."""
    h = hashlib.sha1(b"blob %d\0" % path.stat().st_size)
    _feed(h, path)
    return h.hexdigest()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    _feed(h, path)
    return h.hexdigest()


def _feed(h: Any, path: Path) -> None:
    with path.open("rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)


def _same(op: Any, remote: RemoteFile | None) -> bool:
    """Whether the hub's file is the content of a committed ``CommitOperationAdd`` (hashes computed once)."""
    if remote is None or remote.size != op.upload_info.size:
        return False
    if remote.lfs_sha256 is not None:
        return remote.lfs_sha256 == op.upload_info.sha256.hex()
    with op.as_file() as f:  # regular (non-LFS) files are small (< 10 MiB on the Hub)
        data = f.read()
    return remote.blob_id == hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def mismatches(root: Path, remote: dict[str, RemoteFile]) -> list[str]:
    """Paths (relative to ``root``) whose local file is missing or differs from the hub's size and hash."""
    bad = []
    for rel, rf in sorted(remote.items()):
        path = root / rel
        if (
            not path.is_file()
            or path.stat().st_size != rf.size
            or (
                (sha256_file(path) != rf.lfs_sha256) if rf.lfs_sha256 else (git_blob_sha1(path) != rf.blob_id)
            )
        ):
            bad.append(rel)
    return bad


def remote_files(api: HfApi, repo_id: str, revision: str) -> dict[str, RemoteFile]:
    """Every file of the repo at ``revision`` with its size and hashes, from the hub's tree listing."""
    from huggingface_hub.hf_api import RepoFile

    return {
        f.path: RemoteFile(f.size, f.blob_id, f.lfs.sha256 if f.lfs else None)
        for f in api.list_repo_tree(repo_id, repo_type="dataset", revision=revision, recursive=True)
        if isinstance(f, RepoFile)
    }


# --------------------------------------------------------------------------------------------------------
# errors and retries
# --------------------------------------------------------------------------------------------------------


def _status(err: BaseException) -> int | None:
    response = getattr(err, "response", None)
    return getattr(response, "status_code", None)


def _causes(err: BaseException) -> list[BaseException]:
    """``err`` and what it was raised from (huggingface_hub wraps e.g. LFS upload errors in a
    RuntimeError)."""
    chain: list[BaseException] = []
    while err is not None and err not in chain:
        chain.append(err)
        err = err.__cause__ or err.__context__
    return chain


def _is_transient(err: BaseException) -> bool:
    import httpx

    if isinstance(err, httpx.TransportError):  # connect / read / write errors, timeouts, dropped connections
        return not isinstance(err, httpx.UnsupportedProtocol | httpx.ProxyError)
    status = _status(err)
    return status is not None and (status >= 500 or status in (408, 429))


def _transient(err: BaseException) -> BaseException | None:
    """The connection error or 5xx answer behind ``err``, if there is one (those are worth a retry)."""
    return next((e for e in _causes(err) if _is_transient(e)), None)


def explain(err: BaseException, target: HubTarget, what: str, attempts: int = 1) -> HubError:
    """A HubError with a message a user can act on (never holding the token)."""
    import httpx
    from huggingface_hub.errors import (
        HfHubHTTPError,
        OfflineModeIsEnabled,
        RepositoryNotFoundError,
        RevisionNotFoundError,
    )

    tries = f" after {attempts} attempts" if attempts > 1 else ""
    where = f"{target.url} (dataset {target.repo_id}, revision {target.rev})"
    if isinstance(err, HubError):
        return err
    if isinstance(err, OfflineModeIsEnabled):
        return HubError(f"{what}: HF_HUB_OFFLINE is set; unset it (HF_HUB_OFFLINE=0) to reach {target.url}")
    if isinstance(err, httpx.ConnectError | httpx.ConnectTimeout):
        return HubUnreachableError(
            f"{what}: cannot reach the hub endpoint {target.url}{tries} ({type(err).__name__}: {err}); check"
            " --endpoint / HF_ENDPOINT and the network"
        )
    if isinstance(err, httpx.TransportError):
        return HubUnreachableError(
            f"{what}: the connection to {target.url} failed{tries} ({type(err).__name__}: {err}); nothing was"
            " committed unless a later step says so; run the same command again to resume"
        )
    if isinstance(err, RevisionNotFoundError):
        return HubNotFoundError(f"{what}: revision {target.rev!r} not found on {where}")
    if isinstance(err, RepositoryNotFoundError):
        hint = (
            "no token was sent: " + TOKEN_HELP if _token(target) is None else "check the token's read access"
        )
        return HubNotFoundError(
            f"{what}: dataset repo {target.repo_id} not found on {target.url} (if it is private, {hint})"
        )
    status = _status(err)
    if status in (401, 403):
        return HubAuthError(
            f"{what}: {target.url} refused the token (HTTP {status}); use a token that may"
            f" {'read' if what in _READS else 'write to'} {target.repo_id}: {TOKEN_HELP}"
        )
    if isinstance(err, HfHubHTTPError):
        msg = str(err).splitlines()
        xet = (
            " (set HF_HUB_DISABLE_XET=1 for endpoints without Xet storage)"
            if "xet" in str(err).lower()
            else ""
        )
        return HubError(f"{what} failed on {where}{tries}: {' '.join(m for m in msg if m)}{xet}")
    return HubError(f"{what} failed on {where}: {type(err).__name__}: {err}")


def with_retries[T](fn: Callable[[], T], target: HubTarget, what: str) -> T:
    """Calls ``fn`` up to ``target.retries`` times while it fails with a transient error (see
    `_transient`)."""
    wait = target.backoff_s
    for attempt in range(1, target.retries + 1):
        try:
            return fn()
        except Exception as err:
            cause = _transient(err)
            if cause is None or attempt == target.retries:
                raise explain(cause or err, target, what, attempt) from err
            logger.warning(
                "%s: %s (attempt %d/%d), retrying in %.1f s",
                what,
                type(cause).__name__,
                attempt,
                target.retries,
                wait,
            )
            time.sleep(wait)
            wait *= 2
    raise AssertionError("unreachable")


def _token(target: HubTarget) -> str | None:
    from huggingface_hub import get_token

    return target.token or get_token()


def _api(target: HubTarget, token: str | None) -> HfApi:
    from importlib.metadata import PackageNotFoundError, version

    from huggingface_hub import HfApi

    try:
        ours = version("vla4d")
    except PackageNotFoundError:
        ours = None
    return HfApi(
        endpoint=target.url, token=token if token else False, library_name="vla4d", library_version=ours
    )


# --------------------------------------------------------------------------------------------------------
# push
# --------------------------------------------------------------------------------------------------------


def local_files(root: Path) -> list[str]:
    """Files of a dataset folder that belong on the hub (relative posix paths, sorted)."""
    out = []
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if path.is_file() and not rel.startswith(SKIPPED) and rel != "README.md" and not rel.endswith(".tmp"):
            out.append(rel)
    return out


def push(cfg: PushConfig) -> PushResult:
    """Publishes ``cfg.dataset`` as the dataset repo ``cfg.repo_id`` (see the module doc).

    Raises:
        HubAuthError: no token, or the endpoint refused it.
        HubUnreachableError: the endpoint could not be reached.
        HubVerifyError: after the commit the hub's hashes differ from the local files.
        HubError: any other failure; nothing was committed unless the message says so.
    """
    from huggingface_hub import CommitOperationAdd, CommitOperationDelete
    from huggingface_hub.errors import RevisionNotFoundError

    token = _token(cfg)
    if token is None:
        raise HubAuthError(f"push to {cfg.url}: no Hugging Face token found; {TOKEN_HELP}")
    api = _api(cfg, token)
    info = json.loads((cfg.dataset / "meta" / "info.json").read_text())
    readme = card.build_card(cfg.dataset, cfg.repo_id, cfg.license).encode()
    files = local_files(cfg.dataset)
    if (cfg.dataset / "README.md").is_file():
        logger.warning("%s/README.md is replaced by the generated dataset card on the hub", cfg.dataset)

    repo_url = with_retries(
        lambda: api.create_repo(cfg.repo_id, repo_type="dataset", private=cfg.private, exist_ok=True),
        cfg,
        "create repo",
    )
    if cfg.rev != "main":
        with_retries(
            lambda: api.create_branch(cfg.repo_id, repo_type="dataset", branch=cfg.rev, exist_ok=True),
            cfg,
            f"create branch {cfg.rev}",
        )
    before = with_retries(lambda: remote_files(api, cfg.repo_id, cfg.rev), cfg, "list the hub's files")

    local = set(files)
    deletions = [
        CommitOperationDelete(path_in_repo=p)
        for p in sorted(before)
        if p.startswith(MIRRORED_DIRS) and p not in local
    ]
    additions = [CommitOperationAdd(path_in_repo=p, path_or_fileobj=str(cfg.dataset / p)) for p in files]
    additions.append(CommitOperationAdd(path_in_repo="README.md", path_or_fileobj=readme))
    message = cfg.commit_message or (
        f"Upload {cfg.dataset.name} ({info.get('total_episodes')} episodes, "
        f"{info.get('total_frames')} frames) with vla4d"
    )
    batches = commit_batches(
        [op for op in additions if not _same(op, before.get(op.path_in_repo))],
        deletions,
        cfg.files_per_commit,
    )
    commit_oid = None
    for i, ops in enumerate(batches, 1):
        title = message if len(batches) == 1 else f"{message} ({i}/{len(batches)})"
        what = "commit" if len(batches) == 1 else f"commit {i} of {len(batches)}"
        # The same operation objects are reused across attempts: huggingface_hub marks the LFS files it has
        # uploaded, so a retry only sends what is missing.
        commit_oid = with_retries(
            lambda ops=ops, title=title: (
                api.create_commit(
                    cfg.repo_id, operations=ops, commit_message=title, repo_type="dataset", revision=cfg.rev
                ).oid
            ),
            cfg,
            what,
        )
        if len(batches) > 1:
            logger.info("%s: commit %d of %d (%d files) landed", cfg.repo_id, i, len(batches), len(ops))
    if commit_oid is None:  # the hub already holds exactly this dataset
        commit_oid = with_retries(
            lambda: api.repo_info(cfg.repo_id, repo_type="dataset", revision=cfg.rev).sha,
            cfg,
            "read the head commit",
        )

    after = with_retries(lambda: remote_files(api, cfg.repo_id, commit_oid), cfg, "list the pushed files")
    bad = [op.path_in_repo for op in additions if not _same(op, after.get(op.path_in_repo))]
    if bad:
        raise HubVerifyError(
            f"push to {cfg.url}: commit {commit_oid} does not hold the local content of "
            f"{len(bad)} files ({', '.join(bad[:5])}); run the push again"
        )

    tag = None
    if cfg.tag_version and cfg.rev == "main" and info.get("codebase_version"):
        tag = info["codebase_version"]

        def retag() -> None:
            try:
                api.delete_tag(cfg.repo_id, tag=tag, repo_type="dataset")
            except RevisionNotFoundError:
                pass
            api.create_tag(cfg.repo_id, tag=tag, revision=commit_oid, repo_type="dataset")

        with_retries(retag, cfg, f"tag {tag}")

    changed = [op for op in additions if before.get(op.path_in_repo) != after[op.path_in_repo]]
    return PushResult(
        repo_id=cfg.repo_id,
        endpoint=cfg.url,
        revision=cfg.rev,
        commit=commit_oid,
        url=str(repo_url),
        files=len(additions),
        changed_bytes=sum(op.upload_info.size for op in changed),
        deleted=[d.path_in_repo for d in deletions],
        tag=tag,
        commits=len(batches),
    )


FINAL_FILES = ("meta/info.json", "README.md")  # committed last: a dataset without info.json is not loadable


def commit_batches(additions: list, deletions: list, size: int) -> list[list]:
    """The operations of a push in commits of at most ``size``: the added files, then the deletions, and the
    :data:`FINAL_FILES` among ``additions`` in the last commit (beside the others when they fit)."""
    final = [op for op in additions if op.path_in_repo in FINAL_FILES]
    rest = [op for op in additions if op.path_in_repo not in FINAL_FILES] + deletions
    batches = [rest[i : i + size] for i in range(0, len(rest), size)]
    if final and batches and len(batches[-1]) + len(final) <= size:
        batches[-1] += final  # still the last commit (and a small push stays one commit)
    elif final:
        batches.append(final)
    return batches


# --------------------------------------------------------------------------------------------------------
# pull
# --------------------------------------------------------------------------------------------------------


def pull(cfg: PullConfig) -> PullResult:
    """Downloads ``cfg.repo_id`` at ``cfg.revision`` into ``cfg.out`` and checks every file's hash.

    Raises:
        HubNotFoundError: no such repo / revision (or private without a token that may read it).
        HubUnreachableError: the endpoint could not be reached.
        HubVerifyError: downloaded files differ from the hub's hashes (they are removed; pull again).
        HubError: any other failure.
    """
    from huggingface_hub import snapshot_download

    token = _token(cfg)
    api = _api(cfg, token)
    # Resolve to a commit first: snapshot_download falls back to whatever is on disk when the hub is down,
    # and a pinned commit keeps the listing and the files consistent.
    commit = with_retries(
        lambda: api.repo_info(cfg.repo_id, repo_type="dataset", revision=cfg.rev).sha, cfg, "resolve revision"
    )
    remote = with_retries(lambda: remote_files(api, cfg.repo_id, commit), cfg, "list the hub's files")
    if "meta/info.json" not in remote:  # push writes it last: without it the commit is not a whole dataset
        raise HubError(
            f"pull from {cfg.url}: {cfg.repo_id} @ {cfg.rev} (commit {commit}) holds no meta/info.json:"
            " not a LeRobot dataset, or the first `vla4d push` to it stopped part way (run that push "
            "again); nothing was downloaded"
        )
    cfg.out.mkdir(parents=True, exist_ok=True)
    with_retries(
        lambda: snapshot_download(
            cfg.repo_id,
            repo_type="dataset",
            revision=commit,
            local_dir=cfg.out,
            endpoint=cfg.url,
            token=token if token else False,
            max_workers=cfg.workers,
            library_name="vla4d",
        ),
        cfg,
        "download",
    )
    bad = mismatches(cfg.out, remote)
    if bad:
        for rel in bad:  # drop them with their download metadata so that the next pull fetches them again
            (cfg.out / rel).unlink(missing_ok=True)
            (cfg.out / ".cache" / "huggingface" / "download" / f"{rel}.metadata").unlink(missing_ok=True)
        raise HubVerifyError(
            f"pull from {cfg.url}: {len(bad)} downloaded files do not match the hub's hashes at"
            f" commit {commit} ({', '.join(bad[:5])}); they were removed, pull again"
        )
    extra = sorted(set(local_files(cfg.out)) - remote.keys())
    if extra:
        logger.warning(
            "%s holds %d files that commit %s does not have (e.g. %s)", cfg.out, len(extra), commit, extra[0]
        )
    behind = None
    version = json.loads((cfg.out / "meta" / "info.json").read_text()).get("codebase_version")
    if cfg.revision is None and version:
        refs = with_retries(
            lambda: api.list_repo_refs(cfg.repo_id, repo_type="dataset"), cfg, "list the tags"
        )
        tagged = {t.name: t.target_commit for t in refs.tags}.get(version)
        if tagged is not None and tagged != commit:
            behind = (
                f"{cfg.rev} (commit {commit}) is not where tag {version} points ({tagged}), the revision "
                f"LeRobot loads: a push may be under way or have stopped part way; --revision {version} "
                "pulls the last complete push"
            )
            logger.warning("%s: %s", cfg.repo_id, behind)
    return PullResult(
        repo_id=cfg.repo_id,
        endpoint=cfg.url,
        revision=cfg.rev,
        commit=commit,
        out=cfg.out,
        files=len(remote),
        bytes=sum(r.size for r in remote.values()),
        extra_files=extra,
        behind_tag=behind,
    )

"""A test stand-in for the Hugging Face Hub: the part of its HTTP API that ``huggingface_hub`` uses to push
and
pull a dataset, served on 127.0.0.1 (random free port) from a temp folder. Not a hub: no Xet, no PRs, no
git protocol, one lock around everything.

The protocol was read from the installed ``huggingface_hub`` (1.x) source, which is the ground truth:

* ``POST /api/repos/create`` (hf_api.create_repo): 409 when the repo exists. A new repo gets a first commit
  holding ``.gitattributes``, like the Hub.
* ``POST /api/validate-yaml`` (hf_api._validate_yaml, called by create_commit when README.md is committed).
* ``GET /api/datasets/{repo}[/revision/{rev}]`` (repo_info): ``sha``, ``siblings``, ``private``.
* ``POST /api/datasets/{repo}/preupload/{rev}`` (_commit_api._fetch_upload_modes): ``uploadMode`` per file
  ("lfs" for binary / known binary extensions / > 10 MiB, else "regular") and the ``oid`` already stored at
  that path (git blob sha1 for regular files, sha256 for LFS), which lets the client skip unchanged files.
* ``POST /datasets/{repo}.git/info/lfs/objects/batch`` (lfs.post_lfs_batch_info): "basic" transfer; objects
  already uploaded to this repo get no ``actions`` (the client skips them: this is what makes an interrupted
  push resumable); the others get a signed ``PUT`` href and a ``verify`` href.
* ``PUT /_lfs/upload/{oid}?repo=&sig=`` (lfs._upload_single_part, no auth header: a presigned URL); the body's
  sha256 must equal the oid. ``POST /_lfs/verify/{oid}?repo=&sig=``.
* ``POST /api/datasets/{repo}/commit/{rev}`` (_commit_api._send_commit): NDJSON ``header`` / ``file`` (base64)
  / ``lfsFile`` / ``deletedFile`` / ``deletedFolder``; ``parentCommit`` checked (412).
* ``POST /api/datasets/{repo}/branch/{branch}``, ``POST /api/datasets/{repo}/tag/{rev}`` (409 if the tag
  exists), ``DELETE /api/datasets/{repo}/tag/{tag}`` (404 RevisionNotFound), ``GET
  /api/datasets/{repo}/refs``.
* ``GET /api/datasets/{repo}/tree/{rev}[/{path}]?recursive=&expand=`` (list_repo_tree, utils/_pagination.py):
  pages of ``page_size`` entries linked with a ``Link: <...>; rel="next"`` header (``cursor`` = offset);
  entries carry ``oid`` (git blob sha1; for LFS the sha1 of the pointer file), ``size``, ``lfs`` {oid, size,
  pointerSize}; ``expand`` adds ``lastCommit``.
* ``POST /api/datasets/{repo}/paths-info/{rev}`` (get_paths_info): form-encoded ``paths`` / ``expand``.
* ``HEAD``/``GET /datasets/{repo}/resolve/{rev}/{path}`` (file_download.get_hf_file_metadata / http_get):
  ``X-Repo-Commit``, ``ETag`` (git sha1, or the sha256 for LFS), ``X-Linked-Etag`` / ``X-Linked-Size`` for
  LFS, ``Content-Length``, ``Accept-Ranges``; ``Range: bytes=a-[b]`` answers 206 with ``Content-Range``.
* Errors as the Hub sends them: JSON ``{"error": ...}`` and ``X-Error-Code`` (RepoNotFound, RevisionNotFound,
  EntryNotFound) / ``X-Error-Message`` headers, which hf_raise_for_status maps to its exception classes.

Auth: every write needs ``Authorization: Bearer <token>`` (401 otherwise); reads of private repos too; a wrong
token is refused everywhere (401 "Invalid credentials in Authorization header"). Error bodies never echo
the token.

Fault injection (see :class:`Faults`): ``fail(kind, times, mode)`` answers the next ``times`` requests of a
kind with a 500 (or drops the connection with ``mode="drop"``); ``drop_after(kind, k)`` lets ``k`` requests of
that kind through and then drops every later one until ``clear()``. Kinds are the names in ``_ROUTES`` plus
"lfs_put". Every request is recorded in ``server.requests`` as ``(method, kind, path, status)``.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import re
import secrets
import socket
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Self
from urllib.parse import parse_qs, quote, unquote, urlsplit

LFS_EXTENSIONS = (".parquet", ".mp4", ".gz", ".arrow", ".bin", ".npy", ".npz", ".png", ".jpg", ".safetensors")
LFS_MIN_SIZE = 10 * 1024 * 1024  # the Hub's limit for regular (non-LFS) files
GITATTRIBUTES = "".join(f"*{ext} filter=lfs diff=lfs merge=lfs -text\n" for ext in LFS_EXTENSIONS).encode()
_REPO = r"(?P<type>models|datasets|spaces)/(?P<repo>[^/]+/[^/]+)"
_PREFIXED_REPO = r"(?:(?P<type>datasets|spaces)/)?(?P<repo>[^/]+/[^/]+)"

# (kind, method, regex on the URL path). Order matters: the first match wins.
_ROUTES: list[tuple[str, str, re.Pattern]] = [
    (kind, method, re.compile(pattern))
    for kind, method, pattern in [
        ("whoami", "GET", r"^/api/whoami-v2$"),
        ("create", "POST", r"^/api/repos/create$"),
        ("validate_yaml", "POST", r"^/api/validate-yaml$"),
        ("preupload", "POST", rf"^/api/{_REPO}/preupload/(?P<rev>[^/]+)$"),
        ("commit", "POST", rf"^/api/{_REPO}/commit/(?P<rev>[^/]+)$"),
        ("branch", "POST", rf"^/api/{_REPO}/branch/(?P<rev>[^/]+)$"),
        ("tag", "POST", rf"^/api/{_REPO}/tag/(?P<rev>[^/]+)$"),
        ("tag_delete", "DELETE", rf"^/api/{_REPO}/tag/(?P<rev>[^/]+)$"),
        ("refs", "GET", rf"^/api/{_REPO}/refs$"),
        ("tree", "GET", rf"^/api/{_REPO}/tree/(?P<rev>[^/]+)(?:/(?P<path>.+))?$"),
        ("paths_info", "POST", rf"^/api/{_REPO}/paths-info/(?P<rev>[^/]+)$"),
        ("info", "GET", rf"^/api/{_REPO}(?:/revision/(?P<rev>[^/]+))?$"),
        ("lfs_batch", "POST", rf"^/{_PREFIXED_REPO}\.git/info/lfs/objects/batch$"),
        ("lfs_put", "PUT", r"^/_lfs/upload/(?P<oid>[0-9a-f]{64})$"),
        ("lfs_verify", "POST", r"^/_lfs/verify/(?P<oid>[0-9a-f]{64})$"),
        ("resolve", "HEAD", rf"^/{_PREFIXED_REPO}/resolve/(?P<rev>[^/]+)/(?P<path>.+)$"),
        ("resolve", "GET", rf"^/{_PREFIXED_REPO}/resolve/(?P<rev>[^/]+)/(?P<path>.+)$"),
    ]
]


def git_blob_sha1(data: bytes) -> str:
    """Git's object id of a blob (what the Hub reports as a regular file's ``oid``)."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def lfs_pointer(sha256: str, size: int) -> bytes:
    return f"version https://git-lfs.github.com/spec/v1\noid sha256:{sha256}\nsize {size}\n".encode()


class HubError(Exception):
    """An HTTP error answer: status, message and the Hub's X-Error-Code (if any)."""

    def __init__(self, status: int, message: str, code: str | None = None, headers: dict | None = None):
        super().__init__(message)
        self.status, self.message, self.code, self.headers = status, message, code, headers or {}


@dataclass
class FileEntry:
    size: int
    sha256: str  # of the content (the key of the object store)
    blob_sha1: str  # git blob id of the content, or of the LFS pointer
    lfs: bool


@dataclass
class Commit:
    oid: str
    parent: str | None
    title: str
    date: str
    files: dict[str, FileEntry]


@dataclass
class Repo:
    repo_type: str
    repo_id: str
    private: bool
    branches: dict[str, str] = field(default_factory=dict)
    tags: dict[str, str] = field(default_factory=dict)
    commits: dict[str, Commit] = field(default_factory=dict)
    lfs_objects: set[str] = field(default_factory=set)  # LFS oids uploaded to this repo (the Hub scopes them)

    def resolve(self, rev: str) -> Commit:
        rev = unquote(rev)
        oid = self.branches.get(rev) or self.tags.get(rev)
        if oid is None and re.fullmatch(r"[0-9a-f]{7,40}", rev):
            matches = [c for c in self.commits if c.startswith(rev)]
            oid = matches[0] if len(matches) == 1 else None
        if oid is None:
            raise HubError(404, f"Invalid rev id: {rev}", "RevisionNotFound")
        return self.commits[oid]


@dataclass
class Faults:
    """Fault-injection knobs, shared by the handler threads (guarded by the server's lock)."""

    fail_next: dict[str, list[str]] = field(default_factory=dict)  # kind -> modes of the next requests
    drop_after_n: dict[str, int] = field(default_factory=dict)  # kind -> requests still let through
    delay_s: dict[str, float] = field(default_factory=dict)

    def fail(self, kind: str, times: int = 1, mode: str = "500") -> None:
        assert mode in ("500", "503", "drop"), mode
        self.fail_next.setdefault(kind, []).extend([mode] * times)

    def drop_after(self, kind: str, k: int) -> None:
        self.drop_after_n[kind] = k

    def clear(self) -> None:
        self.fail_next.clear()
        self.drop_after_n.clear()
        self.delay_s.clear()

    def take(self, kind: str) -> str | None:
        modes = self.fail_next.get(kind)
        if modes:
            return modes.pop(0)
        if kind in self.drop_after_n:
            if self.drop_after_n[kind] <= 0:
                return "drop"
            self.drop_after_n[kind] -= 1
        return None


class HubState:
    """Repos and the LFS object store, on disk under ``root``."""

    def __init__(self, root: Path, token: str, page_size: int):
        self.root = root
        self.objects = root / "objects"
        self.objects.mkdir(parents=True, exist_ok=True)
        self.token = token
        self.page_size = page_size
        self.repos: dict[tuple[str, str], Repo] = {}
        self.lock = threading.RLock()
        self.faults = Faults()
        self.requests: list[tuple[str, str, str, int]] = []
        self.secret = secrets.token_bytes(16)

    # -- storage -----------------------------------------------------------------------------------------
    def put_object(self, data: bytes) -> str:
        sha = hashlib.sha256(data).hexdigest()
        path = self.objects / sha
        if not path.exists():
            tmp = path.with_suffix(f".tmp{threading.get_ident()}")
            tmp.write_bytes(data)
            tmp.replace(path)
        return sha

    def has_object(self, sha: str) -> bool:
        return (self.objects / sha).is_file()

    def read_object(self, sha: str) -> bytes:
        return (self.objects / sha).read_bytes()

    def sign(self, oid: str, repo: str) -> str:
        return hmac.new(self.secret, f"{repo}:{oid}".encode(), hashlib.sha256).hexdigest()[:32]

    # -- repos -------------------------------------------------------------------------------------------
    def repo(self, repo_type: str, repo_id: str, auth: str | None, write: bool = False) -> Repo:
        repo = self.repos.get((repo_type, repo_id))
        if repo is None or (repo.private and auth is None):
            raise HubError(401 if auth is None else 404, "Repository not found", "RepoNotFound")
        if write and auth is None:
            raise HubError(401, "You must be authenticated to write to a repo")
        return repo

    def commit(
        self, repo: Repo, branch: str, title: str, files: dict[str, FileEntry], parent: str | None
    ) -> Commit:
        payload = json.dumps(
            {
                "parent": parent,
                "title": title,
                "t": time.time_ns(),
                "files": {p: e.sha256 for p, e in sorted(files.items())},
            }
        ).encode()
        oid = hashlib.sha1(payload).hexdigest()
        c = Commit(
            oid=oid,
            parent=parent,
            title=title,
            files=files,
            date=time.strftime("%Y-%m-%dT%H:%M:%S.000Z", time.gmtime()),
        )
        repo.commits[oid] = c
        repo.branches[branch] = oid
        return c

    def add_file(self, data: bytes, lfs: bool) -> FileEntry:
        sha = self.put_object(data)
        blob = git_blob_sha1(lfs_pointer(sha, len(data)) if lfs else data)
        return FileEntry(size=len(data), sha256=sha, blob_sha1=blob, lfs=lfs)

    def last_commit(self, repo: Repo, head: Commit, path: str) -> Commit:
        """The newest commit reachable from ``head`` that changed ``path`` (or a file below it)."""

        def view(c: Commit | None) -> dict:
            if c is None:
                return {}
            return {p: e.sha256 for p, e in c.files.items() if p == path or p.startswith(path + "/")}

        c = head
        while c.parent is not None and view(c) == view(repo.commits[c.parent]):
            c = repo.commits[c.parent]
        return c


def _upload_mode(path: str, size: int, sample: bytes) -> str:
    if size >= LFS_MIN_SIZE or path.endswith(LFS_EXTENSIONS) or b"\0" in sample:
        return "lfs"
    return "regular"


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        pass

    # -- plumbing ----------------------------------------------------------------------------------------
    @property
    def state(self) -> HubState:
        return self.server.state

    @property
    def base(self) -> str:
        return f"http://{self.server.server_address[0]}:{self.server.server_address[1]}"

    def _body(self) -> bytes:
        if self.headers.get("Transfer-Encoding", "").lower() == "chunked":
            out = bytearray()
            while True:
                size = int(self.rfile.readline().split(b";")[0].strip(), 16)
                if size == 0:
                    while self.rfile.readline() not in (b"\r\n", b"\n", b""):
                        pass
                    return bytes(out)
                out += self.rfile.read(size)
                self.rfile.readline()
        return self.rfile.read(int(self.headers.get("Content-Length") or 0))

    def _auth(self) -> str | None:
        """The token the client sent (None without one); a wrong token is refused outright."""
        header = self.headers.get("Authorization")
        if header is None:
            return None
        token = header.removeprefix("Bearer ").strip()
        if not hmac.compare_digest(token.encode(), self.state.token.encode()):
            raise HubError(401, "Invalid credentials in Authorization header")
        return token

    def _send(
        self,
        status: int,
        body: bytes = b"",
        headers: dict | None = None,
        content_type="application/json",
        length: int | None = None,
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body) if length is None else length))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)
        self._status = status

    def _json(self, payload: Any, status: int = 200, headers: dict | None = None) -> None:
        self._send(status, json.dumps(payload).encode(), headers)

    def _drop(self) -> None:
        self.close_connection = True
        self._status = 0
        try:
            self.connection.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def _dispatch(self) -> None:
        url = urlsplit(self.path)
        self._status = 0
        kind, match = "unknown", None
        for k, method, pattern in _ROUTES:
            if method == self.command and (m := pattern.match(url.path)):
                kind, match = k, m
                break
        body = self._body() if self.command in ("POST", "PUT", "DELETE") else b""
        try:
            with self.state.lock:
                fault = self.state.faults.take(kind)
            if fault == "drop":
                self._drop()
                return
            if fault in ("500", "503"):
                raise HubError(int(fault), "injected failure")
            if match is None:
                raise HubError(404, f"no such endpoint: {self.command} {url.path}")
            handler = getattr(self, f"_do_{kind}")
            with self.state.lock:
                handler(match.groupdict(), parse_qs(url.query), body)
        except HubError as err:
            headers = dict(err.headers)
            if err.code:
                headers["X-Error-Code"] = err.code
            headers["X-Error-Message"] = err.message
            self._json({"error": err.message}, err.status, headers)
        finally:
            with self.state.lock:
                self.state.requests.append((self.command, kind, url.path, self._status))

    do_GET = do_POST = do_PUT = do_DELETE = do_HEAD = _dispatch

    # -- endpoints ---------------------------------------------------------------------------------------
    def _repo(self, g: dict, write: bool = False) -> Repo:
        return self.state.repo(g["type"] or "datasets", g["repo"], self._auth(), write)

    def _do_whoami(self, g, q, body) -> None:
        if self._auth() is None:
            raise HubError(401, "You must be authenticated")
        self._json({"type": "user", "name": "tester", "auth": {"accessToken": {"role": "write"}}})

    def _do_create(self, g, q, body) -> None:
        if self._auth() is None:
            raise HubError(401, "You must be authenticated to create a repo")
        p = json.loads(body)
        repo_type = (p.get("type") or "model") + "s"
        if not p.get("organization"):
            raise HubError(400, "repo ids need a namespace here: namespace/name")
        repo_id = f"{p['organization']}/{p['name']}"
        prefix = "" if repo_type == "models" else f"{repo_type}/"
        url = f"{self.base}/{prefix}{repo_id}"
        if (repo_type, repo_id) in self.state.repos:
            self._json({"error": "You already created this repo", "url": url}, 409)
            return
        repo = Repo(repo_type, repo_id, private=p.get("visibility") == "private" or bool(p.get("private")))
        self.state.repos[(repo_type, repo_id)] = repo
        self.state.commit(
            repo,
            "main",
            "initial commit",
            {".gitattributes": self.state.add_file(GITATTRIBUTES, False)},
            None,
        )
        self._json({"url": url, "name": repo_id})

    def _do_validate_yaml(self, g, q, body) -> None:
        import yaml

        content = json.loads(body).get("content", "")
        if content.startswith("---"):
            try:
                meta = yaml.safe_load(content.split("---", 2)[1])
            except (yaml.YAMLError, IndexError) as err:
                self._json({"errors": [{"message": f"invalid YAML: {err}"}]}, 400)
                return
            if not isinstance(meta, dict):
                self._json({"errors": [{"message": "metadata must be a mapping"}]}, 400)
                return
        self._json({"errors": [], "warnings": []})

    def _do_info(self, g, q, body) -> None:
        repo = self._repo(g)
        c = repo.resolve(g["rev"] or "main")
        self._json(
            {
                "id": repo.repo_id,
                "sha": c.oid,
                "private": repo.private,
                "lastModified": c.date,
                "tags": [],
                "siblings": [{"rfilename": p} for p in sorted(c.files)],
            }
        )

    def _do_refs(self, g, q, body) -> None:
        repo = self._repo(g)

        def refs(d: dict, kind: str) -> list:
            return [
                {"name": n, "ref": f"refs/{kind}/{n}", "targetCommit": oid} for n, oid in sorted(d.items())
            ]

        self._json(
            {
                "branches": refs(repo.branches, "heads"),
                "tags": refs(repo.tags, "tags"),
                "converts": [],
                "pullRequests": [],
            }
        )

    def _do_branch(self, g, q, body) -> None:
        repo = self._repo(g, write=True)
        branch = unquote(g["rev"])
        if branch in repo.branches:
            raise HubError(409, f"Branch {branch} already exists")
        start = (json.loads(body) if body else {}).get("startingPoint") or "main"
        repo.branches[branch] = repo.resolve(start).oid
        self._json({})

    def _do_tag(self, g, q, body) -> None:
        repo = self._repo(g, write=True)
        tag = json.loads(body)["tag"]
        if tag in repo.tags:
            raise HubError(409, f"Tag {tag} already exists")
        repo.tags[tag] = repo.resolve(g["rev"]).oid
        self._json({})

    def _do_tag_delete(self, g, q, body) -> None:
        repo = self._repo(g, write=True)
        tag = unquote(g["rev"])
        if repo.tags.pop(tag, None) is None:
            raise HubError(404, f"Tag {tag} not found", "RevisionNotFound")
        self._json({})

    def _do_preupload(self, g, q, body) -> None:
        repo = self._repo(g, write=True)
        head = repo.resolve(g["rev"])
        files = []
        for f in json.loads(body)["files"]:
            mode = _upload_mode(f["path"], f["size"], base64.b64decode(f["sample"]))
            old = head.files.get(f["path"])
            oid = None if old is None else (old.sha256 if old.lfs else old.blob_sha1)
            files.append({"path": f["path"], "uploadMode": mode, "shouldIgnore": False, "oid": oid})
        self._json({"files": files, "commitOid": head.oid})

    def _do_lfs_batch(self, g, q, body) -> None:
        repo = self._repo(g, write=True)
        p = json.loads(body)
        if p.get("operation") != "upload":
            raise HubError(400, "only the upload operation is served here")
        objects = []
        for o in p["objects"]:
            entry: dict[str, Any] = {"oid": o["oid"], "size": o["size"], "authenticated": True}
            if o["oid"] not in repo.lfs_objects:
                key = f"{repo.repo_type}/{repo.repo_id}"
                query = f"repo={quote(key, safe='')}&sig={self.state.sign(o['oid'], key)}"
                entry["actions"] = {
                    "upload": {"href": f"{self.base}/_lfs/upload/{o['oid']}?{query}", "header": {}},
                    "verify": {"href": f"{self.base}/_lfs/verify/{o['oid']}?{query}", "header": {}},
                }
            objects.append(entry)
        self._send(
            200,
            json.dumps({"transfer": "basic", "objects": objects}).encode(),
            content_type="application/vnd.git-lfs+json",
        )

    def _do_lfs_put(self, g, q, body) -> None:
        oid, repo = g["oid"], self._signed_repo(g["oid"], q)
        if hashlib.sha256(body).hexdigest() != oid:
            raise HubError(400, "uploaded content does not match its oid")
        self.state.put_object(body)
        repo.lfs_objects.add(oid)
        self._send(200, b"", {"ETag": f'"{oid[:32]}"'})

    def _signed_repo(self, oid: str, q: dict) -> Repo:
        key = q.get("repo", [""])[0]
        if not hmac.compare_digest(q.get("sig", [""])[0], self.state.sign(oid, key)):
            raise HubError(403, "bad upload signature")
        repo_type, repo_id = key.split("/", 1)
        return self.state.repos[(repo_type, repo_id)]

    def _do_lfs_verify(self, g, q, body) -> None:
        self._auth()
        if g["oid"] not in self._signed_repo(g["oid"], q).lfs_objects:
            raise HubError(404, "object not uploaded")
        self._json({})

    def _do_commit(self, g, q, body) -> None:
        repo = self._repo(g, write=True)
        branch = unquote(g["rev"])
        if branch not in repo.branches:
            raise HubError(404, f"Invalid rev id: {branch} (commits go to branches)", "RevisionNotFound")
        head = repo.resolve(branch)
        lines = [json.loads(line) for line in body.splitlines() if line.strip()]
        if not lines or lines[0].get("key") != "header":
            raise HubError(400, "commit payload must start with a header line")
        header = lines[0]["value"]
        if header.get("parentCommit") and header["parentCommit"] != head.oid:
            raise HubError(412, "A commit has happened since. Please refresh and try again.")
        files = dict(head.files)
        for line in lines[1:]:
            key, v = line["key"], line["value"]
            if key == "file":
                files[v["path"]] = self.state.add_file(base64.b64decode(v["content"]), lfs=False)
            elif key == "lfsFile":
                if v["oid"] not in repo.lfs_objects:
                    raise HubError(400, f"LFS object {v['oid']} of {v['path']} was never uploaded")
                size = v.get("size") or (self.state.objects / v["oid"]).stat().st_size
                files[v["path"]] = FileEntry(
                    size=size, sha256=v["oid"], blob_sha1=git_blob_sha1(lfs_pointer(v["oid"], size)), lfs=True
                )
            elif key == "deletedFile":
                if files.pop(v["path"], None) is None:
                    raise HubError(404, f"A file with this name doesn't exist: {v['path']}", "EntryNotFound")
            elif key == "deletedFolder":
                prefix = v["path"].rstrip("/") + "/"
                for p in [p for p in files if p.startswith(prefix)]:
                    del files[p]
            else:
                raise HubError(400, f"unknown commit operation {key!r}")
        c = self.state.commit(repo, branch, header.get("summary") or "commit", files, head.oid)
        prefix = "" if repo.repo_type == "models" else f"{repo.repo_type}/"
        self._json(
            {
                "success": True,
                "commitOid": c.oid,
                "pullRequestUrl": None,
                "commitUrl": f"{self.base}/{prefix}{repo.repo_id}/commit/{c.oid}",
            }
        )

    def _entries(self, repo: Repo, c: Commit, path: str, recursive: bool, expand: bool) -> list[dict]:
        path = path.strip("/")
        prefix = path + "/" if path else ""
        if path and path not in c.files and not any(p.startswith(prefix) for p in c.files):
            raise HubError(
                404, f"{path} does not exist on {c.oid}", "EntryNotFound", {"X-Repo-Commit": c.oid}
            )
        if path in c.files:  # a file path lists the file itself
            return [self._file_entry(repo, c, path, expand)]
        out, seen_dirs = [], set()
        for p in sorted(c.files):
            if not p.startswith(prefix):
                continue
            rest = p[len(prefix) :].split("/")
            for depth in range(1, len(rest)):
                d = prefix + "/".join(rest[:depth])
                if d not in seen_dirs and (recursive or depth == 1):
                    seen_dirs.add(d)
                    out.append(self._dir_entry(repo, c, d, expand))
            if recursive or len(rest) == 1:
                out.append(self._file_entry(repo, c, p, expand))
        return out

    def _last_commit(self, repo: Repo, c: Commit, path: str) -> dict:
        lc = self.state.last_commit(repo, c, path)
        return {"id": lc.oid, "title": lc.title, "date": lc.date}

    def _file_entry(self, repo: Repo, c: Commit, p: str, expand: bool) -> dict:
        e = c.files[p]
        out: dict[str, Any] = {"type": "file", "oid": e.blob_sha1, "size": e.size, "path": p}
        if e.lfs:
            out["lfs"] = {"oid": e.sha256, "size": e.size, "pointerSize": len(lfs_pointer(e.sha256, e.size))}
        if expand:
            out["lastCommit"] = self._last_commit(repo, c, p)
        return out

    def _dir_entry(self, repo: Repo, c: Commit, d: str, expand: bool) -> dict:
        below = sorted((p, c.files[p].blob_sha1) for p in c.files if p.startswith(d + "/"))
        out: dict[str, Any] = {
            "type": "directory",
            "oid": hashlib.sha1(repr(below).encode()).hexdigest(),
            "size": 0,
            "path": d,
        }
        if expand:
            out["lastCommit"] = self._last_commit(repo, c, d)
        return out

    def _do_tree(self, g, q, body) -> None:
        repo = self._repo(g)
        c = repo.resolve(g["rev"])
        flag = lambda k: q.get(k, ["false"])[0].lower() in ("1", "true")
        entries = self._entries(repo, c, unquote(g["path"] or ""), flag("recursive"), flag("expand"))
        start = int(q.get("cursor", ["0"])[0])
        page = entries[start : start + self.state.page_size]
        headers = {}
        if start + self.state.page_size < len(entries):
            query = "&".join(f"{k}={quote(v[0])}" for k, v in q.items() if k != "cursor")
            nxt = f"{self.base}{urlsplit(self.path).path}?{query}&cursor={start + self.state.page_size}"
            headers["Link"] = f'<{nxt}>; rel="next"'
        self._json(page, headers=headers)

    def _do_paths_info(self, g, q, body) -> None:
        repo = self._repo(g)
        c = repo.resolve(g["rev"])
        form = parse_qs(body.decode())
        expand = form.get("expand", ["False"])[0].lower() in ("1", "true")
        out = []
        for p in form.get("paths", []):
            p = p.strip("/")
            if p in c.files:
                out.append(self._file_entry(repo, c, p, expand))
            elif any(f.startswith(p + "/") for f in c.files):
                out.append(self._dir_entry(repo, c, p, expand))
        self._json(out)

    def _do_resolve(self, g, q, body) -> None:
        repo = self._repo(g)
        c = repo.resolve(g["rev"])
        path = unquote(g["path"])
        e = c.files.get(path)
        if e is None:
            raise HubError(404, f"Entry not found: {path}", "EntryNotFound", {"X-Repo-Commit": c.oid})
        headers = {"X-Repo-Commit": c.oid, "Accept-Ranges": "bytes"}
        if e.lfs:
            headers |= {
                "ETag": f'"{e.sha256}"',
                "X-Linked-Etag": f'"{e.sha256}"',
                "X-Linked-Size": str(e.size),
            }
        else:
            headers["ETag"] = f'"{e.blob_sha1}"'
        data = self.state.read_object(e.sha256)
        status = 200
        if rng := self.headers.get("Range"):
            m = re.fullmatch(r"bytes=(\d+)-(\d*)", rng.strip())
            if m is None or int(m.group(1)) >= max(len(data), 1):
                raise HubError(416, f"bad range {rng}", headers={"Content-Range": f"bytes */{len(data)}"})
            a = int(m.group(1))
            b = min(int(m.group(2)) if m.group(2) else len(data) - 1, len(data) - 1)
            headers["Content-Range"] = f"bytes {a}-{b}/{len(data)}"
            data, status = data[a : b + 1], 206
        self._send(status, data, headers, content_type="application/octet-stream")


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    state: HubState


class HubServer:
    """Runs the stand-in in a background thread. Use as a context manager or call ``start()`` / ``stop()``.

    Args:
        root: folder for the repos' objects (a pytest tmp dir).
        token: the one token the server accepts.
        page_size: tree-listing page size (small values exercise pagination).
    """

    def __init__(self, root: Path, token: str = "hf_test_token_do_not_print", page_size: int = 1000):
        self.state = HubState(Path(root), token, page_size)
        self._httpd = _Server(("127.0.0.1", 0), _Handler)
        self._httpd.state = self.state
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="hub-stand-in", daemon=True)

    @property
    def endpoint(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}"

    @property
    def token(self) -> str:
        return self.state.token

    @property
    def faults(self) -> Faults:
        return self.state.faults

    @property
    def requests(self) -> list[tuple[str, str, str, int]]:
        return self.state.requests

    def count(self, kind: str, status: int | None = None) -> int:
        with self.state.lock:
            return sum(
                1 for _, k, _, s in self.state.requests if k == kind and (status is None or s == status)
            )

    def repo(self, repo_id: str, repo_type: str = "datasets") -> Repo:
        return self.state.repos[(repo_type, repo_id)]

    def read(self, repo_id: str, path: str, rev: str = "main", repo_type: str = "datasets") -> bytes:
        """A file's bytes as stored (for assertions, without going through HTTP)."""
        with self.state.lock:
            e = self.repo(repo_id, repo_type).resolve(rev).files[path]
            return self.state.read_object(e.sha256)

    def start(self) -> HubServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

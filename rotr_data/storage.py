"""Inputs and outputs at URIs: ``s3://``, ``gs://`` (``gcs://``) and ``file://``, through :mod:`pyarrow.fs`.

A build's stages read and write a local folder: they rename temporary files into place, take a ``flock`` and
memory-map shards, none of which an object store offers. So a URI is *staged*:

* **Inputs.** An input URI (one object, or a prefix holding many) is downloaded into a local staging folder
  before detection, one object at a time through a temporary file and a rename. A later run skips an object
  whose size and modification time match the copy it made (recorded in ``.rotr-fetch.json`` beside it), so a
  growing bucket costs only its new objects. The manifest records the URI, not the staging path.
* **Outputs.** ``--out s3://bucket/prefix`` builds into a local staging folder (it holds the lock and the
  build journal, so a killed build resumes from it) and then *publishes* it: every file except
  ``manifest.json`` is uploaded first (each object PUT is atomic on S3 and GCS), then ``manifest.json`` last,
  and only then are objects under the prefix that the new build no longer has deleted. A reader that starts
  from ``manifest.json`` therefore sees either the previous build or the new one, and every shard it names is
  checked against the manifest's row counts (and sha256, when verified). A staging folder that is missing
  (another machine, a wiped cache) is first filled from the published prefix, so a dataset grown elsewhere
  keeps its split registry (intersections keep their splits). The journal and lock are never published: the
  journal identifies inputs by local path, size and mtime, which another machine does not share, so there the
  tasks run again (to the same bytes) rather than being reused.
* **Reading shards.** :class:`rotr_data.shards.Shard` opens a URI with ``open_input_file`` (a random-access
  file: every read is an HTTP range request) and reads one record batch when a row of it is asked for, so a
  trainer touching one sample downloads that sample's batch, not the shard.

Endpoints and credentials come from the environment, as for any AWS/GCS client (``AWS_ENDPOINT_URL``,
``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_DEFAULT_REGION``; for GCS, application default
credentials), or from query parameters that :meth:`pyarrow.fs.FileSystem.from_uri` understands
(``s3://bucket/prefix?endpoint_override=http://minio:9000&region=us-east-1``). The staging root is
``$ROTR_STAGE_DIR``, else ``~/.cache/rotr/stage``.

Not covered: object stores have no ``flock``, so two machines publishing to one prefix at the same time are not
kept apart (each machine's staging folder is locked, the prefix is not); and ``gs://`` is passed to pyarrow's
GCS filesystem as is, while only ``s3://`` is tested (against a local S3 server).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pyarrow.fs as pafs

from rotr_data import safepath
from rotr_data.canonical.io import sha256_file, write_json
from rotr_data.errors import InputError
from rotr_data.progress import progress_bar

MANIFEST_FILE = "manifest.json"
"""A dataset's build record (:mod:`rotr_data.manifest`); published last, so readers see whole builds."""

REMOTE_SCHEMES = ("s3", "gs", "gcs")
"""URI schemes of object stores (staged)."""

FETCH_RECORD = ".rotr-fetch.json"
"""Beside staged inputs: ``{relative path: [size, mtime_ns]}`` of the objects copied, to skip them next time."""

PUBLISH_RECORD = ".rotr-publish.json"
"""In an output staging folder: ``{"uri": ..., "files": {relative path: [size, sha256]}}`` last published."""

NEVER_PUBLISHED = (".rotr.lock", ".journal", FETCH_RECORD, PUBLISH_RECORD)
"""Top-level names of a staging folder that stay local (lock, build journal, staging records)."""

COPY_BLOCK = 8 << 20
"""Bytes per read/write when copying objects: large enough that HTTP overhead is small, small enough that
memory stays flat on large MCAP files."""


def is_uri(value: str | os.PathLike[str]) -> bool:
    """True for ``scheme://...`` with a scheme this module handles (``s3``, ``gs``, ``gcs``, ``file``)."""
    text = str(value)
    if "://" not in text:
        return False
    return urlsplit(text).scheme.lower() in (*REMOTE_SCHEMES, "file")


def is_remote(value: str | os.PathLike[str]) -> bool:
    """True for an object-store URI (``s3://``, ``gs://``, ``gcs://``)."""
    return is_uri(value) and urlsplit(str(value)).scheme.lower() in REMOTE_SCHEMES


def local_path(value: str | os.PathLike[str]) -> Path:
    """A local path for a plain path or a ``file://`` URI (``file:///data/x`` -> ``/data/x``)."""
    text = str(value)
    if is_uri(text):
        parts = urlsplit(text)
        if parts.scheme.lower() != "file":
            raise InputError(f"{text}: not a local path")
        if parts.netloc not in ("", "localhost"):
            raise InputError(f"{text}: file:// URIs name a local path (file:///abs/path), not host {parts.netloc!r}")
        return Path(parts.path)
    return Path(text)


def _base(uri: str) -> str:
    """The URI without its query (the part that names objects)."""
    return uri.split("?", 1)[0].rstrip("/")


def open_fs(uri: str) -> tuple[pafs.FileSystem, str]:
    """``(filesystem, path inside it)`` for ``uri``; a bad URI or unreachable store is an :class:`InputError`."""
    try:
        fs, path = pafs.FileSystem.from_uri(uri)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(f"{uri}: cannot open this URI: {exc}") from None
    return fs, path.rstrip("/")


def join(uri: str, rel: str) -> str:
    """``uri`` + ``/rel``, keeping the query (endpoint options) at the end."""
    base, _, query = uri.partition("?")
    out = base.rstrip("/") + "/" + rel.lstrip("/")
    return f"{out}?{query}" if query else out


def stage_root() -> Path:
    return Path(os.environ.get("ROTR_STAGE_DIR") or Path.home() / ".cache" / "rotr" / "stage")


def staging_dir(uri: str, role: str) -> Path:
    """The local staging folder of ``uri`` (``role``: ``in`` or ``out``), stable across runs."""
    digest = hashlib.sha256(_base(uri).encode()).hexdigest()[:16]
    name = Path(urlsplit(_base(uri)).path).name or "root"
    return stage_root() / f"{role}-{digest}-{name}"


def _listing(fs: pafs.FileSystem, path: str, uri: str) -> tuple[dict[str, pafs.FileInfo], bool]:
    """``({relative path: FileInfo} of the objects under path, whether path is itself one object)``."""
    try:
        info = fs.get_file_info(path)
        if info.type == pafs.FileType.File:
            return {Path(path).name: info}, True
        if info.type == pafs.FileType.NotFound:
            return {}, False
        found = fs.get_file_info(pafs.FileSelector(path, recursive=True, allow_not_found=True))
    except OSError as exc:
        raise InputError(f"{uri}: cannot list: {exc}") from None
    return {f.path[len(path):].lstrip("/"): f for f in found if f.type == pafs.FileType.File}, False


def _mtime_ns(info: pafs.FileInfo) -> int:
    return int(info.mtime_ns) if info.mtime_ns is not None else -1


def _copy_stream(src: Any, dst: Any) -> int:
    n = 0
    while block := src.read(COPY_BLOCK):
        dst.write(block)
        n += len(block)
    return n


def _download(fs: pafs.FileSystem, src: str, target: Path, name: str) -> int:
    """Copy the object ``src`` to ``target`` through a temporary file and a rename; returns the bytes copied.
    ``name`` (its URI) goes into the error."""
    safepath.ensure_parent(target)  # in a locked output staging folder, never through a link
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as out, fs.open_input_stream(src) as stream:
            n = _copy_stream(stream, out)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise InputError(f"{name}: download failed: {exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return n


@dataclass
class FetchResult:
    path: Path
    """The local copy: a file for a one-object URI, else a folder."""
    fetched: int
    skipped: int
    bytes: int


def fetch(uri: str, *, progress: bool = False) -> FetchResult:
    """Copy the object or prefix ``uri`` into its staging folder (see the module docstring)."""

    fs, path = open_fs(uri)
    objects, single = _listing(fs, path, uri)
    if not objects:
        raise InputError(f"{uri}: no such object or prefix (nothing listed)")
    root = staging_dir(uri, "in")
    dest = root / "data"
    dest.mkdir(parents=True, exist_ok=True)
    rec_path = root / FETCH_RECORD
    try:
        record: dict[str, list[int]] = json.loads(rec_path.read_text()) if rec_path.exists() else {}
    except (OSError, json.JSONDecodeError):
        record = {}  # an unreadable record only costs a fresh download
    fetched = skipped = nbytes = 0
    bar = progress_bar(total=len(objects), desc=f"fetch {_base(uri)}", disable=not progress, unit="obj")
    for rel in sorted(objects):
        info = objects[rel]
        target = dest / rel
        key = [int(info.size), _mtime_ns(info)]
        if record.get(rel) == key and target.is_file() and target.stat().st_size == info.size:
            skipped += 1
        else:
            nbytes += _download(fs, info.path, target, _base(uri) if single else join(_base(uri), rel))
            record[rel] = key
            fetched += 1
        bar.update(1)
    bar.close()
    write_json(rec_path, record)
    return FetchResult(dest / next(iter(objects)) if single else dest, fetched, skipped, nbytes)


def _local_files(folder: Path) -> list[str]:
    out = []
    for p in folder.rglob("*"):
        rel = p.relative_to(folder)
        if rel.parts[0] in NEVER_PUBLISHED or p.name.endswith(".tmp") or not p.is_file():
            continue
        out.append(rel.as_posix())
    return sorted(out)


@dataclass
class PublishResult:
    uploaded: int
    unchanged: int
    deleted: int
    bytes: int


def _put(fs: pafs.FileSystem, local: Path, remote: str, uri: str) -> int:
    try:
        with open(local, "rb") as src, fs.open_output_stream(remote) as dst:
            return _copy_stream(src, dst)
    except OSError as exc:
        raise InputError(f"{uri}: upload of {local.name} failed: {exc}") from None


def publish(folder: Path, uri: str, *, progress: bool = False) -> PublishResult:
    """Publish the local dataset ``folder`` to ``uri``: data objects, then ``manifest.json``, then deletions of
    objects the new build no longer has (see the module docstring). Files unchanged since the last publish to
    the same URI (same size and sha256, object still present with that size) are not uploaded again."""

    fs, prefix = open_fs(uri)
    files = _local_files(folder)
    if MANIFEST_FILE not in files:
        raise InputError(f"{folder}: no manifest.json to publish; the build did not finish")
    rec_path = folder / PUBLISH_RECORD
    try:
        rec = json.loads(rec_path.read_text()) if rec_path.exists() else {}
    except (OSError, json.JSONDecodeError):
        rec = {}
    last = rec.get("files", {}) if rec.get("uri") == _base(uri) else {}
    remote, _ = _listing(fs, prefix, uri)
    done: dict[str, list[Any]] = {}
    uploaded = unchanged = nbytes = 0
    bar = progress_bar(total=len(files), desc=f"publish {_base(uri)}", disable=not progress, unit="file")
    # manifest.json last: until it is replaced, readers follow the previous one.
    for rel in [f for f in files if f != MANIFEST_FILE] + [MANIFEST_FILE]:
        p = folder / rel
        key = [p.stat().st_size, sha256_file(p)]
        r = remote.get(rel)
        if last.get(rel) == key and r is not None and r.size == key[0] and rel != MANIFEST_FILE:
            unchanged += 1
        else:
            nbytes += _put(fs, p, f"{prefix}/{rel}", uri)
            uploaded += 1
        done[rel] = key
        bar.update(1)
    bar.close()
    deleted = 0
    for rel in sorted(set(remote) - set(done)):
        try:
            fs.delete_file(f"{prefix}/{rel}")
        except OSError as exc:
            raise InputError(f"{join(_base(uri), rel)}: could not delete a stale object: {exc}") from None
        deleted += 1
    write_json(rec_path, {"uri": _base(uri), "files": done})
    return PublishResult(uploaded, unchanged, deleted, nbytes)


def pull(uri: str, folder: Path, *, progress: bool = False) -> int:
    """Fill an empty staging ``folder`` from a published ``uri`` (so a build can resume or grow it on another
    machine); returns the number of objects copied, 0 when nothing is published there."""
    fs, prefix = open_fs(uri)
    objects, _ = _listing(fs, prefix, uri)
    if MANIFEST_FILE not in objects:
        return 0

    bar = progress_bar(total=len(objects), desc=f"pull {_base(uri)}", disable=not progress, unit="obj")
    done: dict[str, list[Any]] = {}
    for rel in sorted(objects):
        target = folder / rel
        _download(fs, objects[rel].path, target, join(_base(uri), rel))
        done[rel] = [target.stat().st_size, sha256_file(target)]
        bar.update(1)
    bar.close()
    write_json(folder / PUBLISH_RECORD, {"uri": _base(uri), "files": done})
    return len(objects)


def read_bytes(uri: str) -> bytes:
    """The whole object at ``uri`` (small files: manifests)."""
    fs, path = open_fs(uri)
    try:
        with fs.open_input_stream(path) as fh:
            return fh.read()
    except FileNotFoundError:
        raise InputError(f"{uri}: no such object") from None
    except OSError as exc:
        raise InputError(f"{uri}: cannot read: {exc}") from None


class CountingFile:
    """A read-only random-access file over ``fs.open_input_file`` that counts the bytes read, so tests and
    benches can show that a reader fetched ranges rather than the object. pyarrow wraps it as a PythonFile."""

    def __init__(self, uri: str) -> None:
        fs, path = open_fs(uri)
        try:
            self._f = fs.open_input_file(path)
        except FileNotFoundError:
            raise InputError(f"{uri}: no such object") from None
        except OSError as exc:
            raise InputError(f"{uri}: cannot open: {exc}") from None
        self.bytes_read = 0
        self.reads = 0
        self.closed = False

    def read(self, n: int = -1) -> bytes:
        data = self._f.read() if n is None or n < 0 else self._f.read(n)
        self.bytes_read += len(data)
        self.reads += 1
        return data

    def seek(self, pos: int, whence: int = 0) -> int:
        return self._f.seek(pos, whence)

    def tell(self) -> int:
        return self._f.tell()

    def size(self) -> int:
        return self._f.size()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return False

    def close(self) -> None:
        self._f.close()
        self.closed = True

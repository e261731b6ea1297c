"""Build journal: completed partition tasks survive a killed build.

A journaled stage runs each partition task through :func:`run_journaled`, which writes the task's result to
``DIR/.journal/<stage>/<key>.json`` (atomically) once the task's own outputs are written. The key is a
sha256 of what the task reads: the task's fields (paths, config), a digest of its input files and the
digests of upstream outputs it depends on, and rotr's version. A rerun, after ``kill -9`` at any point or
with logs added, takes the recorded result of every task whose key is unchanged and whose output files still
hold the bytes the result lists, and runs only the others. Outputs are deterministic, so the result is
byte-identical to a clean build.

Raw input files are identified by (path, size, modification time) rather than by content, so that a rerun
does not re-read terabytes of raw logs to find that they are unchanged; an input rewritten in place with the
same size and time is not noticed (delete ``DIR/.journal`` to force a clean build).

The canonical tables a later task reads (its log's and map's, :func:`log_input_files`) are checked against
the sha256 ingest recorded for them in ``manifest.json``: a task is keyed by those digests, but the files can
change under the manifest (a damaged disk, a copy gone wrong, an edit). Before a task runs, its worker hashes
them and refuses a table whose bytes differ (:class:`~rotr_data.errors.InputError` naming the file); the
journal entry records each input's (size, mtime_ns, sha256), and a journaled result is reused only while each
input still has that size and time, or else still hashes to that digest (a copy that changed the times).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rotr_data import __version__, safepath
from rotr_data.canonical import io as cio
from rotr_data.errors import InputError
from rotr_data.manifest import IngestEntry, IngestRecord, Manifest

JOURNAL_DIR = ".journal"


def plain_json(x: Any, base: str) -> Any:
    """JSON-able form of a task field (dataclasses, pydantic models, paths, tuples); paths inside the dataset
    folder ``base`` are made relative to it, so that keys do not depend on where the dataset lives."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: plain_json(getattr(x, f.name), base) for f in dataclasses.fields(x)}
    if hasattr(x, "model_dump"):
        return plain_json(x.model_dump(mode="json"), base)
    if isinstance(x, (Path, str)):
        s = str(x)
        if base and (s == base or s.startswith(base + "/")):
            return "<dataset>" + s[len(base):]
        return s
    if isinstance(x, dict):
        return {str(k): plain_json(v, base) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if isinstance(x, (list, tuple)):
        return [plain_json(v, base) for v in x]
    return x


def stat_digest(path: Path | str) -> str:
    """Digest of a file or folder tree by (relative path, size, mtime_ns) of its files. (A sample world
    generated into the dataset gets new times when it is regenerated, so its tasks rerun then.)"""
    p = Path(path)
    h = hashlib.sha256()
    files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file()) if p.exists() else []
    for q in files:
        st = q.stat()
        rel = q.name if q == p else str(q.relative_to(p))
        h.update(f"{rel}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def task_key(stage: str, task: Any, *, dataset_dir: Path, inputs: Sequence[str] = ()) -> str:
    """The journal key of ``task``: its fields, the digests of what it reads, and rotr's version."""

    base = str(Path(dataset_dir).resolve())
    blob = json.dumps({"stage": stage, "version": __version__, "task": plain_json(task, base), "inputs": list(inputs)},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:32]


@dataclasses.dataclass(frozen=True)
class JournaledTask:
    """A partition task and where its result is journaled (picklable: ``fn`` is a module-level function)."""

    fn: Callable[[Any], Any]
    task: Any
    entry: str
    key: str
    inputs: tuple[tuple[str, str], ...] = ()
    """(path relative to ``base``, expected sha256) of the canonical files the task reads."""
    base: str = ""


_DIGESTS: dict[tuple[str, int, int], str] = {}
"""sha256 by (path, size, mtime_ns), per process: the map that many log tasks of one worker read is hashed once."""


def _digest(path: Path, st: os.stat_result) -> str:
    k = (str(path), st.st_size, st.st_mtime_ns)
    if k not in _DIGESTS:
        _DIGESTS[k] = cio.sha256_file(path)
    return _DIGESTS[k]


def verify_inputs(base: Path | str, inputs: Sequence[tuple[str, str]], *,
                  recorded_by: str = "ingest") -> list[dict[str, Any]]:
    """Check that every ``(path, sha256)`` of ``inputs`` (relative to ``base``) holds the recorded bytes, and
    return their journal records ``{"path", "size", "mtime_ns", "sha256"}``. Raises :class:`InputError` naming
    the first file that is missing or differs (``recorded_by``: the stage whose manifest entry holds the digest,
    the one to rerun)."""
    out = []
    for rel, sha in inputs:
        p = Path(base) / rel
        try:
            st = p.stat()
        except FileNotFoundError:
            raise InputError(f"{p}: missing; {recorded_by} recorded it in manifest.json (rerun the build or "
                             f"{recorded_by} that made this folder to write it again)") from None
        got = _digest(p, st)
        if got != sha:
            raise InputError(f"{p}: its bytes differ from those {recorded_by} recorded in manifest.json (sha256 "
                             f"{got}, manifest {sha}): the file was damaged or replaced after {recorded_by}; rerun "
                             f"the build or {recorded_by} that made this folder to write it again")
        out.append({"path": rel, "size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": sha})
    return out


def inputs_unchanged(base: Path | str, recorded: Any, expected: Sequence[tuple[str, str]]) -> tuple[bool, bool]:
    """Whether journaled input records still describe the files: the same (path, sha256) list as ``expected``,
    and each file with its recorded (size, mtime_ns), or else hashing to its sha256. Returns (unchanged, whether
    some file only changed its size/time records, so that the entry is worth rewriting)."""
    if not isinstance(recorded, list) or [(r.get("path"), r.get("sha256")) if isinstance(r, dict) else None
                                          for r in recorded] != [tuple(e) for e in expected]:
        return False, False
    restat = False
    for r in recorded:
        p = Path(base) / r["path"]
        try:
            st = p.stat()
        except OSError:
            return False, False
        if (st.st_size, st.st_mtime_ns) == (r.get("size"), r.get("mtime_ns")):
            continue
        if _digest(p, st) != r["sha256"]:
            return False, False
        restat = True
    return True, restat


def verify_inputs_cached(base: Path | str, stage: str,
                         groups: Sequence[tuple[Sequence[tuple[str, str]], str]]) -> None:
    """:func:`verify_inputs` for a stage that reads many tables at once (``groups``: (inputs, the stage that
    recorded their digests)), hashing only files whose size or mtime changed since the stage last verified them
    (``.journal/<stage>/inputs.json``). Raises :class:`InputError` naming the first file that differs."""
    folder = safepath.ensure_dir(Path(base) / JOURNAL_DIR / stage, base)
    entry = folder / "inputs.json"
    expected = [tuple(x) for inputs, _ in groups for x in inputs]
    try:
        recorded = cio.read_json(entry).get("inputs") if entry.exists() else None
    except Exception:  # a damaged entry is only a cache miss
        recorded = None
    ok, restat = inputs_unchanged(base, recorded, expected)  # type: ignore[arg-type]
    if ok and not restat:
        return
    records = [r for inputs, by in groups for r in verify_inputs(base, inputs, recorded_by=by)]
    cio.write_json(entry, {"inputs": records})


def run_journaled(j: JournaledTask) -> Any:
    """Check the task's canonical inputs, run it, then record its result (after the task has written its
    outputs) with the inputs' (size, mtime_ns, sha256)."""
    recorded = verify_inputs(j.base, j.inputs)
    result = j.fn(j.task)
    entry: dict[str, Any] = {"key": j.key, "result": result}
    if j.inputs:
        entry["inputs"] = recorded
    cio.write_json(Path(j.entry), entry)
    return result


def journaled_map(executor: Any, fn: Callable[[Any], Any], tasks: Sequence[Any], keys: Sequence[str], *,
                  dataset_dir: Path, stage: str, desc: str,
                  valid: Callable[[Any], bool] = lambda r: True,
                  inputs: Sequence[Sequence[tuple[str, str]]] | None = None) -> tuple[list[Any], int]:
    """``executor.map(fn, tasks)``, reusing the journaled result of every task whose key is unchanged, for
    which ``valid(result)`` holds (its outputs are still there, unchanged) and whose canonical ``inputs[i]``
    ((path relative to DIR, sha256) pairs) still hold their bytes (:func:`inputs_unchanged`); the others run,
    each first checking its inputs (:func:`verify_inputs`). Returns (results in task order, number reused)."""
    folder = safepath.ensure_dir(Path(dataset_dir) / JOURNAL_DIR / stage, dataset_dir)
    results: list[Any] = [None] * len(tasks)
    todo: list[int] = []
    need = [tuple(tuple(x) for x in inputs[i]) if inputs is not None else () for i in range(len(tasks))]
    for i, key in enumerate(keys):
        entry = folder / f"{key}.json"
        rec = None
        if entry.exists():
            try:
                rec = cio.read_json(entry)
            except Exception:  # a damaged entry is only a cache miss
                rec = None
        ok = isinstance(rec, dict) and rec.get("key") == key and valid(rec.get("result"))
        if ok and need[i]:
            ok, restat = inputs_unchanged(dataset_dir, rec.get("inputs"), need[i])  # type: ignore[union-attr]
            if ok and restat:  # same bytes, new times (a copy): record them, so the next run needs no hashing
                cio.write_json(entry, {**rec, "inputs": verify_inputs(dataset_dir, need[i])})  # type: ignore[dict-item]
        if ok:
            results[i] = rec["result"]  # type: ignore[index]
        else:
            todo.append(i)
    ran = executor.map(run_journaled, [JournaledTask(fn, tasks[i], str(folder / f"{keys[i]}.json"), keys[i],
                                                     need[i], str(dataset_dir))
                                       for i in todo], desc=desc)
    for i, r in zip(todo, ran):
        # The same JSON round trip as a reused result, so both give identical manifests.
        results[i] = json.loads(cio.canonical_json(r))
    return results, len(tasks) - len(todo)


def files_unchanged(base: Path, files: Sequence[dict[str, Any]]) -> bool:
    """Every ``{"path", "sha256"}`` of ``files`` (relative to ``base``) exists with that content."""
    for f in files:
        p = Path(base) / f["path"]
        if not p.is_file() or cio.sha256_file(p) != f["sha256"]:
            return False
    return True


def _ingested(manifest: Manifest, log_id: str) -> tuple[IngestRecord | None, IngestRecord | None]:
    """The ingest entries of a log and of its map (a map ingested with its log, as for AV2, included)."""
    ing = manifest.stages.ingest or IngestEntry()
    log = {x.log_id: x for x in ing.logs}.get(log_id)
    return log, (ing.all_maps().get(log.map_id) if log is not None and log.map_id is not None else None)


def _outputs(x: IngestRecord) -> list[tuple[str, str]]:
    return [(f"canonical/{x.folder}/{f.path}", f.sha256) for f in x.outputs or [] if f.sha256]


def log_input_files(manifest: Manifest, log_id: str) -> list[tuple[str, str]]:
    """The canonical files of a log and of its map as ingest recorded them: (path relative to DIR, sha256),
    what a per-log task downstream of ingest reads (see :func:`verify_inputs`)."""
    out: list[tuple[str, str]] = []
    for x in _ingested(manifest, log_id):
        if x is not None and x.folder is not None:
            out += _outputs(x)
    return out


def map_input_files(manifest: Manifest, map_ids: Sequence[str]) -> list[tuple[str, str]]:
    """The canonical files of the maps ``map_ids`` as ingest recorded them: (path relative to DIR, sha256)
    (a map ingested with its log, as for AV2, included)."""
    maps = (manifest.stages.ingest or IngestEntry()).all_maps()
    out: list[tuple[str, str]] = []
    for mid in sorted(set(map_ids)):
        x = maps.get(mid)
        if x is not None and x.folder is not None:
            out += _outputs(x)
    return out


def log_inputs_digest(manifest: Manifest, log_id: str) -> str:
    """What a per-log task downstream of ingest reads, as recorded by ingest: the canonical log's output
    digests and its map's (a map ingested with its log, as for AV2, included)."""
    log, mp = _ingested(manifest, log_id)
    outputs = [None if x is None or x.outputs is None else [f.to_json() for f in x.outputs] for x in (log, mp)]
    return cio.canonical_json(outputs).decode()

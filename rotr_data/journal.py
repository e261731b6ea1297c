"""Build journal: completed partition tasks survive a killed build.

A journaled stage runs each partition task through :func:`run_journaled`, which writes the task's result to
``DIR/.journal/<stage>/<key>.json`` (atomically) once the task's own outputs are written. The key is a
sha256 of what the task reads: the task's fields (paths, config), a digest of its input files and the
digests of upstream outputs it depends on, and rotr's version. A rerun, after ``kill -9`` at any point or
with logs added, takes the recorded result of every task whose key is unchanged and whose output files still
hold the bytes the result lists, and runs only the others. Outputs are deterministic, so the result is
byte-identical to a clean build.

Input files are identified by (path, size, modification time) rather than by content, so that a rerun does
not re-read terabytes of raw logs to find that they are unchanged; an input rewritten in place with the same
size and time is not noticed (delete ``DIR/.journal`` to force a clean build).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rotr_data import safepath
from rotr_data.canonical import io as cio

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
    from rotr_data import __version__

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


def run_journaled(j: JournaledTask) -> Any:
    """Run the task, then record its result (after the task has written its outputs)."""
    result = j.fn(j.task)
    cio.write_json(Path(j.entry), {"key": j.key, "result": result})
    return result


def journaled_map(executor: Any, fn: Callable[[Any], Any], tasks: Sequence[Any], keys: Sequence[str], *,
                  dataset_dir: Path, stage: str, desc: str,
                  valid: Callable[[Any], bool] = lambda r: True) -> tuple[list[Any], int]:
    """``executor.map(fn, tasks)``, reusing the journaled result of every task whose key is unchanged and for
    which ``valid(result)`` holds (its outputs are still there, unchanged). Returns (results in task order,
    number reused)."""
    folder = safepath.ensure_dir(Path(dataset_dir) / JOURNAL_DIR / stage, dataset_dir)
    results: list[Any] = [None] * len(tasks)
    todo: list[int] = []
    for i, key in enumerate(keys):
        entry = folder / f"{key}.json"
        rec = None
        if entry.exists():
            try:
                rec = cio.read_json(entry)
            except Exception:  # a damaged entry is only a cache miss
                rec = None
        if isinstance(rec, dict) and rec.get("key") == key and valid(rec.get("result")):
            results[i] = rec["result"]
        else:
            todo.append(i)
    ran = executor.map(run_journaled, [JournaledTask(fn, tasks[i], str(folder / f"{keys[i]}.json"), keys[i])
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


def log_inputs_digest(manifest: dict[str, Any], log_id: str) -> str:
    """What a per-log task downstream of ingest reads, as recorded by ingest: the canonical log's output
    digests and its map's (a map ingested with its log, as for AV2, included)."""
    ing = manifest.get("stages", {}).get("ingest", {})
    logs = {x["log_id"]: x for x in ing.get("logs", [])}
    maps = {x["map_id"]: x.get("outputs") for x in ing.get("maps", [])}
    for x in logs.values():
        for m in x.get("maps") or []:
            maps.setdefault(m["map_id"], m.get("outputs"))
    log = logs.get(log_id, {})
    return cio.canonical_json([log.get("outputs"), maps.get(log.get("map_id"))]).decode()

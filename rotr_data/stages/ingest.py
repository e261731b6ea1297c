"""Ingest stage: raw sources -> canonical tables.

Partitions are one map source or one log each. Every task function is pure: it reads its input
files, writes its own canonical folder and returns a JSON-able summary; nothing is shared between
tasks, so the executor and the worker count cannot change the output bytes.

The stage names no source: detection, map placement and reading are the adapters' (one per source type,
listed in :mod:`rotr_data.adapters.registry`; ``rotr-data ingest --list-sources`` prints the table).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from rotr_data.adapters.protocol import Adapter, IngestRequest, MissingExtraError
from rotr_data.adapters.registry import MAP_SOURCE, available_adapters, load_adapter, require_adapter
from rotr_data.canonical import io as cio
from rotr_data.canonical.store import safe_id, write_log, write_map
from rotr_data.config import SOURCE_TYPES, IngestConfig, load_recipe
from rotr_data.errors import InputError, PartialInputError
from rotr_data.journal import files_unchanged, stat_digest, task_key
from rotr_data.stages.base import Plan, StageContext, StageOutcome, TaskBatch

MIXED_MAP_SOURCE = "autoware-mcap"
"""Whose recipe tags a ``--map`` that serves logs of several source types."""


@dataclass(frozen=True)
class SourceInput:
    """One detected input: a file or folder and its source type."""

    path: Path
    source_type: str


def _missing_note(missing: list[MissingExtraError]) -> str:
    return "".join(f"; not looked for: {m}" for m in missing)


def _detect_one(p: Path, found: dict[Path, str]) -> None:
    """Add the inputs of one INPUT path whose source type is detected: the first adapter (registry order) that
    recognises the path itself, else, for a folder, every adapter's inputs found below it."""
    adapters, missing = available_adapters()
    named = next((a for a in adapters if a.detect(p)), None)
    if named is not None:
        for q in named.expand(p):
            found.setdefault(q.resolve(), named.name)
        return
    if p.is_file():
        raise InputError(f"{p}: cannot detect the source type (expected .mcap, .osm or an AV2 log folder); "
                         f"pass SOURCE_TYPE explicitly ({', '.join(SOURCE_TYPES)}){_missing_note(missing)}")
    owned = [a.owns for a in adapters if a.owns is not None]
    entries = [q for q in sorted(p.rglob("*")) if not any(own(q) for own in owned)]
    before = len(found)
    for a in adapters:
        for q in a.find(p, entries):
            found.setdefault(q.resolve(), a.name)
    if len(found) == before:
        raise InputError(f"{p}: no inputs found (looked for .mcap, .osm, AV2 sensor and motion folders, "
                         "INTERACTION track files, l5kit .zarr folders, WOMD .tfrecord and ScenarioNet "
                         f"sd_*.pkl files){_missing_note(missing)}")


def detect_inputs(paths: list[Path], *, source_type: str | None = None) -> list[SourceInput]:
    """Resolve INPUT paths to typed inputs, recursing into folders. Sorted, de-duplicated.

    Raises:
        InputError: a path that does not exist, holds no input, or whose type cannot be detected.
        MissingExtraError: an input's source needs a pip extra that is not installed.
    """
    found: dict[Path, str] = {}
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if source_type is None:
            _detect_one(p, found)
            continue
        for q in load_adapter(source_type).expand(p):
            found.setdefault(q.resolve(), source_type)
    for st in sorted(set(found.values()), key=SOURCE_TYPES.index):
        require_adapter(st)  # before any work: a missing extra is one line naming it
    return [SourceInput(p, st) for p, st in sorted(found.items(), key=lambda kv: str(kv[0]))]


# --------------------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class MapTask:
    """Ingest one Lanelet2 map file into ``canonical/maps/<map_id>``."""

    osm_path: Path
    map_id: str
    out_root: Path
    licence: str
    provenance: str
    origin: tuple[float, float] | None = None
    frame_id: str | None = None


@dataclass(frozen=True)
class LogTask:
    """Ingest one log into ``canonical/logs/<log_id>`` (and its map, for AV2)."""

    path: Path
    source_type: str
    out_root: Path
    licence: str
    provenance: str
    map_id: str | None = None
    ingest: IngestConfig = field(default_factory=IngestConfig)


def _output_summary(folder: Path) -> list[dict[str, Any]]:
    out = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and not p.name.startswith("."):
            rows = None
            if p.suffix == ".parquet":
                rows = pq.ParquetFile(p).metadata.num_rows
            out.append({"path": p.name, "rows": rows, "sha256": cio.sha256_file(p)})
    return out


def _relativize_sources(sources: list, out_root: Path) -> None:
    """Store input paths relative to the dataset folder when inside it, so that the canonical files do not
    depend on where the dataset lives."""
    base = out_root.resolve().parent
    for s in sources:
        try:
            s.path = str(Path(s.path).resolve().relative_to(base))
        except ValueError:
            s.path = str(Path(s.path).resolve())


def _map_request(task: MapTask) -> IngestRequest:
    return IngestRequest(task.osm_path, task.licence, task.provenance, task.out_root, map_id=task.map_id,
                         origin=task.origin, frame_id=task.frame_id)


def run_map_task(task: MapTask) -> dict[str, Any]:
    item = next(iter(require_adapter(MAP_SOURCE).ingest(_map_request(task))))
    return _write_map_summary(task, item.map)


def run_log_task(task: LogTask) -> dict[str, Any]:
    """One log input -> its canonical log(s) and own map(s); a source whose inputs hold several logs returns
    ``{"kind": "logs", "logs": [...]}``, written one log at a time."""
    adapter = require_adapter(task.source_type)
    req = IngestRequest(task.path, task.licence, task.provenance, task.out_root, map_id=task.map_id,
                        settings=task.ingest)
    done = [_write_log_summary(task, item.log, item.partial_error,
                               [_write_map_summary(task, item.map)] if item.map is not None else [])
            for item in adapter.ingest(req)]
    return {"kind": "logs", "logs": done} if adapter.many_logs else done[0]


def _write_log_summary(task: LogTask, log: Any, partial_error: str | None, extra_maps: list[dict[str, Any]]
                       ) -> dict[str, Any]:
    log.meta.log_id = safe_id(log.meta.log_id)
    _relativize_sources(log.meta.sources, task.out_root)
    folder = write_log(task.out_root, log)
    return {
        "kind": "log",
        "log_id": log.meta.log_id,
        "map_id": log.meta.map_id,
        "folder": str(folder.relative_to(task.out_root)),
        "outputs": _output_summary(folder),
        "row_counts": dict(log.meta.row_counts),
        "reject_counts": dict(log.meta.reject_counts),
        "partial": log.meta.partial,
        "partial_error": partial_error,
        "licence": log.meta.licence,
        "provenance": log.meta.provenance,
        "maps": extra_maps,
    }


def _write_map_summary(task: LogTask | MapTask, vmap: Any) -> dict[str, Any]:
    """Write a canonical map (sources relative to the dataset) and return its manifest entry."""
    _relativize_sources(vmap.meta.sources, task.out_root)
    folder = write_map(task.out_root, vmap)
    return {
        "kind": "map", "map_id": vmap.meta.map_id, "folder": str(folder.relative_to(task.out_root)),
        "outputs": _output_summary(folder), "warnings": list(vmap.meta.warnings),
        "intersections": vmap.intersections.num_rows, "licence": vmap.meta.licence,
        "provenance": vmap.meta.provenance,
    }


__all__ = [
    "LogTask", "MapTask", "PartialInputError", "SourceInput", "detect_inputs", "run_log_task", "run_map_task",
]


# ------------------------------------------------------------------------------------- plan / reduce
class _RecipeForSource(Mapping[str, str]):
    """Source type -> its built-in recipe (:attr:`Adapter.recipe`), each adapter read when asked for."""

    def __getitem__(self, source_type: str) -> str:
        if source_type not in SOURCE_TYPES:
            raise KeyError(source_type)
        return load_adapter(source_type).recipe

    def __iter__(self) -> Iterator[str]:
        return iter(SOURCE_TYPES)

    def __len__(self) -> int:
        return len(SOURCE_TYPES)


RECIPE_FOR_SOURCE: Mapping[str, str] = _RecipeForSource()
"""The built-in recipe of each source type (its licence/provenance tag)."""


def _tag_for(source_type: str, opts: Any) -> tuple[str, str]:
    """Licence / provenance tag: the recipe's when it names this source type, else that source's recipe."""
    if opts.licence:
        return opts.licence, opts.recipe.provenance
    if opts.recipe.source_type == source_type:
        return opts.recipe.licence, opts.recipe.provenance
    r = load_recipe(RECIPE_FOR_SOURCE[source_type])
    return r.licence, r.provenance


@dataclass
class _MapSources:
    """The map tasks of a plan, one per distinct map file."""

    opts: Any
    canonical: Path
    ingest_cfg: IngestConfig
    tasks: dict[str, MapTask] = field(default_factory=dict)
    digests: dict[str, str] = field(default_factory=dict)

    def add(self, osm: Path, map_id: str, st: str = MAP_SOURCE, origin: tuple[float, float] | None = None,
            tag: tuple[str, str] | None = None) -> str:
        """Register a map source; returns the map id it is ingested under (an identical file that is already
        registered keeps its first id, so one map never becomes two)."""
        licence, prov = tag or _tag_for(st, self.opts)
        digest = cio.sha256_file(osm)
        same = [k for k, d in self.digests.items() if d == digest]
        if same:
            return same[0]
        if map_id in self.digests:
            raise InputError(
                f"{osm}: map id {map_id!r} is already used by a different map ({self.tasks[map_id].osm_path})"
            )
        self.digests[map_id] = digest
        self.tasks[map_id] = MapTask(osm, map_id, self.canonical, licence, prov,
                                     origin or self.ingest_cfg.map_origin_lat_lon, self.ingest_cfg.map_frame_id)
        return map_id


def _override_map(maps: _MapSources, override: Path | None, adapters: list[Adapter]) -> str | None:
    """Register ``--map`` (None without one): read about the origin of the logs' source when it has one, and
    tagged by their source's recipe when they are of one source type."""
    if override is None:
        return None
    if not override.exists():
        raise InputError(f"{override}: --map file not found")
    origin = next((a.map_origin for a in adapters if a.map_origin is not None), None)
    kinds = {a.name for a in adapters if not a.maps_only}
    st = kinds.pop() if len(kinds) == 1 else MIXED_MAP_SOURCE
    return maps.add(override, safe_id(override.stem), st, origin)


def _log_task(si: SourceInput, a: Adapter, maps: _MapSources, override_id: str | None,
              tags_from_logs: bool) -> LogTask:
    """The task of one log input, its map registered first (``--map``, else the one the log comes with)."""
    map_id, tag = None, None
    if a.takes_map:
        map_id = override_id
        if map_id is None and a.attached_map is not None:
            att = a.attached_map(si.path, maps.canonical / "map_sources")
            if att is not None:
                tag = att.tag if tags_from_logs else None
                map_id = att.map_id
                if att.osm_path is not None and att.map_id is not None:
                    map_id = maps.add(att.osm_path, att.map_id, a.name, a.map_origin, tag=tag)
    licence, prov = tag or _tag_for(si.source_type, maps.opts)
    return LogTask(si.path, si.source_type, maps.canonical, licence, prov, map_id, maps.ingest_cfg)


def plan_ingest(ctx: StageContext) -> Plan:
    """Raw -> canonical tasks: one per map, then one per log (a log task reads its map). ``ctx.ingest``:
    ``options`` (the build options), ``inputs`` (detected :class:`SourceInput`) and ``tags_from_logs`` (the
    generated sample world, whose networks differ in licence: each MCAP log and its attached map take the
    licence/provenance of the log's ``rotr.log`` metadata)."""
    assert ctx.ingest is not None, "the ingest stage runs with the build's inputs (rotr_data.build.ingest)"
    opts = ctx.ingest.options
    inputs: list[SourceInput] = list(ctx.ingest.inputs)
    canonical = opts.out_dir / "canonical"
    canonical.mkdir(parents=True, exist_ok=True)
    ingest_cfg = opts.recipe.ingest
    if opts.allow_partial:
        ingest_cfg = ingest_cfg.model_copy(update={"allow_partial": True})
    maps = _MapSources(opts, canonical, ingest_cfg)
    adapter = {st: load_adapter(st) for st in sorted({si.source_type for si in inputs}, key=SOURCE_TYPES.index)}
    override_id = _override_map(maps, opts.map_override, list(adapter.values()))
    # Maps attached to logs first, then standalone map inputs: a standalone copy of an attached map is
    # recognised by its content and not ingested twice.
    ordered = sorted(inputs, key=lambda si: adapter[si.source_type].maps_only)  # stable: keeps the input order
    log_tasks: list[LogTask] = []
    for si in ordered:
        if adapter[si.source_type].maps_only:
            maps.add(si.path, safe_id(si.path.stem), si.source_type)
        else:
            log_tasks.append(_log_task(si, adapter[si.source_type], maps, override_id,
                                       ctx.ingest.tags_from_logs))
    return _journaled_plan(canonical, maps, log_tasks)


def _journaled_plan(canonical: Path, maps: _MapSources, log_tasks: list[LogTask]) -> Plan:
    """Journaled (rotr_data.journal): a rerun after a kill, or with logs added, reuses every completed task
    whose inputs are unchanged."""
    dataset_dir = canonical.parent
    map_list = [maps.tasks[k] for k in sorted(maps.tasks)]
    map_keys = [task_key("ingest-map", t, dataset_dir=dataset_dir, inputs=[stat_digest(t.osm_path)])
                for t in map_list]

    def log_keys(done: list[list[Any]]) -> list[str]:
        # A log task reads its map (signal lanes, frame): the map's output digests are part of its key.
        map_digest = {r["map_id"]: cio.canonical_json(r["outputs"]).decode() for r in done[0]}
        return [task_key("ingest-log", t, dataset_dir=dataset_dir,
                         inputs=[stat_digest(t.path), map_digest.get(t.map_id or "", "")]) for t in log_tasks]

    return Plan([
        TaskBatch("ingest-maps", run_map_task, map_list, map_keys, "ingest maps",
                  valid=lambda r: outputs_unchanged(canonical, r)),
        TaskBatch("ingest-logs", run_log_task, log_tasks, log_keys, "ingest logs",
                  valid=lambda r: outputs_unchanged(canonical, r)),
    ], {"map_sources": maps.digests, "log_tasks": log_tasks, "map_count": len(map_list)})


def reduce_ingest(ctx: StageContext, plan: Plan, results: list[list[Any]]) -> StageOutcome:
    """Task results -> the ingest entry (maps, logs, map sources; reused counts for ``run.json``)."""
    map_results, log_results = results
    log_tasks = plan.state["log_tasks"]
    map_sources = plan.state["map_sources"]
    maps = {r["map_id"]: r for r in map_results}
    # A multi-scene source (lyft-l5) returns one summary per scene log.
    log_results, log_tasks = (
        [x for r in log_results for x in (r["logs"] if r.get("kind") == "logs" else [r])],
        [t for r, t in zip(log_results, log_tasks) for _ in (r["logs"] if r.get("kind") == "logs" else [r])],
    )
    for r in log_results:
        for m in r.pop("maps", []):
            maps.setdefault(m["map_id"], m)
    seen: dict[str, str] = {}
    for r, t in zip(log_results, log_tasks):
        if r["log_id"] in seen:
            raise InputError(f"{t.path}: log id {r['log_id']!r} already produced by {seen[r['log_id']]}")
        seen[r["log_id"]] = str(t.path)
    return StageOutcome({
        "maps": [maps[k] for k in sorted(maps)],
        "logs": sorted(log_results, key=lambda r: r["log_id"]),
        "map_sources": {k: map_sources[k] for k in sorted(map_sources)},
    })


def outputs_unchanged(canonical: Path, result: Any) -> bool:
    """A journaled ingest result still describes the files on disk (its folders' outputs, nested ones too)."""
    if not isinstance(result, dict):
        return False
    if "folder" in result and not files_unchanged(canonical / result["folder"], result.get("outputs") or []):
        return False
    return all(outputs_unchanged(canonical, sub) for sub in (result.get("maps") or []) + (result.get("logs") or []))

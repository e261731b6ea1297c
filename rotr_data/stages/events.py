"""The events stage: one task per canonical log mines its events (:mod:`rotr_data.mining`) into
``DIR/events/<log_id>.parquet``; reduce sums the funnels into ``events/funnel.json`` and the ``stages.events``
entry."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rotr_data.canonical.io import sha256_file, write_json, write_table
from rotr_data.canonical.store import list_logs, read_log, read_map
from rotr_data.errors import ConfigError, InputError
from rotr_data.journal import files_unchanged, log_input_files, log_inputs_digest, task_key
from rotr_data.mining.config import EventsConfig
from rotr_data.mining.mine import mine_events
from rotr_data.mining.schema import EVENTS
from rotr_data.stages.base import Plan, StageContext, StageOutcome, TaskBatch


@dataclass(frozen=True)
class EventsTask:
    """Mine the events of one canonical log into ``DIR/events/<log_id>.parquet``."""

    dataset_dir: str
    log_id: str
    config: EventsConfig


def run_events_task(task: EventsTask) -> dict[str, Any]:
    """Pure stage function: canonical log + its map -> per-log events file and funnel counts."""
    root = Path(task.dataset_dir)
    log = read_log(root / "canonical" / "logs" / task.log_id)
    map_dir = root / "canonical" / "maps" / log.meta.map_id
    out = root / "events" / f"{task.log_id}.parquet"
    result: dict[str, Any] = {"log_id": task.log_id, "map_id": log.meta.map_id, "error": None}
    if not log.meta.map_id:
        mined = mine_events(log, None, task.config)
        rows = write_table(EVENTS, mined.table, out)
        result.update(funnel=mined.funnel, rows=rows, path=f"events/{task.log_id}.parquet", sha256=sha256_file(out),
                      hours=(log.meta.t_end_ns - log.meta.t_start_ns) / 3.6e12)
        return result
    if not (map_dir / "map.json").exists():
        result.update(error=f"log {task.log_id}: its map {log.meta.map_id!r} was not ingested", funnel=None)
        return result
    try:
        mined = mine_events(log, read_map(map_dir), task.config)
    except ConfigError as exc:
        result.update(error=str(exc), funnel=None)
        return result
    rows = write_table(EVENTS, mined.table, out)
    result.update(funnel=mined.funnel, rows=rows, path=f"events/{task.log_id}.parquet", sha256=sha256_file(out),
                  hours=(log.meta.t_end_ns - log.meta.t_start_ns) / 3.6e12)
    return result


def plan_events(ctx: StageContext) -> Plan:
    """One task per ingested log (the manifest's ingest stage, not the folder listing: a rebuild into an
    existing DIR may leave canonical folders of logs that are no longer inputs)."""
    from rotr_data.manifest import read_manifest  # local: rotr_data.manifest imports this module

    d = ctx.dataset_dir
    cfg = ctx.recipe.events
    manifest = read_manifest(d)
    ingested = manifest.stages.ingest.logs if manifest.stages.ingest else None
    log_ids = ([lg.log_id for lg in ingested] if ingested is not None
               else [p.name for p in list_logs(d / "canonical")])
    if not log_ids:
        raise InputError(f"{d}: no canonical logs to mine events from")
    tasks = [EventsTask(str(d), lg, cfg) for lg in log_ids]
    # An events task reads its canonical log and map: their output digests (from the ingest entry) key it.
    keys = [task_key("events", t, dataset_dir=d, inputs=[log_inputs_digest(manifest, t.log_id)]) for t in tasks]
    batch = TaskBatch("events", run_events_task, tasks, keys, "mine events",
                      valid=lambda r: isinstance(r, dict) and (not r.get("path") or files_unchanged(d, [r])),
                      inputs=[log_input_files(manifest, t.log_id) for t in tasks])
    return Plan([batch], {"config": cfg})


def reduce_events(ctx: StageContext, plan: Plan, results: list[list[Any]]) -> StageOutcome:
    """Per-log results -> ``events/funnel.json`` and the ``stages.events`` entry."""
    d = ctx.dataset_dir
    res = results[0]
    errors = sorted({r["error"] for r in res if r["error"]})
    ok = [r for r in res if not r["error"]]
    total: dict[str, int] = {}
    for r in ok:
        for k, v in r["funnel"].items():
            total[k] = total.get(k, 0) + int(v)
    funnel = {"total": dict(sorted(total.items())), "per_log": {r["log_id"]: r["funnel"] for r in ok}}
    write_json(d / "events" / "funnel.json", funnel)
    entry = {"config": plan.state["config"].to_json(), "logs": ok, "errors": errors,
             "funnel": {"path": "events/funnel.json", "sha256": sha256_file(d / "events" / "funnel.json")}}
    if not ok:
        return StageOutcome(entry, errors=errors, fatal=f"{d}: no log yielded events: {'; '.join(errors)}")
    no_map = sorted(r["log_id"] for r in ok if r["funnel"].get("no_map"))
    warns = [f"log {lg}: no map, so its {funnel['per_log'][lg]['no_map']} candidate(s) that reached the "
             "intersection test were rejected as no_map (give one with --map)" for lg in no_map]
    fatal = None
    if not any(r["rows"] for r in ok):
        fatal = (f"{d}: no events found (funnel {funnel['total']})"
                 + (f"; {len(no_map)} log(s) have no map: pass --map MAP.osm" if no_map else ""))
    return StageOutcome(entry, warns, errors, fatal=fatal)

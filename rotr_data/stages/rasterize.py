"""The rasterize stage: events -> compressed shards per split (``DIR/shards/<split>/<split>-NNNNN.arrow``).

Two passes, both streaming (peak memory is one log's canonical tables plus one record batch of rows):

1. per log (a pure task on the executor): render every event of the log into one part file
   ``DIR/shards.tmp/parts/<log_id>/part-00000.arrow`` (rows in ``events.parquet`` order);
2. per split: copy the rows of the parts, logs in sorted order, into shards of about
   ``rasterize.shard_target_mb`` (rows are independent zstd frames, so this copies bytes only).

The shard bytes therefore depend only on the inputs and the config, not on the worker count. The new
shards replace ``DIR/shards`` at the end.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import zstandard

from rotr_data import safepath
from rotr_data.canonical.io import read_table
from rotr_data.columnar import log_slices, table_to_ipc
from rotr_data.errors import InputError
from rotr_data.executor import Executor
from rotr_data.journal import files_unchanged, log_input_files, log_inputs_digest, task_key
from rotr_data.manifest import read_manifest, update_manifest
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.schema import EVENTS
from rotr_data.progress import progress_bar
from rotr_data.raster.route import CHUNK_EVENTS, LogRoutePrior, map_dir_key, route_inputs
from rotr_data.raster.spec import (
    CLASS_CODES,
    CLASS_COLORS,
    DYN_LIGHT_MASK,
    DYN_LIGHT_SHIFT,
    DYN_OTHER_MASK,
    DYN_OTHER_SHIFT,
    DYN_TARGET_MASK,
    DYN_TARGET_SHIFT,
    LIGHT_CODES,
    LIGHT_COLORS,
    ROAD_COLORS,
    ROAD_PALETTE,
    TARGET_BOX_COLOR,
    RasterConfig,
    channel_table,
)
from rotr_data.shards import (
    SHARD_VERSION,
    STRING_COLUMNS,
    Shard,
    ShardRef,
    ShardWriter,
    encode_event,
    encode_route,
    tensor_columns,
)
from rotr_data.stages.base import Plan, StageContext, StageOutcome, TaskBatch
from rotr_data.stages.normalize import LogEventsTask, log_rasterizer, raster_config_of
from rotr_data.stages.runner import guard_stage, run_tasks

SPLITS = ("train", "val", "test")
PARTS_DIR = ".journal/rasterize-parts"
"""Where per-log part files wait for the shard merge (relative to the dataset folder)."""


def shard_meta(cfg: RasterConfig, ecfg: EventsConfig) -> dict[str, Any]:
    """The self-describing document stored in every shard (schema metadata ``rotr.shard``)."""
    t, f = len(ecfg.history_offsets_ns), len(ecfg.future_offsets_ns)
    return {
        "version": SHARD_VERSION,
        "columns": tensor_columns(t, f, cfg.size_px, cfg.size_px),
        "raster_config": cfg.to_json(),
        "history_offsets_ns": [int(x) for x in ecfg.history_offsets_ns],
        "future_offsets_ns": [int(x) for x in ecfg.future_offsets_ns],
        "palettes": palettes(),
        "channel_table": [c.__dict__ for c in channel_table()],
    }


def palettes() -> dict[str, Any]:
    """Colours and codes of the stored palette-index layers (RGB 0-255; divided by 255 at load)."""
    return {
        "road": {"codes": list(ROAD_PALETTE), "colors": {k: list(v) for k, v in ROAD_COLORS.items()}},
        "dynamic_bits": {
            "light": {"shift": DYN_LIGHT_SHIFT, "mask": DYN_LIGHT_MASK, "codes": list(LIGHT_CODES)},
            "other": {"shift": DYN_OTHER_SHIFT, "mask": DYN_OTHER_MASK, "codes": list(CLASS_CODES)},
            "target": {"shift": DYN_TARGET_SHIFT, "mask": DYN_TARGET_MASK},
            "compose_order": ["light", "other", "target"],
        },
        "light_colors": {k: list(v) for k, v in LIGHT_COLORS.items()},
        "class_colors": {k: list(v) for k, v in CLASS_COLORS.items()},
        "target_color": list(TARGET_BOX_COLOR),
    }


@dataclass(frozen=True)
class RasterizeTask(LogEventsTask):
    """One log's split events, rendered into one part file."""


def run_rasterize_task(task: RasterizeTask) -> dict[str, Any]:
    """Pure stage function: one log's events -> one part file; returns counts per split."""
    root = Path(task.dataset_dir)
    ras, ev, vmap, map_dir = log_rasterizer(task, "rasterize", lambda split: pc.not_equal(split, ""))
    meta = shard_meta(task.config, task.events_config)
    # Parts live beside the journal (rotr_data.journal) until the merge has written the shards, so that a
    # killed build keeps the logs it had rasterized.
    part_dir = root / PARTS_DIR / task.log_id
    safepath.remove_tree(part_dir, root)
    writer = ShardWriter(part_dir, "part", meta, 1 << 62, rel_prefix=f"{PARTS_DIR}/{task.log_id}/")
    cctx = zstandard.ZstdCompressor(level=task.config.zstd_level, write_content_size=True, write_checksum=False)
    strings = {n: ev.column(n).to_pylist() for n in STRING_COLUMNS if n != "licence"}
    strings["licence"] = ev.column("licence").to_pylist()
    t0 = ev.column("t0_ns").to_pylist()
    tl = ev.column("tl_state").to_pylist()
    route = LogRoutePrior(vmap, task.config.extent_m, map_dir_key(map_dir))
    f = len(task.events_config.future_offsets_ns)
    stats: dict[str, dict[str, Any]] = {}
    try:
        for c0 in range(0, len(ras), CHUNK_EVENTS):
            # A chunk of events encoded, then its route prior in one batched pass (the rows wait for it, holding
            # only what the route prior reads of each raster), then its rows in events.parquet order.
            idx = range(c0, min(c0 + CHUNK_EVENTS, len(ras)))
            rows, inputs = [], []
            for i in idx:
                r = ras.render(i)
                split = strings["split"][i]
                rows.append(encode_event(r, {**{n: strings[n][i] for n in STRING_COLUMNS}, "t0_ns": t0[i]}, cctx))
                inputs.append(route_inputs(r))
                s = stats.setdefault(split, {"rows": 0, "outside": [0] * f, "valid": [0] * f, "lights": [0] * 4,
                                             "bytes": 0})
                s["rows"] += 1
                for k in range(f):
                    s["valid"][k] += int(r.future_valid[k])
                    s["outside"][k] += int(r.future_valid[k] and r.future_cell[k] < 0)
                s["lights"] = [a + int(b) for a, b in zip(s["lights"], r.light_counts)]
            cols = route.columns(inputs, [tl[i] for i in idx])
            for j, (i, row) in enumerate(zip(idx, rows)):
                row.update(encode_route({k: v[j] for k, v in cols.items()}))
                writer.add(row)
                stats[strings["split"][i]]["bytes"] += sum(len(row[k]) for k in meta["columns"])
        parts = writer.close()
    except BaseException:
        writer.abort()
        raise
    return {"log_id": task.log_id, "parts": parts, "stats": stats}


def plan_rasterize(ctx: StageContext) -> Plan:
    """One task per log with split events, keyed by the log's split events and its canonical inputs."""

    dataset_dir = Path(ctx.dataset_dir)
    cfg = raster_config_of(ctx)
    manifest = read_manifest(dataset_dir)
    stages = manifest.stages
    if not stages.events or not stages.has("split"):
        raise InputError(f"{dataset_dir}: run the events and split stages before rasterize")
    ecfg = stages.events.config or EventsConfig()
    ev = read_table(EVENTS, dataset_dir / "events.parquet")
    slices = log_slices(ev, pc.not_equal(ev.column("split"), ""))
    if not slices:
        raise InputError(f"{dataset_dir}: events.parquet has no events with a split")
    tasks, keys = [], []
    for log_id in sorted(slices):
        part = slices[log_id]
        t = RasterizeTask(str(dataset_dir), log_id, cfg, ecfg)
        # A task reads its log's split events, its canonical log and its map: their digests key it.
        # tl_state: the route prior columns depend on it
        rows = part.select(["event_id", "split", "intersection_id", "tl_state"]).to_pydict()
        digest = hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()
        keys.append(task_key("rasterize", t, dataset_dir=dataset_dir,
                             inputs=[digest, log_inputs_digest(manifest, log_id)]))
        tasks.append(dataclasses.replace(t, events_ipc=table_to_ipc(part)))
    batch = TaskBatch("rasterize", run_rasterize_task, tasks, keys, "rasterize",
                      valid=lambda r: isinstance(r, dict) and files_unchanged(dataset_dir, r.get("parts") or []),
                      inputs=[log_input_files(manifest, t.log_id) for t in tasks])
    return Plan([batch], {"config": cfg, "events_config": ecfg, "normalize": stages.entry_json("normalize")})


def run_rasterize(dataset_dir: Path, cfg: RasterConfig, executor: Executor, *, quiet: bool = False,
                  counts: dict[str, int] | None = None) -> dict[str, Any]:
    """Rasterize every split event into shards with ``cfg``; record and return the ``stages.rasterize``
    manifest entry (the library form of the stage; ``build`` goes through the stage runner).
    ``counts["reused"]`` (when given) receives the number of logs whose journaled parts were reused."""
    guard_stage(Path(dataset_dir), "rasterize")
    ctx = StageContext(Path(dataset_dir), executor, None, quiet=quiet, raster_config=cfg)
    plan = plan_rasterize(ctx)
    results, batch_reused = run_tasks(ctx, plan)
    n_reused = sum(batch_reused)
    if counts is not None:
        counts["reused"] = n_reused
    entry = reduce_rasterize(ctx, plan, results).entry
    update_manifest(Path(dataset_dir), "rasterize", entry)
    return entry


def _merge_parts(dataset_dir: Path, results: list[Any], meta: dict[str, Any], target: int,
                 quiet: bool) -> dict[str, list[dict[str, Any]]]:
    """Copy the rows of every part file into ``DIR/shards/<split>/`` (about ``target`` bytes a shard), then drop
    the spent journal entries and parts; returns the shard records per split."""
    tmp = dataset_dir / "shards.tmp"
    safepath.remove_tree(tmp, dataset_dir)
    shards: dict[str, list[dict[str, Any]]] = {}
    bar = progress_bar(total=sum(p["rows"] for r in results for p in r["parts"]), desc="write shards",
                       disable=quiet)
    parts = [Shard(ShardRef(dataset_dir / p["path"], p["sha256"], p["rows"]), meta["columns"], verify=False)
             for r in results for p in r["parts"]]
    for split in SPLITS:
        writer = ShardWriter(tmp / split, split, meta, target, rel_prefix=f"shards/{split}/")
        # Columnar: each part's record batches filtered to the split and appended as Arrow slices (the same
        # shards and bytes as adding row by row; no column becomes Python objects).
        for part in parts:
            for b in range(len(part.batches)):
                bt = part.batch(b)
                sel = bt.filter(pc.equal(bt.column("split"), split))
                if sel.num_rows:
                    writer.add_batch(sel)
                    bar.update(sel.num_rows)
        lst = writer.close()
        if lst:
            shards[split] = lst
    bar.close()
    del parts
    # The shards are written: the journal entries, then the parts they name, are spent (in this order, so an
    # entry never outlives its part).
    safepath.remove_tree(dataset_dir / ".journal" / "rasterize", dataset_dir)
    safepath.remove_tree(dataset_dir / PARTS_DIR, dataset_dir)
    final = dataset_dir / "shards"
    safepath.remove_tree(final, dataset_dir)
    tmp.rename(final)
    return shards


def _split_summaries(results: list[Any], shards: dict[str, list[dict[str, Any]]],
                     f_s: list[float]) -> dict[str, Any]:
    """Per split with rows: rows, bytes per event, the share outside the grid per horizon and light counts."""
    per_split: dict[str, Any] = {}
    for split in SPLITS:
        agg = {"rows": 0, "outside": np.zeros(len(f_s), np.int64), "valid": np.zeros(len(f_s), np.int64),
               "lights": np.zeros(4, np.int64), "bytes": 0}
        for r in results:
            s = r["stats"].get(split)
            if s:
                agg["rows"] += s["rows"]
                agg["bytes"] += s["bytes"]
                agg["outside"] += np.asarray(s["outside"])
                agg["valid"] += np.asarray(s["valid"])
                agg["lights"] += np.asarray(s["lights"])
        if not agg["rows"]:
            continue
        per_split[split] = {
            "rows": int(agg["rows"]),
            "payload_bytes_per_event": round(agg["bytes"] / agg["rows"], 1),
            "disk_bytes_per_event": round(sum(x["bytes"] for x in shards[split]) / agg["rows"], 1),
            "outside_grid": {f"{h:g}": (round(float(o / v), 6) if v else None)
                             for h, o, v in zip(f_s, agg["outside"], agg["valid"])},
            "light_frame_signals": dict(zip(("go", "yield", "stop", "unknown"), (int(x) for x in agg["lights"]))),
        }
    return per_split


def _channel_entries(pal: dict[str, Any]) -> list[dict[str, Any]]:
    """The channel table of the manifest: which channels are scaled, and the colours of the others."""
    table = []
    for c in channel_table():
        d = dict(c.__dict__)
        if c.group in ("target", "other") and c.index < 14:
            d["scaled"] = True
        else:
            d["scaled"] = False
            d["colors"] = ({"road": pal["road"]["colors"]} if c.index >= 17 else
                           {"target": pal["target_color"], "classes": pal["class_colors"],
                            "lights": pal["light_colors"]})
        table.append(d)
    return table


def reduce_rasterize(ctx: StageContext, plan: Plan, task_results: list[list[Any]]) -> StageOutcome:
    """Parts -> shards of about ``shard_target_mb`` per split (rows copied, never re-encoded), then the
    ``stages.rasterize`` entry."""
    dataset_dir = Path(ctx.dataset_dir)
    cfg, ecfg = plan.state["config"], plan.state["events_config"]
    results = task_results[0]
    meta = shard_meta(cfg, ecfg)
    shards = _merge_parts(dataset_dir, results, meta, int(cfg.shard_target_mb * 1e6), ctx.quiet)
    f_s = [float(x) / NS for x in ecfg.future_offsets_ns]
    per_split = _split_summaries(results, shards, f_s)
    t = len(ecfg.history_offsets_ns)
    pal = palettes()
    entry = {
        "config": cfg.to_json(),
        "tensor": {
            "layout": "(T, C, H, W)", "history_frames": t, "channels": 20, "size_px": cfg.size_px,
            "dense_shape": [t, 20, cfg.size_px, cfg.size_px], "dense_dtype": "float32",
            "future_steps": len(f_s), "future_dt_s": (f_s[1] - f_s[0]) if len(f_s) > 1 else f_s[0],
            "history_offsets_s": [float(x) / NS for x in ecfg.history_offsets_ns], "future_offsets_s": f_s,
            "grid_shape": [cfg.grid_cells, cfg.grid_cells], "grid_cell_m": cfg.cell_m,
        },
        "shard_format": {"container": "Arrow IPC file (Feather v2), uncompressed IPC; layers: zstd frame per row",
                         "schema": "shard", "schema_version": SHARD_VERSION},
        "columns": meta["columns"],
        "palettes": pal,
        "channel_table": _channel_entries(pal),
        "shards": shards,
        "splits": per_split,
        "normalization": (plan.state["normalize"] or {}).get("scales"),
    }
    return StageOutcome(entry)


def outside_grid_share(dataset_dir: Path) -> dict[str, dict[str, float | None]]:
    """For the stats stage: share of valid future steps outside the output grid, per split and horizon (s)."""
    ras = read_manifest(dataset_dir).stages.rasterize
    return {s: v["outside_grid"] for s, v in (ras.splits if ras else {}).items()}

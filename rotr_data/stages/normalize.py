"""The normalize stage: scales of the 14 state channels from the *train* split only.

Each state channel is divided at load time by an estimate of the 99th percentile of its magnitude. The
samples are per (train event, history frame, entity): the target's own 7 values for channels 0-6, and the
values of every other entity whose centre lies inside the extent for channels 7-13 (per entity, not per
summed pixel: collisions are rare). Magnitudes are counted into a fixed log-spaced histogram per log
(:data:`BINS`, 1e-6 .. 1e6, 1 % relative width), merged by summation (so any worker count gives the same
bytes) and the scale is the upper edge of the bin holding the 99th percentile, i.e. accurate to 1 %.
A channel whose 99th percentile is 0 (e.g. covariances unknown everywhere) gets scale 1.

Shards hold physical values, so new logs change the scales without touching any shard.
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

from rotr_data.canonical.io import read_table
from rotr_data.canonical.store import read_log, read_map
from rotr_data.columnar import log_slices, table_from_ipc, table_to_ipc
from rotr_data.errors import InputError
from rotr_data.executor import Executor
from rotr_data.journal import log_input_files, log_inputs_digest, task_key
from rotr_data.manifest import read_manifest, update_manifest
from rotr_data.mining.config import EventsConfig
from rotr_data.mining.schema import EVENTS
from rotr_data.raster.spec import STATE_FEATURES, RasterConfig
from rotr_data.stages.base import Plan, StageContext, StageOutcome, TaskBatch
from rotr_data.stages.runner import guard_stage, run_tasks

QUANTILE = 0.99
BINS = np.geomspace(1e-6, 1e6, int(np.log(1e12) / np.log(1.01)) + 1)
"""Histogram edges of |value|; values below 1e-6 count as 0, above 1e6 in the last bin."""


@dataclass(frozen=True)
class LogEventsTask:
    """A normalize or rasterize task: one log's events (its journal key digests the fields, not the class)."""

    dataset_dir: str
    log_id: str
    config: RasterConfig
    events_config: EventsConfig
    events_ipc: bytes = b""
    """The log's events the stage reads (normalize: train; rasterize: every split) as Arrow IPC, from the
    plan's one read of ``events.parquet``; empty: the task reads the file itself. Not part of the journal key,
    which digests the same rows."""


@dataclass(frozen=True)
class NormalizeTask(LogEventsTask):
    """One log's train events, counted into the normalize histograms."""


def _hist(values: np.ndarray) -> np.ndarray:
    """(N, 7) -> int64 (7, len(BINS) + 1): bin 0 = below BINS[0]; bin k = [BINS[k-1], BINS[k]).

    Unknown (NaN) values are not samples: ``searchsorted`` would put them in the top bin, as if they were
    huge, and a few percent of unknown accelerations would make that channel's scale 1e6."""
    out = np.zeros((values.shape[1], len(BINS) + 1), dtype=np.int64)
    mag = np.abs(values)
    idx = np.searchsorted(BINS, mag, side="right")
    finite = np.isfinite(mag)
    for c in range(values.shape[1]):
        out[c] = np.bincount(idx[finite[:, c], c], minlength=len(BINS) + 1)
    return out


def log_rasterizer(task: LogEventsTask, stage: str, split_mask: Any) -> tuple[Any, Any, Any, Path]:
    """(rasterizer, events, map, map folder) of a normalize or rasterize task's log: its events from the task's
    Arrow IPC (the plan's one read of ``events.parquet``), else read and filtered here by ``split_mask``
    (a function of the ``split`` column)."""
    from rotr_data.raster.render import LogRasterizer  # local: it imports cv2, which is heavy

    root = Path(task.dataset_dir)
    if task.events_ipc:
        ev = EVENTS.conform(table_from_ipc(task.events_ipc), source=f"{stage} task {task.log_id}")
    else:
        ev = read_table(EVENTS, root / "events.parquet")
        ev = ev.filter(pc.and_(pc.equal(ev.column("log_id"), task.log_id), split_mask(ev.column("split"))))
    log = read_log(root / "canonical" / "logs" / task.log_id)
    map_dir = root / "canonical" / "maps" / log.meta.map_id
    vmap = read_map(map_dir)
    return LogRasterizer(log, vmap, ev, task.events_config, task.config), ev, vmap, map_dir


def run_normalize_task(task: NormalizeTask) -> dict[str, Any]:
    """Pure stage function: the train events of one log -> histograms (as lists of ints)."""
    ras, _, _, _ = log_rasterizer(task, "normalize", lambda split: pc.equal(split, "train"))
    tgt, oth = [], []
    for i in range(len(ras)):
        a, b = ras.entity_states(i)
        tgt.append(a)
        oth.append(b)
    t = np.concatenate(tgt) if tgt else np.zeros((0, 7))
    o = np.concatenate(oth) if oth else np.zeros((0, 7))
    hist = np.concatenate([_hist(t), _hist(o)])
    # Sparse encoding keeps the result small: (channel, bin, count) of non-empty bins.
    c, k = np.nonzero(hist)
    return {"log_id": task.log_id, "events": len(ras), "nonzero": [c.tolist(), k.tolist(), hist[c, k].tolist()]}


def scales_from_hist(hist: np.ndarray, q: float = QUANTILE) -> np.ndarray:
    """Upper bin edge of the q-quantile per channel; 1.0 where that quantile is 0 or there are no samples."""
    out = np.ones(hist.shape[0], dtype=np.float64)
    edges = np.r_[BINS, BINS[-1]]
    for c in range(hist.shape[0]):
        total = hist[c].sum()
        if total == 0:
            continue
        k = int(np.searchsorted(np.cumsum(hist[c]), q * total, side="left"))
        if k > 0:
            out[c] = float(edges[k])
    return out


def raster_config_of(ctx: StageContext) -> RasterConfig:
    """The raster config a normalize or rasterize run uses: an explicit one (library callers) or the recipe's."""
    if ctx.raster_config is not None:
        return ctx.raster_config
    if ctx.recipe is None:
        raise InputError(f"{ctx.dataset_dir}: no raster config and no recipe to take it from")
    return ctx.recipe.rasterize


def plan_normalize(ctx: StageContext) -> Plan:
    """One task per log with train events; each reads the log's train events, canonical log and map, whose
    digests key it in the journal."""


    dataset_dir = Path(ctx.dataset_dir)
    cfg = raster_config_of(ctx)
    manifest = read_manifest(dataset_dir)
    ev_stage = manifest.stages.events
    if not ev_stage or not manifest.stages.has("split"):
        raise InputError(f"{dataset_dir}: run the events and split stages before normalize")
    ecfg = ev_stage.config or EventsConfig()
    ev = read_table(EVENTS, dataset_dir / "events.parquet")
    slices = log_slices(ev, pc.equal(ev.column("split"), "train"))
    tasks, keys = [], []
    for log_id in sorted(slices):
        part = slices[log_id]
        t = NormalizeTask(str(dataset_dir), log_id, cfg, ecfg)
        ids = sorted(part.column("event_id").to_pylist())
        digest = hashlib.sha256(json.dumps(ids).encode()).hexdigest()
        keys.append(task_key("normalize", t, dataset_dir=dataset_dir,
                             inputs=[digest, log_inputs_digest(manifest, log_id)]))
        tasks.append(dataclasses.replace(t, events_ipc=table_to_ipc(part)))
    return Plan([TaskBatch("normalize", run_normalize_task, tasks, keys, "normalize",
                           inputs=[log_input_files(manifest, t.log_id) for t in tasks])], {"config": cfg})


def reduce_normalize(ctx: StageContext, plan: Plan, results: list[list[Any]]) -> StageOutcome:
    """Merged histograms -> the scales, as the ``stages.normalize`` entry."""
    res = results[0]
    hist = np.zeros((14, len(BINS) + 1), dtype=np.int64)
    for r in res:
        c, k, n = (np.asarray(x, dtype=np.int64) for x in r["nonzero"])
        np.add.at(hist, (c, k), n)
    scales = scales_from_hist(hist)
    names = [f"target_{n}" for n, _ in STATE_FEATURES] + [f"others_{n}" for n, _ in STATE_FEATURES]
    entry = {
        "config": plan.state["config"].to_json(),
        "method": "99th percentile of |value| over train (event, frame, entity) samples; log-histogram, 1% bins",
        "quantile": QUANTILE,
        "split": "train",
        "train_events": int(sum(r["events"] for r in res)),
        "samples": [int(x) for x in hist.sum(axis=1)],
        "scales": [float(x) for x in scales],
        "channels": names,
        "units": [u for _, u in STATE_FEATURES] * 2,
    }
    return StageOutcome(entry)


def run_normalize(dataset_dir: Path, cfg: RasterConfig, executor: Executor) -> dict[str, Any]:
    """Compute the train-split scales with ``cfg`` and record them under ``stages.normalize`` of
    ``manifest.json`` (the library form of the stage; ``build`` goes through the stage runner)."""
    guard_stage(Path(dataset_dir), "normalize")
    ctx = StageContext(Path(dataset_dir), executor, None, raster_config=cfg)
    plan = plan_normalize(ctx)
    results, _reused = run_tasks(ctx, plan)
    entry = reduce_normalize(ctx, plan, results).entry
    update_manifest(Path(dataset_dir), "normalize", entry)
    return entry

"""The split stage's plan and reduce: cap, intersection-disjoint split (:mod:`rotr_data.splitting.run`), then
the leakage check (:mod:`rotr_data.splitting.leakage`)."""

from __future__ import annotations

from typing import Any

from rotr_data.errors import InputError
from rotr_data.journal import log_input_files, map_input_files, verify_inputs_cached
from rotr_data.manifest import read_manifest
from rotr_data.splitting.leakage import check_dataset
from rotr_data.splitting.run import run_split
from rotr_data.stages.base import Plan, StageContext, StageOutcome


def plan_split(ctx: StageContext) -> Plan:
    """No partition tasks: the split is one decision over every intersection, made on the driver."""
    return Plan([], {})


def reduce_split(ctx: StageContext, plan: Plan, results: list[list[Any]]) -> StageOutcome:
    """Cap, split, then the leakage check (which reads the events entry already in the manifest)."""
    d = ctx.dataset_dir
    manifest = read_manifest(d)
    ev = manifest.stages.events
    if not ev:
        raise InputError(f"{d}: run the events stage before the split stage")
    assert ctx.recipe is not None, "the split stage runs with the dataset's recipe"
    cfg = ctx.recipe.split_config(ctx.split_overrides)
    # The split reads the events tables and their maps (places, control types): bytes that changed since the
    # stage that wrote them are an error naming the file, not a split made from a damaged table.
    # The canonical tables the events came from are checked too: events mined from a table that has since
    # been damaged or replaced are stale, and a split of them would hide it.
    log_ids = sorted({r.log_id for r in ev.logs if r.log_id})
    verify_inputs_cached(d, "split", [
        ([(r.path, r.sha256) for r in ev.logs if r.path and r.sha256], "events"),
        (map_input_files(manifest, [r.map_id for r in ev.logs if r.map_id]), "ingest"),
        ([f for lid in log_ids for f in log_input_files(manifest, lid)], "ingest"),
    ])
    res = run_split(str(d), cfg, [r.path for r in ev.logs])
    entry = {k: v for k, v in res.items() if k != "warnings"}
    ecfg = ctx.recipe.events
    rep = check_dataset(d, strict_logs=ctx.strict, window_s=ecfg.history_s + ecfg.future_s)
    if rep.errors:
        raise InputError(f"{d}: leakage check failed: {'; '.join(rep.errors)}")
    return StageOutcome(entry, res["warnings"] + rep.warnings, [])

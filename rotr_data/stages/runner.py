"""Runs a registered stage: plan -> journaled tasks on the executor -> reduce -> its manifest entry.

Staleness follows from declarations (:mod:`rotr_data.stages.registry`): a stage's *fingerprint* is a sha256
of rotr's version, the recipe sections it declares as config (and the command-line split overrides), and the
manifest entries of every stage upstream of it. After a stage has run, the runner journals its fingerprint,
its entry, its warnings and a (path, size, mtime) digest of the paths it declares as writes in
``.journal/stages/<name>.json``. With ``reuse`` (what ``build`` does), a stage whose fingerprint is unchanged
and whose written paths are untouched is not run again: its journaled entry is recorded as is, so a build
killed after any stage finishes with the same bytes (split report included), and a rerun of a complete build
only re-checks. A changed upstream entry (a log added, a config changed) changes the fingerprint of every stage
below it; their partition tasks are still reused one by one where their own keys are unchanged.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from rotr_data import __version__, safepath
from rotr_data.canonical import io as cio
from rotr_data.errors import InputError
from rotr_data.journal import JOURNAL_DIR, journaled_map, plain_json, stat_digest
from rotr_data.manifest import Manifest, read_manifest, update_manifest, upstream
from rotr_data.stages.base import Plan, StageContext, StageOutcome
from rotr_data.stages.current import stage_running
from rotr_data.stages.registry import STAGES, resolve

STAGE_JOURNAL = "stages"
def fingerprint(ctx: StageContext, stage: str, manifest: Manifest) -> str:
    """What decides a stage's outputs: rotr's version, its declared config, its upstream manifest entries."""
    spec = STAGES[stage]
    recipe = ctx.recipe.to_json() if ctx.recipe is not None else {}
    config = {sec: plain_json(recipe.get(sec), "") for sec in spec.config}
    if stage == "split":
        config["overrides"] = dict(sorted((ctx.split_overrides or {}).items()))
    blob = {"version": __version__, "stage": stage, "config": config,
            "upstream": {s: manifest.stages.entry_json(s) for s in upstream(stage)}}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()


def _writes_digest(dataset_dir: Path, stage: str) -> dict[str, str]:
    return {w: stat_digest(dataset_dir / w) for w in STAGES[stage].writes}


def _record_path(dataset_dir: Path, stage: str) -> Path:
    return dataset_dir / JOURNAL_DIR / STAGE_JOURNAL / f"{stage}.json"


def run_tasks(ctx: StageContext, plan: Plan) -> tuple[list[list[Any]], list[int]]:
    """Map every batch of the plan over the executor, in order, through the journal; returns the results and
    the number of tasks reused, per batch."""
    results, reused = [], []
    for batch in plan.batches:
        keys = batch.keys(results) if callable(batch.keys) else batch.keys
        res, n = journaled_map(ctx.executor, batch.fn, batch.tasks, keys, dataset_dir=ctx.dataset_dir,
                               stage=batch.journal, desc=batch.desc,
                               valid=batch.valid or (lambda r: True), inputs=batch.inputs)
        results.append(res)
        reused.append(n)
    return results, reused


def guard_stage(dataset_dir: Path, stage: str) -> None:
    """Refuse (:class:`rotr_data.safepath.LinkError`, before anything is written) a link anywhere in what
    ``stage`` writes, in the journal, or at the stage's temporary folders (``shards.tmp``): a stage writes and
    deletes there, and never through a link out of the dataset folder. The dataset folder itself may be a link."""
    spec = STAGES[stage]
    safepath.check_paths(dataset_dir, [f"{w}.tmp" for w in spec.writes])
    safepath.check_tree(dataset_dir, (JOURNAL_DIR, *spec.writes))


def execute(ctx: StageContext, stage: str) -> StageOutcome:
    """Plan, tasks and reduce of ``stage`` (no manifest record; ingest's caller composes the manifest)."""
    guard_stage(ctx.dataset_dir, stage)
    return _execute(ctx, stage)


def _execute(ctx: StageContext, stage: str) -> StageOutcome:
    spec = STAGES[stage]
    with stage_running(stage):
        plan: Plan = resolve(spec.plan)(ctx)
        results, reused = run_tasks(ctx, plan)
        outcome: StageOutcome = resolve(spec.reduce)(ctx, plan, results)
    outcome.reused, outcome.batch_reused = sum(reused), reused
    return outcome


def run_registered(ctx: StageContext, stage: str, *, reuse: bool) -> StageOutcome:
    """Run ``stage`` on ``ctx.dataset_dir`` (after ingest) and record its entry in ``manifest.json``."""
    if stage not in STAGES or stage == "ingest":
        raise InputError(f"unknown stage {stage!r}; stages after ingest: {[s for s in STAGES if s != 'ingest']}")
    d = ctx.dataset_dir
    guard_stage(d, stage)
    fp = fingerprint(ctx, stage, read_manifest(d))
    rec_path = _record_path(d, stage)
    if reuse and rec_path.exists():
        try:
            rec = cio.read_json(rec_path)
        except Exception:  # a damaged record is only a cache miss
            rec = None
        if (isinstance(rec, dict) and rec.get("fingerprint") == fp and isinstance(rec.get("entry"), dict)
                and rec.get("writes") == _writes_digest(d, stage)):
            update_manifest(d, stage, rec["entry"])
            return StageOutcome(rec["entry"], list(rec.get("warnings", [])), list(rec.get("errors", [])),
                                reused="stage")
    safepath.remove_file(rec_path, d)
    outcome = _execute(ctx, stage)
    recorded = update_manifest(d, stage, outcome.entry)
    if outcome.fatal:
        raise InputError(outcome.fatal)
    # Round-tripped as the manifest holds it, so a reused entry is byte-identical to a fresh one.
    entry = recorded.stages.entry_json(stage)
    cio.write_json(rec_path, {"fingerprint": fp, "entry": entry, "warnings": outcome.warnings,
                              "errors": outcome.errors, "writes": _writes_digest(d, stage)})
    return outcome

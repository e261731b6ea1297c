"""``DIR/manifest.json``: the stages of a build, what each reads, and the record of what each wrote.

Each stage declares in the registry (:mod:`rotr_data.stage_specs`) the stages whose outputs it reads
(``STAGE_INPUTS``); re-running a stage makes its own entry and every entry downstream of it stale
(:func:`stale_after`), so staleness follows from the declared inputs instead of a hand-written table. The
stage runner records each stage's entry with :func:`update_manifest`; this module imports only the registry's
declarations, no stage and no build code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rotr_data.canonical import io as cio
from rotr_data.errors import InputError
from rotr_data.stage_specs import STAGES

MANIFEST_VERSION = 1

ALL_STAGES: tuple[str, ...] = tuple(STAGES)
"""The stages in run order (the registry's)."""

STAGE_INPUTS: dict[str, tuple[str, ...]] = {name: spec.reads for name, spec in STAGES.items()}
"""Per stage, the stages whose outputs it reads (declared in :mod:`rotr_data.stages.registry`)."""


def stale_after(stage: str) -> tuple[str, ...]:
    """``stage`` and every stage that reads its outputs, directly or through others (in run order)."""
    if stage not in STAGE_INPUTS:
        raise InputError(f"unknown stage {stage!r}; stages: {list(ALL_STAGES)}")
    out = {stage}
    changed = True
    while changed:
        changed = False
        for s, ins in STAGE_INPUTS.items():
            if s not in out and out.intersection(ins):
                out.add(s)
                changed = True
    return tuple(s for s in ALL_STAGES if s in out)


STALE: dict[str, tuple[str, ...]] = {s: stale_after(s) for s in ALL_STAGES}
"""Manifest entries that become stale when a stage is re-run (derived from ``STAGE_INPUTS``)."""


def upstream(stage: str) -> tuple[str, ...]:
    """Every stage ``stage`` reads, directly or through others (in run order)."""
    out: set[str] = set()
    todo = list(STAGE_INPUTS[stage])
    while todo:
        s = todo.pop()
        if s not in out:
            out.add(s)
            todo += STAGE_INPUTS[s]
    return tuple(s for s in ALL_STAGES if s in out)


def update_manifest(dataset_dir: Path, stage: str, entry: dict[str, Any]) -> None:
    """Record ``stage``'s outputs; the entries that depend on it are dropped, being stale now."""
    path = Path(dataset_dir) / "manifest.json"
    if not path.exists():
        raise InputError(f"{dataset_dir}: no manifest.json; run `rotr-data build` or `rotr-data ingest` first")
    manifest = cio.read_json(path)
    stages = manifest.setdefault("stages", {})
    for later in stale_after(stage):
        stages.pop(later, None)
    stages[stage] = entry
    cio.write_json(path, manifest)

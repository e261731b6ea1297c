"""``DIR/manifest.json``: the stages of a build, what each reads, and the record of what each wrote.

Each stage declares the stages whose outputs it reads (``STAGE_INPUTS``); re-running a stage makes its own
entry and every entry downstream of it stale (:func:`stale_after`), so staleness follows from the declared
inputs instead of a hand-written table. Stages record their outputs with :func:`update_manifest`; this
module imports no stage and no build code, so stages never import the build module back.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rotr_data.canonical import io as cio
from rotr_data.errors import InputError

MANIFEST_VERSION = 1

ALL_STAGES = ("ingest", "events", "split", "normalize", "rasterize", "stats")
"""The stages in run order."""

STAGE_INPUTS: dict[str, tuple[str, ...]] = {
    "ingest": (),
    "events": ("ingest",),
    "split": ("events",),
    "normalize": ("split",),
    # Shards hold physical values and the loaders apply the scales: rasterize does not read normalize.
    "rasterize": ("split",),
    "stats": ("split", "normalize", "rasterize"),
}
"""Per stage, the stages whose outputs it reads."""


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

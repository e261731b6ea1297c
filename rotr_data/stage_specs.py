"""The declarations of a build's stages: every stage, in run order, with what it reads, writes and is
configured by, and the ``module:function`` names of its plan and reduce.

Pure data, below the stages: :mod:`rotr_data.manifest` reads it (staleness follows from ``reads``) without
importing any stage, and :mod:`rotr_data.stages.registry` resolves the functions it names when a stage runs.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StageSpec:
    """One registered stage."""

    name: str
    reads: tuple[str, ...]
    """The stages whose outputs (manifest entries and files) it reads."""
    writes: tuple[str, ...]
    """Paths under DIR it writes (besides its manifest entry)."""
    config: tuple[str, ...]
    """Recipe sections that configure it (their values are part of its fingerprint)."""
    plan: str
    """``module:function`` of ``plan(ctx) -> Plan``."""
    reduce: str
    """``module:function`` of ``reduce(ctx, plan, results) -> StageOutcome``; ``results[i]`` holds batch i's."""
    doc: str


_S = "rotr_data.stages"

STAGES: dict[str, StageSpec] = {s.name: s for s in (
    StageSpec("ingest", (), ("canonical",), ("ingest",), f"{_S}.ingest:plan_ingest", f"{_S}.ingest:reduce_ingest",
              "raw inputs -> validated canonical maps and logs (one task per map, then per log)"),
    StageSpec("events", ("ingest",), ("events",), ("events",), f"{_S}.events:plan_events",
              f"{_S}.events:reduce_events", "canonical logs -> candidate events near intersections (one task per log)"),
    StageSpec("split", ("events",), ("events.parquet", "splits"), ("split", "events"), f"{_S}.split:plan_split",
              f"{_S}.split:reduce_split", "cap per intersection, disjoint split, leakage check (driver)"),
    StageSpec("normalize", ("split",), (), ("rasterize",), f"{_S}.normalize:plan_normalize",
              f"{_S}.normalize:reduce_normalize", "99th-percentile state scales over train (one task per train log)"),
    # Shards hold physical values and the loaders apply the scales: rasterize does not read normalize.
    StageSpec("rasterize", ("split",), ("shards",), ("rasterize",), f"{_S}.rasterize:plan_rasterize",
              f"{_S}.rasterize:reduce_rasterize", "events -> 20-channel raster parts per log, merged into shards"),
    StageSpec("stats", ("split", "normalize", "rasterize"), ("stats", "README.md"), (), f"{_S}.stats:plan_stats",
              f"{_S}.stats:reduce_stats", "statistics report, plots and the dataset card (driver)"),
)}
"""Every stage, in run order."""

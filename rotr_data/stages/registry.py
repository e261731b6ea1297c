"""The stage registry: every stage of a build, in run order, with what it reads, writes and is configured by.

The plan and reduce functions are named as ``module:function`` and imported when the stage runs
(:func:`resolve`), as entry points are: the registry stays a declaration that :mod:`rotr_data.manifest` can
read (staleness follows from ``reads``) without importing every stage, and no stage imports the registry.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from rotr_data.stages.base import StageSpec

_S = "rotr_data.stages"

STAGES: dict[str, StageSpec] = {s.name: s for s in (
    StageSpec("ingest", (), ("canonical",), ("ingest",), f"{_S}.ingest:plan_ingest", f"{_S}.ingest:reduce_ingest",
              "raw inputs -> validated canonical maps and logs (one task per map, then per log)"),
    StageSpec("events", ("ingest",), ("events",), ("events",), f"{_S}.events:plan_events",
              f"{_S}.events:reduce_events", "canonical logs -> candidate events near intersections (one task per log)"),
    StageSpec("split", ("events",), ("events.parquet", "splits"), ("split", "events"), f"{_S}.split_stage:plan_split",
              f"{_S}.split_stage:reduce_split", "cap per intersection, disjoint split, leakage check (driver)"),
    StageSpec("normalize", ("split",), (), ("rasterize",), f"{_S}.normalize:plan_normalize",
              f"{_S}.normalize:reduce_normalize", "99th-percentile state scales over train (one task per train log)"),
    # Shards hold physical values and the loaders apply the scales: rasterize does not read normalize.
    StageSpec("rasterize", ("split",), ("shards",), ("rasterize",), f"{_S}.rasterize:plan_rasterize",
              f"{_S}.rasterize:reduce_rasterize", "events -> 20-channel raster parts per log, merged into shards"),
    StageSpec("stats", ("split", "normalize", "rasterize"), ("stats", "README.md"), (), f"{_S}.stats:plan_stats",
              f"{_S}.stats:reduce_stats", "statistics report, plots and the dataset card (driver)"),
)}
"""Every stage, in run order."""


def resolve(ref: str) -> Callable[..., Any]:
    """The function named by ``module:function``."""
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)  # type: ignore[no-any-return]

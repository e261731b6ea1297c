"""The Stage protocol: what every stage declares and the shapes its plan / tasks / reduce exchange.

A stage runs in three steps (driven by :mod:`rotr_data.stages.runner`):

1. **plan** (driver): reads the manifest and the stage's config and returns a :class:`Plan`: batches of pure
   tasks (one partition each: a map, a log), each task with its journal key, run in order;
2. **tasks** (executor: process pool or Ray): each batch's function is mapped over its tasks; completed tasks
   are journaled, so a killed build reuses them (:func:`rotr_data.journal.journaled_map`);
3. **reduce** (driver): combines the task results, writes the stage's own files (shards, reports) and returns
   a :class:`StageOutcome` whose ``entry`` the runner records under ``stages.<name>`` of ``manifest.json``.

Plan and reduce never record to the manifest and never call the build module or the runner; the declarations
(:mod:`rotr_data.stage_specs`, resolved by :mod:`rotr_data.stages.registry`) give each stage's reads, writes
and config sections.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from rotr_data.config import Recipe
from rotr_data.executor import Executor
from rotr_data.raster.spec import RasterConfig


class IngestOptions(Protocol):
    """What the ingest stage reads of the build's options (a :class:`rotr_data.build.BuildOptions`)."""

    @property
    def out_dir(self) -> Path: ...
    @property
    def recipe(self) -> Recipe: ...
    @property
    def map_override(self) -> Path | None: ...
    @property
    def licence(self) -> str | None: ...
    @property
    def allow_partial(self) -> bool: ...


class RawInput(Protocol):
    """One detected raw input (a :class:`rotr_data.stages.ingest.SourceInput`)."""

    @property
    def path(self) -> Path: ...
    @property
    def source_type(self) -> str: ...


@dataclass
class IngestInputs:
    """The ingest stage's driver inputs."""

    options: IngestOptions
    inputs: Sequence[RawInput]
    """The detected inputs, in the order they are ingested."""
    tags_from_logs: bool = False
    """The generated sample world, whose networks differ in licence: each MCAP log and its attached map take
    the licence/provenance of the log's ``rotr.log`` metadata."""


@dataclass
class StageContext:
    """What a stage's plan and reduce see."""

    dataset_dir: Path
    executor: Executor
    recipe: Recipe | None
    """The dataset's recipe; None for library runs of normalize / rasterize given a ``raster_config``."""
    quiet: bool = True
    split_overrides: dict[str, Any] = field(default_factory=dict)
    strict: bool = False
    raster_config: RasterConfig | None = None
    """normalize / rasterize: an explicit raster config (library callers); None: the recipe's ``rasterize``."""
    ingest: IngestInputs | None = None
    """ingest: the build options and detected inputs (set by :func:`rotr_data.build.ingest`)."""


@dataclass
class TaskBatch:
    """Pure tasks mapped over the executor, journaled under ``.journal/<journal>/<key>.json``."""

    journal: str
    fn: Callable[[Any], Any]
    """A module-level function (picklable for process pools and Ray) of one task."""
    tasks: Sequence[Any]
    keys: Sequence[str] | Callable[[list[list[Any]]], Sequence[str]]
    """One journal key per task; or a function of the earlier batches' results (a log task's key holds the
    output digests of the map it reads, known once the map batch has run)."""
    desc: str
    valid: Callable[[Any], bool] | None = None
    """Whether a journaled result still describes the files on disk (else the task runs again)."""
    inputs: Sequence[Sequence[tuple[str, str]]] | None = None
    """Per task, the canonical files it reads as (path relative to DIR, sha256 recorded by ingest)
    (:func:`rotr_data.journal.log_input_files`): checked before the task runs and before its journaled result
    is reused, so a table damaged after ingest is an error, not a silently reused result."""


@dataclass
class Plan:
    batches: list[TaskBatch] = field(default_factory=list)
    state: dict[str, Any] = field(default_factory=dict)
    """Whatever the plan computed that reduce needs (configs, tables read once)."""


@dataclass
class StageOutcome:
    entry: dict[str, Any]
    """The ``stages.<name>`` manifest entry (deterministic: same inputs, same bytes)."""
    warnings: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    fatal: str | None = None
    """Recorded first, then raised as an :class:`~rotr_data.errors.InputError` (e.g. no events found)."""
    reused: Any = 0
    """What the journal reused, for ``run.json``: tasks reused, or ``"stage"`` when the whole stage was; filled
    by the runner."""
    batch_reused: list[int] = field(default_factory=list)
    """Tasks reused per batch of the plan; filled by the runner."""

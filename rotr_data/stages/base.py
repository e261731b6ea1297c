"""The Stage protocol: what every stage declares and the shapes its plan / tasks / reduce exchange.

A stage runs in three steps (driven by :mod:`rotr_data.stages.runner`):

1. **plan** (driver): reads the manifest and the stage's config and returns a :class:`Plan`: batches of pure
   tasks (one partition each: a map, a log), each task with its journal key, run in order;
2. **tasks** (executor: process pool or Ray): each batch's function is mapped over its tasks; completed tasks
   are journaled, so a killed build reuses them (:func:`rotr_data.journal.journaled_map`);
3. **reduce** (driver): combines the task results, writes the stage's own files (shards, reports) and returns
   a :class:`StageOutcome` whose ``entry`` the runner records under ``stages.<name>`` of ``manifest.json``.

Plan and reduce never record to the manifest and never import the build module or the runner; the registry
(:mod:`rotr_data.stages.registry`) declares each stage's reads, writes and config sections.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class StageContext:
    """What a stage's plan and reduce see."""

    dataset_dir: Path
    executor: Any
    """A :class:`rotr_data.executor.Executor` (``map``, ``workers``)."""
    recipe: Any
    """The dataset's :class:`rotr_data.config.Recipe`."""
    quiet: bool = True
    split_overrides: dict[str, Any] = field(default_factory=dict)
    strict: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    """Stage-specific driver inputs (ingest: the build options and detected inputs)."""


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

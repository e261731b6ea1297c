"""``DIR/manifest.json``: the stages of a build, what each reads, and the record of what each wrote.

Each stage declares in the registry (:mod:`rotr_data.stage_specs`) the stages whose outputs it reads
(``STAGE_INPUTS``); re-running a stage makes its own entry and every entry downstream of it stale
(:func:`stale_after`), so staleness follows from the declared inputs instead of a hand-written table. The
stage runner records each stage's entry with :func:`update_manifest`; this module imports only the registry's
declarations and the stage config models, no stage runner and no build code.

The file is read and written only here: :func:`read_manifest` validates it into a typed :class:`Manifest`
(a bad manifest is one :class:`InputError` naming the file and the field), :func:`write_manifest` and
:func:`update_manifest` write it. The models tolerate what older or partial manifests lack (every field is
optional) and keep keys they do not know, and a model is written back with exactly the keys it was read or
built with (``exclude_unset``), so the bytes of a manifest are those of the dict it came from. Payloads that
a reader checks itself with messages of its own (the rasterize tensor, columns and shards, the scales) are
kept as read.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, WrapValidator

from rotr_data.canonical import io as cio
from rotr_data.configmodel import config_error
from rotr_data.errors import ConfigError, InputError
from rotr_data.mining.config import EventsConfig
from rotr_data.raster.spec import RasterConfig
from rotr_data.splitting.config import SplitConfig
from rotr_data.stage_specs import STAGES
from rotr_data.storage import MANIFEST_FILE, is_remote, join, read_bytes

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


Number = int | float
"""A JSON number kept as written (an int is not turned into a float)."""


class ManifestModel(BaseModel):
    """Base of the manifest's records: no coercion (a value is what the JSON holds), unknown keys kept (a
    newer or older build may record more), values immutable."""

    model_config = ConfigDict(strict=True, extra="allow", frozen=True)

    def to_json(self) -> dict[str, Any]:
        """The JSON form: the keys this record was read or built with, in that order."""
        return self.model_dump(mode="json", exclude_unset=True)


def _in_place(value: Any, handler: Any) -> Any:
    """A stage config's own error (a :class:`ConfigError` naming its field) as a validation error of the
    manifest field that holds it, so that the message names the whole path (``stages.events.config``)."""
    try:
        return handler(value)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None


InPlace = WrapValidator(_in_place)


class FileRecord(ManifestModel):
    """A file a stage wrote: its path relative to DIR and sha256 (and rows, for tables)."""

    path: str | None = None
    sha256: str | None = None
    rows: int | None = None


class IngestRecord(ManifestModel):
    """One ingested map or log (``kind``) and the canonical files ingest wrote for it."""

    kind: str | None = None
    map_id: str | None = None
    log_id: str | None = None
    folder: str | None = None
    licence: str | None = None
    provenance: str | None = None
    outputs: list[FileRecord] | None = None
    row_counts: dict[str, int] = Field(default_factory=dict)
    reject_counts: dict[str, int] = Field(default_factory=dict)
    partial: Any = None
    partial_error: Any = None
    intersections: int = 0
    warnings: list[str] = Field(default_factory=list)
    maps: list[IngestRecord] | None = None
    """Maps ingested with this log (AV2: one map per log)."""


class IngestEntry(ManifestModel):
    """``stages.ingest``: every map and log ingested."""

    maps: list[IngestRecord] = Field(default_factory=list)
    logs: list[IngestRecord] = Field(default_factory=list)

    def all_maps(self) -> dict[str, IngestRecord]:
        """Every ingested map by id, those ingested with a log (as for AV2) included."""
        maps = {x.map_id or "": x for x in self.maps}
        for lg in self.logs:
            for m in lg.maps or []:
                maps.setdefault(m.map_id or "", m)
        return maps


class EventsLogRecord(ManifestModel):
    """One log's events table (``events/<log_id>.parquet``)."""

    log_id: str | None = None
    map_id: str | None = None
    path: str | None = None
    sha256: str | None = None
    rows: int | None = None
    hours: Number | None = None
    funnel: dict[str, Any] | None = None
    error: Any = None


class EventsEntry(ManifestModel):
    """``stages.events``: the events config used and every log's events table."""

    config: Annotated[EventsConfig | None, InPlace] = None
    errors: list[Any] = Field(default_factory=list)
    funnel: FileRecord | None = None
    logs: list[EventsLogRecord] = Field(default_factory=list)


class SplitReport(ManifestModel):
    """The split report (also ``splits/report.json``)."""

    config: Annotated[SplitConfig | None, InPlace] = None
    events: dict[str, int] = Field(default_factory=dict)
    intersections: dict[str, int] = Field(default_factory=dict)
    capped: int = 0
    test_fraction_achieved: Number = 0
    test_fraction_target: Number | None = None
    group_by: str | None = None


class SplitEntry(ManifestModel):
    """``stages.split``: the split events table, the intersection registry and the report."""

    events: FileRecord | None = None
    registry: FileRecord | None = None
    report: SplitReport | None = None


class NormalizeEntry(ManifestModel):
    """``stages.normalize``: the train-split scales and the raster config they were computed in."""

    config: Annotated[RasterConfig | None, InPlace] = None
    scales: Any = None
    """14 divisors (checked by :func:`rotr_data.shards.read_dataset_info`)."""
    channels: list[str] | None = None
    units: list[str] | None = None


class RasterizeEntry(ManifestModel):
    """``stages.rasterize``: the raster config, the tensor layout, the shards and per-split figures. The
    layout, columns and shards are checked by their reader (:func:`rotr_data.shards.read_dataset_info`)."""

    config: Annotated[RasterConfig | None, InPlace] = None
    tensor: Any = None
    columns: Any = None
    channel_table: Any = None
    shards: Any = None
    splits: dict[str, dict[str, Any]] = Field(default_factory=dict)
    normalization: Any = None


class StatsEntry(ManifestModel):
    """``stages.stats``: the statistics files."""

    outputs: list[FileRecord] = Field(default_factory=list)


class Stages(ManifestModel):
    """``stages``: one entry per stage that has run (a stage re-run drops the entries downstream of it)."""

    ingest: IngestEntry | None = None
    events: EventsEntry | None = None
    split: SplitEntry | None = None
    normalize: NormalizeEntry | None = None
    rasterize: RasterizeEntry | None = None
    stats: StatsEntry | None = None

    def entry_json(self, stage: str) -> dict[str, Any] | None:
        """A stage's entry as the manifest holds it (None when the stage has not run)."""
        entry = getattr(self, stage, None) if stage in type(self).model_fields else (self.model_extra or {}).get(stage)
        return entry.to_json() if isinstance(entry, ManifestModel) else entry

    def has(self, stage: str) -> bool:
        """Whether ``stage`` has an entry (even an empty one)."""
        return stage in self.model_fields_set or stage in (self.model_extra or {})


class RecipeRecord(ManifestModel):
    """``recipe``: the recipe as built (:meth:`rotr_data.config.Recipe.to_json`: stage sections as written)."""

    name: str | None = None
    licence: str | None = None
    provenance: str | None = None
    source_type: str | None = None
    sample_world: dict[str, Any] | None = None
    ingest: dict[str, Any] | None = None
    events: dict[str, Any] | None = None
    split: dict[str, Any] | None = None
    rasterize: dict[str, Any] | None = None

    def recipe(self, *, where: str) -> Any:
        """The :class:`rotr_data.config.Recipe` it records (the ingest topics and unset ingest options are
        left to their defaults: no stage after ingest reads them)."""
        from rotr_data.config import recipe_from_dict  # local: rotr_data.config builds on this module's models

        rec = self.to_json()
        ingest = dict(rec.pop("ingest", None) or {})
        ingest.pop("topics", None)
        return recipe_from_dict({**rec, "ingest": {k: v for k, v in ingest.items() if v is not None}}, where=where)


class InputRecord(ManifestModel):
    """One input file or folder and its sha256."""

    path: str | None = None
    source_type: str | None = None
    sha256: str | None = None


class Manifest(ManifestModel):
    """``DIR/manifest.json`` (``schemas/manifest.v1.json``)."""

    manifest_version: int | None = None
    rotr_version: str | None = None
    recipe: RecipeRecord = Field(default_factory=RecipeRecord)
    options: dict[str, Any] = Field(default_factory=dict)
    schema_versions: dict[str, int] = Field(default_factory=dict)
    inputs: list[InputRecord] = Field(default_factory=list)
    stages: Stages = Field(default_factory=Stages)
    provenance: list[dict[str, Any]] = Field(default_factory=list)


def manifest_path(dataset_dir: Path | str) -> Path:
    """``DIR/manifest.json`` of a local dataset folder."""
    return Path(dataset_dir) / MANIFEST_FILE


def has_manifest(dataset_dir: Path | str) -> bool:
    """Whether the local folder holds a manifest (a build's ingest has finished there)."""
    return manifest_path(dataset_dir).is_file()


def manifest_from_json(doc: Any, *, where: str) -> Manifest:
    """Validate a manifest document; a bad one is an :class:`InputError` naming ``where`` and the field."""
    if not isinstance(doc, dict):
        raise InputError(f"{where}: a manifest must be a JSON object, got {type(doc).__name__}")
    try:
        return Manifest.model_validate(doc)
    except ValidationError as exc:
        raise InputError(str(config_error(exc, where=where))) from None
    except ConfigError as exc:  # a stage config's own cross-field check
        raise InputError(f"{where}: {exc}") from None


def read_manifest(dataset_dir: Path | str) -> Manifest:
    """Read and validate ``DIR/manifest.json`` (``dataset_dir`` a folder or an object-store URI)."""
    if is_remote(dataset_dir):
        where = join(str(dataset_dir), MANIFEST_FILE)
        raw = read_bytes(where)
        try:
            doc = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{where}: not JSON: {exc}") from None
        return manifest_from_json(doc, where=where)
    path = manifest_path(dataset_dir)
    return manifest_from_json(cio.read_json(path), where=str(path))


def write_manifest(dataset_dir: Path, manifest: Manifest | dict[str, Any]) -> Path:
    """Write ``DIR/manifest.json`` (canonical JSON); a dict is validated first. Returns the path."""
    path = manifest_path(dataset_dir)
    if isinstance(manifest, dict):
        manifest = manifest_from_json(_plain(manifest), where=str(path))
    cio.write_json(path, manifest.to_json())
    return path


def new_manifest(dataset_dir: Path, fields: dict[str, Any], ingest: dict[str, Any]) -> Path:
    """Write the manifest of a fresh build: its top-level ``fields`` and the ingest entry (each later stage's
    entry is added by :func:`update_manifest`). Returns the path."""
    return write_manifest(dataset_dir, {**fields, "stages": {"ingest": ingest}})


def replace_entry(dataset_dir: Path, stage: str, entry: dict[str, Any]) -> Manifest:
    """Write the manifest with ``stage``'s entry replaced and every other entry kept (tools that edit a built
    manifest; a stage's own run records through :func:`update_manifest`)."""
    path = manifest_path(dataset_dir)
    doc = read_manifest(dataset_dir).to_json()
    doc.setdefault("stages", {})[stage] = _plain(entry)
    manifest = manifest_from_json(doc, where=str(path))
    cio.write_json(path, manifest.to_json())
    return manifest


def _plain(obj: Any) -> Any:
    """The JSON form of ``obj`` as :func:`rotr_data.canonical.io.write_json` would write it (tuples as lists)."""
    return json.loads(cio.canonical_json(obj))


def update_manifest(dataset_dir: Path, stage: str, entry: dict[str, Any]) -> Manifest:
    """Record ``stage``'s outputs; the entries that depend on it are dropped, being stale now."""
    path = manifest_path(dataset_dir)
    if not path.exists():
        raise InputError(f"{dataset_dir}: no manifest.json; run `rotr-data build` or `rotr-data ingest` first")
    doc = read_manifest(dataset_dir).to_json()
    stages = doc.setdefault("stages", {})
    for later in stale_after(stage):
        stages.pop(later, None)
    stages[stage] = _plain(entry)
    manifest = manifest_from_json(doc, where=str(path))
    cio.write_json(path, manifest.to_json())
    return manifest

"""The canonical store on disk.

Layout (under a dataset's ``canonical/`` folder)::

    logs/<log_id>/log.json             LogMeta (schemas/log_meta.v1.json)
    logs/<log_id>/tracks.parquet       TRACKS
    logs/<log_id>/ego.parquet          EGO
    logs/<log_id>/traffic_lights.parquet TRAFFIC_LIGHTS
    logs/<log_id>/rejects.parquet      REJECTS
    logs/<log_id>/track_summary.parquet TRACK_SUMMARY (derived at ingest, for statistics)
    logs/<log_id>/track_categories.parquet TRACK_CATEGORIES (only for sources that name track roles)
    maps/<map_id>/map.json             MapMeta (schemas/map_meta.v1.json)
    maps/<map_id>/<table>.parquet      LANES, CROSSWALKS, ROAD_LINES, DRIVABLE_AREAS, INTERSECTIONS,
                                       TRAFFIC_LIGHT_LANES
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
import pyarrow as pa

from rotr_data.canonical import tables as T
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates
from rotr_data.canonical.io import (
    prepare_table,
    read_json,
    read_table,
    sort_order,
    write_json,
    write_prepared,
    write_table,
)
from rotr_data.canonical.quality import Rejects
from rotr_data.columnar import sorted_codes
from rotr_data.errors import InputError, SchemaError

LOG_META_VERSION = 1
MAP_META_VERSION = 1
_MetaT = TypeVar("_MetaT", bound="_MetaJson")
_SAFE_ID = re.compile(r"^[A-Za-z0-9._\-]+$")


def safe_id(value: str) -> str:
    """Make an id usable as a folder name, deterministically (unsafe characters become '_')."""
    out = re.sub(r"[^A-Za-z0-9._\-]", "_", value).strip(".")
    return out or "_"


@dataclass
class SourceFile:
    """An input file with its content hash."""

    path: str
    sha256: str


class _MetaJson:
    """``to_json`` / ``from_json`` of a metadata file (``_FILE``: log.json, map.json) of version ``_VERSION``."""

    _FILE: ClassVar[str]
    _VERSION: ClassVar[int]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]  # the subclasses are dataclasses

    @classmethod
    def from_json(cls: type[_MetaT], obj: dict[str, Any], *, source: str) -> _MetaT:
        """A checked copy of the JSON object; a wrong type, version or field is a :class:`SchemaError`."""
        if not isinstance(obj, dict):
            raise SchemaError(f"{source}: {cls._FILE} must be a JSON object, got {type(obj).__name__}")
        v = obj.get("schema_version")
        if v != cls._VERSION:
            raise SchemaError(f"{source}: {cls._FILE} schema_version {v!r}, expected {cls._VERSION}")
        try:
            obj = dict(obj)
            obj["sources"] = [SourceFile(**s) for s in obj.get("sources", [])]
            return cls(**cls._nested_from_json(obj))
        except (TypeError, ValueError) as exc:
            raise SchemaError(f"{source}: {cls._FILE} does not match schema: {exc}") from None

    @classmethod
    def _nested_from_json(cls, obj: dict[str, Any]) -> dict[str, Any]:
        """``obj`` with its nested dataclasses other than ``sources`` built (in place)."""
        return obj


@dataclass
class LogMeta(_MetaJson):
    """Metadata of one canonical log (``log.json``).

    ``frame`` names the metric map frame shared by all positions of the log and by its map.
    ``licence`` and ``provenance`` are carried to every event and shard derived from the log.
    """

    log_id: str
    map_id: str
    frame: str
    source_type: str
    licence: str
    provenance: str
    sources: list[SourceFile] = field(default_factory=list)
    t_start_ns: int = 0
    t_end_ns: int = 0
    row_counts: dict[str, int] = field(default_factory=dict)
    reject_counts: dict[str, int] = field(default_factory=dict)
    partial: dict[str, Any] | None = None
    """Set when the input was only partly recoverable: byte offset, messages lost."""
    notes: list[str] = field(default_factory=list)
    schema_version: int = LOG_META_VERSION

    _FILE = "log.json"
    _VERSION = LOG_META_VERSION


@dataclass
class Projection:
    """How geodetic coordinates were projected to the metric map frame, to reproduce it.

    ``kind`` is ``utm`` (pyproj UTM zone of the origin, offset so the origin is (0, 0)),
    ``local_xy`` (the map's own ``local_x``/``local_y`` tags were used) or ``none`` (already metric).
    """

    kind: str
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float | None = None
    crs: str | None = None
    """pyproj CRS string of the projection, e.g. 'EPSG:32632'."""
    origin_easting_m: float | None = None
    origin_northing_m: float | None = None


@dataclass
class MapMeta(_MetaJson):
    """Metadata of one canonical map (``map.json``)."""

    map_id: str
    frame: str
    source_type: str
    licence: str
    provenance: str
    projection: Projection = field(default_factory=lambda: Projection(kind="none"))
    sources: list[SourceFile] = field(default_factory=list)
    row_counts: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    """Counted, unambiguous repairs made while reading the source map."""
    schema_version: int = MAP_META_VERSION

    _FILE = "map.json"
    _VERSION = MAP_META_VERSION

    @classmethod
    def _nested_from_json(cls, obj: dict[str, Any]) -> dict[str, Any]:
        obj["projection"] = Projection(**obj.get("projection", {"kind": "none"}))
        return obj


@dataclass
class LogData:
    """One canonical log in memory."""

    meta: LogMeta
    tracks: Tracks
    ego: EgoPoses
    traffic_lights: TrafficLightStates
    rejects: Rejects
    track_categories: pa.Table | None = None
    """``TRACK_CATEGORIES`` rows, or None when the source names no track roles (no file is written)."""


@dataclass
class VectorMap:
    """One canonical map in memory: a pyarrow table per map table (see ``rotr_data.canonical.tables``)."""

    meta: MapMeta
    lanes: pa.Table
    crosswalks: pa.Table
    road_lines: pa.Table
    drivable_areas: pa.Table
    intersections: pa.Table
    traffic_light_lanes: pa.Table

    def table(self, name: str) -> pa.Table:
        return getattr(self, name)


def polylines_to_numpy(column: pa.ChunkedArray | pa.Array, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Flatten a ``list<fixed_size_list<float64, dim>>`` column to ``(points (P, dim) float64,
    offsets (N + 1,) int64)``: row ``i`` owns ``points[offsets[i]:offsets[i + 1]]``."""
    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    if len(arr) == 0:
        return np.zeros((0, dim)), np.zeros(1, dtype=np.int64)
    offsets = arr.offsets.to_numpy().astype(np.int64)
    offsets = offsets - offsets[0]
    pts = arr.flatten().flatten().to_numpy(zero_copy_only=False).reshape(-1, dim)
    return pts.astype(np.float64), offsets


# --------------------------------------------------------------------------------- write / read
def _check_id(kind: str, value: str) -> None:
    if not _SAFE_ID.match(value):
        raise InputError(f"{kind} {value!r} is not a safe folder name; use safe_id()")


def track_summary(tracks: Tracks) -> pa.Table:
    """One row per track (see :data:`rotr_data.canonical.tables.TRACK_SUMMARY`), vectorized."""
    if len(tracks) == 0:
        return T.TRACK_SUMMARY.schema.empty_table()
    table = pa.table({f.name: pa.array(getattr(tracks, f.name), f.type) for f in T.TRACKS.fields
                      if f.name in _SUMMARY_COLUMNS})
    order, keys = sort_order(T.TRACKS, table)
    if order is not None:
        table = table.take(pa.array(order))
    return summary_of_sorted(table, keys.get("track_id"))


_SUMMARY_COLUMNS = ("log_id", "timestamp_ns", "track_id", "object_class", "x_m", "y_m")


def summary_of_sorted(table: pa.Table, code: np.ndarray | None = None) -> pa.Table:
    """:func:`track_summary` of a TRACKS table already in canonical (timestamp, track) order, as the writer
    holds it; ``code``: the sorted dictionary codes of its ``track_id`` (computed when not given).

    The same rows as sorting the tracks by (track, time) first: the canonical sort and the stable sort by
    track code after it keep rows of one (track, time) in input order, as one stable (track, time) sort does.
    """
    n = table.num_rows
    if n == 0:
        return T.TRACK_SUMMARY.schema.empty_table()
    if code is None:
        code = sorted_codes(table.column("track_id"))[0]
    n_ids = int(code.max()) + 1
    # Rows are in time order, so a stable sort by track code alone gives (track, time) order; codes that fit
    # 16 bits sort by radix (linear time).
    order = np.argsort(code.astype(np.uint16) if n_ids <= 1 << 16 else code, kind="stable")
    c = code[order]
    t = table.column("timestamp_ns").to_numpy()[order]
    x, y = table.column("x_m").to_numpy()[order], table.column("y_m").to_numpy()[order]
    same = np.r_[False, c[1:] == c[:-1]]
    dt = np.r_[0, np.diff(t)]
    steps = dt[same]
    step = float(np.median(steps)) if len(steps) else 1e8
    gap = ~same | (dt > 1.5 * step)
    run_start = np.flatnonzero(gap)
    run_end = np.r_[run_start[1:], n] - 1
    run_len_s = (t[run_end] - t[run_start]) / 1e9
    # Runs are in track order and every track starts one: the longest per track is a segmented max.
    track_first_run = np.flatnonzero(~same[run_start])
    longest = np.maximum.reduceat(run_len_s, track_first_run)
    seg = np.where(same, np.hypot(np.r_[0, np.diff(x)], np.r_[0, np.diff(y)]), 0.0)
    path = np.bincount(c, weights=seg, minlength=n_ids)
    first = np.r_[True, ~same[1:]]
    last = np.r_[~same[1:], True]
    first_rows = pa.array(order[first])
    cls_code, cls_dict = sorted_codes(table.column("object_class"))
    # Majority class per track (ties: the first class in sorted order, argmax's first maximum).
    counts = np.bincount(code * len(cls_dict) + cls_code, minlength=n_ids * len(cls_dict)).reshape(n_ids, -1)
    out = pa.table({
        "log_id": table.column("log_id").take(first_rows),
        "track_id": table.column("track_id").take(first_rows),
        "object_class": cls_dict.take(pa.array(counts.argmax(axis=1))),
        "first_ns": pa.array(t[first]),
        "last_ns": pa.array(t[last]),
        "n_rows": pa.array(np.bincount(c, minlength=n_ids).astype(np.int64)),
        "longest_run_s": pa.array(longest),
        "path_length_m": pa.array(path),
    })
    return T.TRACK_SUMMARY.conform(out, source="track summary")


def write_log(root: Path, log: LogData) -> Path:
    """Write ``log`` to ``root/logs/<log_id>/``; returns that folder."""
    _check_id("log_id", log.meta.log_id)
    out = Path(root) / "logs" / log.meta.log_id
    if log.meta.t_end_ns == 0 and (len(log.tracks) or len(log.ego)):
        times = np.concatenate([log.tracks.timestamp_ns, log.ego.timestamp_ns])
        log.meta.t_start_ns, log.meta.t_end_ns = int(times.min()), int(times.max())
    # The tracks are validated and sorted once; the summary groups the sorted table by the track codes the
    # sort computed, instead of sorting the tracks again.
    tracks_path = out / "tracks.parquet"
    tracks, keys = prepare_table(T.TRACKS, log.tracks.to_arrow(), source=str(tracks_path))
    counts = {
        "tracks": write_prepared(T.TRACKS, tracks, tracks_path),
        "ego": write_table(T.EGO, log.ego.to_arrow(), out / "ego.parquet"),
        "traffic_lights": write_table(T.TRAFFIC_LIGHTS, log.traffic_lights.to_arrow(), out / "traffic_lights.parquet"),
        "rejects": write_table(T.REJECTS, log.rejects.to_arrow(), out / "rejects.parquet", sort=False),
        "track_summary": write_table(T.TRACK_SUMMARY, summary_of_sorted(tracks, keys.get("track_id")),
                                     out / "track_summary.parquet"),
    }
    if log.track_categories is not None:
        counts["track_categories"] = write_table(T.TRACK_CATEGORIES, log.track_categories,
                                                 out / "track_categories.parquet")
    ts = tracks.column("timestamp_ns").to_numpy()
    counts["frames"] = int(np.count_nonzero(np.diff(ts))) + 1 if len(ts) else 0  # sorted: distinct = changes + 1
    log.meta.row_counts = counts
    log.meta.reject_counts = log.rejects.counts()
    write_json(out / "log.json", log.meta.to_json())
    return out


def read_log_meta(log_dir: Path) -> LogMeta:
    p = Path(log_dir) / "log.json"
    return LogMeta.from_json(read_json(p), source=str(p))


def read_log(log_dir: Path) -> LogData:
    """Read and validate a canonical log folder."""
    log_dir = Path(log_dir)
    meta = read_log_meta(log_dir)
    rej_table = read_table(T.REJECTS, log_dir / "rejects.parquet")
    rejects = Rejects(meta.log_id)
    rejects.extend_columns(rej_table.to_pydict())
    return LogData(
        meta=meta,
        tracks=Tracks.from_arrow(read_table(T.TRACKS, log_dir / "tracks.parquet", dictionary_strings=True)),
        ego=EgoPoses.from_arrow(read_table(T.EGO, log_dir / "ego.parquet", dictionary_strings=True)),
        traffic_lights=TrafficLightStates.from_arrow(
            read_table(T.TRAFFIC_LIGHTS, log_dir / "traffic_lights.parquet", dictionary_strings=True)
        ),
        rejects=rejects,
        track_categories=(read_table(T.TRACK_CATEGORIES, log_dir / "track_categories.parquet")
                          if (log_dir / "track_categories.parquet").exists() else None),
    )


def write_map(root: Path, vmap: VectorMap) -> Path:
    """Write ``vmap`` to ``root/maps/<map_id>/``; returns that folder."""
    _check_id("map_id", vmap.meta.map_id)
    out = Path(root) / "maps" / vmap.meta.map_id
    counts = {}
    for name, spec in T.MAP_TABLES.items():
        counts[name] = write_table(spec, vmap.table(name), out / f"{name}.parquet")
    vmap.meta.row_counts = counts
    write_json(out / "map.json", vmap.meta.to_json())
    return out


def read_map(map_dir: Path) -> VectorMap:
    """Read and validate a canonical map folder."""
    map_dir = Path(map_dir)
    p = map_dir / "map.json"
    meta = MapMeta.from_json(read_json(p), source=str(p))
    tabs = {name: read_table(spec, map_dir / f"{name}.parquet") for name, spec in T.MAP_TABLES.items()}
    return VectorMap(meta=meta, **tabs)


def list_logs(root: Path) -> list[Path]:
    base = Path(root) / "logs"
    return sorted(p for p in base.iterdir() if (p / "log.json").exists()) if base.exists() else []


def list_maps(root: Path) -> list[Path]:
    base = Path(root) / "maps"
    return sorted(p for p in base.iterdir() if (p / "map.json").exists()) if base.exists() else []


def empty_map_tables(map_id: str) -> dict[str, pa.Table]:
    """Empty, schema-correct tables for every map table (adapters fill what their source has)."""
    return {name: spec.schema.empty_table() for name, spec in T.MAP_TABLES.items()}

"""Visualisation of events and logs: ``rotr-data show`` (PNG, Figure 1 of the paper) and
``rotr-data export-mcap`` (Foxglove-viewable MCAP).

This module holds what both need and nothing heavy (numpy and pyarrow only): resolving an id to an event
or a log, loading its canonical log and map, and sampling track / ego states at given times. Everything is
read from the canonical tables and ``DIR/events.parquet``, never from raw sources.

Frames: positions from the tables are in the log's metric *map frame* (m). The *raster frame* of an event
(``rotr_data.raster.spec``) has its origin at the target's t0 position and axes parallel to the map
(``align="map"``) or rotated so the target's t0 heading is +x (``align="heading"``).
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from rotr_data.canonical.containers import EgoPoses, Tracks
from rotr_data.canonical.store import LogData, VectorMap, polylines_to_numpy, read_log, read_map
from rotr_data.errors import InputError
from rotr_data.geometry.polyline import lane_ring
from rotr_data.geometry.se2 import frame_rotation, to_frame
from rotr_data.manifest import has_manifest, read_manifest
from rotr_data.mining.lights import lane_signals

NS = 1_000_000_000
TOLERANCE_NS = 50_000_000
"""A track's state at a time is its nearest row within ±50 ms (the events stage's default tolerance)."""
EGO_LENGTH_M = 4.8
EGO_WIDTH_M = 2.0
"""The canonical ego table has no extent; the ego box is drawn with a typical passenger-car size (m)."""

LIGHT_TOLERANCE_NS = 2 * TOLERANCE_NS
"""A signal's state at a time is its observation nearest that time within ±100 ms (as the events stage)."""

__all__ = [
    "EGO_LENGTH_M",
    "EGO_WIDTH_M",
    "LIGHT_TOLERANCE_NS",
    "NS",
    "TOLERANCE_NS",
    "EventContext",
    "agents_in_window",
    "check_dataset",
    "crop_geometry",
    "ego_at",
    "event_context",
    "find_event",
    "frame_rotation",
    "lane_lights",
    "lane_polylines",
    "lane_signals",
    "load_event",
    "load_log",
    "map_geometry",
    "nearest_rows",
    "raster_settings",
    "resolve_id",
    "signal_states_at",
    "to_frame",
    "track_ids",
]


def check_dataset(dataset_dir: Path) -> Path:
    """Return ``dataset_dir`` if it looks like a rotr dataset, else raise a one-line :class:`InputError`."""
    d = Path(dataset_dir)
    if not d.is_dir():
        raise InputError(f"{d}: no such dataset folder; build one with `rotr-data build --out {d}`")
    if not (d / "canonical" / "logs").is_dir():
        raise InputError(f"{d}: not a rotr dataset (no canonical/logs/); build one with `rotr-data build --out {d}`")
    return d


def _events_table_path(d: Path) -> Path:
    return d / "events.parquet"


def find_event(dataset_dir: Path, event_id: str) -> dict[str, Any] | None:
    """The row of ``DIR/events.parquet`` with ``event_id``, as a dict, or None if absent."""
    p = _events_table_path(Path(dataset_dir))
    if not p.exists():
        return None
    table = pq.read_table(p, filters=[("event_id", "=", str(event_id))])
    if table.num_rows == 0:
        return None
    return table.slice(0, 1).to_pylist()[0]


def _unknown_id_error(d: Path, value: str, *, logs_too: bool) -> InputError:
    if not _events_table_path(d).exists():
        hint = f"{d}/events.parquet does not exist (run `rotr-data events {shlex.quote(str(d))}`)"
    else:
        hint = f"see {d}/events.parquet (column event_id)"
    if logs_too:
        logs = sorted(p.name for p in (d / "canonical" / "logs").iterdir() if (p / "log.json").exists())
        shown = ", ".join(logs[:5]) + (", …" if len(logs) > 5 else "")
        return InputError(f"no event or log {value!r} in {d}; {hint} or {d}/canonical/logs/ ({shown or 'none'})")
    return InputError(f"no event {value!r} in {d}; {hint}")


def resolve_id(dataset_dir: Path, value: str, *, logs_too: bool = True) -> tuple[str, Any]:
    """Resolve ``value`` to ``("event", event row dict)`` or ``("log", log_id)``; events win on a clash."""
    d = check_dataset(dataset_dir)
    row = find_event(d, value)
    if row is not None:
        return "event", row
    if logs_too and (d / "canonical" / "logs" / value / "log.json").exists():
        return "log", value
    raise _unknown_id_error(d, value, logs_too=logs_too)


def raster_settings(dataset_dir: Path) -> dict[str, Any]:
    """``align`` and ``extent_m`` of the dataset's raster (the manifest's recipe), with the paper's defaults."""
    out: dict[str, Any] = {"align": "map", "extent_m": 50.0, "size_px": 128}
    if has_manifest(dataset_dir):
        rec = read_manifest(dataset_dir).recipe.rasterize or {}
        out.update({k: rec[k] for k in out if k in rec})
    return out


def track_ids(tracks: Tracks) -> np.ndarray:
    """``tracks.track_id`` as a ``str`` array, converted once per table and cached on it (drawing many events
    of one log would otherwise convert the whole column for each)."""
    cached = tracks.__dict__.get("_rotr_ids_str")
    if cached is None or len(cached) != len(tracks.track_id):
        cached = tracks.track_id.astype(str)
        tracks.__dict__["_rotr_ids_str"] = cached
    return cached


def nearest_rows(timestamp_ns: np.ndarray, track_id: np.ndarray, t_ns: int, tol_ns: int = TOLERANCE_NS) -> np.ndarray:
    """Indices of one row per track: the row nearest ``t_ns`` within ``tol_ns``; sorted by track id."""
    dt = np.abs(timestamp_ns.astype(np.int64) - np.int64(t_ns))
    cand = np.flatnonzero(dt <= tol_ns)
    if len(cand) == 0:
        return cand
    ids = track_id[cand].astype(str)
    order = np.lexsort((dt[cand], ids))
    ids_o = ids[order]
    first = np.r_[True, ids_o[1:] != ids_o[:-1]]
    return cand[order[first]]


def ego_at(ego: EgoPoses, t_ns: int, tol_ns: int = 2 * TOLERANCE_NS) -> int | None:
    """Row of the ego pose nearest ``t_ns`` (within ``tol_ns``), or None."""
    if len(ego) == 0:
        return None
    i = int(np.argmin(np.abs(ego.timestamp_ns.astype(np.int64) - np.int64(t_ns))))
    return i if abs(int(ego.timestamp_ns[i]) - t_ns) <= tol_ns else None


@dataclass
class EventContext:
    """One event with its canonical log and map.

    ``origin`` is the target's t0 position (map frame, m); ``yaw0`` its t0 heading (rad, CCW from map +x),
    taken like the events stage does: the direction of motion over the last history second when it moved
    more than 0.5 m, else the box yaw. ``rot`` maps map-frame vectors into the raster frame of ``align``.
    """

    dataset_dir: Path
    event: dict[str, Any]
    log: LogData
    vmap: VectorMap
    t0_ns: int
    target_row: int
    origin: np.ndarray
    yaw0: float
    align: str
    rot: np.ndarray

    @property
    def event_id(self) -> str:
        return str(self.event["event_id"])

    @property
    def track_id(self) -> str:
        return str(self.event["track_id"])

    def target_rows(self) -> np.ndarray:
        """All rows of the target track, sorted by time."""
        tr = self.log.tracks
        rows = np.flatnonzero(track_ids(tr) == self.track_id)
        return rows[np.argsort(tr.timestamp_ns[rows], kind="stable")]


def load_log(dataset_dir: Path, log_id: str) -> tuple[LogData, VectorMap]:
    """Read the canonical log ``log_id`` and its map; a missing map is a one-line error."""
    d = check_dataset(dataset_dir)
    log = read_log(d / "canonical" / "logs" / log_id)
    map_dir = d / "canonical" / "maps" / log.meta.map_id
    if not (map_dir / "map.json").exists():
        raise InputError(f"log {log_id}: its map {log.meta.map_id!r} is not in {d}/canonical/maps/")
    return log, read_map(map_dir)


def load_event(dataset_dir: Path, event_id: str, *, align: str | None = None) -> EventContext:
    """Load the event ``event_id`` of ``DIR/events.parquet``; ``align`` defaults to the dataset's raster."""
    d = check_dataset(dataset_dir)
    kind, row = resolve_id(d, event_id, logs_too=False)
    assert kind == "event"
    log, vmap = load_log(d, str(row["log_id"]))
    return event_context(d, row, log, vmap, align=align)


def event_context(dataset_dir: Path, row: dict[str, Any], log: LogData, vmap: VectorMap, *,
                  align: str | None = None) -> EventContext:
    """The :class:`EventContext` of the events-table ``row`` with its already loaded ``log`` and ``vmap`` (so a
    caller drawing many events of one log reads it once)."""
    d = Path(dataset_dir)
    event_id = str(row["event_id"])
    tr: Tracks = log.tracks
    t0 = int(row["t0_ns"])
    rows = np.flatnonzero(track_ids(tr) == str(row["track_id"]))
    if len(rows) == 0:
        raise InputError(f"event {event_id}: track {row['track_id']!r} is not in log {row['log_id']}")
    dt = np.abs(tr.timestamp_ns[rows].astype(np.int64) - t0)
    r0 = int(rows[np.argmin(dt)])
    origin = np.array([tr.x_m[r0], tr.y_m[r0]])
    # Heading as the events stage defines it: motion over the last history second, else the box yaw.
    back = rows[np.argmin(np.abs(tr.timestamp_ns[rows].astype(np.int64) - (t0 - NS)))]
    d_xy = origin - np.array([tr.x_m[back], tr.y_m[back]])
    yaw0 = float(np.arctan2(d_xy[1], d_xy[0])) if np.hypot(*d_xy) > 0.5 else float(tr.yaw_rad[r0])
    align = align or raster_settings(d)["align"]
    if align not in ("map", "heading"):
        raise InputError(f"align must be 'map' or 'heading', got {align!r}")
    rot = frame_rotation(yaw0 if align == "heading" else 0.0)
    return EventContext(d, row, log, vmap, t0, r0, origin, yaw0, align, rot)


def _split(column: Any, dim: int) -> list[np.ndarray]:
    pts, off = polylines_to_numpy(column, dim)
    return [pts[off[i]:off[i + 1], :2] for i in range(len(off) - 1)]


def map_geometry(vmap: VectorMap) -> dict[str, list[np.ndarray]]:
    """The map as lists of (P, 2) map-frame point arrays (m), by element kind.

    Kinds: ``drivable_area``, ``lane_surface`` and ``intersection`` (closed polygons), ``crosswalk``
    (polygons), ``boundary_<marking>`` for every :class:`~rotr_data.canonical.enums.MarkingType` value
    (open polylines; boundaries shared by two lanes appear twice), ``stop_line``, ``yield_line``.
    """
    out: dict[str, list[np.ndarray]] = {
        "drivable_area": [p for p in _split(vmap.drivable_areas.column("polygon"), 2) if len(p) >= 3],
        "intersection": [p for p in _split(vmap.intersections.column("polygon"), 2) if len(p) >= 3],
        "crosswalk": [p for p in _split(vmap.crosswalks.column("polygon"), 2) if len(p) >= 3],
    }
    left = _split(vmap.lanes.column("left_boundary"), 3)
    right = _split(vmap.lanes.column("right_boundary"), 3)
    out["lane_surface"] = [lane_ring(a, b) for a, b in zip(left, right) if len(a) + len(b) >= 3]
    for side, lines in (("left_marking", left), ("right_marking", right)):
        for marking, line in zip(vmap.lanes.column(side).to_pylist(), lines):
            if len(line) >= 2:
                out.setdefault(f"boundary_{marking}", []).append(line)
    kinds = vmap.road_lines.column("kind").to_pylist()
    for kind, line in zip(kinds, _split(vmap.road_lines.column("polyline"), 2)):
        if len(line) >= 2:
            out.setdefault(f"{kind}_line", []).append(line)
    return out


def crop_geometry(geom: dict[str, list[np.ndarray]], origin: np.ndarray, rot: np.ndarray,
                  half_m: float) -> dict[str, list[np.ndarray]]:
    """Transform every element into the frame (``origin``, ``rot``) and keep those whose bounding box meets
    the square of half-size ``half_m`` (m) around the origin."""
    out: dict[str, list[np.ndarray]] = {}
    for kind, items in geom.items():
        kept = []
        for p in items:
            q = to_frame(p, origin, rot)
            lo, hi = q.min(axis=0), q.max(axis=0)
            if (lo <= half_m).all() and (hi >= -half_m).all():
                kept.append(q)
        out[kind] = kept
    return out


# ------------------------------------------------------------------------------------------- lights
def signal_states_at(log: LogData, t_ns: int, tol_ns: int = LIGHT_TOLERANCE_NS) -> dict[str, str]:
    """signal_id -> state (go, yield, stop, unknown) of the observation nearest ``t_ns`` within ``tol_ns``."""
    tl = log.traffic_lights
    if len(tl) == 0:
        return {}
    dt = np.abs(tl.timestamp_ns.astype(np.int64) - np.int64(t_ns))
    cand = np.flatnonzero(dt <= tol_ns)
    if len(cand) == 0:
        return {}
    sig = tl.signal_id[cand].astype(str)
    order = np.lexsort((dt[cand], sig))
    first = np.r_[True, sig[order][1:] != sig[order][:-1]]
    rows = cand[order[first]]
    return dict(zip(tl.signal_id[rows].astype(str).tolist(), tl.state[rows].astype(str).tolist()))


def lane_lights(log: LogData, vmap: VectorMap, t_ns: int) -> dict[str, str]:
    """lane_id -> light state at ``t_ns`` for every lane governed by a signal observed then."""
    states = signal_states_at(log, t_ns)
    return {lane: states[sig] for lane, sig in lane_signals(vmap).items() if sig in states}


def lane_polylines(vmap: VectorMap) -> tuple[list[str], list[np.ndarray], list[np.ndarray]]:
    """(lane ids, centrelines (P, 2), lane surface polygons (Q, 2)) of every lane, map frame (m)."""
    ids = [str(x) for x in vmap.lanes.column("lane_id").to_pylist()]
    centre = _split(vmap.lanes.column("centerline"), 3)
    left = _split(vmap.lanes.column("left_boundary"), 3)
    right = _split(vmap.lanes.column("right_boundary"), 3)
    surface = [lane_ring(a, b) for a, b in zip(left, right)]
    return ids, centre, surface


def agents_in_window(tracks: Tracks, rows: np.ndarray, target_id: str, origin: np.ndarray,
                     half_m: float) -> np.ndarray:
    """Of the t0 ``rows`` (one per track), those of *other* tracks whose centre lies in the map-axis-aligned
    square of half-size ``half_m`` around ``origin``: the events stage's ``n_agents`` rule. The ego is not a
    track and never counted; the raster adds it as one more entity when ``include_ego`` is set."""
    rows = np.asarray(rows, dtype=np.int64)
    other = track_ids(tracks)[rows] != str(target_id)
    inside = (np.abs(tracks.x_m[rows] - origin[0]) <= half_m) & (np.abs(tracks.y_m[rows] - origin[1]) <= half_m)
    return rows[other & inside]

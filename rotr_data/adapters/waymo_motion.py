"""Waymo Open Motion Dataset (WOMD) scenario TFRecords -> canonical logs + maps, without TensorFlow.

Input: TFRecord files (``*.tfrecord``, ``*.tfrecord-00000-of-01000``) whose records are serialized
``Scenario`` protos. Framing and both masked CRC-32C checksums are verified by
:mod:`rotr_data.formats.tfrecord`; the protos are decoded by ``protobuf`` from rotr's own
``rotr_data/formats/womd/scenario.proto`` (unknown fields skipped and counted in ``log.json`` notes;
a declared field with a wrong wire type is an error naming the record and the field path). Each record
(one scenario, ~9 s at 10 Hz) becomes one log ``womd_<scenario_id>`` and one map ``womd_<scenario_id>``.

Frame
    WOMD positions are in a per-dataset global frame with an arbitrary offset (m), shared by tracks,
    signals and the map; it is named ``womd/global`` (no projection). Time: ``timestamps_seconds`` are
    relative to the scenario start; ``timestamp_ns = round(t_s * 1e9)`` (the absolute time is not
    published).

Tracks: measured vs derived
    * Measured: position x, y, z (``center_*``), yaw (``heading``, unwrapped in the file, wrapped here to
      (-pi, pi]), velocity (``velocity_x/y``) and extent (``length, width, height``).
    * Derived (``derived_mask``): acceleration and its covariance, by the local quadratic least-squares
      fit on positions of :func:`rotr_data.adapters.av2_sensor.smoothed_derivatives` (k = 3, actual
      timestamps; per track; a gap in ``valid`` is bridged on real time); ``existence_prob`` = 1.0.
    * Unknown (NaN): position and velocity covariance (WOMD publishes none).
    * Invalid states (``valid = false``; all their fields are 0) never become rows; their count is
      noted in ``log.json``. The SDC track (``sdc_track_index``) becomes ``ego.parquet`` (quaternion from
      the yaw) and is not in ``tracks``.

Classes (``source_label`` keeps the WOMD enum name)
    TYPE_VEHICLE -> vehicle (WOMD does not separate trucks or buses); TYPE_PEDESTRIAN -> pedestrian;
    TYPE_CYCLIST -> cyclist; TYPE_OTHER, TYPE_UNSET -> unknown; any other value -> quarantined
    (``unknown_class_label``, source label ``ObjectType_<n>``).

Traffic lights (``dynamic_map_states``, one per timestamp; one signal per lane)
    signal_id ``signal_<lane>``, ``lane_ids = [<lane>]``. LANE_STATE_GO, LANE_STATE_ARROW_GO -> go;
    LANE_STATE_CAUTION, LANE_STATE_ARROW_CAUTION, LANE_STATE_FLASHING_CAUTION, LANE_STATE_FLASHING_STOP ->
    yield (flashing lights are yield in the canonical model, as for Autoware); LANE_STATE_STOP,
    LANE_STATE_ARROW_STOP -> stop; LANE_STATE_UNKNOWN and other values -> unknown. ``source_state`` keeps
    the enum name. Every controlled lane gets a ``traffic_light_lanes`` row and a derived stop line, and so
    does each of its predecessors (the approach lanes ending at the stop point; an approach lane feeding
    several signals has one row per signal).

Map (see :func:`womd_map`)
    * Lanes: centreline measured (``polyline``); ``entry_lanes`` -> predecessors, ``exit_lanes`` ->
      successors, ``left/right_neighbors`` -> neighbours; ``speed_limit_mph`` * 0.44704 -> m/s (0 ->
      NaN, unknown); TYPE_FREEWAY, TYPE_SURFACE_STREET -> vehicle, TYPE_BIKE_LANE -> bike, TYPE_UNDEFINED ->
      other. **Boundaries are derived**: WOMD gives none per lane, only ``left/right_boundaries`` segments
      naming a road line or road edge over a range of centreline indices. Per centreline point the half
      width is the distance to that feature (clipped to [0.75, 3.0] m); points without one take the lane's
      median, else 1.8 m. The boundary is the centreline offset by it along the normal.
    * Markings (per lane side, the boundary type covering the most centreline points; no boundary
      segment -> virtual): TYPE_BROKEN_SINGLE_WHITE, TYPE_BROKEN_SINGLE_YELLOW, TYPE_BROKEN_DOUBLE_YELLOW ->
      dashed; TYPE_SOLID_SINGLE_WHITE, TYPE_SOLID_SINGLE_YELLOW -> solid; TYPE_SOLID_DOUBLE_WHITE,
      TYPE_SOLID_DOUBLE_YELLOW -> double_solid; TYPE_PASSING_DOUBLE_YELLOW -> solid_dashed (WOMD does not
      say which side is solid); TYPE_UNKNOWN -> unknown; any road edge (EDGE_TYPE_ROAD_EDGE_BOUNDARY,
      _MEDIAN, _UNKNOWN) -> curb. Road lines and road edges are represented through these markings (the
      canonical model has no free-standing line table).
    * Crosswalks -> crosswalks (polygon). Speed bumps -> ``road_lines`` of kind ``speed_bump`` (closed
      outline; ``lane_ids`` = lanes whose centreline crosses it). Driveways are counted, not converted.
    * Stop signs -> a derived stop line across each listed lane at its centreline point nearest the
      sign (``regulatory_id`` ``stopsign_<id>``); ids of lanes missing from the map are counted.
    * Signals -> a derived stop line across the lane at its ``stop_point`` (``signal_<lane>``).
    * **Intersections are derived** (WOMD has no intersection flag; ``derivation = junction_lanes``):
      junction lanes = signal-controlled lanes (their ``stop_point`` is their first centreline point) ∪
      stop-sign lanes whose first point lies within 5 m of the sign ∪ lanes whose centreline crosses
      another lane's centreline more than 1 m from both lanes' ends. Junction lanes whose derived
      footprints lie within 0.5 m form one intersection (polygon = closed union; id = smallest lane id).
      Control: signalized if any member lane has a signal; else all_way_stop if every entry member
      (one whose predecessors are outside the cluster) is stop-sign controlled, priority if only some
      are; else unknown. Junction lanes get ``is_intersection``, their intersection id and a
      ``turn_direction`` from their heading change. The per-criterion counts are in ``map.json``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.adapters.av2_sensor import smoothed_derivatives
from rotr_data.adapters.derived_map import (
    DEFAULT_HALF_WIDTH_M,
    cluster_intersections,
    cross_line,
    crossing_lanes,
    linestrings,
    nearest_index,
    offset_boundaries,
    turn_direction,
)
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle
from rotr_data.canonical.enums import FieldFlag, IntersectionControl, IntersectionDerivation, MarkingType
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, MapMeta, Projection, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError
from rotr_data.formats.tfrecord import iter_records
from rotr_data.formats.womd import parse_scenario, scenario_pb2
from rotr_data.maps.geometry import exterior_ccw, largest_polygon

SOURCE_TYPE = "waymo_motion"
FRAME = "womd/global"
LICENCE = "Waymo Open Dataset License for Non-Commercial Use"
MPH_TO_MPS = 0.44704
STOP_SIGN_START_M = 5.0
HALF_WIDTH_CLIP_M = (0.75, 3.0)


def _enum_names(enum: Any) -> dict[int, str]:
    return {v.number: v.name for v in enum.DESCRIPTOR.values}


OBJECT_TYPE_NAMES = _enum_names(scenario_pb2.ObjectType)
LANE_STATE_NAMES = _enum_names(scenario_pb2.LaneSignalState)
ROAD_LINE_NAMES = _enum_names(scenario_pb2.RoadLineType)
ROAD_EDGE_NAMES = _enum_names(scenario_pb2.RoadEdgeType)
LANE_TYPE_NAMES = _enum_names(scenario_pb2.LaneType)

WOMD_CLASS_MAP: dict[str, str] = {
    "TYPE_VEHICLE": "vehicle", "TYPE_PEDESTRIAN": "pedestrian", "TYPE_CYCLIST": "cyclist",
    "TYPE_OTHER": "unknown", "TYPE_UNSET": "unknown",
}
"""WOMD object type name -> canonical class (other values: "" = quarantined)."""

WOMD_LIGHT_MAP: dict[str, str] = {
    "LANE_STATE_GO": "go", "LANE_STATE_ARROW_GO": "go",
    "LANE_STATE_CAUTION": "yield", "LANE_STATE_ARROW_CAUTION": "yield",
    "LANE_STATE_FLASHING_CAUTION": "yield", "LANE_STATE_FLASHING_STOP": "yield",
    "LANE_STATE_STOP": "stop", "LANE_STATE_ARROW_STOP": "stop",
    "LANE_STATE_UNKNOWN": "unknown",
}
"""WOMD lane signal state name -> canonical TrafficLightState value (other values: unknown)."""

WOMD_LINE_MARKING: dict[str, str] = {
    "TYPE_BROKEN_SINGLE_WHITE": MarkingType.DASHED.value, "TYPE_BROKEN_SINGLE_YELLOW": MarkingType.DASHED.value,
    "TYPE_BROKEN_DOUBLE_YELLOW": MarkingType.DASHED.value,
    "TYPE_SOLID_SINGLE_WHITE": MarkingType.SOLID.value, "TYPE_SOLID_SINGLE_YELLOW": MarkingType.SOLID.value,
    "TYPE_SOLID_DOUBLE_WHITE": MarkingType.DOUBLE_SOLID.value,
    "TYPE_SOLID_DOUBLE_YELLOW": MarkingType.DOUBLE_SOLID.value,
    "TYPE_PASSING_DOUBLE_YELLOW": MarkingType.SOLID_DASHED.value,
    "TYPE_UNKNOWN": MarkingType.UNKNOWN.value,
}
"""WOMD road line type name -> MarkingType value; road edges are always ``curb``."""

WOMD_LANE_TYPE: dict[str, str] = {
    "TYPE_FREEWAY": "vehicle", "TYPE_SURFACE_STREET": "vehicle", "TYPE_BIKE_LANE": "bike", "TYPE_UNDEFINED": "other",
}


def _name(names: dict[int, str], value: int, enum: str) -> str:
    return names.get(int(value), f"{enum}_{int(value)}")


@dataclass(frozen=True)
class ScenarioRecord:
    """One decoded record of a WOMD TFRecord file."""

    index: int
    offset: int
    scenario: Any
    unknown_fields: dict[str, int]


def read_scenarios(path: Path | str) -> Iterator[ScenarioRecord]:
    """Decode every record of a WOMD TFRecord file (checksums verified; see the module docstring)."""
    for rec in iter_records(path):
        scn, unknown = parse_scenario(rec.data, where=f"{path}: record {rec.index} at byte offset {rec.offset}")
        yield ScenarioRecord(rec.index, rec.offset, scn, unknown)


# ------------------------------------------------------------------------------------ tracks
_STATE_FIELDS = ("center_x", "center_y", "center_z", "length", "width", "height", "heading",
                 "velocity_x", "velocity_y", "valid")


_STATE_DTYPES = {"center_x": np.float64, "center_y": np.float64, "center_z": np.float64, "length": np.float32,
                 "width": np.float32, "height": np.float32, "heading": np.float32, "velocity_x": np.float32,
                 "velocity_y": np.float32, "valid": np.bool_}
# A fully populated ObjectState serializes to 59 bytes: (tag, value) for fields 2..11 in number order.
_PACKED_STATE = np.dtype([
    (name, [("tag", "u1"), ("v", "<f8" if number <= 4 else "<f4" if number <= 10 else "u1")])
    for name, number in zip(_STATE_FIELDS, range(2, 12))
])
_PACKED_TAGS = np.array([(n << 3) | (1 if n <= 4 else 5 if n <= 10 else 0) for n in range(2, 12)], dtype=np.uint8)
_STATES_TAG = (3 << 3) | 2  # Track.states, length-delimited


def state_columns(scn: Any, where: str) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """All ``ObjectState`` fields as flat ``(T * S,)`` columns (track-major), plus each state's track and
    step index.

    Fast path (columnar): each Track is re-serialized (C, ~5 us) and its fully populated 59-byte states are
    read at once through a numpy structured dtype, after checking their framing and every field tag.
    States of any other layout (invalid states carry only some fields; unknown fields) are read through
    protobuf; of an invalid state only ``valid`` is read (the rest is zeros and never becomes a row). The
    two paths are cross-checked in the tests (:func:`state_columns_protobuf`). Raises :class:`InputError`
    when a track's state count differs from the number of timestamps.
    """
    n_t = len(scn.timestamps_seconds)
    tracks = scn.tracks
    lengths = np.fromiter((len(tr.states) for tr in tracks), dtype=np.int64, count=len(tracks))
    bad = np.flatnonzero(lengths != n_t)
    if len(bad):
        i = int(bad[0])
        raise InputError(f"{where}: track {i} (id {tracks[i].id}) has {lengths[i]} states but the scenario has "
                         f"{n_t} timestamps")
    n = len(tracks) * n_t
    cols = {f: np.zeros(n, dtype=dt) for f, dt in _STATE_DTYPES.items()}
    raws = [tr.SerializeToString() for tr in tracks]
    buf = np.frombuffer(b"".join(raws), dtype=np.uint8)
    # Entry k of a track is (tag 0x1a, 1-byte length, payload); upb writes fields in number order, so the
    # states close each Track and their offsets follow from their sizes alone (checked below).
    size = np.fromiter((st.ByteSize() for tr in tracks for st in tr.states), dtype=np.int64, count=n)
    end = np.cumsum([len(r) for r in raws])
    ent = (size + 2).reshape(len(tracks), n_t) if n else np.zeros((0, n_t), np.int64)
    start = (end[:, None] - ent[:, ::-1].cumsum(axis=1)[:, ::-1]).ravel() if n else np.zeros(0, np.int64)
    framed = (size < 128) & (buf[np.clip(start, 0, max(len(buf) - 1, 0))] == _STATES_TAG)
    framed &= buf[np.clip(start + 1, 0, max(len(buf) - 1, 0))] == np.minimum(size, 127)
    fast = np.flatnonzero(framed & (size == _PACKED_STATE.itemsize))
    slow = np.ones(n, dtype=bool)
    if len(fast):
        block = buf[(start[fast] + 2)[:, None] + np.arange(_PACKED_STATE.itemsize)]
        rec = np.ascontiguousarray(block).view(_PACKED_STATE).ravel()
        ok = np.all(np.stack([rec[f]["tag"] for f in _STATE_FIELDS], axis=1) == _PACKED_TAGS, axis=1)
        for f in _STATE_FIELDS:
            cols[f][fast[ok]] = rec[f]["v"][ok]
        slow[fast[ok]] = False
    # Everything else through protobuf; a state that is not valid is never a row, so its other fields
    # (zeros) are not read.
    for r in np.flatnonzero(slow).tolist():
        st = tracks[r // n_t].states[r % n_t]
        if st.valid:
            for f in _STATE_FIELDS:
                cols[f][r] = getattr(st, f)
    track_index = np.repeat(np.arange(len(tracks)), n_t)
    step = np.tile(np.arange(n_t), len(tracks))
    return cols, track_index, step


def state_columns_protobuf(scn: Any) -> dict[str, np.ndarray]:
    """Reference for :func:`state_columns`: every field of every state through protobuf accessors."""
    states = [st for tr in scn.tracks for st in tr.states]
    return {f: np.array([getattr(s, f) for s in states], dtype=_STATE_DTYPES[f]) for f in _STATE_FIELDS}


def _tracks_and_ego(
    scn: Any, log_id: str, t_ns: np.ndarray, where: str
) -> tuple[Tracks, np.ndarray, EgoPoses, int]:
    """Valid states -> Tracks (canonical order) with record locators, the SDC -> EgoPoses; plus the
    number of invalid states skipped."""
    cols, ti, step = state_columns(scn, where)
    valid = cols["valid"].astype(bool)
    n_invalid = int((~valid).sum())
    sdc = int(scn.sdc_track_index) if scn.HasField("sdc_track_index") else -1
    ids = np.array([str(tr.id) for tr in scn.tracks], dtype=object)
    types = np.array([_name(OBJECT_TYPE_NAMES, tr.object_type, "ObjectType") for tr in scn.tracks], dtype=object)

    ego_rows = np.flatnonzero(valid & (ti == sdc))
    yaw_e = wrap_angle(cols["heading"][ego_rows].astype(np.float64))
    ego = EgoPoses(
        log_id=np.full(len(ego_rows), log_id, dtype=object), timestamp_ns=t_ns[step[ego_rows]],
        x_m=cols["center_x"][ego_rows], y_m=cols["center_y"][ego_rows], z_m=cols["center_z"][ego_rows],
        qw=np.cos(yaw_e / 2), qx=np.zeros(len(ego_rows)), qy=np.zeros(len(ego_rows)), qz=np.sin(yaw_e / 2),
        yaw_rad=yaw_e, vx_mps=cols["velocity_x"][ego_rows].astype(np.float32),
        vy_mps=cols["velocity_y"][ego_rows].astype(np.float32),
    )

    rows = np.flatnonzero(valid & (ti != sdc))  # already in (track, time) order
    tr_i, st_i = ti[rows], step[rows]
    ts = t_ns[st_i]
    x, y = cols["center_x"][rows], cols["center_y"][rows]
    d = smoothed_derivatives(ts, np.stack([x, y], axis=1), tr_i, k=3)
    n = len(rows)
    f32 = np.float32
    label = types[tr_i]
    cls = np.array([WOMD_CLASS_MAP.get(str(v), "") for v in types], dtype=object)[tr_i]
    measured = int(FieldFlag.POSITION | FieldFlag.Z | FieldFlag.YAW | FieldFlag.VELOCITY | FieldFlag.EXTENT)
    der = np.full(n, int(FieldFlag.EXISTENCE), dtype=np.int64)
    der |= np.where(np.isfinite(d["ax"]), int(FieldFlag.ACCELERATION), 0)
    der |= np.where(np.isfinite(d["acc_xx"]), int(FieldFlag.ACCELERATION_COV), 0)
    nan = np.full(n, np.nan, f32)
    tracks = Tracks(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=ts, track_id=ids[tr_i], object_class=cls,
        source_label=label, existence_prob=np.ones(n, dtype=f32),
        x_m=x, y_m=y, z_m=cols["center_z"][rows], yaw_rad=wrap_angle(cols["heading"][rows].astype(np.float64)),
        vx_mps=cols["velocity_x"][rows].astype(f32), vy_mps=cols["velocity_y"][rows].astype(f32),
        ax_mps2=d["ax"].astype(f32), ay_mps2=d["ay"].astype(f32),
        length_m=cols["length"][rows].astype(f32), width_m=cols["width"][rows].astype(f32),
        height_m=cols["height"][rows].astype(f32),
        pos_cov_xx=nan, pos_cov_xy=nan.copy(), pos_cov_yy=nan.copy(),
        vel_cov_xx=nan.copy(), vel_cov_xy=nan.copy(), vel_cov_yy=nan.copy(),
        acc_cov_xx=d["acc_xx"].astype(f32), acc_cov_xy=d["acc_xy"].astype(f32), acc_cov_yy=d["acc_yy"].astype(f32),
        measured_mask=np.full(n, measured, dtype=np.uint16), derived_mask=der.astype(np.uint16),
    )
    record = np.char.add(np.char.add(np.char.add("track ", tr_i.astype(str)), " state "), st_i.astype(str))
    final = np.lexsort((tracks.track_id.astype(str), ts))
    return tracks.take(final), record[final], ego, n_invalid


def _traffic_lights(scn: Any, log_id: str, t_ns: np.ndarray, where: str) -> tuple[TrafficLightStates, dict]:
    """Lane signal states -> TrafficLightStates; also ``{lane_id: stop_point xyz}`` of every signal lane."""
    dms = scn.dynamic_map_states
    if len(dms) > len(t_ns):
        raise InputError(f"{where}: {len(dms)} dynamic_map_states but only {len(t_ns)} timestamps")
    lanes, states, steps = [], [], []
    stop_points: dict[str, np.ndarray] = {}
    for k, dm in enumerate(dms):
        for ls in dm.lane_states:
            lid = str(ls.lane)
            lanes.append(lid)
            states.append(int(ls.state))
            steps.append(k)
            if lid not in stop_points and ls.HasField("stop_point"):
                p = ls.stop_point
                stop_points[lid] = np.array([p.x, p.y, p.z])
    n = len(lanes)
    src = np.array([_name(LANE_STATE_NAMES, s, "LaneSignalState") for s in states], dtype=object)
    tl = TrafficLightStates(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=t_ns[np.asarray(steps, dtype=np.int64)],
        signal_id=np.array([f"signal_{lid}" for lid in lanes], dtype=object),
        lane_ids=np.array([[lid] for lid in lanes] + [None], dtype=object)[:-1],
        state=np.array([WOMD_LIGHT_MAP.get(s, "unknown") for s in src], dtype=object), source_state=src,
    )
    return tl, stop_points


# --------------------------------------------------------------------------------------- map
def _xyz(points: Any) -> np.ndarray:
    return np.array([(p.x, p.y, p.z) for p in points], dtype=np.float64).reshape(-1, 3)


def womd_map(
    scn: Any, map_id: str, stop_points: dict[str, np.ndarray], *, licence: str, provenance: str,
    sources: list[SourceFile], where: str,
) -> VectorMap:
    """The scenario's map features -> a canonical map (see the module docstring for every rule)."""
    lanes: dict[str, Any] = {}
    boundary_feats: dict[int, tuple[str, np.ndarray]] = {}  # id -> (marking, polyline)
    boundary_src: dict[int, str] = {}
    crosswalks, bumps, stop_signs = [], [], []
    n_driveway = 0
    for f in scn.map_features:
        kind = f.WhichOneof("feature_data")
        if kind == "lane":
            lanes[str(f.id)] = f.lane
        elif kind == "road_line":
            name = _name(ROAD_LINE_NAMES, f.road_line.type, "RoadLineType")
            boundary_feats[int(f.id)] = (WOMD_LINE_MARKING.get(name, "unknown"), _xyz(f.road_line.polyline))
            boundary_src[int(f.id)] = name
        elif kind == "road_edge":
            boundary_feats[int(f.id)] = (MarkingType.CURB.value, _xyz(f.road_edge.polyline))
            boundary_src[int(f.id)] = _name(ROAD_EDGE_NAMES, f.road_edge.type, "RoadEdgeType")
        elif kind == "crosswalk":
            crosswalks.append((str(f.id), _xyz(f.crosswalk.polygon)))
        elif kind == "speed_bump":
            bumps.append((str(f.id), _xyz(f.speed_bump.polygon)))
        elif kind == "stop_sign":
            stop_signs.append((str(f.id), [str(x) for x in f.stop_sign.lane], _xyz([f.stop_sign.position])[0]))
        elif kind == "driveway":
            n_driveway += 1
    if not lanes:
        raise InputError(f"{where}: the scenario map has no lanes")
    ids = sorted(lanes, key=int)
    cls = [_xyz(lanes[i].polyline) for i in ids]
    for lid, cl in zip(ids, cls):
        if len(cl) == 0:
            raise InputError(f"{where}: lane {lid} has an empty polyline")
    warnings: list[str] = []

    # Derived half widths and markings from the boundary segments.
    lines = {fid: shapely.linestrings(p[:, :2]) for fid, (_m, p) in boundary_feats.items() if len(p) >= 2}
    half: dict[str, dict[str, np.ndarray]] = {}
    marking: dict[str, dict[str, tuple[str, str]]] = {}
    for lid, cl in zip(ids, cls):
        lane = lanes[lid]
        half[lid], marking[lid] = {}, {}
        for side, segs in (("left", lane.left_boundaries), ("right", lane.right_boundaries)):
            h = np.full(len(cl), np.nan)
            votes: Counter[tuple[str, str]] = Counter()
            for seg in segs:
                fid = int(seg.boundary_feature_id)
                a, b = max(int(seg.lane_start_index), 0), min(int(seg.lane_end_index), len(cl) - 1)
                if fid not in lines or b < a:
                    continue
                h[a:b + 1] = shapely.distance(shapely.points(cl[a:b + 1, :2]), lines[fid])
                votes[(boundary_feats[fid][0], boundary_src[fid])] += b - a + 1
            half[lid][side] = h
            marking[lid][side] = votes.most_common(1)[0][0] if votes else (MarkingType.VIRTUAL.value, "")
    known = np.concatenate([v[~np.isnan(v)] for d in half.values() for v in d.values()] or [np.zeros(0)])
    default = float(np.median(np.clip(known, *HALF_WIDTH_CLIP_M))) if len(known) else DEFAULT_HALF_WIDTH_M
    lefts, rights = {}, {}
    n_default = 0
    for lid, cl in zip(ids, cls):
        hs = {}
        for side in ("left", "right"):
            h = half[lid][side]
            miss = np.isnan(h)
            n_default += int(miss.sum())
            fill = float(np.median(h[~miss])) if (~miss).any() else default
            hs[side] = np.clip(np.where(miss, fill, h), *HALF_WIDTH_CLIP_M)
        half[lid] = hs
        lefts[lid], rights[lid] = offset_boundaries(cl, hs["left"], hs["right"])
    warnings.append(f"lane boundaries derived by offsetting centrelines ({n_default} of "
                    f"{2 * sum(len(c) for c in cls)} point half-widths defaulted; default {default:.2f} m)")

    # Junction lanes.
    index = {lid: k for k, lid in enumerate(ids)}
    signal_lanes = {lid for lid in stop_points if lid in index}
    dangling_sig = len(stop_points) - len(signal_lanes)
    stop_lanes: dict[str, str] = {}  # lane -> stop sign id (lanes starting at the sign)
    bldr = MapBuilder(map_id)
    dangling_stop = 0
    for sid, lane_list, pos in stop_signs:
        for lid in lane_list:
            if lid not in index:
                dangling_stop += 1
                continue
            cl = cls[index[lid]]
            k, _dist = nearest_index(cl, pos)
            if float(np.hypot(*(cl[0, :2] - pos[:2]))) <= STOP_SIGN_START_M:
                stop_lanes.setdefault(lid, sid)
                k = 0
            bldr.add_road_line(f"stopsign_{sid}_{lid}", "stop",
                               cross_line(cl, k, half[lid]["left"][k], half[lid]["right"][k]),
                               [lid], regulatory_id=f"stopsign_{sid}")
    crossing = crossing_lanes(cls)
    cross_set = {ids[k] for k in np.flatnonzero(crossing)}
    junction = sorted(signal_lanes | set(stop_lanes) | cross_set, key=int)
    clusters = cluster_intersections(junction, [lefts[j] for j in junction], [rights[j] for j in junction])
    inter_of: dict[str, str] = {}
    for iid, poly, members in clusters:
        mset = set(members)
        for lid in members:
            inter_of[lid] = iid
        entries = [m for m in members if not any(str(p) in mset for p in lanes[m].entry_lanes)]
        if mset & signal_lanes:
            control = IntersectionControl.SIGNALIZED.value
        elif mset & set(stop_lanes):
            control = (IntersectionControl.ALL_WAY_STOP.value if entries and all(m in stop_lanes for m in entries)
                       else IntersectionControl.PRIORITY.value)
        else:
            control = IntersectionControl.UNKNOWN.value
        bldr.add_intersection(iid, poly, members, control=control,
                              derivation=IntersectionDerivation.JUNCTION_LANES.value)
    warnings.append(f"intersections derived from junction lanes: {len(signal_lanes)} signal-controlled, "
                    f"{len(stop_lanes)} starting at a stop sign, {len(cross_set)} with crossing centrelines "
                    f"-> {len(junction)} lanes in {len(clusters)} intersections")

    # Lanes.
    dangling = {"successors": 0, "predecessors": 0, "neighbors": 0}
    for lid, cl in zip(ids, cls):
        lane = lanes[lid]
        succ = [str(x) for x in lane.exit_lanes]
        pred = [str(x) for x in lane.entry_lanes]
        ln = [str(nb.feature_id) for nb in lane.left_neighbors]
        rn = [str(nb.feature_id) for nb in lane.right_neighbors]
        dangling["successors"] += sum(x not in index for x in succ)
        dangling["predecessors"] += sum(x not in index for x in pred)
        dangling["neighbors"] += sum(x not in index for x in ln + rn)
        mph = float(lane.speed_limit_mph)
        (lm, lsrc), (rm, rsrc) = marking[lid]["left"], marking[lid]["right"]
        inter = lid in inter_of
        bldr.add_lane(
            lid, centerline=cl, left_boundary=lefts[lid], right_boundary=rights[lid],
            lane_type=WOMD_LANE_TYPE.get(_name(LANE_TYPE_NAMES, lane.type, "LaneType"), "other"),
            left_marking=lm, right_marking=rm, left_marking_source=lsrc, right_marking_source=rsrc,
            successors=succ, predecessors=pred, left_neighbors=ln, right_neighbors=rn,
            turn_direction=turn_direction(cl) if inter else "none", is_intersection=inter,
            intersection_id=inter_of.get(lid), speed_limit_mps=mph * MPH_TO_MPS if mph > 0 else float("nan"),
        )
    for what, count in dangling.items():
        if count:
            warnings.append(f"{count} {what} ids point outside the map (kept)")
    if dangling_stop:
        warnings.append(f"{dangling_stop} stop-sign lane ids point outside the map (no stop line)")
    if dangling_sig:
        warnings.append(f"{dangling_sig} signal lanes are not in the map (states kept, no stop line)")

    # Signals: association and stop lines at the stop points.
    for lid in sorted(signal_lanes, key=int):
        cl = cls[index[lid]]
        k, _d = nearest_index(cl, stop_points[lid])
        line_id = f"signal_{lid}"
        bldr.add_road_line(line_id, "stop", cross_line(cl, k, half[lid]["left"][k], half[lid]["right"][k]), [lid],
                           regulatory_id=line_id)
        bldr.add_traffic_light_lane(line_id, lid, line_id)
        # WOMD controls the junction lane itself; the canonical association also names the approach lanes
        # that end at the stop line (their predecessors), as Lanelet2 maps do.
        for pred in sorted({str(x) for x in lanes[lid].entry_lanes} & set(index), key=int):
            bldr.add_traffic_light_lane(line_id, pred, line_id)

    for cid, poly in crosswalks:
        if len(poly) < 3:
            warnings.append(f"crosswalk {cid}: fewer than 3 points (skipped)")
            continue
        p = Polygon(poly[:, :2])
        if not p.is_valid:
            p = largest_polygon(shapely.make_valid(p))
        if p.is_empty:
            warnings.append(f"crosswalk {cid}: degenerate polygon (skipped)")
            continue
        bldr.add_crosswalk(cid, exterior_ccw(p))
    if bumps:
        cl_lines = linestrings([c for c in cls if len(c) >= 2])
        cl_ids = [lid for lid, c in zip(ids, cls) if len(c) >= 2]
        for bid, poly in bumps:
            if len(poly) < 3:
                warnings.append(f"speed bump {bid}: fewer than 3 points (skipped)")
                continue
            outline = np.vstack([poly[:, :2], poly[:1, :2]])
            hit = shapely.intersects(cl_lines, Polygon(poly[:, :2]).buffer(0))
            bldr.add_road_line(f"speed_bump_{bid}", "speed_bump", outline, [cl_ids[k] for k in np.flatnonzero(hit)])
    if n_driveway:
        warnings.append(f"{n_driveway} driveways not converted (no canonical table)")
    meta = MapMeta(map_id=map_id, frame=FRAME, source_type="waymo_motion_map", licence=licence,
                   provenance=provenance, projection=Projection(kind="none"), sources=sources, warnings=warnings)
    return bldr.build(meta)


# ------------------------------------------------------------------------------------ entry
def scenario_to_canonical(
    rec: ScenarioRecord, *, source: Path, sha256: str, licence: str = LICENCE, provenance: str = ""
) -> tuple[LogData, VectorMap]:
    """One decoded scenario -> (canonical log, its map)."""
    scn = rec.scenario
    where = f"{source}: record {rec.index} at byte offset {rec.offset}"
    sid = scn.scenario_id or f"{source.stem}_{rec.index}"
    log_id = safe_id(f"womd_{sid}")
    prov = "; ".join(x for x in (provenance, f"scenario_id={sid}", f"{source.name} record {rec.index}") if x)
    t_s = np.asarray(scn.timestamps_seconds, dtype=np.float64)
    if len(t_s) == 0:
        raise InputError(f"{where}: scenario {sid} has no timestamps")
    if np.any(np.diff(t_s) <= 0) or not np.all(np.isfinite(t_s)):
        raise InputError(f"{where}: scenario {sid}: timestamps_seconds are not strictly increasing")
    t_ns = np.round(t_s * 1e9).astype(np.int64)
    sources = [SourceFile(path=str(source), sha256=sha256)]
    tracks, record, ego, n_invalid = _tracks_and_ego(scn, log_id, t_ns, where)
    tl, stop_points = _traffic_lights(scn, log_id, t_ns, where)
    vmap = womd_map(scn, log_id, stop_points, licence=licence, provenance=prov, sources=list(sources), where=where)
    rejects = Rejects(log_id)
    tracks = quarantine_tracks(tracks, rejects, source=str(source),
                               record=np.char.add(f"record {rec.index} ", record.astype(str)))
    notes = [f"{n_invalid} invalid states (valid=false) not converted",
             f"current_time_index={int(scn.current_time_index)}",
             "acceleration: local quadratic fit on positions, k=3; velocity measured",
             f"sdc_track_index={int(scn.sdc_track_index)} -> ego"]
    if len(scn.tracks_to_predict):
        notes.append("tracks_to_predict: " + ", ".join(
            f"{scn.tracks[p.track_index].id}" for p in scn.tracks_to_predict if 0 <= p.track_index < len(scn.tracks)))
    if rec.unknown_fields:
        notes.append("unknown proto fields skipped: " + ", ".join(f"{k} x{v}" for k, v in rec.unknown_fields.items()))
    meta = LogMeta(
        log_id=log_id, map_id=vmap.meta.map_id, frame=FRAME, source_type=SOURCE_TYPE, licence=licence,
        provenance=prov, sources=sources, t_start_ns=int(t_ns[0]), t_end_ns=int(t_ns[-1]), notes=notes,
    )
    return LogData(meta=meta, tracks=tracks, ego=ego, traffic_lights=tl, rejects=rejects), vmap


def iter_waymo_motion(
    path: Path | str, *, licence: str = LICENCE, provenance: str = ""
) -> Iterator[tuple[LogData, VectorMap]]:
    """Yield (log, map) per scenario of a WOMD TFRecord file, in record order, one scenario in memory at a
    time (a release shard holds hundreds).

    Raises:
        TFRecordError: bad checksum or cut record (file, record index, byte offset).
        InputError: undecodable proto, wrong wire type, inconsistent scenario.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such TFRecord file")
    digest = sha256_file(path)
    for rec in read_scenarios(path):
        yield scenario_to_canonical(rec, source=path, sha256=digest, licence=licence, provenance=provenance)


def ingest_waymo_motion(
    path: Path | str, *, licence: str = LICENCE, provenance: str = ""
) -> list[tuple[LogData, VectorMap]]:
    """Every scenario of a WOMD TFRecord file as (log, map) pairs (see :func:`iter_waymo_motion`)."""
    return list(iter_waymo_motion(path, licence=licence, provenance=provenance))


def is_womd_tfrecord(path: Path) -> bool:
    """A file named ``*.tfrecord`` or ``*.tfrecord-NNNNN-of-NNNNN`` (the WOMD release names)."""
    name = Path(path).name
    return name.endswith(".tfrecord") or ".tfrecord-" in name


__all__ = [
    "FRAME", "LICENCE", "WOMD_CLASS_MAP", "WOMD_LANE_TYPE", "WOMD_LIGHT_MAP", "WOMD_LINE_MARKING", "ScenarioRecord",
    "ingest_waymo_motion", "is_womd_tfrecord", "iter_waymo_motion", "read_scenarios", "scenario_to_canonical",
    "state_columns", "state_columns_protobuf", "womd_map",
]

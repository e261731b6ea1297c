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
      fit on positions of :func:`rotr_data.adapters.kinematics.smoothed_derivatives` (k = 3, actual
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
      width is the planar distance to that feature's polyline (where ranges overlap, the later segment in the
      file names it; clipped to [0.75, 3.0] m); points without one take the median of their lane side's
      measured half widths, else the median of all (clipped) ones, else 1.8 m. The boundary is the
      centreline offset by it along the normal (central-difference tangents).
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

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.adapters.derived_map import DEFAULT_HALF_WIDTH_M, cluster_intersections, crossing_lanes
from rotr_data.adapters.kinematics import smoothed_derivatives
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest
from rotr_data.adapters.womd_names import WOMD_LIGHT_MAP
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle
from rotr_data.canonical.enums import FieldFlag, IntersectionControl, IntersectionDerivation, MarkingType
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, MapMeta, Projection, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError
from rotr_data.formats.tfrecord import iter_records
from rotr_data.formats.womd import (
    decode_points,
    flatten_encodings,
    parse_scenario,
    points_xyz,
    repeated_encodings,
    scenario_encodings,
    scenario_pb2,
)
from rotr_data.geometry.distance import point_polyline_distances
from rotr_data.geometry.polygon import exterior_ccw, largest_polygon, linestrings
from rotr_data.geometry.polyline import nearest_index, packed_turn_directions, packed_unit_normals
from rotr_data.geometry.ragged import expand_ranges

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
    payload: bytes = b""
    """The record's bytes (the serialized ``Scenario``), for :func:`rotr_data.formats.womd.scenario_encodings`."""


def read_scenarios(path: Path | str) -> Iterator[ScenarioRecord]:
    """Decode every record of a WOMD TFRecord file (checksums verified; see the module docstring)."""
    for rec in iter_records(path):
        scn, unknown = parse_scenario(rec.data, where=f"{path}: record {rec.index} at byte offset {rec.offset}")
        yield ScenarioRecord(rec.index, rec.offset, scn, unknown, rec.data)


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
# The invalid states of the published files carry only center_z and valid = false: 11 bytes.
_INVALID_STATE_SIZE = 11
_INVALID_TAGS = ((4 << 3) | 1, (11 << 3) | 0)


def state_columns(
    scn: Any, where: str, encodings: Any = None
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """All ``ObjectState`` fields as flat ``(T * S,)`` columns (track-major), plus each state's track and
    step index.

    Fast path (columnar): every state's encoding comes from ``encodings`` (the record's
    :func:`rotr_data.formats.womd.scenario_encodings`) or else from
    :func:`rotr_data.formats.womd.repeated_encodings` (each Track re-serialized and parsed into a shadow
    message, in C); the fully populated 59-byte states are read at once through a numpy structured dtype
    after checking every field tag, and the 11-byte invalid states of the published files (``center_z``,
    then ``valid = false``) are recognised from their tags. States of any other layout (other fields set,
    unknown fields) are parsed by protobuf one by one; of an invalid state only ``valid`` is read (the rest
    is zeros and never becomes a row). The two paths are cross-checked in the tests
    (:func:`state_columns_protobuf`). Raises :class:`InputError` when a track's state count differs from
    the number of timestamps.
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
    entries, _offsets = _state_encodings(scn, encodings)  # track-major, n_t per track (checked above)
    size = np.fromiter(map(len, entries), dtype=np.int64, count=n)
    is_full = size == _PACKED_STATE.itemsize
    fast = np.flatnonzero(is_full)
    slow = np.ones(n, dtype=bool)
    if len(fast):
        # The 59-byte encodings joined back to back are an array of the structured dtype (zero copy).
        rec = np.frombuffer(b"".join(itertools.compress(entries, is_full.tolist())), dtype=_PACKED_STATE)
        ok = np.all(np.stack([rec[f]["tag"] for f in _STATE_FIELDS], axis=1) == _PACKED_TAGS, axis=1)
        for f in _STATE_FIELDS:
            cols[f][fast[ok]] = rec[f]["v"][ok]
        slow[fast[ok]] = False
    # (0x21, center_z, 0x58, 0x00): exactly center_z and valid = false; never a row, nothing else to read.
    is_short = size == _INVALID_STATE_SIZE
    if is_short.any():
        raw = np.frombuffer(b"".join(itertools.compress(entries, is_short.tolist())), dtype=np.uint8).reshape(-1, 11)
        slow[np.flatnonzero(is_short)[(raw[:, 0] == _INVALID_TAGS[0]) & (raw[:, 9] == _INVALID_TAGS[1])
                                      & (raw[:, 10] == 0)]] = False
    # Everything else through protobuf; a state that is not valid is never a row, so its other fields
    # (zeros) are not read.
    for r in np.flatnonzero(slow).tolist():
        st = scenario_pb2.ObjectState.FromString(entries[r])
        if st.valid:
            for f in _STATE_FIELDS:
                cols[f][r] = getattr(st, f)
    track_index = np.repeat(np.arange(len(tracks)), n_t)
    step = np.tile(np.arange(n_t), len(tracks))
    return cols, track_index, step


def _state_encodings(scn: Any, encodings: Any) -> tuple[list[bytes], np.ndarray]:
    """Every state's encoding, track-major: from the record's shadow parse when given and consistent (same
    track and state counts), else by re-serializing the tracks."""
    if encodings is not None and len(encodings.tracks) == len(scn.tracks):
        entries, offsets = flatten_encodings([tr.states for tr in encodings.tracks])
        if np.array_equal(np.diff(offsets), [len(tr.states) for tr in scn.tracks]):
            return entries, offsets
    return repeated_encodings(list(scn.tracks), "states")


def state_columns_protobuf(scn: Any) -> dict[str, np.ndarray]:
    """Reference for :func:`state_columns`: every field of every state through protobuf accessors."""
    states = [st for tr in scn.tracks for st in tr.states]
    return {f: np.array([getattr(s, f) for s in states], dtype=_STATE_DTYPES[f]) for f in _STATE_FIELDS}


def _tracks_and_ego(
    scn: Any, log_id: str, t_ns: np.ndarray, where: str, record_prefix: str = "", encodings: Any = None
) -> tuple[Tracks, np.ndarray, EgoPoses, int]:
    """Valid states -> Tracks (canonical order) with record locators (``f"{record_prefix}track <i> state
    <k>"``), the SDC -> EgoPoses; plus the number of invalid states skipped."""
    cols, ti, step = state_columns(scn, where, encodings)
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
    # Locators from one string per track and one per step (concatenated per row by numpy's object add):
    # the same strings as formatting every row, at a tenth of the cost.
    by_track = np.array([f"{record_prefix}track {i} state " for i in range(len(scn.tracks))], dtype=object)
    by_step = np.array([str(k) for k in range(len(t_ns))], dtype=object)
    record = by_track[tr_i] + by_step[st_i]
    # Canonical order (timestamp, track_id string): the ids' sorted ranks order like the strings themselves.
    _u, id_rank = np.unique(ids.astype(str), return_inverse=True)
    final = np.lexsort((id_rank[tr_i], ts))
    return tracks.take(final), record[final], ego, n_invalid


def _traffic_lights(scn: Any, log_id: str, t_ns: np.ndarray, where: str) -> tuple[TrafficLightStates, dict]:
    """Lane signal states -> TrafficLightStates; also ``{lane_id: stop_point xyz}`` of every signal lane."""
    dms = scn.dynamic_map_states
    if len(dms) > len(t_ns):
        raise InputError(f"{where}: {len(dms)} dynamic_map_states but only {len(t_ns)} timestamps")
    # Columnar: the lane and state of every (step, lane state) row in one pass, then names per distinct value.
    rows = [ls for dm in dms for ls in dm.lane_states]
    steps = np.repeat(np.arange(len(dms)), [len(dm.lane_states) for dm in dms])
    lane_u, first, lane_code = np.unique(np.array([ls.lane for ls in rows], dtype=np.int64), return_index=True,
                                         return_inverse=True)
    lane_str = np.array([str(v) for v in lane_u.tolist()], dtype=object)
    lanes = lane_str[lane_code]
    state_u, state_code = np.unique(np.array([ls.state for ls in rows], dtype=np.int64), return_inverse=True)
    src_u = np.array([_name(LANE_STATE_NAMES, v, "LaneSignalState") for v in state_u.tolist()], dtype=object)
    src = src_u[state_code]
    # The first stop point given for each lane (almost always on the lane's first row).
    stop_points: dict[str, np.ndarray] = {}
    for code, r0 in enumerate(first.tolist()):
        cand = [r0] if rows[r0].HasField("stop_point") else np.flatnonzero(lane_code == code).tolist()
        for r in cand:
            if rows[r].HasField("stop_point"):
                p = rows[r].stop_point
                stop_points[str(lane_str[code])] = np.array([p.x, p.y, p.z])
                break
    n = len(rows)
    signal_u = np.array([f"signal_{v}" for v in lane_str], dtype=object)
    state_u_map = np.array([WOMD_LIGHT_MAP.get(v, "unknown") for v in src_u], dtype=object)
    tl = TrafficLightStates(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=t_ns[steps],
        signal_id=signal_u[lane_code],
        lane_ids=np.array([[lid] for lid in lanes] + [None], dtype=object)[:-1],
        state=state_u_map[state_code], source_state=src,
    )
    return tl, stop_points


# --------------------------------------------------------------------------------------- map
def _points(messages: list[Any], field: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rotr_data.formats.womd.points_xyz` of messages of possibly different types (road lines and
    road edges), in the given order."""
    kinds = [m.DESCRIPTOR.full_name for m in messages]
    if len(set(kinds)) <= 1:
        return points_xyz(messages, field)
    xyz = [np.zeros((0, 3))] * len(messages)
    for kind in dict.fromkeys(kinds):
        idx = [i for i, k in enumerate(kinds) if k == kind]
        pts, off = points_xyz([messages[i] for i in idx], field)
        for j, i in enumerate(idx):
            xyz[i] = pts[off[j]:off[j + 1]]
    counts = np.array([len(p) for p in xyz], dtype=np.int64)
    return np.concatenate(xyz), np.r_[0, np.cumsum(counts)]


def _group_medians(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """``np.median`` of ``values`` within each group ``0 .. n_groups - 1`` (NaN for an empty group), from one
    sort instead of one call per group; the same values (the middle one, or the mean of the middle two)."""
    # By value, then stably by group: numpy radix-sorts 16-bit keys, several times faster than a lexsort.
    by_value = np.argsort(values)
    key = group[by_value].astype(np.int16 if n_groups <= np.iinfo(np.int16).max else np.int64)
    v = values[by_value[np.argsort(key, kind="stable")]]
    count = np.bincount(group, minlength=n_groups)
    start = np.cumsum(count) - count
    med = np.full(n_groups, np.nan)
    has = count > 0
    lo, hi = (start + (count - 1) // 2)[has], (start + count // 2)[has]
    med[has] = (v[lo] + v[hi]) / 2  # odd count: lo == hi and (a + a) / 2 == a exactly
    return med


def womd_map(
    scn: Any, map_id: str, stop_points: dict[str, np.ndarray], *, licence: str, provenance: str,
    sources: list[SourceFile], where: str, encodings: Any = None,
) -> VectorMap:
    """The scenario's map features -> a canonical map (see the module docstring for every rule).

    Columnar over all lanes (one map per scenario, so this runs once per record): polylines are read packed
    (from ``encodings``, the record's :func:`rotr_data.formats.womd.scenario_encodings`, when given, else
    by :func:`rotr_data.formats.womd.points_xyz`); half widths, normals and boundaries are computed for every
    centreline point at once; per-lane medians come from one sort; lanes go to the builder as one block.
    """
    lanes: dict[str, Any] = {}
    lane_at: dict[str, int] = {}  # lane id -> index in scn.map_features
    boundary_feats: dict[int, tuple[str, str, Any, int]] = {}  # id -> (marking, source name, message, index)
    crosswalks: list[tuple[str, Any, int]] = []
    bumps: list[tuple[str, Any, int]] = []
    stop_signs: list[tuple[str, list[str], np.ndarray]] = []
    n_driveway = 0
    kinds = [f.WhichOneof("feature_data") for f in scn.map_features]
    for i, (f, kind) in enumerate(zip(scn.map_features, kinds)):
        if kind == "lane":
            lanes[str(f.id)], lane_at[str(f.id)] = f.lane, i
        elif kind == "road_line":
            name = _name(ROAD_LINE_NAMES, f.road_line.type, "RoadLineType")
            boundary_feats[int(f.id)] = (WOMD_LINE_MARKING.get(name, "unknown"), name, f.road_line, i)
        elif kind == "road_edge":
            boundary_feats[int(f.id)] = (MarkingType.CURB.value, _name(ROAD_EDGE_NAMES, f.road_edge.type,
                                                                       "RoadEdgeType"), f.road_edge, i)
        elif kind == "crosswalk":
            crosswalks.append((str(f.id), f.crosswalk, i))
        elif kind == "speed_bump":
            bumps.append((str(f.id), f.speed_bump, i))
        elif kind == "stop_sign":
            p = f.stop_sign.position
            stop_signs.append((str(f.id), [str(x) for x in f.stop_sign.lane],
                               np.array([p.x, p.y, p.z], dtype=np.float64)))
        elif kind == "driveway":
            n_driveway += 1
    if not lanes:
        raise InputError(f"{where}: the scenario map has no lanes")
    shadow = encodings.map_features if encodings is not None else None
    if shadow is not None and len(shadow) != len(scn.map_features):
        shadow = None

    def read_points(messages: list[Any], at: list[int], field: str) -> tuple[np.ndarray, np.ndarray]:
        """Packed points of ``messages`` (features ``at``): from the shadow parse when it agrees with the
        parsed messages (same point count each; a feature of another kind in the shadow has none), else by
        re-serializing them."""
        if shadow is not None:
            per = [getattr(getattr(shadow[i], kinds[i]), field) for i in at]
            if [len(x) for x in per] == [len(getattr(m, field)) for m in messages]:
                return decode_points(*flatten_encodings(per))
        return _points(messages, field)

    ids = sorted(lanes, key=int)
    lane_msgs = [lanes[i] for i in ids]
    # All centrelines packed; lane k owns cl_off[k]:cl_off[k+1].
    cl_xyz, cl_off = read_points(lane_msgs, [lane_at[i] for i in ids], "polyline")
    n_pts = np.diff(cl_off)
    empty = np.flatnonzero(n_pts == 0)
    if len(empty):
        raise InputError(f"{where}: lane {ids[int(empty[0])]} has an empty polyline")
    bounds = list(zip(cl_off[:-1].tolist(), cl_off[1:].tolist()))
    cls = [cl_xyz[a:b] for a, b in bounds]
    n_lanes, n_cl = len(ids), len(cl_xyz)
    warnings: list[str] = []

    # Derived half widths and markings from the boundary segments. Per (side, centreline point): the last
    # segment covering it names the feature it is measured to (later segments overwrite earlier ones).
    fids = list(boundary_feats)
    line_xyz, line_off = read_points([boundary_feats[fid][2] for fid in fids], [boundary_feats[fid][3] for fid in fids],
                                     "polyline")
    line_of = {fid: k for k, fid in enumerate(fids) if line_off[k + 1] - line_off[k] >= 2}
    # One row per boundary segment, in file order: (lane, side, feature, first and last centreline index).
    seg_rows = np.array([(k, side, seg.boundary_feature_id, seg.lane_start_index, seg.lane_end_index)
                         for k, ln in enumerate(lane_msgs)
                         for side, segs in ((0, ln.left_boundaries), (1, ln.right_boundaries)) for seg in segs],
                        dtype=np.int64).reshape(-1, 5)
    s_lane, s_side = seg_rows[:, 0], seg_rows[:, 1]
    s_first, s_last = np.maximum(seg_rows[:, 3], 0), np.minimum(seg_rows[:, 4], n_pts[s_lane] - 1)
    s_line = np.array([line_of.get(fid, -1) for fid in seg_rows[:, 2].tolist()], dtype=np.int64)
    use = np.flatnonzero((s_line >= 0) & (s_last >= s_first))  # segments naming a polyline, non-empty range
    s_count = s_last[use] - s_first[use] + 1
    covering = np.full(2 * n_cl, -1, dtype=np.int64)  # side-major: left half widths, then right ones
    owner, covered = expand_ranges(s_side[use] * n_cl + cl_off[s_lane[use]] + s_first[use], s_count)
    np.maximum.at(covering, covered, use[owner])  # the later segment wins where ranges overlap
    # Markings: per lane side, the (marking, source name) pair covering the most points, the first one met
    # on a tie (as Counter.most_common); no segment -> virtual.
    pair_code: dict[tuple[str, str], int] = {}
    s_pair = np.array([pair_code.setdefault(boundary_feats[fid][:2], len(pair_code))
                       for fid in seg_rows[use, 2].tolist()], dtype=np.int64)
    marking = np.full((2 * n_lanes, 2), None, dtype=object)  # row 2 * lane + side: (marking, source name)
    marking[:] = (MarkingType.VIRTUAL.value, "")
    if len(use):
        n_pairs = len(pair_code)
        key, inv = np.unique((s_lane[use] * 2 + s_side[use]) * n_pairs + s_pair, return_inverse=True)
        first = np.full(len(key), len(use))
        np.minimum.at(first, inv, np.arange(len(use)))
        order = np.lexsort((first, -np.bincount(inv, weights=s_count), key // n_pairs))
        group = key[order] // n_pairs
        top = order[np.r_[True, group[1:] != group[:-1]]]
        pairs = np.empty((n_pairs, 2), dtype=object)
        pairs[:] = list(pair_code)
        marking[key[top] // n_pairs] = pairs[key[top] % n_pairs]
    half = np.full(2 * n_cl, np.nan)
    measured = np.flatnonzero(covering >= 0)
    if len(measured):
        half[measured] = point_polyline_distances(cl_xyz[measured % n_cl, :2], s_line[covering[measured]],
                                                  line_xyz, line_off)
    miss = np.isnan(half)
    known = half[~miss]
    default = float(np.median(np.clip(known, *HALF_WIDTH_CLIP_M))) if len(known) else DEFAULT_HALF_WIDTH_M
    group = np.tile(np.repeat(np.arange(n_lanes), n_pts), 2) + np.repeat([0, n_lanes], n_cl)  # side * L + lane
    fill = _group_medians(known, group[~miss], 2 * n_lanes)
    fill = np.where(np.isnan(fill), default, fill)
    half = np.clip(np.where(miss, fill[group], half), *HALF_WIDTH_CLIP_M)
    half_l, half_r = half[:n_cl], half[n_cl:]
    n_default = int(miss.sum())
    normals = packed_unit_normals(cl_xyz, cl_off)
    left, right = cl_xyz.copy(), cl_xyz.copy()
    left[:, :2] += normals * half_l[:, None]
    right[:, :2] -= normals * half_r[:, None]
    warnings.append(f"lane boundaries derived by offsetting centrelines ({n_default} of "
                    f"{2 * n_cl} point half-widths defaulted; default {default:.2f} m)")

    def stop_line(lane_k: int, point_k: int) -> np.ndarray:
        """:func:`cross_line` at centreline point ``point_k`` of lane ``lane_k`` (same arithmetic)."""
        i = bounds[lane_k][0] + point_k
        p, nrm = cl_xyz[i, :2], normals[i]
        return np.stack([p - nrm * half_r[i], p + nrm * half_l[i]])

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
            bldr.add_road_line(f"stopsign_{sid}_{lid}", "stop", stop_line(index[lid], k), [lid],
                               regulatory_id=f"stopsign_{sid}")
    crossing = crossing_lanes(cls)
    cross_set = {ids[k] for k in np.flatnonzero(crossing)}
    junction = sorted(signal_lanes | set(stop_lanes) | cross_set, key=int)
    jk = [index[j] for j in junction]
    clusters = cluster_intersections(junction, [left[slice(*bounds[k])] for k in jk],
                                     [right[slice(*bounds[k])] for k in jk])
    inter_of: dict[str, str] = {}
    controls: list[str] = []
    for iid, _poly, members in clusters:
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
        controls.append(control)
    # One columnar block: the polygons go straight into Arrow (see MapBuilder.add_intersections).
    bldr.add_intersections([c[0] for c in clusters], [c[1] for c in clusters], [c[2] for c in clusters],
                           control=controls, derivation=[IntersectionDerivation.JUNCTION_LANES.value] * len(clusters))
    warnings.append(f"intersections derived from junction lanes: {len(signal_lanes)} signal-controlled, "
                    f"{len(stop_lanes)} starting at a stop sign, {len(cross_set)} with crossing centrelines "
                    f"-> {len(junction)} lanes in {len(clusters)} intersections")

    # Lanes, as one columnar block.
    succ = [list(map(str, ln.exit_lanes)) for ln in lane_msgs]
    pred = [list(map(str, ln.entry_lanes)) for ln in lane_msgs]
    left_nb = [[str(nb.feature_id) for nb in ln.left_neighbors] for ln in lane_msgs]
    right_nb = [[str(nb.feature_id) for nb in ln.right_neighbors] for ln in lane_msgs]
    dangling = {"successors": sum(x not in index for v in succ for x in v),
                "predecessors": sum(x not in index for v in pred for x in v),
                "neighbors": sum(x not in index for v in left_nb + right_nb for x in v)}
    mph = np.array([ln.speed_limit_mph for ln in lane_msgs], dtype=np.float64)
    lane_types = [ln.type for ln in lane_msgs]
    lane_type_of = {t: WOMD_LANE_TYPE.get(_name(LANE_TYPE_NAMES, t, "LaneType"), "other") for t in set(lane_types)}
    is_inter = np.array([lid in inter_of for lid in ids], dtype=bool)
    bldr.add_lanes(
        ids, centerline=(cl_xyz, cl_off), left_boundary=(left, cl_off), right_boundary=(right, cl_off),
        lane_type=[lane_type_of[t] for t in lane_types],
        left_marking=marking[0::2, 0], right_marking=marking[1::2, 0],
        left_marking_source=marking[0::2, 1], right_marking_source=marking[1::2, 1],
        successors=succ, predecessors=pred, left_neighbors=left_nb, right_neighbors=right_nb,
        turn_direction=np.where(is_inter, packed_turn_directions(cl_xyz, cl_off), "none"),
        is_intersection=is_inter, intersection_id=[inter_of.get(lid) for lid in ids],
        speed_limit_mps=np.where(mph > 0, mph * MPH_TO_MPS, np.nan),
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
        k, _d = nearest_index(cls[index[lid]], stop_points[lid])
        line_id = f"signal_{lid}"
        bldr.add_road_line(line_id, "stop", stop_line(index[lid], k), [lid], regulatory_id=line_id)
        bldr.add_traffic_light_lane(line_id, lid, line_id)
        # WOMD controls the junction lane itself; the canonical association also names the approach lanes
        # that end at the stop line (their predecessors), as Lanelet2 maps do.
        for p in sorted({str(x) for x in lanes[lid].entry_lanes if str(x) in index}, key=int):
            bldr.add_traffic_light_lane(line_id, p, line_id)

    cw_xyz, cw_off = read_points([m for _c, m, _i in crosswalks], [i for _c, _m, i in crosswalks], "polygon")
    for (cid, _m, _i), a, b in zip(crosswalks, cw_off[:-1], cw_off[1:]):
        poly = cw_xyz[a:b]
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
        # Centreline bounding boxes first: only lanes whose box meets the bump's are tested exactly.
        cl_lo = np.minimum.reduceat(cl_xyz[:, :2], cl_off[:-1], axis=0)
        cl_hi = np.maximum.reduceat(cl_xyz[:, :2], cl_off[:-1], axis=0)
        bump_xyz, bump_off = read_points([m for _b, m, _i in bumps], [i for _b, _m, i in bumps], "polygon")
        for (bid, _m, _i), a, b in zip(bumps, bump_off[:-1], bump_off[1:]):
            poly = bump_xyz[a:b]
            if len(poly) < 3:
                warnings.append(f"speed bump {bid}: fewer than 3 points (skipped)")
                continue
            outline = np.vstack([poly[:, :2], poly[:1, :2]])
            area = Polygon(poly[:, :2]).buffer(0)
            x0, y0, x1, y1 = area.bounds if not area.is_empty else (np.nan,) * 4
            near = np.flatnonzero((n_pts >= 2) & (cl_lo[:, 0] <= x1) & (cl_hi[:, 0] >= x0)
                                  & (cl_lo[:, 1] <= y1) & (cl_hi[:, 1] >= y0))
            hit = near[shapely.intersects(linestrings([cls[k] for k in near.tolist()]), area)] if len(near) else near
            bldr.add_road_line(f"speed_bump_{bid}", "speed_bump", outline, [ids[k] for k in hit.tolist()])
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
    # One shadow parse of the record's bytes gives every state and map point encoding (no re-serializing).
    encodings = scenario_encodings(rec.payload) if rec.payload else None
    tracks, record, ego, n_invalid = _tracks_and_ego(scn, log_id, t_ns, where, record_prefix=f"record {rec.index} ",
                                                     encodings=encodings)
    tl, stop_points = _traffic_lights(scn, log_id, t_ns, where)
    vmap = womd_map(scn, log_id, stop_points, licence=licence, provenance=prov, sources=list(sources), where=where,
                    encodings=encodings)
    rejects = Rejects(log_id)
    tracks = quarantine_tracks(tracks, rejects, source=str(source),
                               record=record)
    notes = [f"{n_invalid} invalid states (valid=false) not converted",
             f"current_time_index={int(scn.current_time_index)}",
             "acceleration: causal local quadratic fit on positions, 15 samples (k=3); velocity measured",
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


# ------------------------------------------------------------------------------------------ adapter
def _ingest(req: IngestRequest) -> Iterator[Ingested]:
    """Written one scenario at a time: a WOMD shard holds hundreds."""
    n = 0
    for log, vmap in iter_waymo_motion(req.path, licence=req.licence, provenance=req.provenance):
        n += 1
        yield Ingested(log=log, map=vmap)
    if not n:
        raise InputError(f"{req.path}: TFRecord file holds no records")


def _files(entries: Sequence[Path]) -> list[Path]:
    return [q for q in entries if q.is_file() and is_womd_tfrecord(q)]


def _expand(p: Path) -> list[Path]:
    if not p.is_dir():
        return [p]
    files = _files(sorted(p.rglob("*")))
    if not files:
        raise InputError(f"{p}: no *.tfrecord files found for source type waymo-motion")
    return files


ADAPTER = Adapter(
    # A file named as INPUT with .tfrecord anywhere in its name; in folders, the release names only.
    name="waymo-motion", detect=lambda p: p.is_file() and ".tfrecord" in p.name,
    detect_rule="`*.tfrecord`, `*.tfrecord-NNNNN-of-NNNNN` (WOMD scenario protos; a log and a map per scenario)",
    recipe="waymo_motion", licence="Waymo Open Dataset License for Non-Commercial Use", ingest=_ingest,
    extra="waymo", requires=("google.protobuf", "google_crc32c"), expand=_expand,
    find=lambda folder, entries: _files(entries), many_logs=True,
)

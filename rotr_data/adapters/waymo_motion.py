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

from rotr_data.adapters.kinematics import grid_rows
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest, files_below
from rotr_data.adapters.womd_map import FRAME, WOMD_LANE_TYPE, WOMD_LINE_MARKING, womd_map
from rotr_data.adapters.womd_names import WOMD_LIGHT_MAP
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError
from rotr_data.formats.tfrecord import iter_records
from rotr_data.formats.womd import (
    enum_name,
    enum_names,
    flatten_encodings,
    parse_scenario,
    repeated_encodings,
    scenario_encodings,
    scenario_pb2,
)

SOURCE_TYPE = "waymo_motion"
LICENCE = "Waymo Open Dataset License for Non-Commercial Use"

OBJECT_TYPE_NAMES = enum_names(scenario_pb2.ObjectType)
LANE_STATE_NAMES = enum_names(scenario_pb2.LaneSignalState)

WOMD_CLASS_MAP: dict[str, str] = {
    "TYPE_VEHICLE": "vehicle", "TYPE_PEDESTRIAN": "pedestrian", "TYPE_CYCLIST": "cyclist",
    "TYPE_OTHER": "unknown", "TYPE_UNSET": "unknown",
}
"""WOMD object type name -> canonical class (other values: "" = quarantined)."""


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
    types = np.array([enum_name(OBJECT_TYPE_NAMES, tr.object_type, "ObjectType") for tr in scn.tracks], dtype=object)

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
    tr_i, st_i, ts, x, y, d = grid_rows(rows, ti, step, t_ns, cols["center_x"], cols["center_y"])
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
    src_u = np.array([enum_name(LANE_STATE_NAMES, v, "LaneSignalState") for v in state_u.tolist()], dtype=object)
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


ADAPTER = Adapter(
    # A file named as INPUT with .tfrecord anywhere in its name; in folders, the release names only.
    name="waymo-motion", detect=lambda p: p.is_file() and ".tfrecord" in p.name,
    detect_rule="`*.tfrecord`, `*.tfrecord-NNNNN-of-NNNNN` (WOMD scenario protos; a log and a map per scenario)",
    recipe="waymo_motion", licence="Waymo Open Dataset License for Non-Commercial Use", ingest=_ingest,
    extra="waymo", requires=("google.protobuf", "google_crc32c"),
    expand=files_below("waymo-motion", "*.tfrecord", lambda p: _files(sorted(p.rglob("*")))),
    find=lambda folder, entries: _files(entries), many_logs=True,
)

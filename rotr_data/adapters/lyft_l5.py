"""Lyft Level 5 Prediction (l5kit zarr v2) -> canonical logs, one per scene.

Input layout (l5kit's)::

    <root>/meta.json                   world_to_ecef (4x4), ecef_to_aerial (4x4)
    <root>/<name>.zarr/                zarr v2 group (``.zgroup``, ``.zattrs``: format_version, labels)
                       scenes/         frame_index_interval [start, end), host, start_time, end_time
                       frames/         timestamp (ns, Unix), agent_index_interval, traffic_light_faces_index_interval,
                                       ego_translation (3,), ego_rotation (3, 3)
                       agents/         centroid (2,), extent (3,), yaw, velocity (2,), track_id,
                                       label_probabilities (17,)
                       traffic_light_faces/  face_id, traffic_light_id, traffic_light_face_status (3,)

(``meta.json`` is looked for beside the ``.zarr`` folder and one level up.) Read with the ``zarr`` package,
version 2 (``zarr>=2.18,<3``: zarr 3.1 cannot open these stores, whose structured dtypes have sub-array
fields). Every array is checked for missing chunks first: zarr v2 would silently return the fill value
for them, so a missing chunk is an :class:`InputError` naming the array, the chunk and its rows. A chunk
that fails to decompress is an InputError naming the same.

Frame and time
    Positions are in l5kit's metric *world* frame; ``meta.json``'s ``world_to_ecef`` ties it to the earth.
    The canonical frame is ``lyft_l5/world_<sha256(world_to_ecef)[:8]>`` (every scene of one world shares
    it), and the world origin's WGS84 lat/lon/height (pyproj, EPSG:4978 -> EPSG:4979) goes into the log's
    notes. Timestamps are ``frames.timestamp`` (ns since the Unix epoch): ``scenes.start_time`` /
    ``end_time`` are known to be wrong (in the sample they do not bracket the frames) and are ignored. Each
    agent row takes the timestamp of the frame whose ``agent_index_interval`` holds it.

One log per scene: ``lyft_<zarr stem>_<scene index, 5 digits>``; track ids are unique only within a scene.

Measured vs derived
    * measured: ``centroid`` (x, y), ``yaw``, ``velocity`` (vx, vy), ``extent`` (length, width, height),
      and the existence / class confidence (the winning label probability).
    * derived: acceleration (+ covariance) by the local quadratic fit of
      :func:`rotr_data.adapters.kinematics.smoothed_derivatives` (k = 3); the ego velocity by the same fit.
    * unknown (NaN): agent z, position and velocity covariance.

Classes: label = argmax of ``label_probabilities`` over the 17 ``.zattrs`` labels; ``source_label`` keeps
    that label's name. When its probability is below :data:`LABEL_THRESHOLD` (0.5) the class is ``unknown``
    (the label is not trusted). Mapping (names without the ``PERCEPTION_LABEL_`` prefix): CAR, VAN,
    EMERGENCY_VEHICLE, OTHER_VEHICLE -> vehicle; BUS, TRUCK, TRAM -> bus_truck; MOTORCYCLE, MOTORCYCLIST ->
    motorcyclist; BICYCLE, CYCLIST -> cyclist; PEDESTRIAN -> pedestrian; NOT_SET, UNKNOWN, DONTCARE, ANIMAL,
    AVRESEARCH_LABEL_DONTCARE -> unknown. A label name outside this list maps to ``""`` (quarantined).

Ego: one row per frame from ``ego_translation`` and ``ego_rotation`` (world <- ego), quaternion from the
    rotation matrix; the ego is not in ``agents``.

Traffic lights: one row per (frame, ``traffic_light_id``). ``traffic_light_face_status`` is one-hot
    [ACTIVE, INACTIVE, UNKNOWN]. Which colour a face shows is defined only by the semantic map, so without
    one the canonical ``state`` is ``unknown``; ``source_state`` lists the faces, e.g.
    ``active:OD0J;unknown:vuem,9bGo``. ``lane_ids`` is empty (no map association).

Map: the Lyft semantic map (protobuf) is not read; the shared sample has none. A log without a map is
    ingested with ``map_id = ""``; the events stage then rejects its candidates with the counted funnel
    reason ``no_map``. ``rotr-data build … --map MAP.osm`` gives a Lanelet2 map instead, which must be
    expressed in the same world frame (``local_x``/``local_y`` node tags); the log then takes that map's id and
    frame.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyproj

from rotr_data.adapters.kinematics import ACCELERATION_KEYS, RowLocator, smoothed_derivatives
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest, detected_below
from rotr_data.canonical.containers import (
    EgoPoses,
    Tracks,
    TrafficLightStates,
    full_object,
    wrap_angle,
    yaw_from_quaternion,
)
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, safe_id
from rotr_data.columnar import sorted_codes
from rotr_data.errors import InputError

from .lyft_l5_zarr import ARRAYS, check_chunks, check_intervals, is_lyft_zarr, open_group, read_rows, zarr_digest

SOURCE_TYPE = "lyft_l5"
LABEL_THRESHOLD = 0.5
"""Minimum probability of the argmax label for it to set the class; below it the class is ``unknown``."""

LYFT_CLASS_MAP: dict[str, str] = {
    **{f"PERCEPTION_LABEL_{k}": "vehicle" for k in ("CAR", "VAN", "EMERGENCY_VEHICLE", "OTHER_VEHICLE")},
    **{f"PERCEPTION_LABEL_{k}": "bus_truck" for k in ("BUS", "TRUCK", "TRAM")},
    "PERCEPTION_LABEL_MOTORCYCLE": "motorcyclist", "PERCEPTION_LABEL_MOTORCYCLIST": "motorcyclist",
    "PERCEPTION_LABEL_BICYCLE": "cyclist", "PERCEPTION_LABEL_CYCLIST": "cyclist",
    "PERCEPTION_LABEL_PEDESTRIAN": "pedestrian",
    **{f"PERCEPTION_LABEL_{k}": "unknown" for k in ("NOT_SET", "UNKNOWN", "DONTCARE", "ANIMAL")},
    "AVRESEARCH_LABEL_DONTCARE": "unknown",
}
"""l5kit label name -> canonical ObjectClass value; names not listed map to "" (quarantined)."""

FACE_STATUS = ("active", "inactive", "unknown")
"""Order of the one-hot ``traffic_light_face_status`` columns."""


def find_meta_json(zarr_path: Path) -> Path:
    zarr_path = Path(zarr_path)
    for c in (zarr_path.parent / "meta.json", zarr_path.parent.parent / "meta.json"):
        if c.is_file():
            return c
    raise InputError(f"{zarr_path}: no meta.json found (looked in {zarr_path.parent} and its parent); "
                     "it defines the world frame")


def read_world(meta_path: Path) -> tuple[str, np.ndarray, list[str]]:
    """``(frame name, world_to_ecef (4, 4), notes)`` from l5kit's ``meta.json``."""
    try:
        obj = json.loads(Path(meta_path).read_text())
        w2e = np.asarray(obj["world_to_ecef"], dtype=np.float64)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{meta_path}: cannot read world_to_ecef: {exc}") from None
    if w2e.shape != (4, 4) or not np.all(np.isfinite(w2e)):
        raise InputError(f"{meta_path}: world_to_ecef must be a finite 4x4 matrix, got shape {w2e.shape}")
    frame = f"lyft_l5/world_{hashlib.sha256(np.ascontiguousarray(w2e).tobytes()).hexdigest()[:8]}"
    notes = [f"world_to_ecef: {json.dumps(w2e.tolist())}"]
    try:
        tf = pyproj.Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True)
        lon, lat, h = tf.transform(*w2e[:3, 3])
        notes.append(f"world origin: lat {lat:.6f} deg, lon {lon:.6f} deg, height {h:.1f} m (WGS84)")
    except Exception:  # the note is informative only
        pass
    return frame, w2e, notes



def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotation matrices -> ``(N, 4)`` unit quaternions (w, x, y, z), w >= 0."""
    m = R
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([
        np.stack([1 + tr, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1),
        np.stack([m[:, 2, 1] - m[:, 1, 2], 1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], m[:, 0, 1] + m[:, 1, 0],
                  m[:, 0, 2] + m[:, 2, 0]], 1),
        np.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
                  m[:, 1, 2] + m[:, 2, 1]], 1),
        np.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                  1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]], 1),
    ], 1)  # (N, 4 candidates, 4); pick the best-conditioned one (largest diagonal term)
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], 1)
    q = cand[np.arange(len(m)), np.argmax(diag, axis=1)]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def agents_to_tracks(
    agents: np.ndarray, agent_ts: np.ndarray, labels: list[str], log_id: str, row0: int
) -> tuple[Tracks, RowLocator]:
    """Structured agent rows of one scene (frame order) -> Tracks in canonical (timestamp, track) order + row
    locators (``locator.rows - row0``: each row's position in ``agents``). Columnar."""
    tracks, record, _codes = _agents_to_tracks(agents, agent_ts, labels, log_id, row0)
    return tracks, record


def _agents_to_tracks(
    agents: np.ndarray, agent_ts: np.ndarray, labels: list[str], log_id: str, row0: int
) -> tuple[Tracks, RowLocator, np.ndarray]:
    """:func:`agents_to_tracks`, plus a track code per output row (equal exactly where track ids are)."""
    f32 = np.float32
    n = len(agents)
    probs = agents["label_probabilities"]
    if probs.ndim != 2 or probs.shape[1] != len(labels):
        raise InputError(f"label_probabilities has {probs.shape[1:]} columns but .zattrs names {len(labels)} labels")
    best = np.argmax(probs, axis=1)
    p_best = probs[np.arange(n), best].astype(f32)
    # Track ids: hashed to codes (no sort of every row); the canonical order compares the id strings, so the
    # distinct ids are ranked in string order (digits: byte order = numpy's str order).
    enc = pc.dictionary_encode(pa.array(agents["track_id"].astype(np.int64)))
    code = enc.indices.to_numpy().astype(np.int64)
    names = enc.dictionary.to_numpy().astype(str)
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names, kind="stable")] = np.arange(len(names))
    # Rows are emitted in canonical (timestamp, track) order, the order the writer stores, so it moves none;
    # the stable sort keeps repeated (timestamp, track) rows in input order.
    final = np.lexsort((rank[code], agent_ts))
    code, ts, best, p_best = code[final], agent_ts[final], best[final], p_best[final]
    # Low-confidence labels with a known class become "unknown": a lookup per (label, low) pair.
    cls_of_label = np.asarray([LYFT_CLASS_MAP.get(x, "") for x in labels], dtype=object)
    cls_low = np.where(cls_of_label != "", "unknown", cls_of_label).astype(object)
    cls = np.concatenate([cls_of_label, cls_low])[best + len(labels) * (p_best < LABEL_THRESHOLD)]
    lab = np.asarray(labels, dtype=object)
    xy = agents["centroid"][final].astype(np.float64)
    # The fit runs per track in time order: the rows are time-sorted already, so a stable sort by track code
    # gives (track, time) order, repeated rows in input order as before.
    by_track = np.argsort(code.astype(np.uint16) if len(names) <= 1 << 16 else code, kind="stable")
    d = smoothed_derivatives(ts[by_track], xy[by_track], code[by_track], k=3)
    back = np.empty(n, dtype=np.int64)
    back[by_track] = np.arange(n)
    d = {k: d[k][back] for k in ACCELERATION_KEYS}  # reordered: only the outputs used below
    ext = agents["extent"][final].astype(f32)
    vel = agents["velocity"][final].astype(f32)
    nan = np.full(n, np.nan, f32)
    measured = int(FieldFlag.POSITION | FieldFlag.YAW | FieldFlag.VELOCITY | FieldFlag.EXTENT | FieldFlag.EXISTENCE)
    der = np.zeros(n, dtype=np.int64)
    der |= np.where(np.isfinite(d["ax"]), int(FieldFlag.ACCELERATION), 0)
    der |= np.where(np.isfinite(d["acc_xx"]), int(FieldFlag.ACCELERATION_COV), 0)
    tracks = Tracks(
        log_id=full_object(n, log_id), timestamp_ns=ts, track_id=names.astype(object)[code],
        object_class=cls, source_label=lab[best], existence_prob=p_best,
        x_m=xy[:, 0].copy(), y_m=xy[:, 1].copy(), z_m=np.full(n, np.nan),
        yaw_rad=wrap_angle(agents["yaw"][final].astype(np.float64)),
        vx_mps=vel[:, 0].copy(), vy_mps=vel[:, 1].copy(), ax_mps2=d["ax"].astype(f32), ay_mps2=d["ay"].astype(f32),
        length_m=ext[:, 0].copy(), width_m=ext[:, 1].copy(), height_m=ext[:, 2].copy(),
        pos_cov_xx=nan, pos_cov_xy=nan.copy(), pos_cov_yy=nan.copy(),
        vel_cov_xx=nan.copy(), vel_cov_xy=nan.copy(), vel_cov_yy=nan.copy(),
        acc_cov_xx=d["acc_xx"].astype(f32), acc_cov_xy=d["acc_xy"].astype(f32), acc_cov_yy=d["acc_yy"].astype(f32),
        measured_mask=np.full(n, measured, dtype=np.uint16), derived_mask=der.astype(np.uint16),
    )
    return tracks, RowLocator("agents row ", final + row0), code


def _ego(frames: np.ndarray, log_id: str) -> EgoPoses:
    ts = frames["timestamp"].astype(np.int64)
    p = frames["ego_translation"].astype(np.float64)
    q = _quat_from_matrix(frames["ego_rotation"].astype(np.float64))
    d = smoothed_derivatives(ts, p[:, :2], np.zeros(len(ts), dtype=np.int64), k=3)
    return EgoPoses(
        log_id=full_object(len(ts), log_id), timestamp_ns=ts, x_m=p[:, 0], y_m=p[:, 1], z_m=p[:, 2],
        qw=q[:, 0], qx=q[:, 1], qy=q[:, 2], qz=q[:, 3], yaw_rad=yaw_from_quaternion(q[:, 0], q[:, 1], q[:, 2], q[:, 3]),
        vx_mps=d["vx"].astype(np.float32), vy_mps=d["vy"].astype(np.float32),
    )


def _sorted_lists(lists: pa.ListArray) -> pa.ListArray:
    """Each list of strings sorted (as ``sorted`` would: code point order is UTF-8 byte order), columnar: the
    flattened values sorted by (list, value)."""
    flat = lists.flatten()
    order = np.lexsort((sorted_codes(flat)[0], pc.list_parent_indices(lists).to_numpy()))
    offsets = lists.offsets.to_numpy()
    return pa.ListArray.from_arrays(pa.array(offsets - offsets[0]), flat.take(pa.array(order)))


def _lights(faces: np.ndarray, face_ts: np.ndarray, log_id: str) -> TrafficLightStates:
    """One row per (frame, traffic_light_id); state unknown (no map), faces listed in source_state."""
    if len(faces) == 0:
        return TrafficLightStates.empty()
    status = faces["traffic_light_face_status"]
    code = np.where(status.max(axis=1) > 0.5, np.argmax(status, axis=1), 2)
    try:
        t = pa.table({
            "t": pa.array(face_ts), "light": pa.array(faces["traffic_light_id"].astype(str)),
            "face": pa.array(faces["face_id"].astype(str)), "status": pa.array(np.asarray(FACE_STATUS)[code]),
        })
    except (UnicodeDecodeError, pa.ArrowInvalid) as exc:  # a damaged chunk of a <U16 id column
        raise InputError(f"log {log_id}: traffic_light_faces: face or light ids are not text: {exc}") from None
    # Sorted first (the same stable order as t.sort_by([t, light, status, face]), on integer keys: ids as
    # sorted dictionary codes, byte order as pyarrow compares strings; status by index, FACE_STATUS being in
    # string order), so the groups come out in order. The "distinct" aggregation does not promise the order of
    # its lists (on the 500k-row bench tile 46 of 13,400 came out unsorted, e.g. "unknown:dtRI,MGkm"), so each
    # face list is sorted after it, as the parts of a row are.
    order = np.lexsort((sorted_codes(t.column("face"))[0], code, sorted_codes(t.column("light"))[0], face_ts))
    t = t.take(pa.array(order))
    g = t.group_by(["t", "light", "status"], use_threads=False).aggregate([("face", "distinct")])
    g = g.sort_by([("t", "ascending"), ("light", "ascending"), ("status", "ascending")])
    faces_sorted = _sorted_lists(g.column("face_distinct").combine_chunks())
    part = pc.binary_join_element_wise(g.column("status"), pc.binary_join(faces_sorted, ","), ":")
    g = g.append_column("part", part)
    rows = g.group_by(["t", "light"], use_threads=False).aggregate([("part", "list")])
    rows = rows.sort_by([("t", "ascending"), ("light", "ascending")])
    # Each row's parts sorted and joined with ";".
    sorted_parts = _sorted_lists(rows.column("part_list").combine_chunks())
    n = rows.num_rows
    return TrafficLightStates(
        log_id=full_object(n, log_id), timestamp_ns=rows.column("t").to_numpy().astype(np.int64),
        signal_id=np.asarray(rows.column("light").to_pylist(), dtype=object),
        lane_ids=np.asarray([[] for _ in range(n)] + [None], dtype=object)[:-1],
        state=full_object(n, "unknown"),
        source_state=np.asarray(pc.binary_join(sorted_parts, ";").to_pylist(), dtype=object),
    )


def scene_count(zarr_path: Path) -> int:
    return int(open_group(Path(zarr_path))["scenes"].shape[0])


def _text_field(row: np.void, name: str) -> str:
    """An informative field of a record (the scene's host, its recorded times) as text: '?' when the store
    lacks it or it is not readable."""
    try:
        return str(row[name])
    except (ValueError, KeyError, IndexError, UnicodeDecodeError):
        return "?"


def iter_lyft_l5(
    zarr_path: Path, *, scenes: list[int] | None = None, licence: str = "CC BY-NC-SA 4.0 (Lyft Level 5 terms)",
    provenance: str = "",
) -> Iterator[LogData]:
    """Yield one canonical log per scene of an l5kit zarr (all scenes, or the indices in ``scenes``).

    Raises:
        InputError: missing meta.json, arrays, fields or chunks; undecodable chunks; inconsistent intervals.
    """
    zarr_path = Path(zarr_path)
    meta_path = find_meta_json(zarr_path)
    frame_name, _w2e, world_notes = read_world(meta_path)
    g = open_group(zarr_path)
    try:
        labels = list(g.attrs.get("labels", []))
    except Exception as exc:  # a malformed .zattrs
        raise InputError(f"{zarr_path}/.zattrs: unreadable group attributes: {type(exc).__name__}: {exc}") from None
    if not labels:
        raise InputError(f"{zarr_path}/.zattrs: no 'labels' list (needed to name label_probabilities columns)")
    sc_arr, fr_arr, ag_arr, tl_arr = (g[a] for a in ARRAYS)
    all_scenes = read_rows(sc_arr, 0, sc_arr.shape[0], f"{zarr_path}/scenes")
    check_intervals(all_scenes["frame_index_interval"].astype(np.int64), fr_arr.shape[0], f"{zarr_path}/scenes",
                     "frame_index_interval")
    sources = [SourceFile(path=str(meta_path), sha256=sha256_file(meta_path)),
               SourceFile(path=str(zarr_path), sha256=zarr_digest(zarr_path))]
    for si in (scenes if scenes is not None else range(len(all_scenes))):
        if not 0 <= si < len(all_scenes):
            raise InputError(f"{zarr_path}: scene {si} does not exist ({len(all_scenes)} scenes)")
        f0, f1 = (int(v) for v in all_scenes["frame_index_interval"][si])
        log_id = safe_id(f"lyft_{zarr_path.stem}_{si:05d}")
        frames = read_rows(fr_arr, f0, f1, f"{zarr_path}/frames")
        where = f"{zarr_path}/frames"
        ts = frames["timestamp"].astype(np.int64)
        if len(ts) > 1 and np.any(np.diff(ts) <= 0):
            k = int(np.flatnonzero(np.diff(ts) <= 0)[0]) + 1
            raise InputError(f"{where}: row {f0 + k}: timestamp {ts[k]} not after the previous frame")
        ai = frames["agent_index_interval"].astype(np.int64)
        ti = frames["traffic_light_faces_index_interval"].astype(np.int64)
        check_intervals(ai, ag_arr.shape[0], where, "agent_index_interval")
        check_intervals(ti, tl_arr.shape[0], where, "traffic_light_faces_index_interval")
        a0, a1 = (int(ai[0, 0]), int(ai[-1, 1])) if len(ai) else (0, 0)
        agents = read_rows(ag_arr, a0, a1, f"{zarr_path}/agents")
        agent_ts = np.repeat(ts, ai[:, 1] - ai[:, 0])
        try:
            tracks, record, codes = _agents_to_tracks(agents, agent_ts, labels, log_id, a0)
        except InputError as exc:
            raise InputError(f"{zarr_path}/agents: {exc}") from None
        rejects = Rejects(log_id)
        # The rows come in canonical order; the quarantine rules (and the rejects' order) follow agents order.
        tracks = quarantine_tracks(tracks, rejects, source=f"{zarr_path}/agents", record=record, track_codes=codes,
                                   input_order=record.rows - a0)
        t0, t1 = (int(ti[0, 0]), int(ti[-1, 1])) if len(ti) else (0, 0)
        faces = read_rows(tl_arr, t0, t1, f"{zarr_path}/traffic_light_faces")
        lights = _lights(faces, np.repeat(ts, ti[:, 1] - ti[:, 0]), log_id)
        ego = _ego(frames, log_id)
        sc = all_scenes[si]
        meta = LogMeta(
            log_id=log_id, map_id="", frame=frame_name, source_type=SOURCE_TYPE, licence=licence,
            provenance=provenance, sources=list(sources),
            t_start_ns=int(ts.min()) if len(ts) else 0, t_end_ns=int(ts.max()) if len(ts) else 0,
            notes=[f"scene {si} of {zarr_path.name}, host {_text_field(sc, 'host')}, frames {f0}..{f1 - 1}",
                   "time: frames.timestamp (scenes.start_time/end_time ignored: known to be wrong; here "
                   f"{_text_field(sc, 'start_time')}..{_text_field(sc, 'end_time')} vs frames "
                   f"{int(ts.min()) if len(ts) else 0}.."
                   f"{int(ts.max()) if len(ts) else 0})",
                   f"class: argmax of label_probabilities, unknown below p = {LABEL_THRESHOLD}",
                   "map: none in the source (the Lyft semantic map is not read); see --map",
                   *world_notes],
        )
        yield LogData(meta=meta, tracks=tracks, ego=ego, traffic_lights=lights, rejects=rejects)


__all__ = ["FACE_STATUS", "LABEL_THRESHOLD", "LYFT_CLASS_MAP", "agents_to_tracks", "check_chunks", "find_meta_json",
           "is_lyft_zarr", "iter_lyft_l5", "read_world", "scene_count"]


# ------------------------------------------------------------------------------------------ adapter
def _ingest(req: IngestRequest) -> Iterator[Ingested]:
    frame = req.map_frame()
    for lg in iter_lyft_l5(req.path, licence=req.licence, provenance=req.provenance):
        if req.map_id:
            # --map: the map must be in the scene's world frame; the log takes its id and frame name.
            lg.meta.map_id, lg.meta.frame = req.map_id, frame or lg.meta.frame
            lg.meta.notes = [n for n in lg.meta.notes if not n.startswith("map: none")]
            lg.meta.notes.append(f"map: {req.map_id} (--map)")
        yield Ingested(log=lg)


ADAPTER = Adapter(
    name="lyft-l5", detect=is_lyft_zarr,
    detect_rule="an l5kit zarr v2 folder (scenes, frames, agents; `meta.json` beside it); no map unless `--map`",
    recipe="lyft_l5",
    licence="CC BY-NC-SA 4.0 (Lyft Level 5 Prediction dataset terms; confirm before use beyond internal testing)",
    ingest=_ingest, extra="lyft", requires=("zarr",),
    expand=detected_below("lyft-l5", "an l5kit .zarr folder", is_lyft_zarr), many_logs=True, takes_map=True,
)

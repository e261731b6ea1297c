"""Autoware ROS 2 MCAP logs -> canonical log tables.

Reads ``TrackedObjects`` (tracks), the traffic-signal topic (traffic lights) and ``Odometry`` (ego) with
the schemas embedded in the file (current ``autoware_perception_msgs`` or legacy
``autoware_auto_perception_msgs`` layout; both give identical tables for identical content).

Conversion rules (all vectorized over the whole log):

* ``track_id``: the 16-byte UUID as 32 lower-case hex characters.
* ``object_class``: from the highest-probability classification (first one on ties): UNKNOWN→unknown,
  CAR→vehicle, TRUCK/BUS/TRAILER→bus_truck, MOTORCYCLE→motorcyclist, BICYCLE→cyclist,
  PEDESTRIAN→pedestrian; a label value without a known constant name → ``""`` (quarantined as
  ``unknown_class_label``); an object without classifications → unknown. ``source_label`` is the constant
  name (``"value <v>"`` for unnamed values).
* Pose: position and pose covariance are in the map (header) frame. ``yaw`` from the quaternion; it is
  *measured* when ``orientation_availability == AVAILABLE`` and *derived* otherwise (the box axis is
  kept but its sign may be unknown).
* Twist and acceleration are in the object frame: rotated to the map frame with the object's rotation
  ``R`` (``v_map = R v``, ``Σ_map = R Σ Rᵀ`` on the linear 3×3 block), then (x, y) is stored.
  Acceleration is *unknown* (NaN, no flag) when its vector and covariance are all zero (trackers that do
  not estimate it leave it zeroed). A 2×2 covariance block that is all zero is unknown (NaN, no flag).
* Extent from ``shape.dimensions`` (length, width, height). For polygon shapes with zero length or
  width the footprint's axis-aligned extent in the object frame is used and flagged *derived*.
* Ego from ``Odometry``: pose as is; twist rotated from ``child_frame_id`` (base_link) to the map.
* Traffic lights: one row per group per message, ``signal_id = str(group id)``, ``lane_ids`` from
  ``signal_lanes``. ``source_state`` joins ``color/shape/status`` (lower case) of each element with
  ``+``. Canonical ``state``: each *lit* element (status SOLID_ON or FLASHING) votes — FLASHING (any
  colour) → yield; a solid circle RED → stop, AMBER → yield, GREEN → go; a solid *arrow* → go (it grants
  a movement of the group); WHITE or UNKNOWN colour/shape → unknown. The group takes the most
  permissive vote (go > yield > stop > unknown). No elements, only SOLID_OFF elements, or an UNKNOWN
  status → unknown.
"""

from __future__ import annotations

import binascii
import hashlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rotr_data.adapters.protocol import Adapter, AttachedMap, Ingested, IngestRequest, files_below
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, yaw_from_quaternion
from rotr_data.canonical.enums import FieldFlag, ObjectClass, RejectReason, TrafficLightState
from rotr_data.canonical.io import atomic_write_bytes, sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, read_map, safe_id
from rotr_data.errors import InputError, PartialInputError
from rotr_data.ros2 import mcapio
from rotr_data.ros2.frames import AUTOWARE_LABELS, TL_COLORS, TL_SHAPES, TL_STATUSES
from rotr_data.ros2.reader import AutowareLog, read_autoware_mcap
from rotr_data.ros2.writer import METADATA_NAME, AutowareTopics

SOURCE_TYPE = "autoware_mcap"

_CLASS_OF_LABEL: dict[str, str] = {
    "UNKNOWN": ObjectClass.UNKNOWN.value, "CAR": ObjectClass.VEHICLE.value, "TRUCK": ObjectClass.BUS_TRUCK.value,
    "BUS": ObjectClass.BUS_TRUCK.value, "TRAILER": ObjectClass.BUS_TRUCK.value,
    "MOTORCYCLE": ObjectClass.MOTORCYCLIST.value, "BICYCLE": ObjectClass.CYCLIST.value,
    "PEDESTRIAN": ObjectClass.PEDESTRIAN.value,
}


@dataclass
class AutowareIngestResult:
    """Canonical log plus the attached map (``.osm`` bytes, if any) and the ``rotr.log`` metadata."""

    log: LogData
    map_name: str | None = None
    map_bytes: bytes | None = None
    metadata: dict[str, str] = field(default_factory=dict)


def _rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (K, 3, 3) of quaternions ``q`` (K, 4) (x, y, z, w), normalized first."""
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=1),
        ],
        axis=1,
    )


def _cov2(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(xx, xy, yy) float32 of 2×2 blocks ``c`` (K, 2, 2), NaN where the block is all zero; and known mask."""
    known = np.any(c != 0, axis=(1, 2))
    out = [np.where(known, c[:, i, j], np.nan).astype(np.float32) for i, j in ((0, 0), (0, 1), (1, 1))]
    return out[0], out[1], out[2], known


def _segment_argmax(prob: np.ndarray, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the max of each segment (first on ties) and a has-elements mask, vectorized."""
    counts = np.diff(offsets)
    seg = np.repeat(np.arange(len(counts)), counts)
    order = np.lexsort((np.arange(len(prob)), -prob.astype(np.float64), seg))
    has = counts > 0
    best = np.zeros(len(counts), dtype=np.int64)
    best[has] = order[offsets[:-1][has]]
    return best, has


def _tracks(log: AutowareLog, log_id: str) -> tuple[Tracks, np.ndarray]:
    b = log.objects
    k = len(b.existence_prob)
    counts = np.diff(b.msg_offsets)
    msg = np.repeat(np.arange(len(b)), counts)
    obj_in_msg = np.arange(k) - np.repeat(b.msg_offsets[:-1], counts)
    record = np.char.add(np.char.add(np.char.add("msg ", log.objects_index[msg].astype(str)), " obj "),
                         obj_in_msg.astype(str)).astype(object)

    hexed = binascii.hexlify(np.ascontiguousarray(b.uuid).tobytes())
    track_id = np.frombuffer(hexed, dtype="S32").astype(str).astype(object) if k else np.zeros(0, dtype=object)

    best, has = _segment_argmax(b.class_prob, b.class_offsets)
    lab = np.where(has, b.class_label[best] if len(b.class_label) else 0, 0)
    raw = np.where(has, log.raw_labels[best] if len(log.raw_labels) else 0, 0)
    known = lab < len(AUTOWARE_LABELS)
    names = np.array(list(AUTOWARE_LABELS), dtype=object)
    source_label = np.empty(k, dtype=object)
    source_label[known] = names[lab[known]]
    source_label[~has] = "NONE"
    for v in np.unique(raw[~known]):
        source_label[~known & (raw == v)] = log.objects_codec.raw_label_name(int(v))
    cls_names = np.array([_CLASS_OF_LABEL[n] for n in AUTOWARE_LABELS], dtype=object)
    object_class = np.full(k, "", dtype=object)
    object_class[known] = cls_names[lab[known]]

    R = _rotation(b.orientation) if k else np.zeros((0, 3, 3))
    yaw = yaw_from_quaternion(b.orientation[:, 3], b.orientation[:, 0], b.orientation[:, 1], b.orientation[:, 2])
    v_map = np.einsum("kij,kj->ki", R, b.twist_linear)
    a_map = np.einsum("kij,kj->ki", R, b.accel_linear)
    rt = np.swapaxes(R, 1, 2)
    vcov = R @ b.twist_cov[:, :3, :3] @ rt
    acov = R @ b.accel_cov[:, :3, :3] @ rt
    acc_known = np.any(b.accel_linear != 0, axis=1) | np.any(b.accel_cov != 0, axis=(1, 2))
    a_map[~acc_known] = np.nan
    pxx, pxy, pyy, pk = _cov2(b.pose_cov[:, :2, :2])
    vxx, vxy, vyy, vk = _cov2(vcov[:, :2, :2])
    axx, axy, ayy, ak = _cov2(acov[:, :2, :2])
    ak &= acc_known

    length = b.dimensions[:, 0].copy()
    width = b.dimensions[:, 1].copy()
    derived_extent = np.zeros(k, dtype=bool)
    fcount = np.diff(b.footprint_offsets)
    poly = (b.shape_type == 2) & (fcount > 0) & ((length <= 0) | (width <= 0))
    if poly.any():
        starts = b.footprint_offsets[:-1][fcount > 0]
        fx, fy = b.footprint[:, 0].astype(np.float64), b.footprint[:, 1].astype(np.float64)
        ext_x = np.zeros(k)
        ext_y = np.zeros(k)
        ext_x[fcount > 0] = np.maximum.reduceat(fx, starts) - np.minimum.reduceat(fx, starts)
        ext_y[fcount > 0] = np.maximum.reduceat(fy, starts) - np.minimum.reduceat(fy, starts)
        length[poly], width[poly] = ext_x[poly], ext_y[poly]
        derived_extent = poly

    F = FieldFlag
    measured = np.full(k, int(F.POSITION | F.Z | F.VELOCITY | F.EXISTENCE), dtype=np.int64)
    avail = b.orientation_availability == 2
    measured |= np.where(avail, int(F.YAW), 0)
    measured |= np.where(acc_known, int(F.ACCELERATION), 0)
    measured |= np.where(derived_extent, 0, int(F.EXTENT))
    measured |= np.where(pk, int(F.POSITION_COV), 0)
    measured |= np.where(vk, int(F.VELOCITY_COV), 0)
    measured |= np.where(ak, int(F.ACCELERATION_COV), 0)
    derived = np.where(avail, 0, int(F.YAW)) | np.where(derived_extent, int(F.EXTENT), 0)

    f32 = np.float32
    tracks = Tracks(
        log_id=np.full(k, log_id, dtype=object), timestamp_ns=b.stamp_ns[msg].astype(np.int64),
        track_id=track_id, object_class=object_class, source_label=source_label,
        existence_prob=b.existence_prob.astype(f32),
        x_m=b.position[:, 0].copy(), y_m=b.position[:, 1].copy(), z_m=b.position[:, 2].copy(), yaw_rad=yaw,
        vx_mps=v_map[:, 0].astype(f32), vy_mps=v_map[:, 1].astype(f32),
        ax_mps2=a_map[:, 0].astype(f32), ay_mps2=a_map[:, 1].astype(f32),
        length_m=length.astype(f32), width_m=width.astype(f32), height_m=b.dimensions[:, 2].astype(f32),
        pos_cov_xx=pxx, pos_cov_xy=pxy, pos_cov_yy=pyy, vel_cov_xx=vxx, vel_cov_xy=vxy, vel_cov_yy=vyy,
        acc_cov_xx=axx, acc_cov_xy=axy, acc_cov_yy=ayy,
        measured_mask=measured.astype(np.uint16), derived_mask=derived.astype(np.uint16),
    )
    return tracks, record


def _ego(log: AutowareLog, log_id: str, rejects: Rejects, source: str) -> EgoPoses:
    o = log.odometry
    if o is None or not len(o):
        return EgoPoses.empty()
    q = o.orientation
    R = _rotation(q)
    v = np.einsum("kij,kj->ki", R, o.twist_linear)
    ok = np.isfinite(o.position[:, :2]).all(axis=1) & np.isfinite(q).all(axis=1)
    for i in np.flatnonzero(~ok):
        rejects.add(table="ego", reason=RejectReason.NON_FINITE, detail="position or orientation is not finite",
                    source=source, record=f"odometry msg {int(log.odometry_index[i])}",
                    timestamp_ns=int(o.stamp_ns[i]))
    n = len(o)
    ego = EgoPoses(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=o.stamp_ns.astype(np.int64),
        x_m=o.position[:, 0].copy(), y_m=o.position[:, 1].copy(), z_m=o.position[:, 2].copy(),
        qw=q[:, 3].copy(), qx=q[:, 0].copy(), qy=q[:, 1].copy(), qz=q[:, 2].copy(),
        yaw_rad=yaw_from_quaternion(q[:, 3], q[:, 0], q[:, 1], q[:, 2]),
        vx_mps=v[:, 0].astype(np.float32), vy_mps=v[:, 1].astype(np.float32),
    )
    return ego.take(np.flatnonzero(ok))


_RANK_NAMES = (TrafficLightState.UNKNOWN.value, TrafficLightState.STOP.value, TrafficLightState.YIELD.value,
               TrafficLightState.GO.value)
"""Vote codes 0..3, ordered by permissiveness; -1 = no vote (bulb off)."""


def element_votes(color: np.ndarray, shape: np.ndarray, status: np.ndarray) -> np.ndarray:
    """Per-element vote (E,) int8 of the documented rule: -1 off, 0 unknown, 1 stop, 2 yield, 3 go."""
    C, S, T = TL_COLORS.index, TL_SHAPES.index, TL_STATUSES.index
    vote = np.zeros(len(color), dtype=np.int8)
    solid = status == T("SOLID_ON")
    circle = shape == S("CIRCLE")
    arrow = (shape > S("CIRCLE")) & (shape < len(TL_SHAPES)) & (shape != S("CROSS"))
    vote[solid & circle & (color == C("RED"))] = 1
    vote[solid & circle & (color == C("AMBER"))] = 2
    vote[solid & circle & (color == C("GREEN"))] = 3
    vote[solid & arrow & (color != C("RED")) & (color < len(TL_COLORS)) & (color != C("UNKNOWN"))] = 3
    vote[solid & arrow & (color == C("RED"))] = 1
    vote[status == T("FLASHING")] = 2
    vote[status == T("SOLID_OFF")] = -1
    return vote


def _names(values: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    table = np.array([n.lower() for n in names] + ["?"] * (256 - len(names)), dtype=object)
    return table[values.astype(np.int64)]


def _joined_states(elem: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """``"+".join(elem[offsets[i]:offsets[i + 1]])`` for every group ``i``, as an object array of str.

    Built column by column (the j-th element of every group that has one), not group by group: a log holds
    tens of thousands of groups with one to a few elements each."""
    g = len(offsets) - 1
    count = np.diff(offsets)
    out = np.empty(g, dtype=object)
    out[:] = ""
    if not len(elem):
        return out
    first = count > 0
    out[first] = elem[offsets[:-1][first]]
    for j in range(1, int(count.max())):
        more = count > j
        out[more] = out[more] + "+" + elem[offsets[:-1][more] + j]
    return out


def _traffic_lights(log: AutowareLog, log_id: str, signal_lanes: dict[str, list[str]] | None) -> TrafficLightStates:
    s = log.signals
    if s is None or not len(s.group_id):
        return TrafficLightStates.empty()
    g = len(s.group_id)
    counts = np.diff(s.msg_offsets)
    msg = np.repeat(np.arange(len(s)), counts)
    ecount = np.diff(s.element_offsets)
    votes = element_votes(s.color, s.shape, s.status)
    best = np.full(g, -1, dtype=np.int64)
    nz = ecount > 0
    if len(votes):
        best[nz] = np.maximum.reduceat(votes.astype(np.int64), s.element_offsets[:-1][nz])
    state = np.array(_RANK_NAMES, dtype=object)[np.maximum(best, 0)]
    # Each distinct (color, shape, status) element and each distinct group id is named once: a log repeats
    # a few of them on every row.
    code = (s.color.astype(np.int64) << 16) | (s.shape.astype(np.int64) << 8) | s.status.astype(np.int64)
    ucode, einv = np.unique(code, return_inverse=True)
    uc, ush, ust = (ucode >> 16) & 0xFF, (ucode >> 8) & 0xFF, ucode & 0xFF
    names = _names(uc, TL_COLORS) + "/" + _names(ush, TL_SHAPES) + "/" + _names(ust, TL_STATUSES)
    elem = names[einv.reshape(-1)]
    source_state = _joined_states(elem, s.element_offsets)
    ugid, ginv = np.unique(s.group_id, return_inverse=True)
    usid = ugid.astype(str).astype(object)
    sid = usid[ginv.reshape(-1)]
    lanes = signal_lanes or {}
    # Rows of one signal share one list object (as the canonical reader gives them).
    ulanes = np.array([list(lanes.get(x, [])) for x in usid] + [None], dtype=object)[:-1]
    lane_ids = ulanes[ginv.reshape(-1)]
    return TrafficLightStates(
        log_id=np.full(g, log_id, dtype=object), timestamp_ns=s.stamp_ns[msg].astype(np.int64),
        signal_id=sid, lane_ids=lane_ids, state=state, source_state=source_state,
    )


def _convert(
    log: AutowareLog, path: Path, *, log_id: str | None, signal_lanes: dict[str, list[str]] | None,
    licence: str, provenance: str,
) -> AutowareIngestResult:
    meta_in = dict(log.metadata.get(METADATA_NAME, {}))
    osm = next((a for a in log.attachments if a[0].lower().endswith(".osm")), None)
    map_name = osm[0] if osm else None
    map_id = meta_in.get("map_id") or (Path(map_name).stem if map_name else None)
    lid = safe_id(log_id or meta_in.get("log_id") or path.stem)
    source = str(path)
    rejects = Rejects(lid)
    tracks, record = _tracks(log, lid)
    tracks = quarantine_tracks(tracks, rejects, source=source, record=record)
    for u in log.undecodable:
        kind = next((k for k, t in log.topic_names.items() if t == u.topic), "objects")
        table = {"objects": "tracks", "signals": "traffic_lights", "odometry": "ego"}[kind]
        rejects.add(table=table, reason=RejectReason.UNDECODABLE, detail="message bytes do not fit the schema",
                    source=source, record=f"{u.topic} msg {u.index}", timestamp_ns=u.log_time_ns)
    ego = _ego(log, lid, rejects, source)
    tl = _traffic_lights(log, lid, signal_lanes)
    frame_id = (log.objects.frame_id[0] if len(log.objects) else
                (log.odometry.frame_id[0] if log.odometry is not None and len(log.odometry) else "map"))
    times = [t for t in (tracks.timestamp_ns, ego.timestamp_ns, tl.timestamp_ns) if len(t)]
    t0 = int(min(int(t.min()) for t in times)) if times else 0
    t1 = int(max(int(t.max()) for t in times)) if times else 0
    notes = [f"layout {log.layout}"]
    meta = LogMeta(
        log_id=lid, map_id=safe_id(map_id) if map_id else "unknown",
        frame=f"{map_id}/{frame_id}" if map_id else frame_id, source_type=SOURCE_TYPE,
        licence=licence if licence != "unknown" else meta_in.get("licence", licence),
        provenance=provenance or meta_in.get("provenance", ""),
        sources=[SourceFile(path=source, sha256=sha256_file(path))], t_start_ns=t0, t_end_ns=t1,
        reject_counts=rejects.counts(), partial=log.partial, notes=notes,
    )
    return AutowareIngestResult(
        log=LogData(meta=meta, tracks=tracks, ego=ego, traffic_lights=tl, rejects=rejects),
        map_name=map_name, map_bytes=osm[3] if osm else None, metadata=meta_in,
    )


def ingest_autoware_mcap(
    path: Path,
    *,
    log_id: str | None = None,
    topics: AutowareTopics | None = None,
    signal_lanes: dict[str, list[str]] | None = None,
    licence: str = "unknown",
    provenance: str = "",
    allow_partial: bool = False,
) -> AutowareIngestResult:
    """Ingest one Autoware MCAP into a canonical :class:`LogData` (see the module docstring for rules).

    ``log_id`` defaults to the ``rotr.log`` metadata's ``log_id``, else the file stem. A damaged file
    raises :class:`PartialInputError` whose ``recovered`` is the :class:`AutowareIngestResult` of the
    recovered part, unless ``allow_partial`` (then ``log.meta.partial`` holds the damage report).
    """
    path = Path(path)
    topics = topics or AutowareTopics()
    kw = {"log_id": log_id, "signal_lanes": signal_lanes, "licence": licence, "provenance": provenance}
    try:
        log = read_autoware_mcap(path, topics=topics, allow_partial=allow_partial)
    except PartialInputError as exc:
        rec = exc.recovered
        if not isinstance(rec, AutowareLog):
            raise
        raise PartialInputError(str(exc), recovered=_convert(rec, path, **kw)) from None
    return _convert(log, path, **kw)


# ------------------------------------------------------------------------------------------ adapter
def extract_mcap_map(mcap_path: Path, dest_dir: Path) -> tuple[str | None, Path | None, dict[str, str]]:
    """Find the ``.osm`` attachment and ``rotr.log`` metadata of an MCAP without decoding messages.

    The attachment is written to ``dest_dir/<sha256[:16]>/<name>`` (content-addressed, so logs that
    carry the same map share one file). Returns (map_id, path, metadata).
    """
    # An intact file: attachments and metadata from its summary's indexes (no chunk is read). A damaged one
    # (no usable summary, a cut or corrupt record): the tolerant scanner, which still yields the attachments
    # before the damage; attachment CRCs are checked either way.
    scan = mcapio.stream_scan(mcap_path, [])
    if scan is None:
        try:
            data = Path(mcap_path).read_bytes()
        except OSError as exc:
            raise InputError(f"{mcap_path}: cannot read: {exc}") from None
        scan = mcapio.scan_mcap(data, decode_chunks=False)
        del data
    meta: dict[str, str] = dict(scan.metadata.get(METADATA_NAME, {}))
    found = next((a for a in scan.attachments if a[0].endswith(".osm")), None)
    if scan.error:
        # The log task reports the damage in detail (and names a cut-off map attachment).
        meta["_scan_error"] = scan.error
    if found is None:
        return meta.get("map_id"), None, meta
    name, _t, _media, blob = found
    digest = hashlib.sha256(blob).hexdigest()
    dest = dest_dir / digest[:16] / Path(name).name
    if not dest.exists():
        atomic_write_bytes(dest, blob)
    map_id = meta.get("map_id") or safe_id(Path(name).stem)
    return map_id, dest, meta


def _attached_map(path: Path, dest_dir: Path) -> AttachedMap:
    """The map attached to the MCAP (or only named by its metadata), with the log's own licence tag."""
    map_id, osm, meta = extract_mcap_map(path, dest_dir)
    tag = (meta["licence"], meta.get("provenance", "")) if meta.get("licence") else None
    return AttachedMap(map_id, osm, tag)


def _signal_lanes(req: IngestRequest) -> dict[str, list[str]] | None:
    """Signal id -> the lanes it controls, from the log's ingested map (None if no such map)."""
    folder = req.map_folder()
    if folder is None:
        return None
    tll = read_map(folder).traffic_light_lanes.to_pydict()
    lanes: dict[str, list[str]] = {}
    for sig, lane in zip(tll["signal_id"], tll["lane_id"]):
        lanes.setdefault(sig, []).append(lane)
    return {k: sorted(set(v)) for k, v in lanes.items()}


def _ingest(req: IngestRequest) -> Iterator[Ingested]:
    t = req.settings.topics
    topics = AutowareTopics(objects=t.objects, signals=t.signals, odometry=t.odometry)
    res = ingest_autoware_mcap(req.path, topics=topics, signal_lanes=_signal_lanes(req), licence=req.licence,
                               provenance=req.provenance, allow_partial=req.settings.allow_partial)
    log = res.log
    if req.map_id:
        log.meta.map_id = req.map_id
        frame = req.map_frame()
        if frame is not None:
            # The log's positions are in its map's metric frame: name that frame, as the map does.
            log.meta.frame = frame
        elif not log.meta.frame.startswith(f"{req.map_id}/"):
            log.meta.frame = f"{req.map_id}/{log.meta.frame.split('/')[-1]}"
    partial = f"{req.path}: {log.meta.partial.get('summary')}" if log.meta.partial else None
    yield Ingested(log=log, partial_error=partial)


def _is_mcap(p: Path) -> bool:
    return p.is_file() and p.suffix == ".mcap"


ADAPTER = Adapter(
    name="autoware-mcap", detect=_is_mcap,
    detect_rule="`*.mcap` (a ROS 2 bag; its map: the attached `.osm` or `--map`)",
    recipe="autoware_mcap", licence="unknown (set the licence of your logs here)", ingest=_ingest,
    expand=files_below("autoware-mcap", ".mcap", lambda p: sorted(p.rglob("*.mcap"))),
    takes_map=True, attached_map=_attached_map,
)

"""Export an event or a whole log as a Foxglove-viewable MCAP file (protobuf ``foxglove.*`` schemas).

Topics (all frames are named: ``map`` is the log's metric map frame; its canonical name is in the file's
``rotr`` metadata record):

=================== ======================= ===================================================================
topic               schema                  content
=================== ======================= ===================================================================
``/map``            foxglove.SceneUpdate    the static map: one entity per element kind (lane boundaries by
                                            marking, crosswalks, intersections, stop/yield lines, drivable
                                            area outline), frame ``map``, ``lifetime`` 0, ``frame_locked``;
                                            sent at the first frame and again every ``map_period_s`` (2 s) so a
                                            viewer that seeks or scrubs finds a recent copy
``/objects``        foxglove.SceneUpdate    at 10 Hz: one cube entity per track (id = track id, coloured by class,
                                            the target red) and the ego (green); each message first deletes all
                                            older entities, so boxes of vanished tracks disappear
``/target/future``  foxglove.SceneUpdate    event export only, at 10 Hz: the target's true future t0+1 … t0+5 s
                                            as a pink line strip (frame ``map``)
``/lights``         foxglove.SceneUpdate    traffic-light states: the junction lane connections each signal
                                            governs (``rotr_data.viz.lane_signals``) as centreline LINE_LISTs, one
                                            entity ``lights/<state>`` per state (go green, yield amber, stop red,
                                            unknown grey; metadata: lane ids), frame ``map``; sent when any state
                                            changes and every ``map_period_s``; each message deletes the older
                                            entities, so a state without lanes disappears
``/tf``             foxglove.FrameTransform at 10 Hz: ``map`` -> ``target`` (event export) or ``map`` -> ``ego``
                                            (log export)
=================== ======================= ===================================================================

The ``/map`` layer also carries the lane centrelines (entity ``map/centerline``, thin blue-grey lines).

Times: message ``log_time`` and ``publish_time`` are the canonical ``timestamp_ns`` of the frame. An event
export covers t0 - 2.5 s … t0 + 5 s, a log export its whole time span, on a 10 Hz grid; a track's state
at a grid time is its nearest row within ±50 ms. The bytes depend only on the dataset and options (no
wall-clock times; fixed library string; deterministic protobuf serialisation).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data import __version__
from rotr_data.errors import InputError
from rotr_data.viz import (
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    LIGHT_TOLERANCE_NS,
    NS,
    crop_geometry,
    frame_rotation,
    lane_polylines,
    lane_signals,
    load_event,
    load_log,
    map_geometry,
    resolve_id,
)

try:  # optional dependency: only the export needs it
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.descriptor_pb2 import FileDescriptorSet
    from google.protobuf.duration_pb2 import Duration
    from google.protobuf.timestamp_pb2 import Timestamp
except ImportError:  # pragma: no cover - exercised only without the extra installed
    SceneUpdate = None  # type: ignore[assignment,misc]

FRAME_HZ = 10.0
MAP_FRAME = "map"
TOPICS = ("/map", "/objects", "/target/future", "/lights", "/tf")

RGBA: dict[str, tuple[float, float, float, float]] = {
    "vehicle": (0.12, 0.31, 0.85, 0.85),
    "bus_truck": (0.12, 0.31, 0.85, 0.85),
    "motorcyclist": (0.12, 0.31, 0.85, 0.85),
    "pedestrian": (0.88, 0.0, 0.88, 0.9),
    "cyclist": (1.0, 0.55, 0.0, 0.9),
    "unknown": (0.5, 0.5, 0.5, 0.8),
    "ego": (0.09, 0.64, 0.29, 0.9),
    "target": (1.0, 0.0, 0.0, 0.95),
    "future": (1.0, 0.56, 0.78, 1.0),
}
"""Entity colours, the same classes and hues as ``rotr-data show`` and the raster."""
LIGHT_RGBA: dict[str, tuple[float, float, float, float]] = {
    "go": (0.12, 0.66, 0.23, 1.0),
    "yield": (0.95, 0.70, 0.0, 1.0),
    "stop": (0.88, 0.09, 0.11, 1.0),
    "unknown": (0.54, 0.54, 0.54, 1.0),
}
"""Light-state colours of ``/lights``, as ``rotr-data show`` and the raster's light masks."""
LIGHT_THICKNESS_M = 0.5
MAP_RGBA: dict[str, tuple[tuple[float, float, float, float], float]] = {
    "drivable_area": ((0.55, 0.55, 0.55, 0.6), 0.10),
    "intersection": ((0.85, 0.72, 0.35, 0.9), 0.12),
    "crosswalk": ((0.95, 0.95, 0.95, 0.9), 0.12),
    "boundary_solid": ((0.9, 0.9, 0.9, 1.0), 0.12),
    "boundary_dashed": ((0.7, 0.7, 0.7, 1.0), 0.08),
    "boundary_double_solid": ((0.95, 0.8, 0.1, 1.0), 0.18),
    "boundary_solid_dashed": ((0.8, 0.8, 0.8, 1.0), 0.12),
    "boundary_dashed_solid": ((0.8, 0.8, 0.8, 1.0), 0.12),
    "boundary_curb": ((1.0, 0.55, 0.0, 1.0), 0.15),
    "boundary_unknown": ((0.6, 0.6, 0.6, 1.0), 0.06),
    "stop_line": ((0.9, 0.1, 0.1, 1.0), 0.3),
    "yield_line": ((1.0, 0.85, 0.15, 1.0), 0.3),
    "centerline": ((0.45, 0.6, 0.8, 0.8), 0.05),
}
"""(RGBA, line thickness m) per map element kind; virtual boundaries are not exported."""
_CLOSED = ("drivable_area", "intersection", "crosswalk")


@dataclass
class ExportInfo:
    """What :func:`export_mcap` wrote: message counts per topic and entity counts."""

    path: Path
    kind: str
    """``event`` or ``log``."""
    frames: int
    messages: dict[str, int] = field(default_factory=dict)
    map_entities: int = 0
    object_entities: int = 0
    """Cube entities summed over all ``/objects`` messages."""


def _with_centerlines(vmap: Any) -> dict[str, list[np.ndarray]]:
    """The map's element lists (``map_geometry``) plus ``centerline``: every lane's centreline (m)."""
    geom = map_geometry(vmap)
    geom["centerline"] = [c for c in lane_polylines(vmap)[1] if len(c) >= 2]
    return geom


def _require() -> None:
    if SceneUpdate is None:
        raise InputError("export-mcap needs the 'foxglove-schemas-protobuf' package: "
                         "pip install foxglove-schemas-protobuf")


def _ts(t_ns: int) -> Timestamp:
    return Timestamp(seconds=int(t_ns) // NS, nanos=int(t_ns) % NS)


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _quat_z(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


def _descriptor_set(message_class: Any) -> bytes:
    """Serialized FileDescriptorSet of ``message_class`` and its dependencies (dependencies first), as the
    MCAP protobuf profile requires for a schema record."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                seen.add(dep.name)
                add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString(deterministic=True)


class _Writer:
    """A thin MCAP writer of protobuf messages with deterministic headers."""

    def __init__(self, stream: Any) -> None:
        from mcap.writer import CompressionType, Writer  # local: optional dependency (the export extra)

        self._w = Writer(stream, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=f"rotr {__version__}")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def write(self, topic: str, msg: Any, t_ns: int) -> None:
        name = type(msg).DESCRIPTOR.full_name
        if topic not in self._channels:
            if name not in self._schemas:
                self._schemas[name] = self._w.register_schema(name=name, encoding="protobuf",
                                                              data=_descriptor_set(type(msg)))
            self._channels[topic] = self._w.register_channel(topic=topic, message_encoding="protobuf",
                                                             schema_id=self._schemas[name])
        seq = self.counts.get(topic, 0)
        self._w.add_message(channel_id=self._channels[topic], log_time=int(t_ns), publish_time=int(t_ns),
                            data=msg.SerializeToString(deterministic=True), sequence=seq)
        self.counts[topic] = seq + 1

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, data)

    def finish(self) -> None:
        self._w.finish()


def _line(points: np.ndarray, kind: int, rgba: tuple[float, float, float, float], thickness: float,
          z: float = 0.0) -> LinePrimitive:
    pts = [Point3(x=float(x), y=float(y), z=z) for x, y in points]
    return LinePrimitive(type=kind, pose=Pose(position=Vector3(), orientation=_quat_z(0.0)), thickness=thickness,
                         scale_invariant=False, points=pts, color=_color(rgba))


def map_update(geom: dict[str, list[np.ndarray]], t_ns: int) -> SceneUpdate:
    """One SceneUpdate holding the map: an entity ``map/<kind>`` per element kind, one LINE_LIST primitive
    each (segments of all elements of that kind), map frame, lifetime 0 (stays until replaced)."""
    entities = []
    for kind, (rgba, thick) in MAP_RGBA.items():
        items = geom.get(kind) or []
        segs = []
        for p in items:
            q = np.vstack([p, p[:1]]) if kind in _CLOSED else p
            segs.append(np.stack([q[:-1], q[1:]], 1).reshape(-1, 2))
        if not segs:
            continue
        z = 0.02 if kind.startswith(("stop", "yield")) else 0.01
        entities.append(SceneEntity(
            timestamp=_ts(t_ns), frame_id=MAP_FRAME, id=f"map/{kind}", lifetime=Duration(), frame_locked=True,
            metadata=[KeyValuePair(key="elements", value=str(len(items)))],
            lines=[_line(np.vstack(segs), LinePrimitive.LINE_LIST, rgba, thick, z)]))
    return SceneUpdate(entities=entities)


def light_update(lanes: dict[str, np.ndarray], states: dict[str, str], t_ns: int) -> SceneUpdate:
    """One ``/lights`` SceneUpdate: deletes older entities, then an entity ``lights/<state>`` per state holding
    the centrelines of the lane connections in that state (``lanes``: lane id -> (P, 2) map-frame m,
    ``states``: lane id -> state)."""
    entities = []
    for state, rgba in LIGHT_RGBA.items():
        ids = sorted(lid for lid, st in states.items() if st == state and lid in lanes)
        segs = [np.stack([lanes[i][:-1], lanes[i][1:]], 1).reshape(-1, 2) for i in ids if len(lanes[i]) >= 2]
        if not segs:
            continue
        entities.append(SceneEntity(
            timestamp=_ts(t_ns), frame_id=MAP_FRAME, id=f"lights/{state}", lifetime=Duration(), frame_locked=True,
            metadata=[KeyValuePair(key="state", value=state), KeyValuePair(key="lanes", value=",".join(ids))],
            lines=[_line(np.vstack(segs), LinePrimitive.LINE_LIST, rgba, LIGHT_THICKNESS_M, 0.04)]))
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=_ts(t_ns), type=SceneEntityDeletion.ALL)],
                       entities=entities)


def _light_frames(log: Any, vmap: Any, grid: np.ndarray, keep: Any) -> tuple[dict[str, np.ndarray],
                                                                          list[dict[str, str]]]:
    """The junction lane connections governed by a signal (those ``keep`` accepts), and per grid time the
    state of each (a signal's observation nearest the grid time within ±100 ms)."""
    signal_of = lane_signals(vmap)
    ids, centre, _ = lane_polylines(vmap)
    junction = vmap.lanes.column("is_intersection").to_pylist()
    lanes = {lid: c for lid, c, j in zip(ids, centre, junction) if j and lid in signal_of and keep(c)}
    tl = log.traffic_lights
    if not lanes or len(tl) == 0:
        return lanes, [{} for _ in grid]
    sig = tl.signal_id.astype(str)
    frames = _states_on_grid(tl.timestamp_ns, sig, grid, LIGHT_TOLERANCE_NS)
    out = []
    for g in range(len(grid)):
        rows = frames.get(g, np.zeros(0, dtype=np.int64))
        st = dict(zip(sig[rows].tolist(), tl.state[rows].astype(str).tolist()))
        out.append({lid: st[signal_of[lid]] for lid in lanes if signal_of[lid] in st})
    return lanes, out


def _grid(t_start: int, t_end: int) -> np.ndarray:
    step = round(NS / FRAME_HZ)
    return t_start + np.arange(0, max(0, t_end - t_start) // step + 1, dtype=np.int64) * step


def _states_on_grid(ts: np.ndarray, ids: np.ndarray, grid: np.ndarray, tol_ns: int) -> dict[int, np.ndarray]:
    """For each grid index, the rows (one per track, nearest within ``tol_ns``) of the tracks present."""
    step = int(grid[1] - grid[0]) if len(grid) > 1 else round(NS / FRAME_HZ)
    k = np.rint((ts.astype(np.int64) - grid[0]) / step).astype(np.int64)
    dt = np.abs(ts.astype(np.int64) - (grid[0] + k * step))
    ok = (k >= 0) & (k < len(grid)) & (dt <= tol_ns)
    rows = np.flatnonzero(ok)
    order = np.lexsort((dt[rows], ids[rows], k[rows]))
    rows = rows[order]
    kk, ii = k[rows], ids[rows]
    first = np.r_[True, (kk[1:] != kk[:-1]) | (ii[1:] != ii[:-1])]
    rows, kk = rows[first], kk[first]
    bounds = np.searchsorted(kk, np.arange(len(grid) + 1))
    return {g: rows[bounds[g]:bounds[g + 1]] for g in range(len(grid)) if bounds[g + 1] > bounds[g]}


def _cube(x: float, y: float, z: float, yaw: float, size: tuple[float, float, float],
          rgba: tuple[float, float, float, float]) -> CubePrimitive:
    return CubePrimitive(pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=_quat_z(yaw)),
                         size=Vector3(x=size[0], y=size[1], z=size[2]), color=_color(rgba))


@dataclass
class _Export:
    """What an export draws: the log and map, the time span (ns), the target (events only), the map
    geometry (map frame) and which lane centrelines carry lights (``keep``)."""

    kind: str
    ctx: Any
    log: Any
    vmap: Any
    t_start: int
    t_end: int
    target: str | None
    geom: dict[str, list[np.ndarray]]
    keep: Callable[[np.ndarray], bool]


def _export_source(dataset_dir: Path, id_value: str, map_radius_m: float) -> _Export:
    """The event (map elements within ``map_radius_m`` of the target's t0 position) or the log (whole map)."""
    kind, row = resolve_id(dataset_dir, id_value)
    if kind != "event":
        log, vmap = load_log(dataset_dir, row)
        return _Export(kind, None, log, vmap, int(log.meta.t_start_ns), int(log.meta.t_end_ns), None,
                       _with_centerlines(vmap), lambda c: True)
    ctx = load_event(dataset_dir, id_value, align="map")
    geom = crop_geometry(_with_centerlines(ctx.vmap), ctx.origin, frame_rotation(0.0), map_radius_m)
    geom = {k: [p + ctx.origin for p in v] for k, v in geom.items()}  # back to the map frame
    origin = ctx.origin

    def keep(c: np.ndarray) -> bool:
        return bool(len(c)) and bool((np.abs(c - origin) <= map_radius_m).all(axis=1).any())
    return _Export(kind, ctx, ctx.log, ctx.vmap, ctx.t0_ns - round(2.5 * NS), ctx.t0_ns + 5 * NS, ctx.track_id,
                   geom, keep)


def _object_entities(src: _Export, t: int, rows: list[int], ego_rows: np.ndarray | None, ids: np.ndarray,
                     h_of: np.ndarray, z_of: np.ndarray) -> list[SceneEntity]:
    """The boxes of the tracks (rows) and of the ego on one frame at ``t`` (ns)."""
    tr, eg = src.log.tracks, src.log.ego
    entities = []
    for r in rows:
        is_t = ids[r] == src.target
        rgba = RGBA["target"] if is_t else RGBA.get(str(tr.object_class[r]), RGBA["unknown"])
        h = float(h_of[r])
        speed = float(np.hypot(tr.vx_mps[r], tr.vy_mps[r]))
        entities.append(SceneEntity(
            timestamp=_ts(t), frame_id=MAP_FRAME, id=f"track/{ids[r]}", lifetime=Duration(),
            metadata=[KeyValuePair(key="class", value=str(tr.object_class[r])),
                      KeyValuePair(key="speed_mps", value=f"{speed:.2f}")],
            cubes=[_cube(float(tr.x_m[r]), float(tr.y_m[r]), float(z_of[r]), float(tr.yaw_rad[r]),
                         (float(tr.length_m[r]), float(tr.width_m[r]), h), rgba)]))
    if ego_rows is not None and len(ego_rows):
        e = int(ego_rows[0])
        entities.append(SceneEntity(
            timestamp=_ts(t), frame_id=MAP_FRAME, id="ego", lifetime=Duration(),
            metadata=[KeyValuePair(key="class", value="ego")],
            cubes=[_cube(float(eg.x_m[e]), float(eg.y_m[e]), 0.75, float(eg.yaw_rad[e]),
                         (EGO_LENGTH_M, EGO_WIDTH_M, 1.5), RGBA["ego"])]))
    return entities


def _frame_pose(src: _Export, rows: np.ndarray, ego_rows: np.ndarray | None, ids: np.ndarray
                ) -> tuple[str, float, float, float] | None:
    """map -> target (event) or map -> ego (log), from the nearest state on this frame: (child, x, y, yaw)."""
    tr, eg = src.log.tracks, src.log.ego
    if src.target is not None:
        hit = rows[ids[rows] == src.target]
        if len(hit):
            r = int(hit[0])
            return ("target", float(tr.x_m[r]), float(tr.y_m[r]), float(tr.yaw_rad[r]))
    elif ego_rows is not None and len(ego_rows):
        e = int(ego_rows[0])
        return ("ego", float(eg.x_m[e]), float(eg.y_m[e]), float(eg.yaw_rad[e]))
    return None


def export_mcap(dataset_dir: Path, id_value: str, out_path: Path, *, map_period_s: float = 2.0,
                map_radius_m: float = 150.0) -> ExportInfo:
    """Write the event or log ``id_value`` of ``dataset_dir`` to ``out_path`` (see the module docstring).

    An event export keeps the map elements within ``map_radius_m`` of the target's t0 position; a log
    export keeps the whole map.
    """
    _require()
    src = _export_source(dataset_dir, id_value, map_radius_m)
    log, ctx, target = src.log, src.ctx, src.target
    tr, eg = log.tracks, log.ego
    grid = _grid(src.t_start, src.t_end)
    light_lanes, light_states = _light_frames(log, src.vmap, grid, src.keep)
    ids = tr.track_id.astype(str)
    per_frame = _states_on_grid(tr.timestamp_ns, ids, grid, NS // 20)
    ego_frames = _states_on_grid(eg.timestamp_ns, np.zeros(len(eg), dtype="<U1"), grid, NS // 20)
    h_of = np.where(np.isfinite(tr.height_m), tr.height_m, 1.5).astype(np.float64)
    # z_m is the box centre; without it the box stands on z = 0.
    z_of = np.where(np.isfinite(tr.z_m), tr.z_m, h_of / 2)
    future_pts = np.zeros((0, 2))
    if target is not None:
        trow = ctx.target_rows()
        fut = trow[(tr.timestamp_ns[trow] >= ctx.t0_ns) & (tr.timestamp_ns[trow] <= ctx.t0_ns + 5 * NS + NS // 20)]
        future_pts = np.stack([tr.x_m[fut], tr.y_m[fut]], -1)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    info = ExportInfo(out_path, src.kind, len(grid))
    map_every = max(1, round(map_period_s * FRAME_HZ))
    tmp = out_path.with_name(out_path.name + ".tmp")
    with open(tmp, "wb") as fh:
        w = _Writer(fh)
        w.metadata("rotr", {"dataset": Path(dataset_dir).name, "kind": src.kind, "id": str(id_value),
                            "log_id": log.meta.log_id, "map_id": log.meta.map_id, "map_frame": log.meta.frame,
                            "licence": log.meta.licence, "rotr_version": __version__})
        for g, t in enumerate(grid.tolist()):
            if g % map_every == 0:
                mu = map_update(src.geom, t)
                info.map_entities = len(mu.entities)
                w.write("/map", mu, t)
            rows = per_frame.get(g, np.zeros(0, dtype=np.int64))
            ego_rows = ego_frames.get(g)
            entities = _object_entities(src, t, rows.tolist(), ego_rows, ids, h_of, z_of)
            info.object_entities += len(entities)
            # Delete everything older than this frame first, so tracks that ended do not linger (deletions
            # only remove entities with an earlier timestamp, never the ones of this message).
            w.write("/objects", SceneUpdate(
                deletions=[SceneEntityDeletion(timestamp=_ts(t), type=SceneEntityDeletion.ALL)],
                entities=entities), t)
            if light_lanes and (g % map_every == 0 or light_states[g] != light_states[g - 1]):
                w.write("/lights", light_update(light_lanes, light_states[g], t), t)
            if target is not None and len(future_pts) >= 2:
                w.write("/target/future", SceneUpdate(entities=[SceneEntity(
                    timestamp=_ts(t), frame_id=MAP_FRAME, id="target/future", lifetime=Duration(), frame_locked=True,
                    metadata=[KeyValuePair(key="t0_ns", value=str(ctx.t0_ns))],
                    lines=[_line(future_pts, LinePrimitive.LINE_STRIP, RGBA["future"], 0.3, 0.05)])]), t)
            pose = _frame_pose(src, rows, ego_rows, ids)
            if pose is not None:
                w.write("/tf", FrameTransform(timestamp=_ts(t), parent_frame_id=MAP_FRAME, child_frame_id=pose[0],
                                              translation=Vector3(x=pose[1], y=pose[2], z=0.0),
                                              rotation=_quat_z(pose[3])), t)
        w.finish()
    tmp.replace(out_path)
    info.messages = dict(sorted(w.counts.items()))
    return info

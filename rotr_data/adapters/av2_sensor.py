"""Argoverse 2 Sensor Dataset logs -> canonical log + map.

Input layout (one log folder)::

    <log_id>/annotations.feather | annotations_with_ego.feather   cuboids, ego frame, 10 Hz
    <log_id>/city_SE3_egovehicle.feather                           ego poses, city frame, ~170 Hz, irregular
    <log_id>/map/log_map_archive_<log_id>____<CITY>_city_<n>.json  vector map, city frame

Frames and conventions
    * Cuboids are in the ego frame of their own lidar sweep (x forward, y left, z up, m). The ego pose
      ``city_SE3_egovehicle`` maps ego to city: ``p_city = R(q) @ p_ego + t``. Each cuboid is moved with the
      pose whose ``timestamp_ns`` is *equal* to the sweep time (the pose stream contains every sweep time
      exactly, so this is an exact join; a sweep without a pose is an :class:`InputError`).
    * Cuboid orientation is composed the same way, ``q_city = q_ego * q_box``, and the yaw is read from the
      composed quaternion and wrapped to (-pi, pi].
    * The canonical frame is the AV2 city frame, named ``av2/<CITY>_city`` (e.g. ``av2/PIT_city``); the map
      shares it, so there is no projection (``Projection(kind="none")``).

Velocity and acceleration (``derived_mask``)
    Per track, sorted by time, a quadratic ``p(tau) = a + b tau + c tau^2`` is fitted by least squares to
    x and y over the sample and the ``4k + 2`` before it (``k = 3`` for 10 Hz cuboids: 15 samples, 1.4 s),
    on the *actual* timestamps (``tau = t - t_i``, s): a causal fit, as a tracker's, so that an event's t0
    state reads no future position (:mod:`rotr_data.adapters.kinematics`). Velocity is ``b`` and
    acceleration ``2c`` at ``tau = 0``. Early in a track the window is shorter: 2 samples give a line
    (velocity only), 1 sample gives nothing (NaN). Covariances come from the fit: the residual
    (co)variance ``s_uv = sum r_u r_v / (W - 3)`` times the relevant diagonal entry of ``(A^T A)^-1``; they
    are NaN when the fit has no residual degrees of freedom (``W <= 3``). They describe fit noise, not
    annotation bias. Ego velocity uses the same causal fit over 23 pose samples (~130 ms at ~170 Hz).

Fields
    Position (x, y, z), yaw and extent are *measured* (human-annotated). Position covariance is unknown
    (NaN): AV2 publishes no annotation uncertainty. ``existence_prob`` is 1.0 (ground-truth labels) and
    flagged as derived (a default, not a measurement).

Classes (``source_label`` keeps the AV2 category)
    REGULAR_VEHICLE -> vehicle; LARGE_VEHICLE, BUS, BOX_TRUCK, TRUCK, TRUCK_CAB, VEHICULAR_TRAILER,
    SCHOOL_BUS, ARTICULATED_BUS, RAILED_VEHICLE, MESSAGE_BOARD_TRAILER, TRAFFIC_LIGHT_TRAILER -> bus_truck;
    MOTORCYCLE, MOTORCYCLIST -> motorcyclist; BICYCLE, BICYCLIST, WHEELED_RIDER -> cyclist;
    PEDESTRIAN, STROLLER, WHEELCHAIR, OFFICIAL_SIGNALER -> pedestrian; WHEELED_DEVICE (the device; its
    rider is a separate WHEELED_RIDER cuboid), DOG, ANIMAL and static objects (BOLLARD, CONSTRUCTION_CONE,
    CONSTRUCTION_BARREL, SIGN, STOP_SIGN, MOBILE_PEDESTRIAN_CROSSING_SIGN) -> unknown. Any other label maps
    to ``""`` and is quarantined (``unknown_class_label``). EGO_VEHICLE rows are dropped (the ego is in
    ``ego.parquet``).

Ego
    All rows of ``city_SE3_egovehicle.feather`` are kept (not only sweep times), so downstream code can
    interpolate the ego at any time in the log.

Map (:func:`rotr_data.adapters.av2_map.ingest_av2_map`, shared with ``av2_motion``)
    Lanes with centrelines computed as the mean of the resampled boundaries, markings, topology (ids
    pointing outside the cropped map are kept and counted in ``MapMeta.warnings``), pedestrian crossings
    (``edge1 + reversed(edge2)``), drivable areas (closed implicitly) and intersections from
    ``is_intersection`` lane clusters (``derivation = lane_flag``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

from rotr_data.adapters.av2_map import AV2_MARKING_MAP, ingest_av2_map, map_id_from_filename
from rotr_data.adapters.kinematics import smoothed_derivatives
from rotr_data.adapters.protocol import Adapter, ingest_log_and_map
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle, yaw_from_quaternion
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import LogData, LogMeta, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError

SOURCE_TYPE = "av2_sensor"
ANNOTATION_FILES = ("annotations.feather", "annotations_with_ego.feather")
EGO_LABEL = "EGO_VEHICLE"

AV2_CLASS_MAP: dict[str, str] = {
    "REGULAR_VEHICLE": "vehicle",
    **{k: "bus_truck" for k in (
        "LARGE_VEHICLE", "BUS", "BOX_TRUCK", "TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER", "SCHOOL_BUS",
        "ARTICULATED_BUS", "RAILED_VEHICLE", "MESSAGE_BOARD_TRAILER", "TRAFFIC_LIGHT_TRAILER")},
    "MOTORCYCLE": "motorcyclist", "MOTORCYCLIST": "motorcyclist",
    "BICYCLE": "cyclist", "BICYCLIST": "cyclist", "WHEELED_RIDER": "cyclist",
    "PEDESTRIAN": "pedestrian", "STROLLER": "pedestrian", "WHEELCHAIR": "pedestrian",
    "OFFICIAL_SIGNALER": "pedestrian",
    **{k: "unknown" for k in (
        "WHEELED_DEVICE", "DOG", "ANIMAL", "BOLLARD", "CONSTRUCTION_CONE", "CONSTRUCTION_BARREL", "SIGN",
        "STOP_SIGN", "MOBILE_PEDESTRIAN_CROSSING_SIGN")},
}
"""AV2 category -> canonical ObjectClass value; labels not listed map to "" (quarantined)."""




# ------------------------------------------------------------------------------ rotations
def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``(N, 4)`` unit quaternions (w, x, y, z) -> ``(N, 3, 3)`` rotation matrices."""
    w, x, y, z = (q[:, i] for i in range(4))
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1),
    ], axis=1)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(N, 4)`` quaternions (w, x, y, z)."""
    aw, ax, ay, az = (a[:, i] for i in range(4))
    bw, bx, by, bz = (b[:, i] for i in range(4))
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=1)


def _col(t: pa.Table, name: str, source: str) -> np.ndarray:
    if name not in t.column_names:
        raise InputError(f"{source}: missing column '{name}'")
    return t.column(name).to_numpy()


def _read_feather(path: Path) -> pa.Table:
    try:
        return feather.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(f"{path}: cannot read feather file: {exc}") from None


# ------------------------------------------------------------------------------ log
def _read_ego(path: Path, log_id: str) -> tuple[EgoPoses, np.ndarray, np.ndarray]:
    """Ego poses (all rows) plus ``(N, 4)`` quaternions and ``(N, 3)`` translations, sorted by time."""
    t = _read_feather(path)
    src = str(path)
    ts = _col(t, "timestamp_ns", src).astype(np.int64)
    q = np.stack([_col(t, c, src) for c in ("qw", "qx", "qy", "qz")], axis=1).astype(np.float64)
    p = np.stack([_col(t, c, src) for c in ("tx_m", "ty_m", "tz_m")], axis=1).astype(np.float64)
    order = np.argsort(ts, kind="stable")
    ts, q, p = ts[order], q[order], p[order]
    if len(ts) and np.any(np.diff(ts) <= 0):
        bad = int(np.flatnonzero(np.diff(ts) <= 0)[0]) + 1
        raise InputError(f"{src}: duplicate ego timestamp {ts[bad]} (row {order[bad]})")
    if not np.all(np.isfinite(q)) or not np.all(np.isfinite(p)):
        raise InputError(f"{src}: non-finite ego pose")
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    d = smoothed_derivatives(ts, p[:, :2], np.zeros(len(ts), dtype=np.int64), k=5)  # the causal window: 23 poses
    ego = EgoPoses(
        log_id=np.full(len(ts), log_id, dtype=object), timestamp_ns=ts,
        x_m=p[:, 0], y_m=p[:, 1], z_m=p[:, 2],
        qw=q[:, 0], qx=q[:, 1], qy=q[:, 2], qz=q[:, 3],
        yaw_rad=yaw_from_quaternion(q[:, 0], q[:, 1], q[:, 2], q[:, 3]),
        vx_mps=d["vx"].astype(np.float32), vy_mps=d["vy"].astype(np.float32),
    )
    return ego, q, p


def _build_tracks(
    ann: pa.Table, src: str, log_id: str, ego_ts: np.ndarray, ego_q: np.ndarray, ego_p: np.ndarray
) -> tuple[Tracks, np.ndarray]:
    """Cuboids (ego frame) -> Tracks (city frame), in (track, time) order, plus input row locators."""
    cat = np.asarray(_col(ann, "category", src), dtype=object)
    keep = np.flatnonzero(cat != EGO_LABEL)
    ann = ann.take(pa.array(keep))
    cat = cat[keep]
    ts = _col(ann, "timestamp_ns", src).astype(np.int64)
    tid = np.asarray(_col(ann, "track_uuid", src), dtype=object)
    # Exact join of every sweep time to its ego pose.
    j = np.searchsorted(ego_ts, ts)
    jc = np.clip(j, 0, len(ego_ts) - 1)
    miss = (j >= len(ego_ts)) | (ego_ts[jc] != ts)
    if np.any(miss):
        r = int(np.flatnonzero(miss)[0])
        raise InputError(f"{src}: row {keep[r]}: no ego pose at timestamp_ns {ts[r]} (exact match required)")
    q_box = np.stack([_col(ann, c, src) for c in ("qw", "qx", "qy", "qz")], axis=1).astype(np.float64)
    p_box = np.stack([_col(ann, c, src) for c in ("tx_m", "ty_m", "tz_m")], axis=1).astype(np.float64)
    R = _quat_to_matrix(ego_q[jc])
    p_city = np.einsum("nij,nj->ni", R, p_box) + ego_p[jc]
    q_city = _quat_mul(ego_q[jc], q_box)
    yaw = yaw_from_quaternion(q_city[:, 0], q_city[:, 1], q_city[:, 2], q_city[:, 3])

    # Sort by (track, time) for the per-track fit; input row index is the record locator.
    codes = np.unique(tid.astype(str), return_inverse=True)[1]
    order = np.lexsort((ts, codes))
    ts, tid, cat, codes = ts[order], tid[order], cat[order], codes[order]
    p_city, yaw = p_city[order], yaw[order]
    record = np.char.add("row ", keep[order].astype(str))
    # The fit needs strictly increasing times per track; duplicates are left for quarantine_tracks.
    d = smoothed_derivatives(ts, p_city[:, :2], codes, k=3)
    n = len(ts)
    f32 = np.float32
    cls = np.array([AV2_CLASS_MAP.get(str(c), "") for c in cat], dtype=object)
    measured = int(FieldFlag.POSITION | FieldFlag.Z | FieldFlag.YAW | FieldFlag.EXTENT)
    der = np.full(n, int(FieldFlag.EXISTENCE), dtype=np.int64)
    der |= np.where(np.isfinite(d["vx"]), int(FieldFlag.VELOCITY), 0)
    der |= np.where(np.isfinite(d["ax"]), int(FieldFlag.ACCELERATION), 0)
    der |= np.where(np.isfinite(d["vel_xx"]), int(FieldFlag.VELOCITY_COV), 0)
    der |= np.where(np.isfinite(d["acc_xx"]), int(FieldFlag.ACCELERATION_COV), 0)
    size = {c: _col(ann, c, src).astype(f32)[order] for c in ("length_m", "width_m", "height_m")}
    tracks = Tracks(
        log_id=np.full(n, log_id, dtype=object), timestamp_ns=ts, track_id=tid, object_class=cls,
        source_label=cat, existence_prob=np.ones(n, dtype=f32),
        x_m=p_city[:, 0], y_m=p_city[:, 1], z_m=p_city[:, 2], yaw_rad=wrap_angle(yaw),
        vx_mps=d["vx"].astype(f32), vy_mps=d["vy"].astype(f32),
        ax_mps2=d["ax"].astype(f32), ay_mps2=d["ay"].astype(f32),
        length_m=size["length_m"], width_m=size["width_m"], height_m=size["height_m"],
        pos_cov_xx=np.full(n, np.nan, f32), pos_cov_xy=np.full(n, np.nan, f32), pos_cov_yy=np.full(n, np.nan, f32),
        vel_cov_xx=d["vel_xx"].astype(f32), vel_cov_xy=d["vel_xy"].astype(f32), vel_cov_yy=d["vel_yy"].astype(f32),
        acc_cov_xx=d["acc_xx"].astype(f32), acc_cov_xy=d["acc_xy"].astype(f32), acc_cov_yy=d["acc_yy"].astype(f32),
        measured_mask=np.full(n, measured, dtype=np.uint16), derived_mask=der.astype(np.uint16),
    )
    # Canonical order is (timestamp, track); quarantine checks order per track, which this preserves.
    final = np.lexsort((tid.astype(str), ts))
    return tracks.take(final), record[final]


def find_map_file(log_dir: Path) -> Path:
    """The ``map/log_map_archive_*.json`` of a log folder (exactly one)."""
    files = sorted((Path(log_dir) / "map").glob("log_map_archive_*.json"))
    if len(files) != 1:
        raise InputError(f"{log_dir}/map: expected exactly one log_map_archive_*.json, found {len(files)}")
    return files[0]


def ingest_av2_sensor(
    log_dir: Path,
    *,
    licence: str = "CC BY-NC-SA 4.0 (Argoverse 2 terms of use)",
    provenance: str = "",
) -> tuple[LogData, VectorMap]:
    """Read one AV2 sensor log folder into a canonical log and its map (both in the city frame).

    Args:
        log_dir: the ``<log_id>`` folder (see the module docstring for its layout).
        licence: carried into ``LogMeta``/``MapMeta``.
        provenance: free text carried likewise (e.g. dataset split and release).

    Returns:
        ``(log, map)``; ``log.meta.map_id == map.meta.map_id`` and both share ``frame``.

    Raises:
        InputError: missing files/columns, or a sweep without an exactly matching ego pose.
        MapError: a map file that cannot be interpreted.
    """
    log_dir = Path(log_dir)
    if not log_dir.is_dir():
        raise InputError(f"{log_dir}: not a directory")
    log_id = safe_id(log_dir.name)
    ann_paths = [log_dir / n for n in ANNOTATION_FILES if (log_dir / n).exists()]
    if not ann_paths:
        raise InputError(f"{log_dir}: none of {list(ANNOTATION_FILES)} found")
    if len(ann_paths) > 1:
        raise InputError(f"{log_dir}: both {ANNOTATION_FILES[0]} and {ANNOTATION_FILES[1]} exist; ambiguous")
    ann_path, ego_path = ann_paths[0], log_dir / "city_SE3_egovehicle.feather"
    if not ego_path.exists():
        raise InputError(f"{ego_path}: missing")
    map_path = find_map_file(log_dir)

    vmap = ingest_av2_map(map_path, licence=licence, provenance=provenance)
    ego, ego_q, ego_p = _read_ego(ego_path, log_id)
    ann = _read_feather(ann_path)
    tracks, record = _build_tracks(ann, str(ann_path), log_id, ego.timestamp_ns, ego_q, ego_p)
    rejects = Rejects(log_id)
    tracks = quarantine_tracks(tracks, rejects, source=str(ann_path), record=record)

    all_ts = np.concatenate([tracks.timestamp_ns, ego.timestamp_ns])
    meta = LogMeta(
        log_id=log_id, map_id=vmap.meta.map_id, frame=vmap.meta.frame, source_type=SOURCE_TYPE,
        licence=licence, provenance=provenance,
        # The paths as given (not relative to the log folder): the ingest stage stores them relative to the
        # dataset, which must not depend on the working directory.
        sources=[SourceFile(path=str(p), sha256=sha256_file(p)) for p in (ann_path, ego_path, map_path)],
        t_start_ns=int(all_ts.min()) if len(all_ts) else 0, t_end_ns=int(all_ts.max()) if len(all_ts) else 0,
        notes=["ego: all city_SE3_egovehicle rows kept (irregular ~170 Hz)",
               "velocity/acceleration: causal local quadratic fit, 15 samples (tracks), 23 (ego)"],
    )
    return LogData(meta=meta, tracks=tracks, ego=ego, traffic_lights=TrafficLightStates.empty(),
                   rejects=rejects), vmap


__all__ = ["AV2_CLASS_MAP", "AV2_MARKING_MAP", "find_map_file", "ingest_av2_map", "ingest_av2_sensor",
           "map_id_from_filename", "smoothed_derivatives"]


# ------------------------------------------------------------------------------------------ adapter
_ingest = ingest_log_and_map(ingest_av2_sensor)


def is_av2_log(p: Path) -> bool:
    """An AV2 sensor log folder: annotations and ``city_SE3_egovehicle.feather``."""
    has_ann = any((p / a).exists() for a in ANNOTATION_FILES)
    return p.is_dir() and has_ann and (p / "city_SE3_egovehicle.feather").exists()


def _expand(p: Path) -> list[Path]:
    """A log folder, or a folder of log folders (one level)."""
    if not p.is_dir() or is_av2_log(p):
        return [p]
    subs = sorted(q for q in p.iterdir() if is_av2_log(q))
    if not subs:
        raise InputError(f"{p}: not an Argoverse 2 sensor log folder (needs {ANNOTATION_FILES[0]} "
                         "and city_SE3_egovehicle.feather)")
    return subs


ADAPTER = Adapter(
    name="av2-sensor", detect=is_av2_log,
    detect_rule="a folder with `annotations.feather` and `city_SE3_egovehicle.feather` (its map: `map/*.json`)",
    recipe="av2_sensor", licence="CC BY-NC-SA 4.0 (Argoverse 2 terms of use; non-commercial)", ingest=_ingest,
    expand=_expand,
)

"""Random but valid Autoware message frames, for tests and the decode benchmark (deterministic per seed)."""

from __future__ import annotations

import numpy as np

from rotr_data.ros2.frames import AUTOWARE_LABELS, ObjectsFrame, OdometryFrame, TrafficSignalsFrame
from rotr_data.ros2.writer import AutowareMcapWriter


def _cov(rng: np.random.Generator, k: int) -> np.ndarray:
    a = rng.normal(size=(k, 6, 6)) * 0.1
    return a @ np.swapaxes(a, 1, 2)


def random_objects_frame(
    rng: np.random.Generator, stamp_ns: int, k: int, *, frame_id: str = "map", max_classes: int = 3,
    polygon_share: float = 0.3, uuids: np.ndarray | None = None,
) -> ObjectsFrame:
    """``k`` objects with 1..``max_classes`` classifications each; a ``polygon_share`` of them carry a
    3..8-point polygon footprint (shape_type 2)."""
    ncls = rng.integers(1, max_classes + 1, size=k)
    poly = rng.random(k) < polygon_share
    npts = np.where(poly, rng.integers(3, 9, size=k), 0)
    yaw = rng.uniform(-np.pi, np.pi, size=k)
    q = np.zeros((k, 4))
    q[:, 2], q[:, 3] = np.sin(yaw / 2), np.cos(yaw / 2)
    m, p = int(ncls.sum()), int(npts.sum())
    co = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(ncls, out=co[1:])
    fo = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(npts, out=fo[1:])
    return ObjectsFrame(
        stamp_ns=stamp_ns, frame_id=frame_id,
        uuid=uuids if uuids is not None else rng.integers(0, 256, size=(k, 16), dtype=np.uint8),
        existence_prob=rng.random(k).astype(np.float32), class_offsets=co,
        class_label=rng.integers(0, len(AUTOWARE_LABELS), size=m).astype(np.uint8),
        class_prob=rng.random(m).astype(np.float32),
        position=rng.normal(size=(k, 3)) * 50, orientation=q, pose_cov=_cov(rng, k),
        orientation_availability=rng.integers(0, 3, size=k).astype(np.uint8),
        twist_linear=rng.normal(size=(k, 3)), twist_angular=rng.normal(size=(k, 3)) * 0.1, twist_cov=_cov(rng, k),
        accel_linear=rng.normal(size=(k, 3)), accel_angular=rng.normal(size=(k, 3)) * 0.1, accel_cov=_cov(rng, k),
        is_stationary=rng.random(k) < 0.2, shape_type=np.where(poly, 2, 0).astype(np.uint8),
        footprint_offsets=fo, footprint=rng.normal(size=(p, 3)).astype(np.float32),
        dimensions=np.abs(rng.normal(size=(k, 3))) + 0.5,
    )


def random_signals_frame(rng: np.random.Generator, stamp_ns: int, g: int) -> TrafficSignalsFrame:
    """``g`` groups with 0..3 elements each; colours, shapes, statuses are valid TL_* indices."""
    ne = rng.integers(0, 4, size=g)
    e = int(ne.sum())
    eo = np.zeros(g + 1, dtype=np.int64)
    np.cumsum(ne, out=eo[1:])
    return TrafficSignalsFrame(
        stamp_ns=stamp_ns, group_id=rng.integers(1, 1 << 30, size=g).astype(np.int64), element_offsets=eo,
        color=rng.integers(0, 5, size=e).astype(np.uint8), shape=rng.integers(0, 11, size=e).astype(np.uint8),
        status=rng.integers(0, 4, size=e).astype(np.uint8), confidence=rng.random(e).astype(np.float32),
    )


def random_odometry_frame(rng: np.random.Generator, stamp_ns: int) -> OdometryFrame:
    yaw = rng.uniform(-np.pi, np.pi)
    return OdometryFrame(
        stamp_ns=stamp_ns, frame_id="map", child_frame_id="base_link", position=rng.normal(size=3) * 10,
        orientation=np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]), pose_cov=_cov(rng, 1)[0],
        twist_linear=rng.normal(size=3), twist_angular=rng.normal(size=3) * 0.1, twist_cov=_cov(rng, 1)[0],
    )


POINTCLOUD_SCHEMA = "uint8[] data\n"
"""A stand-in for ``sensor_msgs/msg/PointCloud2``: one opaque byte array (rotr never decodes it)."""


def write_log_with_blob_topic(path: str, *, seconds: float, blob_bytes: int, blob_hz: float = 10.0,
                              objects_per_frame: int = 30, seed: int = 0, chunk_size: int = 1 << 20,
                              interleave: bool = True) -> dict[str, int]:
    """An Autoware log (objects, signals, odometry at 10 Hz) with a lidar-sized opaque topic ``/sensing/lidar``
    (``blob_bytes`` per message at ``blob_hz``) written beside it; returns message counts per kind.

    ``interleave=False`` writes the lidar messages after all the others (as a merge of per-topic recordings
    does), so that chunks hold one kind or the other."""
    rng = np.random.default_rng(seed)
    brng = np.random.default_rng([seed, 1])
    t0 = 1_700_000_000_000_000_000
    n = round(seconds * 10)
    every = max(round(10 / blob_hz), 1)
    counts = {"objects": 0, "signals": 0, "odometry": 0, "blob": 0}
    with AutowareMcapWriter(path, chunk_size=chunk_size) as w:
        ch = w.add_topic("/sensing/lidar", schema_name="rotr_test/msg/Blob", schema_text=POINTCLOUD_SCHEMA)
        for k in range(n):
            t = t0 + k * 100_000_000
            w.write_objects(random_objects_frame(rng, t, objects_per_frame))
            w.write_signals(random_signals_frame(rng, t, 4))
            w.write_odometry(random_odometry_frame(rng, t))
            counts["objects"] += 1
            counts["signals"] += 1
            counts["odometry"] += 1
            if k % every == 0 and interleave:
                w.write_raw(ch, t, brng.bytes(blob_bytes))  # fresh bytes: incompressible, like clouds
                counts["blob"] += 1
        if not interleave:
            for k in range(0, n, every):
                w.write_raw(ch, t0 + k * 100_000_000, brng.bytes(blob_bytes))
                counts["blob"] += 1
    return counts

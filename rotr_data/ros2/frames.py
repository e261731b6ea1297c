"""Struct-of-arrays payloads of the three Autoware topics, as the MCAP writer takes them and the fast
decoder returns them. Field meanings follow the ROS 2 messages; frames are noted per field.

These are the *message-level* form (one per ROS message). The Autoware ingest adapter turns a stream
of them into the canonical tables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(kw_only=True)
class ObjectArrays:
    """The per-object arrays of ``TrackedObjects``: one message's (:class:`ObjectsFrame`, which documents
    them) or a batch's concatenation of them (:class:`rotr_data.ros2.autoware.ObjectsBatch`)."""

    uuid: np.ndarray
    existence_prob: np.ndarray
    class_offsets: np.ndarray
    class_label: np.ndarray
    class_prob: np.ndarray
    position: np.ndarray
    orientation: np.ndarray
    pose_cov: np.ndarray
    orientation_availability: np.ndarray
    twist_linear: np.ndarray
    twist_angular: np.ndarray
    twist_cov: np.ndarray
    accel_linear: np.ndarray
    accel_angular: np.ndarray
    accel_cov: np.ndarray
    is_stationary: np.ndarray
    shape_type: np.ndarray
    footprint_offsets: np.ndarray
    footprint: np.ndarray
    dimensions: np.ndarray


@dataclass
class ObjectsFrame(ObjectArrays):
    """One ``TrackedObjects`` message with ``K`` objects.

    Shapes and dtypes:

    * ``uuid`` (K, 16) uint8: ``unique_identifier_msgs/UUID`` bytes.
    * ``existence_prob`` (K,) float32.
    * ``class_offsets`` (K + 1,) int64; object ``k`` owns classifications
      ``class_label[class_offsets[k]:class_offsets[k + 1]]`` and the same slice of ``class_prob``.
      ``class_label`` (M,) uint8 holds the *canonical Autoware label name index* into
      :data:`AUTOWARE_LABELS` (writer and decoder translate to each layout's own enum values);
      ``class_prob`` (M,) float32.
    * ``position`` (K, 3) float64, m, in ``frame_id`` (the map frame).
    * ``orientation`` (K, 4) float64, quaternion (x, y, z, w), map <- object.
    * ``pose_cov`` (K, 6, 6) float64, row-major ROS covariance over (x, y, z, roll, pitch, yaw).
    * ``orientation_availability`` (K,) uint8 (0 unavailable, 1 sign unknown, 2 available).
    * ``twist_linear``/``twist_angular`` (K, 3) float64, m/s and rad/s, in the *object* frame
      (Autoware convention: x is longitudinal velocity).
    * ``twist_cov`` (K, 6, 6) float64, object frame.
    * ``accel_linear``/``accel_angular`` (K, 3) float64, m/s² and rad/s², object frame; ``accel_cov``
      (K, 6, 6) float64.
    * ``is_stationary`` (K,) bool.
    * ``shape_type`` (K,) uint8 (0 bounding box, 1 cylinder, 2 polygon).
    * ``footprint_offsets`` (K + 1,) int64 and ``footprint`` (P, 3) float32: polygon points in the object
      frame, m (may be empty for boxes).
    * ``dimensions`` (K, 3) float64: length, width, height, m.
    """

    stamp_ns: int
    frame_id: str

    def __len__(self) -> int:
        return len(self.existence_prob)


AUTOWARE_LABELS: tuple[str, ...] = ("UNKNOWN", "CAR", "TRUCK", "BUS", "TRAILER", "MOTORCYCLE", "BICYCLE", "PEDESTRIAN")
"""Label names shared by both Autoware layouts; ``ObjectsFrame.class_label`` indexes this tuple."""


@dataclass(kw_only=True)
class SignalArrays:
    """The per-group and per-element arrays of a traffic-signal message (:class:`TrafficSignalsFrame`, which
    documents them) or a batch's concatenation of them (:class:`rotr_data.ros2.autoware.SignalsBatch`)."""

    group_id: np.ndarray
    element_offsets: np.ndarray
    color: np.ndarray
    shape: np.ndarray
    status: np.ndarray
    confidence: np.ndarray


@dataclass
class TrafficSignalsFrame(SignalArrays):
    """One traffic-signal message with ``G`` groups and ``E`` elements (bulbs) in total.

    * ``group_id`` (G,) int64: Lanelet2 ``traffic_light`` regulatory-element id.
    * ``element_offsets`` (G + 1,) int64: group ``g`` owns elements ``[offsets[g], offsets[g + 1])``.
    * ``color`` / ``shape`` / ``status`` (E,) uint8: indices into :data:`TL_COLORS`, :data:`TL_SHAPES`,
      :data:`TL_STATUSES` (layout-independent; the writer and decoder map to each layout's constants).
    * ``confidence`` (E,) float32.
    """

    stamp_ns: int

    def __len__(self) -> int:
        return len(self.group_id)


TL_COLORS: tuple[str, ...] = ("UNKNOWN", "RED", "AMBER", "GREEN", "WHITE")
TL_SHAPES: tuple[str, ...] = (
    "UNKNOWN", "CIRCLE", "LEFT_ARROW", "RIGHT_ARROW", "UP_ARROW", "UP_LEFT_ARROW", "UP_RIGHT_ARROW",
    "DOWN_ARROW", "DOWN_LEFT_ARROW", "DOWN_RIGHT_ARROW", "CROSS",
)
TL_STATUSES: tuple[str, ...] = ("UNKNOWN", "SOLID_OFF", "SOLID_ON", "FLASHING")


@dataclass(kw_only=True)
class OdometryArrays:
    """The kinematic arrays of ``nav_msgs/Odometry``: one message's (:class:`OdometryFrame`, which documents
    them) or a batch's, with a leading (N,) axis (:class:`rotr_data.ros2.autoware.OdometryBatch`)."""

    position: np.ndarray
    orientation: np.ndarray
    pose_cov: np.ndarray
    twist_linear: np.ndarray
    twist_angular: np.ndarray
    twist_cov: np.ndarray


@dataclass
class OdometryFrame(OdometryArrays):
    """One ``nav_msgs/Odometry`` message (ego kinematic state).

    * ``position`` (3,) float64 m and ``orientation`` (4,) float64 (x, y, z, w), map <- base_link.
    * ``pose_cov`` (6, 6) float64.
    * ``twist_linear``/``twist_angular`` (3,) float64 in ``child_frame_id`` (base_link); ``twist_cov`` (6, 6).
    """

    stamp_ns: int
    frame_id: str
    child_frame_id: str

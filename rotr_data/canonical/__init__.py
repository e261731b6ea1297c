"""The canonical log and map model: versioned tables, struct-of-arrays containers and the on-disk store."""

from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates, wrap_angle, yaw_from_quaternion
from rotr_data.canonical.enums import (
    VEHICLE_CLASSES,
    FieldFlag,
    IntersectionControl,
    IntersectionDerivation,
    MarkingType,
    ObjectClass,
    RejectReason,
    TrafficLightState,
    TurnDirection,
)
from rotr_data.canonical.quality import Rejects, quarantine_tracks
from rotr_data.canonical.store import (
    LogData,
    LogMeta,
    MapMeta,
    Projection,
    SourceFile,
    VectorMap,
    list_logs,
    list_maps,
    polylines_to_numpy,
    read_log,
    read_map,
    safe_id,
    write_log,
    write_map,
)

__all__ = [
    "VEHICLE_CLASSES", "EgoPoses", "FieldFlag", "IntersectionControl", "IntersectionDerivation", "LogData",
    "LogMeta", "MapBuilder", "MapMeta", "MarkingType", "ObjectClass", "Projection", "RejectReason", "Rejects",
    "SourceFile", "Tracks", "TrafficLightState", "TrafficLightStates", "TurnDirection", "VectorMap",
    "list_logs", "list_maps", "polylines_to_numpy", "quarantine_tracks", "read_log", "read_map", "safe_id",
    "wrap_angle", "write_log", "write_map", "yaw_from_quaternion",
]

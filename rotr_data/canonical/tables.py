"""The canonical tables (schema version 1 unless a table says otherwise: intersections and road_lines are v2).

Conventions shared by all tables:

* Units are SI: metres, seconds, radians, m/s, m/s². Time is ``int64`` nanoseconds (``*_ns``).
* All positions of one log are in one metric, right-handed map frame (x east-ish, y north-ish, z up), the
  frame named in the log's ``log.json`` (``frame``) and shared with its map.
* Yaw is counter-clockwise from the map +x axis, wrapped to (-pi, pi].
* Covariances are 2x2 in the map frame, stored as their three distinct entries (xx, xy, yy).
"""

from __future__ import annotations

import pyarrow as pa

from rotr_data.canonical.enums import (
    IntersectionControl,
    IntersectionDerivation,
    MarkingType,
    ObjectClass,
    RejectReason,
    TrackCategory,
    TrafficLightState,
    TurnDirection,
)
from rotr_data.canonical.spec import POLYLINE2, POLYLINE3, STRING_LIST, FieldSpec, TableSpec

F32 = pa.float32()
_CAUSAL = "; NaN if unknown; when derived (derived_mask), from this and earlier positions only"
"""Velocity and acceleration that rotr derives never read a later position (``adapters.kinematics``)."""
F64 = pa.float64()
I64 = pa.int64()
STR = pa.string()


LOG_ID = FieldSpec("log_id", STR, "", "Log identifier")
"""The first column of every log table."""
MAP_ID = FieldSpec("map_id", STR, "", "Map identifier")
"""The first column of every map table."""


def _cov(prefix: str, unit: str, what: str) -> list[FieldSpec]:
    return [
        FieldSpec(f"{prefix}_cov_{c}", F32, unit, f"{what} covariance entry {c} (map frame); NaN if unknown")
        for c in ("xx", "xy", "yy")
    ]


TRACKS = TableSpec(
    name="tracks",
    version=1,
    description="Perceived or annotated objects: one row per (timestamp, track). Excludes the ego.",
    sort_by=("timestamp_ns", "track_id"),
    fields=(
        LOG_ID,
        FieldSpec("timestamp_ns", I64, "ns", "Measurement time"),
        FieldSpec("track_id", STR, "", "Track id, stable within the log (UUID hex or source id)"),
        FieldSpec("object_class", STR, "", "Canonical class", allowed=tuple(ObjectClass.names())),
        FieldSpec("source_label", STR, "", "Class label exactly as the source names it"),
        FieldSpec("existence_prob", F32, "1", "Existence probability / classification confidence in [0, 1]"),
        FieldSpec("x_m", F64, "m", "Box centre x, map frame", finite=True),
        FieldSpec("y_m", F64, "m", "Box centre y, map frame", finite=True),
        FieldSpec("z_m", F64, "m", "Box centre z, map frame; NaN if unknown"),
        FieldSpec("yaw_rad", F64, "rad", "Heading of the box +x axis, CCW from map +x, in (-pi, pi]", finite=True),
        FieldSpec("vx_mps", F32, "m/s", "Velocity x, map frame" + _CAUSAL),
        FieldSpec("vy_mps", F32, "m/s", "Velocity y, map frame" + _CAUSAL),
        FieldSpec("ax_mps2", F32, "m/s^2", "Acceleration x, map frame" + _CAUSAL),
        FieldSpec("ay_mps2", F32, "m/s^2", "Acceleration y, map frame" + _CAUSAL),
        FieldSpec("length_m", F32, "m", "Box extent along its heading", finite=True),
        FieldSpec("width_m", F32, "m", "Box extent across its heading", finite=True),
        FieldSpec("height_m", F32, "m", "Box height; NaN if unknown"),
        *_cov("pos", "m^2", "Position"),
        *_cov("vel", "m^2/s^2", "Velocity"),
        *_cov("acc", "m^2/s^4", "Acceleration"),
        FieldSpec("measured_mask", pa.uint16(), "bits", "FieldFlag bits of fields the source measured"),
        FieldSpec("derived_mask", pa.uint16(), "bits", "FieldFlag bits of fields rotr derived"),
    ),
)

EGO = TableSpec(
    name="ego",
    version=1,
    description="Ego vehicle poses in the map frame: one row per pose message.",
    sort_by=("timestamp_ns",),
    fields=(
        LOG_ID,
        FieldSpec("timestamp_ns", I64, "ns", "Pose time"),
        FieldSpec("x_m", F64, "m", "Ego reference point x, map frame", finite=True),
        FieldSpec("y_m", F64, "m", "Ego reference point y, map frame", finite=True),
        FieldSpec("z_m", F64, "m", "Ego z, map frame; NaN if unknown"),
        FieldSpec("qw", F64, "1", "Orientation quaternion w (map <- ego)", finite=True),
        FieldSpec("qx", F64, "1", "Orientation quaternion x", finite=True),
        FieldSpec("qy", F64, "1", "Orientation quaternion y", finite=True),
        FieldSpec("qz", F64, "1", "Orientation quaternion z", finite=True),
        FieldSpec("yaw_rad", F64, "rad", "Heading, CCW from map +x, in (-pi, pi]", finite=True),
        FieldSpec("vx_mps", F32, "m/s", "Velocity x, map frame; NaN if unknown"),
        FieldSpec("vy_mps", F32, "m/s", "Velocity y, map frame; NaN if unknown"),
    ),
)

TRAFFIC_LIGHTS = TableSpec(
    name="traffic_lights",
    version=1,
    description="Observed traffic-light group states: one row per (timestamp, signal group).",
    sort_by=("timestamp_ns", "signal_id"),
    fields=(
        LOG_ID,
        FieldSpec("timestamp_ns", I64, "ns", "Observation time"),
        FieldSpec("signal_id", STR, "", "Signal / group id (Lanelet2: the traffic_light regulatory element id)"),
        FieldSpec("lane_ids", STRING_LIST, "", "Map lane ids this signal controls (from the map association)"),
        FieldSpec("state", STR, "", "Canonical state", allowed=tuple(TrafficLightState.names())),
        FieldSpec("source_state", STR, "", "State as the source encodes it, e.g. 'red/circle/solid_on'"),
    ),
)

REJECTS = TableSpec(
    name="rejects",
    version=1,
    description="Quarantined input rows with the reason. Nothing is dropped silently.",
    sort_by=(),
    fields=(
        LOG_ID,
        FieldSpec("table", STR, "", "Canonical table the row was meant for"),
        FieldSpec("reason", STR, "", "Why it was rejected", allowed=tuple(RejectReason.names())),
        FieldSpec("detail", STR, "", "Human-readable detail: offending column and value"),
        FieldSpec("source", STR, "", "Input file"),
        FieldSpec("record", STR, "", "Record locator in the input (message index, row index)"),
        FieldSpec("timestamp_ns", I64, "ns", "Row timestamp, if known", nullable=True),
        FieldSpec("track_id", STR, "", "Track id, if known", nullable=True),
    ),
)

TRACK_SUMMARY = TableSpec(
    name="track_summary",
    version=1,
    description="Per-track summary written at ingest, so that statistics never re-read the tracks.",
    sort_by=("track_id",),
    fields=(
        LOG_ID,
        FieldSpec("track_id", STR, "", "Track id"),
        FieldSpec(
            "object_class", STR, "", "Most frequent canonical class of the track", allowed=tuple(ObjectClass.names())
        ),
        FieldSpec("first_ns", I64, "ns", "First timestamp"),
        FieldSpec("last_ns", I64, "ns", "Last timestamp"),
        FieldSpec("n_rows", I64, "", "Rows of the track"),
        FieldSpec("longest_run_s", F64, "s", "Longest continuous run (no gap above 1.5x the log's median step)"),
        FieldSpec("path_length_m", F64, "m", "Summed planar distance between consecutive rows"),
    ),
)

TRACK_CATEGORIES = TableSpec(
    name="track_categories",
    version=1,
    description="Per-track role in a forecasting scenario (focal / scored / unscored / fragment), as the source "
    "assigns it. Written only for sources that name track roles (AV2 Motion Forecasting); one row per track. "
    "A separate table rather than a tracks column: the role is a property of the track, not of each "
    "observation, and the tracks table (written by every adapter) keeps its schema version.",
    sort_by=("track_id",),
    fields=(
        LOG_ID,
        FieldSpec("track_id", STR, "", "Track id, as in the tracks table (the ego has no row there)"),
        FieldSpec("category", STR, "", "Canonical role", allowed=tuple(TrackCategory.names())),
        FieldSpec("source_value", STR, "", "The role exactly as the source encodes it (AV2: object_category 0-3)"),
    ),
)

# ---------------------------------------------------------------------------------------------- map
def _polygon_table(name: str, description: str, id_field: FieldSpec) -> TableSpec:
    """A v1 map table of closed polygons, one row per ``id_field`` (its sort key)."""
    return TableSpec(
        name=name,
        version=1,
        description=description,
        sort_by=(id_field.name,),
        fields=(MAP_ID, id_field, FieldSpec("polygon", POLYLINE2, "m", "Polygon vertices (x, y), counter-clockwise")),
    )


LANES = TableSpec(
    name="lanes",
    version=1,
    description="Lanes (lanelets / lane segments) of one map. Polylines run in the driving direction.",
    sort_by=("lane_id",),
    fields=(
        MAP_ID,
        FieldSpec("lane_id", STR, "", "Lane id, unique in the map (source id as string)"),
        FieldSpec("lane_type", STR, "", "vehicle, bike, bus, crosswalk, other"),
        FieldSpec("centerline", POLYLINE3, "m", "Centreline points (x, y, z), map frame"),
        FieldSpec("left_boundary", POLYLINE3, "m", "Left boundary points (x, y, z)"),
        FieldSpec("right_boundary", POLYLINE3, "m", "Right boundary points (x, y, z)"),
        FieldSpec("left_marking", STR, "", "Left boundary marking", allowed=tuple(MarkingType.names())),
        FieldSpec("right_marking", STR, "", "Right boundary marking", allowed=tuple(MarkingType.names())),
        FieldSpec("left_marking_source", STR, "", "Left marking as the source names it"),
        FieldSpec("right_marking_source", STR, "", "Right marking as the source names it"),
        FieldSpec("successors", STRING_LIST, "", "Lane ids reachable straight after this lane"),
        FieldSpec("predecessors", STRING_LIST, "", "Lane ids leading into this lane"),
        FieldSpec("left_neighbors", STRING_LIST, "", "Adjacent same-direction lanes on the left"),
        FieldSpec("right_neighbors", STRING_LIST, "", "Adjacent same-direction lanes on the right"),
        FieldSpec("turn_direction", STR, "", "Turn through an intersection", allowed=tuple(TurnDirection.names())),
        FieldSpec("is_intersection", pa.bool_(), "", "Lane lies inside an intersection"),
        FieldSpec("intersection_id", STR, "", "Intersection containing the lane", nullable=True),
        FieldSpec("speed_limit_mps", F32, "m/s", "Speed limit; NaN if unknown"),
    ),
)

CROSSWALKS = _polygon_table("crosswalks", "Pedestrian crossings as closed polygons (first point not repeated).",
                            FieldSpec("crosswalk_id", STR, "", "Crosswalk id"))

ROAD_LINES = TableSpec(
    name="road_lines",
    version=2,
    description="Stop lines, yield lines and speed bumps (v2 added kind speed_bump).",
    migrations={1: lambda t: t},  # v1 -> v2 only widened the allowed kinds
    sort_by=("line_id",),
    fields=(
        MAP_ID,
        FieldSpec("line_id", STR, "", "Line id"),
        FieldSpec("kind", STR, "", "stop, yield or speed_bump (closed outline)",
                  allowed=("stop", "yield", "speed_bump")),
        FieldSpec("polyline", POLYLINE2, "m", "Line vertices (x, y)"),
        FieldSpec("lane_ids", STRING_LIST, "", "Lanes that end at / are governed by this line"),
        FieldSpec(
            "regulatory_id", STR, "", "Regulatory element (traffic light, stop sign) that owns it", nullable=True
        ),
    ),
)

DRIVABLE_AREAS = _polygon_table("drivable_areas", "Drivable area polygons (first point not repeated).",
                                FieldSpec("area_id", STR, "", "Area id"))

INTERSECTIONS = TableSpec(
    name="intersections",
    version=2,
    migrations={1: lambda t: t},  # v1 -> v2 only widened the allowed derivations (junction_lanes)
    description="Intersections: one polygon and a stable id each, with the lanes inside.",
    sort_by=("intersection_id",),
    fields=(
        MAP_ID,
        FieldSpec("intersection_id", STR, "", "Stable id within the map; global id is map_id/intersection_id"),
        FieldSpec("polygon", POLYLINE2, "m", "Outer polygon vertices (x, y), counter-clockwise"),
        FieldSpec("lane_ids", STRING_LIST, "", "Lanes inside the intersection"),
        FieldSpec("control", STR, "", "How right of way is regulated", allowed=tuple(IntersectionControl.names())),
        FieldSpec("derivation", STR, "", "How the polygon was obtained", allowed=tuple(IntersectionDerivation.names())),
        FieldSpec("centroid_x_m", F64, "m", "Polygon centroid x", finite=True),
        FieldSpec("centroid_y_m", F64, "m", "Polygon centroid y", finite=True),
    ),
)

TRAFFIC_LIGHT_LANES = TableSpec(
    name="traffic_light_lanes",
    version=1,
    description="Association of traffic-light signals to the lanes they govern.",
    sort_by=("signal_id", "lane_id"),
    fields=(
        MAP_ID,
        FieldSpec("signal_id", STR, "", "Signal id (Lanelet2 traffic_light regulatory element id)"),
        FieldSpec("lane_id", STR, "", "Governed lane (typically the lane ending at the stop line)"),
        FieldSpec("stop_line_id", STR, "", "Stop line of this signal for that lane", nullable=True),
    ),
)

LOG_TABLES: dict[str, TableSpec] = {
    t.name: t for t in (TRACKS, EGO, TRAFFIC_LIGHTS, REJECTS, TRACK_SUMMARY, TRACK_CATEGORIES)
}
MAP_TABLES: dict[str, TableSpec] = {
    t.name: t for t in (LANES, CROSSWALKS, ROAD_LINES, DRIVABLE_AREAS, INTERSECTIONS, TRAFFIC_LIGHT_LANES)
}
ALL_TABLES: dict[str, TableSpec] = {**LOG_TABLES, **MAP_TABLES}

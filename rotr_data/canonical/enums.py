"""Enumerations of the canonical model.

Every enum is stored on disk by its lower-case ``value`` string, so a Parquet file stays readable with
pyarrow alone. The source's own label is always kept beside it (``source_label``/``source_state``).
"""

from __future__ import annotations

import enum


class ValueEnum(str, enum.Enum):
    """A canonical enum: stored by its ``value`` string, which :meth:`names` lists in declaration order."""

    @classmethod
    def names(cls) -> list[str]:
        return [c.value for c in cls]


class ObjectClass(ValueEnum):
    """Canonical class of a tracked object."""

    VEHICLE = "vehicle"
    """Passenger car, van, pickup."""
    BUS_TRUCK = "bus_truck"
    """Bus, truck, trailer and other large vehicles."""
    MOTORCYCLIST = "motorcyclist"
    """Motorcycle or moped with or without its rider."""
    CYCLIST = "cyclist"
    """Bicycle with or without its rider."""
    PEDESTRIAN = "pedestrian"
    """Person on foot, stroller, wheelchair."""
    UNKNOWN = "unknown"
    """Anything else, or a class the source could not name."""


VEHICLE_CLASSES: frozenset[str] = frozenset(
    {ObjectClass.VEHICLE.value, ObjectClass.BUS_TRUCK.value, ObjectClass.MOTORCYCLIST.value}
)
"""Classes that count as vehicles for target selection (the paper predicts vehicles)."""


class TrafficLightState(ValueEnum):
    """Permissibility of the lanes a traffic-light group controls."""

    GO = "go"
    """Green: proceed."""
    YIELD = "yield"
    """Amber, flashing, or unprotected / permissive phase: proceed with caution or yield."""
    STOP = "stop"
    """Red: stop."""
    UNKNOWN = "unknown"
    """Not observed or not decodable."""


class MarkingType(ValueEnum):
    """Painted type of a lane boundary."""

    SOLID = "solid"
    DASHED = "dashed"
    DOUBLE_SOLID = "double_solid"
    SOLID_DASHED = "solid_dashed"
    """Solid on the left side of the boundary (as seen in the driving direction), dashed on the right."""
    DASHED_SOLID = "dashed_solid"
    VIRTUAL = "virtual"
    """No paint: a logical boundary, e.g. inside an intersection."""
    CURB = "curb"
    """Physical road border (curbstone, road_border)."""
    UNKNOWN = "unknown"


class TurnDirection(ValueEnum):
    """Turn a lane makes through an intersection."""

    STRAIGHT = "straight"
    LEFT = "left"
    RIGHT = "right"
    UTURN = "uturn"
    NONE = "none"
    """Not an intersection lane, or the source gives no turn."""


class IntersectionControl(ValueEnum):
    """How right of way is regulated at an intersection."""

    SIGNALIZED = "signalized"
    ALL_WAY_STOP = "all_way_stop"
    PRIORITY = "priority"
    """Right-of-way / yield signs: one road has priority."""
    UNCONTROLLED = "uncontrolled"
    UNKNOWN = "unknown"


class IntersectionDerivation(ValueEnum):
    """How an intersection polygon was obtained."""

    TAGGED = "tagged"
    """The source map tags it explicitly (Lanelet2 ``intersection_area``)."""
    LANE_FLAG = "lane_flag"
    """Union of lanes the source flags as intersection lanes (AV2 ``is_intersection``)."""
    CLUSTERED = "clustered"
    """Clustered from lanes with turn_direction, traffic-light / right-of-way / all-way-stop elements,
    or lanes overlapping other lanes' footprints."""
    JUNCTION_LANES = "junction_lanes"
    """Clustered from lanes inferred to be junction lanes in a map without intersection flags or lane
    footprints (WOMD): signal-controlled lanes, lanes starting at a stop point, lanes whose centreline
    crosses another lane's centreline away from both ends. Added in intersections schema v2."""


class TrackCategory(ValueEnum):
    """Role of a track in a forecasting scenario, as the source assigns it (``track_categories`` table).

    AV2 Motion Forecasting ``object_category``: 0 -> fragment, 1 -> unscored, 2 -> scored, 3 -> focal.
    """

    FOCAL = "focal"
    """The track the scenario was mined for (one per scenario)."""
    SCORED = "scored"
    """Evaluated by the benchmark, besides the focal track."""
    UNSCORED = "unscored"
    """Observed long enough to be used as context, not evaluated."""
    FRAGMENT = "fragment"
    """A short or partial track, context only."""


class RejectReason(ValueEnum):
    """Why a row was quarantined into the ``rejects`` table."""

    NON_FINITE = "non_finite"
    OUT_OF_ORDER = "out_of_order_timestamp"
    DUPLICATE = "duplicate_timestamp_track"
    UNKNOWN_CLASS = "unknown_class_label"
    ZERO_SIZE = "zero_size_box"
    UNDECODABLE = "undecodable_message"


class FieldFlag(enum.IntFlag):
    """Bits of ``measured_mask`` / ``derived_mask`` in the tracks table.

    A bit in ``measured_mask`` says the source measured the field; a bit in ``derived_mask`` says rotr
    derived it (finite differences, fit residuals, defaults). A field with neither bit is unavailable and
    holds NaN.
    """

    POSITION = 1 << 0
    Z = 1 << 1
    YAW = 1 << 2
    VELOCITY = 1 << 3
    ACCELERATION = 1 << 4
    EXTENT = 1 << 5
    POSITION_COV = 1 << 6
    VELOCITY_COV = 1 << 7
    ACCELERATION_COV = 1 << 8
    EXISTENCE = 1 << 9

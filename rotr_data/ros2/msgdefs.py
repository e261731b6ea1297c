"""ROS 2 ``ros2msg`` schema texts of the Autoware topics rotr reads and writes.

Each ``*_SCHEMA`` string is the MCAP ``ros2msg`` form: the main message definition followed by every
dependency, each introduced by a line of 80 ``=`` and ``MSG: pkg/Name`` (what ``mcap-ros2-support`` and
rosbag2 emit). Constants keep their real names and values; the codec maps enum values to
layout-independent indices *by constant name*, so the two layouts may number them differently.

Two layouts:

* **current** (``autoware_perception_msgs``, Autoware ≥ 2023): ``TrackedObjects`` and
  ``TrafficLightGroupArray`` (``TrafficLightElement`` colour/shape/status each numbered from 1 with a
  shared ``UNKNOWN = 0``).
* **legacy** (``autoware_auto_perception_msgs``, tier4 fork used by Autoware.universe until 2023):
  ``TrackedObjects`` (same field layout as the current one in the public definitions) and
  ``TrafficSignalArray`` (``std_msgs/Header`` instead of a bare stamp, ``int32 map_primitive_id`` instead
  of an ``int64`` group id, and ``TrafficLight`` constants in *one* numbering space: RED=1 … WHITE=4,
  CIRCLE=5 … CROSS=14, SOLID_OFF=15, SOLID_ON=16, FLASHING=17, UNKNOWN=18 — from the public
  ``tier4/autoware_auto_msgs`` ``TrafficLight.idl``).
"""

from __future__ import annotations

SEP = "=" * 80
"""Separator line between definitions in a concatenated ``ros2msg`` schema."""


def _join(main: str, deps: list[tuple[str, str]]) -> str:
    parts = [main.strip() + "\n"]
    for name, text in deps:
        parts.append(f"{SEP}\nMSG: {name}\n{text.strip()}\n")
    return "".join(parts)


# ------------------------------------------------------------------------------ common dependencies
_TIME = "int32 sec\nuint32 nanosec"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id"
_UUID = "uint8[16] uuid"
_POINT = "float64 x\nfloat64 y\nfloat64 z"
_POINT32 = "float32 x\nfloat32 y\nfloat32 z"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1"
_POSE = "Point position\nQuaternion orientation"
_POSE_COV = "Pose pose\nfloat64[36] covariance"
_TWIST = "Vector3 linear\nVector3 angular"
_TWIST_COV = "Twist twist\nfloat64[36] covariance"
_ACCEL = "Vector3 linear\nVector3 angular"
_ACCEL_COV = "Accel accel\nfloat64[36] covariance"
_POLYGON = "Point32[] points"

_GEOMETRY_DEPS = [
    ("geometry_msgs/PoseWithCovariance", _POSE_COV),
    ("geometry_msgs/Pose", _POSE),
    ("geometry_msgs/Point", _POINT),
    ("geometry_msgs/Quaternion", _QUATERNION),
    ("geometry_msgs/TwistWithCovariance", _TWIST_COV),
    ("geometry_msgs/Twist", _TWIST),
    ("geometry_msgs/Vector3", _VECTOR3),
    ("geometry_msgs/AccelWithCovariance", _ACCEL_COV),
    ("geometry_msgs/Accel", _ACCEL),
]

_CLASSIFICATION = """
uint8 UNKNOWN = 0
uint8 CAR = 1
uint8 TRUCK = 2
uint8 BUS = 3
uint8 TRAILER = 4
uint8 MOTORCYCLE = 5
uint8 BICYCLE = 6
uint8 PEDESTRIAN = 7

uint8 label
float32 probability
"""

_KINEMATICS = """
# Only position is available, orientation is empty. Note that the shape can be an oriented
# bounding box but the direction the object is facing is unknown, in which case
# orientation_availability is set to UNAVAILABLE.
uint8 UNAVAILABLE = 0
# The orientation is determined up to a sign flip.
uint8 SIGN_UNKNOWN = 1
# The full orientation is available.
uint8 AVAILABLE = 2

geometry_msgs/PoseWithCovariance pose_with_covariance
uint8 orientation_availability
geometry_msgs/TwistWithCovariance twist_with_covariance
geometry_msgs/AccelWithCovariance acceleration_with_covariance
bool is_stationary
"""

_SHAPE = """
uint8 BOUNDING_BOX=0
uint8 CYLINDER=1
uint8 POLYGON=2

uint8 type
geometry_msgs/Polygon footprint
geometry_msgs/Vector3 dimensions
"""


def _tracked_objects(pkg: str) -> str:
    main = f"std_msgs/Header header\n{pkg}/TrackedObject[] objects"
    tracked_object = (
        "unique_identifier_msgs/UUID object_id\n"
        "float32 existence_probability\n"
        f"{pkg}/ObjectClassification[] classification\n"
        f"{pkg}/TrackedObjectKinematics kinematics\n"
        f"{pkg}/Shape shape"
    )
    return _join(
        main,
        [
            ("std_msgs/Header", _HEADER),
            ("builtin_interfaces/Time", _TIME),
            (f"{pkg}/TrackedObject", tracked_object),
            ("unique_identifier_msgs/UUID", _UUID),
            (f"{pkg}/ObjectClassification", _CLASSIFICATION),
            (f"{pkg}/TrackedObjectKinematics", _KINEMATICS),
            *_GEOMETRY_DEPS,
            (f"{pkg}/Shape", _SHAPE),
            ("geometry_msgs/Polygon", _POLYGON),
            ("geometry_msgs/Point32", _POINT32),
        ],
    )


TRACKED_OBJECTS_NAME = "autoware_perception_msgs/msg/TrackedObjects"
TRACKED_OBJECTS_SCHEMA = _tracked_objects("autoware_perception_msgs")

LEGACY_TRACKED_OBJECTS_NAME = "autoware_auto_perception_msgs/msg/TrackedObjects"
LEGACY_TRACKED_OBJECTS_SCHEMA = _tracked_objects("autoware_auto_perception_msgs")

_TL_COLORS = ("RED", "AMBER", "GREEN", "WHITE")
_TL_SHAPES = ("CIRCLE", "LEFT_ARROW", "RIGHT_ARROW", "UP_ARROW", "UP_LEFT_ARROW", "UP_RIGHT_ARROW", "DOWN_ARROW",
              "DOWN_LEFT_ARROW", "DOWN_RIGHT_ARROW", "CROSS")
_TL_STATUSES = ("SOLID_OFF", "SOLID_ON", "FLASHING")
_TL_FIELDS = "uint8 color\nuint8 shape\nuint8 status\nfloat32 confidence\n"


def _uint8_constants(heading: str, names: tuple[str, ...], first: int) -> str:
    """``# constants for HEADING`` and one ``uint8 NAME = value`` line a name, numbered from ``first``."""
    return "".join([f"# constants for {heading}\n", *(f"uint8 {n} = {first + i}\n" for i, n in enumerate(names))])


# The current layout numbers colour, shape and status each from 1, with a shared UNKNOWN = 0.
_TL_ELEMENT = "\n".join([
    "",
    _uint8_constants("common use", ("UNKNOWN",), 0),
    _uint8_constants("color", _TL_COLORS, 1),
    _uint8_constants("shape", _TL_SHAPES, 1),
    _uint8_constants("status", _TL_STATUSES, 1),
    "# variables\n" + _TL_FIELDS,
])

TRAFFIC_LIGHT_GROUP_ARRAY_NAME = "autoware_perception_msgs/msg/TrafficLightGroupArray"
TRAFFIC_LIGHT_GROUP_ARRAY_SCHEMA = _join(
    "builtin_interfaces/Time stamp\nautoware_perception_msgs/TrafficLightGroup[] traffic_light_groups",
    [
        ("builtin_interfaces/Time", _TIME),
        (
            "autoware_perception_msgs/TrafficLightGroup",
            "int64 traffic_light_group_id\nautoware_perception_msgs/TrafficLightElement[] elements",
        ),
        ("autoware_perception_msgs/TrafficLightElement", _TL_ELEMENT),
    ],
)

# The legacy layout numbers all of them in one space, UNKNOWN last.
_LEGACY_TL = "\n".join([
    "",
    _uint8_constants("color", _TL_COLORS, 1),
    _uint8_constants("shape", _TL_SHAPES, 1 + len(_TL_COLORS)),
    _uint8_constants("status", _TL_STATUSES, 1 + len(_TL_COLORS) + len(_TL_SHAPES)),
    _uint8_constants("common use", ("UNKNOWN",), 1 + len(_TL_COLORS) + len(_TL_SHAPES) + len(_TL_STATUSES)),
    _TL_FIELDS,
])

LEGACY_TRAFFIC_SIGNAL_ARRAY_NAME = "autoware_auto_perception_msgs/msg/TrafficSignalArray"
LEGACY_TRAFFIC_SIGNAL_ARRAY_SCHEMA = _join(
    "std_msgs/Header header\nautoware_auto_perception_msgs/TrafficSignal[] signals",
    [
        ("std_msgs/Header", _HEADER),
        ("builtin_interfaces/Time", _TIME),
        (
            "autoware_auto_perception_msgs/TrafficSignal",
            "int32 map_primitive_id\nautoware_auto_perception_msgs/TrafficLight[] lights",
        ),
        ("autoware_auto_perception_msgs/TrafficLight", _LEGACY_TL),
    ],
)

ODOMETRY_NAME = "nav_msgs/msg/Odometry"
ODOMETRY_SCHEMA = _join(
    "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist",
    [
        ("std_msgs/Header", _HEADER),
        ("builtin_interfaces/Time", _TIME),
        *_GEOMETRY_DEPS[:7],
    ],
)

SCHEMAS: dict[str, str] = {
    TRACKED_OBJECTS_NAME: TRACKED_OBJECTS_SCHEMA,
    LEGACY_TRACKED_OBJECTS_NAME: LEGACY_TRACKED_OBJECTS_SCHEMA,
    TRAFFIC_LIGHT_GROUP_ARRAY_NAME: TRAFFIC_LIGHT_GROUP_ARRAY_SCHEMA,
    LEGACY_TRAFFIC_SIGNAL_ARRAY_NAME: LEGACY_TRAFFIC_SIGNAL_ARRAY_SCHEMA,
    ODOMETRY_NAME: ODOMETRY_SCHEMA,
}
"""Schema name (``pkg/msg/Name``) -> ``ros2msg`` text."""

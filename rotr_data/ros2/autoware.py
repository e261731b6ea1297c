"""Autoware message bindings: map between the generic CDR :class:`~rotr_data.ros2.cdr.Level` tree and
struct-of-arrays *batches* of :mod:`rotr_data.ros2.frames` payloads, for both layouts.

A batch concatenates ``N`` messages: every per-object (per-group) array of the frame is concatenated and
``msg_offsets`` (N + 1,) int64 says which rows belong to which message. Nested offsets
(``class_offsets``, ``footprint_offsets``, ``element_offsets``) are global within the batch.

Enumerations go through constant *names*: the ``label`` constants of the schema's
``ObjectClassification`` are looked up in :data:`AUTOWARE_LABELS`, the traffic-light constants in
:data:`TL_COLORS` / :data:`TL_SHAPES` / :data:`TL_STATUSES`. A value without a known name decodes to
:data:`UNRECOGNISED` (255).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TypeVar

import numpy as np

from rotr_data.errors import InputError
from rotr_data.ros2 import msgdefs
from rotr_data.ros2.cdr import Level, Plan, compile_plan, decode_batch
from rotr_data.ros2.frames import (
    AUTOWARE_LABELS,
    TL_COLORS,
    TL_SHAPES,
    TL_STATUSES,
    ObjectArrays,
    ObjectsFrame,
    OdometryArrays,
    OdometryFrame,
    SignalArrays,
    TrafficSignalsFrame,
)

UNRECOGNISED = 255
"""Decoded enum index of a value the schema gives no known constant name for."""


def _offsets(counts: np.ndarray) -> np.ndarray:
    out = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=out[1:])
    return out


def _cat(arrs: list[np.ndarray], shape: tuple[int, ...], dtype: type) -> np.ndarray:
    return np.concatenate(arrs) if arrs else np.zeros((0, *shape), dtype=dtype)


def _cat_offsets(offs: list[np.ndarray]) -> np.ndarray:
    counts = [np.diff(o) for o in offs]
    return _offsets(np.concatenate(counts) if counts else np.zeros(0, dtype=np.int64))


def _stamps(frames: list[ObjectsFrame] | list[TrafficSignalsFrame] | list[OdometryFrame]) -> np.ndarray:
    return np.array([f.stamp_ns for f in frames], dtype=np.int64)


def _msg_offsets(frames: list[ObjectsFrame] | list[TrafficSignalsFrame]) -> np.ndarray:
    return _offsets(np.array([len(f) for f in frames], dtype=np.int64))


_B = TypeVar("_B", bound="_Batch")


class _Batch:
    """What every batch shares: ``N`` messages stamped ``stamp_ns`` (N,) int64, concatenated field by field."""

    stamp_ns: np.ndarray

    def __len__(self) -> int:
        return len(self.stamp_ns)

    @classmethod
    def concat(cls: type[_B], parts: list[_B]) -> _B:
        """``parts`` as one batch: str lists joined, ``*offsets`` re-based, arrays concatenated."""
        kw: dict = {}
        for f in fields(cls):  # every subclass is a dataclass
            vals = [getattr(p, f.name) for p in parts]
            if isinstance(vals[0], list):
                kw[f.name] = [s for v in vals for s in v]
            elif f.name.endswith("offsets"):
                kw[f.name] = _cat_offsets(vals)
            else:
                kw[f.name] = np.concatenate(vals)
        return cls(**kw)


@dataclass
class ObjectsBatch(ObjectArrays, _Batch):
    """``N`` ``TrackedObjects`` messages, ``K`` objects in total; fields as :class:`ObjectsFrame`.

    ``stamp_ns`` (N,) int64, ``frame_id`` list of N str, ``msg_offsets`` (N + 1,) int64; the remaining
    arrays are the concatenation of the frames' arrays (``class_offsets`` (K + 1,) and
    ``footprint_offsets`` (K + 1,) index the batch-wide ``class_*`` / ``footprint`` arrays).
    """

    stamp_ns: np.ndarray
    frame_id: list[str]
    msg_offsets: np.ndarray

    _OBJ = (
        ("uuid", (16,), np.uint8), ("existence_prob", (), np.float32), ("position", (3,), np.float64),
        ("orientation", (4,), np.float64), ("pose_cov", (6, 6), np.float64),
        ("orientation_availability", (), np.uint8), ("twist_linear", (3,), np.float64),
        ("twist_angular", (3,), np.float64), ("twist_cov", (6, 6), np.float64),
        ("accel_linear", (3,), np.float64), ("accel_angular", (3,), np.float64),
        ("accel_cov", (6, 6), np.float64), ("is_stationary", (), np.bool_), ("shape_type", (), np.uint8),
        ("dimensions", (3,), np.float64),
    )

    @classmethod
    def from_frames(cls, frames: list[ObjectsFrame]) -> ObjectsBatch:
        kw: dict = {name: _cat([np.asarray(getattr(f, name), dtype=dt).reshape(-1, *shp) for f in frames], shp, dt)
                    for name, shp, dt in cls._OBJ}
        kw["class_label"] = _cat([np.asarray(f.class_label, dtype=np.uint8) for f in frames], (), np.uint8)
        kw["class_prob"] = _cat([np.asarray(f.class_prob, dtype=np.float32) for f in frames], (), np.float32)
        kw["footprint"] = _cat([np.asarray(f.footprint, dtype=np.float32).reshape(-1, 3) for f in frames],
                               (3,), np.float32)
        kw["class_offsets"] = _cat_offsets([np.asarray(f.class_offsets) for f in frames])
        kw["footprint_offsets"] = _cat_offsets([np.asarray(f.footprint_offsets) for f in frames])
        return cls(
            stamp_ns=_stamps(frames),
            frame_id=[f.frame_id for f in frames],
            msg_offsets=_msg_offsets(frames),
            **kw,
        )

    def frame(self, i: int) -> ObjectsFrame:
        """Message ``i`` as an :class:`ObjectsFrame` (offsets rebased to 0)."""
        a, b = int(self.msg_offsets[i]), int(self.msg_offsets[i + 1])
        co = self.class_offsets[a : b + 1]
        fo = self.footprint_offsets[a : b + 1]
        kw = {name: getattr(self, name)[a:b] for name, _, _ in self._OBJ}
        return ObjectsFrame(
            stamp_ns=int(self.stamp_ns[i]), frame_id=self.frame_id[i], class_offsets=co - co[0],
            class_label=self.class_label[co[0] : co[-1]], class_prob=self.class_prob[co[0] : co[-1]],
            footprint_offsets=fo - fo[0], footprint=self.footprint[fo[0] : fo[-1]], **kw,
        )

    @classmethod
    def concat(cls, parts: list[ObjectsBatch]) -> ObjectsBatch:
        return parts[0] if len(parts) == 1 else super().concat(parts)


@dataclass
class SignalsBatch(SignalArrays, _Batch):
    """``N`` traffic-signal messages, ``G`` groups, ``E`` elements; fields as :class:`TrafficSignalsFrame`."""

    stamp_ns: np.ndarray
    msg_offsets: np.ndarray

    @classmethod
    def from_frames(cls, frames: list[TrafficSignalsFrame]) -> SignalsBatch:
        return cls(
            stamp_ns=_stamps(frames),
            msg_offsets=_msg_offsets(frames),
            group_id=_cat([np.asarray(f.group_id, dtype=np.int64) for f in frames], (), np.int64),
            element_offsets=_cat_offsets([np.asarray(f.element_offsets) for f in frames]),
            **{k: _cat([np.asarray(getattr(f, k), dtype=np.uint8) for f in frames], (), np.uint8)
               for k in ("color", "shape", "status")},
            confidence=_cat([np.asarray(f.confidence, dtype=np.float32) for f in frames], (), np.float32),
        )


@dataclass
class OdometryBatch(OdometryArrays, _Batch):
    """``N`` odometry messages; arrays as :class:`OdometryFrame` with a leading (N,) axis."""

    stamp_ns: np.ndarray
    frame_id: list[str]
    child_frame_id: list[str]

    @classmethod
    def from_frames(cls, frames: list[OdometryFrame]) -> OdometryBatch:
        def st(name: str, shape: tuple[int, ...]) -> np.ndarray:
            return _cat([np.asarray(getattr(f, name), dtype=np.float64).reshape(1, *shape) for f in frames],
                        shape, np.float64)

        return cls(
            stamp_ns=_stamps(frames),
            frame_id=[f.frame_id for f in frames], child_frame_id=[f.child_frame_id for f in frames],
            position=st("position", (3,)), orientation=st("orientation", (4,)), pose_cov=st("pose_cov", (6, 6)),
            twist_linear=st("twist_linear", (3,)), twist_angular=st("twist_angular", (3,)),
            twist_cov=st("twist_cov", (6, 6)),
        )


# ------------------------------------------------------------------------------------ enum tables
def _lut(constants: dict, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(value -> index LUT (256,) uint8, index -> value (len(names),) uint8) by constant name."""
    fwd = np.full(256, UNRECOGNISED, dtype=np.uint8)
    inv = np.zeros(len(names), dtype=np.uint8)
    for i, name in enumerate(names):
        c = constants.get(name)
        if c is None:
            continue
        fwd[int(c[1]) & 0xFF] = i
        inv[i] = int(c[1])
    return fwd, inv


def _vec(lvl: Level, prefix: str, comps: str) -> np.ndarray:
    return np.stack([lvl.cols[f"{prefix}.{c}"] for c in comps], axis=1)


def _stamp(lvl: Level, prefix: str) -> np.ndarray:
    return lvl.cols[f"{prefix}.sec"].astype(np.int64) * 1_000_000_000 + lvl.cols[f"{prefix}.nanosec"].astype(np.int64)


def _put_vec(cols: dict, prefix: str, comps: str, arr: np.ndarray) -> None:
    for i, c in enumerate(comps):
        cols[f"{prefix}.{c}"] = arr[:, i]


def _put_stamp(cols: dict, prefix: str, ns: np.ndarray) -> None:
    sec, nsec = np.divmod(np.asarray(ns, dtype=np.int64), 1_000_000_000)
    cols[f"{prefix}.sec"] = sec.astype(np.int32)
    cols[f"{prefix}.nanosec"] = nsec.astype(np.uint32)


# -------------------------------------------------------------------------------------- objects
class ObjectsCodec:
    """Bind a compiled ``TrackedObjects`` plan (either layout) to :class:`ObjectsBatch`."""

    def __init__(self, plan: Plan, *, source: str = "") -> None:
        self.plan = plan
        for p in ("header", "objects", "objects.classification", "objects.kinematics", "objects.shape"):
            if not plan.has_path(p):
                raise InputError(f"{source}: schema {plan.schema_name!r} has no field {p!r}; not a TrackedObjects")
        consts = plan.constants_of("objects.classification")
        self.label_field = "label" if "label" in {f.name for f in plan.types[self._cls_type()].fields} \
            else "classification"
        self.label_lut, self.label_inv = _lut(consts, AUTOWARE_LABELS)
        self.label_names = np.array([*AUTOWARE_LABELS, *([""] * (256 - len(AUTOWARE_LABELS)))], dtype=object)

    def _cls_type(self) -> str:
        obj = next(f for f in self.plan.types[self.plan.main].fields if f.name == "objects").base
        return next(f for f in self.plan.types[obj].fields if f.name == "classification").base

    def raw_label_name(self, value: int) -> str:
        """Constant name of a raw label value in this schema, or ``"value <v>"``."""
        for name, (_, v) in self.plan.constants_of("objects.classification").items():
            if v == value:
                return name
        return f"value {value}"

    def to_batch(self, lvl: Level) -> tuple[ObjectsBatch, np.ndarray]:
        """Returns the batch and the *raw* label values (M,) uint8 (for reporting unknown labels)."""
        off, o = lvl.seqs["objects"]
        coff, c = o.seqs["classification"]
        foff, fp = o.seqs["shape.footprint.points"]
        raw = c.cols[self.label_field].astype(np.uint8)
        k = "kinematics."
        pw, tw, aw = k + "pose_with_covariance.", k + "twist_with_covariance.", k + "acceleration_with_covariance."
        batch = ObjectsBatch(
            stamp_ns=_stamp(lvl, "header.stamp"), frame_id=lvl.strs["header.frame_id"], msg_offsets=off,
            uuid=o.cols["object_id.uuid"], existence_prob=o.cols["existence_probability"],
            class_offsets=coff, class_label=self.label_lut[raw], class_prob=c.cols["probability"],
            position=_vec(o, pw + "pose.position", "xyz"), orientation=_vec(o, pw + "pose.orientation", "xyzw"),
            pose_cov=o.cols[pw + "covariance"].reshape(-1, 6, 6),
            orientation_availability=o.cols[k + "orientation_availability"],
            twist_linear=_vec(o, tw + "twist.linear", "xyz"), twist_angular=_vec(o, tw + "twist.angular", "xyz"),
            twist_cov=o.cols[tw + "covariance"].reshape(-1, 6, 6),
            accel_linear=_vec(o, aw + "accel.linear", "xyz"), accel_angular=_vec(o, aw + "accel.angular", "xyz"),
            accel_cov=o.cols[aw + "covariance"].reshape(-1, 6, 6),
            is_stationary=o.cols[k + "is_stationary"], shape_type=o.cols["shape.type"],
            footprint_offsets=foff,
            footprint=np.stack([fp.cols[c_] for c_ in "xyz"], axis=1) if fp.n else np.zeros((0, 3), np.float32),
            dimensions=_vec(o, "shape.dimensions", "xyz"),
        )
        return batch, raw

    def to_level(self, b: ObjectsBatch) -> Level:
        top = Level(len(b))
        _put_stamp(top.cols, "header.stamp", b.stamp_ns)
        top.strs["header.frame_id"] = list(b.frame_id)
        k = "kinematics."
        pw, tw, aw = k + "pose_with_covariance.", k + "twist_with_covariance.", k + "acceleration_with_covariance."
        o = Level(len(b.existence_prob))
        oc = o.cols
        oc["object_id.uuid"] = b.uuid
        oc["existence_probability"] = b.existence_prob
        _put_vec(oc, pw + "pose.position", "xyz", b.position)
        _put_vec(oc, pw + "pose.orientation", "xyzw", b.orientation)
        oc[pw + "covariance"] = b.pose_cov.reshape(-1, 36)
        oc[k + "orientation_availability"] = b.orientation_availability
        _put_vec(oc, tw + "twist.linear", "xyz", b.twist_linear)
        _put_vec(oc, tw + "twist.angular", "xyz", b.twist_angular)
        oc[tw + "covariance"] = b.twist_cov.reshape(-1, 36)
        _put_vec(oc, aw + "accel.linear", "xyz", b.accel_linear)
        _put_vec(oc, aw + "accel.angular", "xyz", b.accel_angular)
        oc[aw + "covariance"] = b.accel_cov.reshape(-1, 36)
        oc[k + "is_stationary"] = b.is_stationary
        oc["shape.type"] = b.shape_type
        _put_vec(oc, "shape.dimensions", "xyz", b.dimensions)
        c = Level(len(b.class_label))
        lab = np.asarray(b.class_label, dtype=np.int64)
        if len(lab) and int(lab.max()) >= len(AUTOWARE_LABELS):
            raise ValueError(f"class_label index {int(lab.max())} outside AUTOWARE_LABELS")
        c.cols[self.label_field] = self.label_inv[lab]
        c.cols["probability"] = b.class_prob
        fp = Level(len(b.footprint))
        _put_vec(fp.cols, "", "xyz", b.footprint)
        fp.cols = {k_.lstrip("."): v for k_, v in fp.cols.items()}
        o.seqs["classification"] = (b.class_offsets, c)
        o.seqs["shape.footprint.points"] = (b.footprint_offsets, fp)
        top.seqs["objects"] = (b.msg_offsets, o)
        return top


class SignalsCodec:
    """Bind ``TrafficLightGroupArray`` (current) or ``TrafficSignalArray`` (legacy) to :class:`SignalsBatch`."""

    def __init__(self, plan: Plan, *, source: str = "") -> None:
        self.plan = plan
        if plan.has_path("traffic_light_groups.elements"):
            self.stamp, self.groups, self.gid, self.elems = "stamp", "traffic_light_groups", \
                "traffic_light_group_id", "elements"
        elif plan.has_path("signals.lights"):
            self.stamp, self.groups, self.gid, self.elems = "header.stamp", "signals", "map_primitive_id", "lights"
        else:
            raise InputError(f"{source}: schema {plan.schema_name!r} is neither TrafficLightGroupArray "
                             "nor TrafficSignalArray")
        consts = plan.constants_of(f"{self.groups}.{self.elems}")
        self.luts = {k: _lut(consts, names) for k, names in
                     (("color", TL_COLORS), ("shape", TL_SHAPES), ("status", TL_STATUSES))}

    def to_batch(self, lvl: Level) -> SignalsBatch:
        off, g = lvl.seqs[self.groups]
        eoff, e = g.seqs[self.elems]
        return SignalsBatch(
            stamp_ns=_stamp(lvl, self.stamp), msg_offsets=off, group_id=g.cols[self.gid].astype(np.int64),
            element_offsets=eoff, color=self.luts["color"][0][e.cols["color"]],
            shape=self.luts["shape"][0][e.cols["shape"]], status=self.luts["status"][0][e.cols["status"]],
            confidence=e.cols["confidence"],
        )

    def to_level(self, b: SignalsBatch) -> Level:
        top = Level(len(b))
        _put_stamp(top.cols, self.stamp, b.stamp_ns)
        if self.stamp == "header.stamp":
            top.strs["header.frame_id"] = [""] * len(b)
        g = Level(len(b.group_id))
        g.cols[self.gid] = b.group_id
        e = Level(len(b.color))
        for k in ("color", "shape", "status"):
            e.cols[k] = self.luts[k][1][np.asarray(b.__dict__[k], dtype=np.int64)]
        e.cols["confidence"] = b.confidence
        g.seqs[self.elems] = (b.element_offsets, e)
        top.seqs[self.groups] = (b.msg_offsets, g)
        return top


class OdometryCodec:
    """Bind ``nav_msgs/Odometry`` to :class:`OdometryBatch`."""

    def __init__(self, plan: Plan, *, source: str = "") -> None:
        self.plan = plan
        if not plan.has_path("pose.pose") or not plan.has_path("twist.twist"):
            raise InputError(f"{source}: schema {plan.schema_name!r} is not nav_msgs/Odometry")

    def to_batch(self, lvl: Level) -> OdometryBatch:
        return OdometryBatch(
            stamp_ns=_stamp(lvl, "header.stamp"), frame_id=lvl.strs["header.frame_id"],
            child_frame_id=lvl.strs["child_frame_id"], position=_vec(lvl, "pose.pose.position", "xyz"),
            orientation=_vec(lvl, "pose.pose.orientation", "xyzw"),
            pose_cov=lvl.cols["pose.covariance"].reshape(-1, 6, 6),
            twist_linear=_vec(lvl, "twist.twist.linear", "xyz"), twist_angular=_vec(lvl, "twist.twist.angular", "xyz"),
            twist_cov=lvl.cols["twist.covariance"].reshape(-1, 6, 6),
        )

    def to_level(self, b: OdometryBatch) -> Level:
        top = Level(len(b))
        c = top.cols
        _put_stamp(c, "header.stamp", b.stamp_ns)
        top.strs["header.frame_id"] = list(b.frame_id)
        top.strs["child_frame_id"] = list(b.child_frame_id)
        _put_vec(c, "pose.pose.position", "xyz", b.position)
        _put_vec(c, "pose.pose.orientation", "xyzw", b.orientation)
        c["pose.covariance"] = b.pose_cov.reshape(-1, 36)
        _put_vec(c, "twist.twist.linear", "xyz", b.twist_linear)
        _put_vec(c, "twist.twist.angular", "xyz", b.twist_angular)
        c["twist.covariance"] = b.twist_cov.reshape(-1, 36)
        return top


def layout_schemas(legacy: bool) -> dict[str, tuple[str, str]]:
    """``{"objects" | "signals" | "odometry": (schema name, ros2msg text)}`` of one layout."""
    if legacy:
        return {
            "objects": (msgdefs.LEGACY_TRACKED_OBJECTS_NAME, msgdefs.LEGACY_TRACKED_OBJECTS_SCHEMA),
            "signals": (msgdefs.LEGACY_TRAFFIC_SIGNAL_ARRAY_NAME, msgdefs.LEGACY_TRAFFIC_SIGNAL_ARRAY_SCHEMA),
            "odometry": (msgdefs.ODOMETRY_NAME, msgdefs.ODOMETRY_SCHEMA),
        }
    return {
        "objects": (msgdefs.TRACKED_OBJECTS_NAME, msgdefs.TRACKED_OBJECTS_SCHEMA),
        "signals": (msgdefs.TRAFFIC_LIGHT_GROUP_ARRAY_NAME, msgdefs.TRAFFIC_LIGHT_GROUP_ARRAY_SCHEMA),
        "odometry": (msgdefs.ODOMETRY_NAME, msgdefs.ODOMETRY_SCHEMA),
    }


CODECS = {"objects": ObjectsCodec, "signals": SignalsCodec, "odometry": OdometryCodec}


def make_codec(
    kind: str, schema_name: str, text: str, *, source: str = ""
) -> ObjectsCodec | SignalsCodec | OdometryCodec:
    """Compile ``text`` and bind it for topic ``kind``.

    The codec is tried once on an empty batch, so a schema that parses but lacks a field the codec reads
    (a renamed or missing member) is an :class:`InputError` naming the field, not a ``KeyError`` later."""
    codec = CODECS[kind](compile_plan(schema_name, text, source=source), source=source)
    try:
        codec.to_batch(decode_batch(codec.plan, [])[0])
    except KeyError as exc:
        raise InputError(f"{source}: schema {schema_name!r} lacks the field {exc.args[0]!r} that a {kind} "
                         "message needs") from None
    return codec

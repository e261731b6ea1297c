"""Waymo Open Motion Dataset ``Scenario`` protos, decoded with ``protobuf`` (no TensorFlow).

``scenario.proto`` beside this file is rotr's own definition of the wire layout (see its header);
``scenario_pb2.py`` is generated from it by ``grpcio-tools`` and committed (regeneration command in
the ``.proto``; a test checks that the two agree).

:func:`parse_scenario` adds two checks that protobuf itself does not make:

* **Unknown fields** (field numbers this ``.proto`` does not declare, e.g. the lidar fields 12/13 of
  newer releases) are skipped and *counted* per ``Message.field_number``.
* **Wrong wire type**: protobuf parsers silently move a declared field with an unexpected wire type
  into the unknown fields. Here that is an :class:`InputError` naming the message path, the field and
  both wire types.

Both need a walk over every message, which costs far more than the parse; so the walk runs only when
the payload may carry unknown fields, detected in O(1) Python calls: after ``DiscardUnknownFields()``,
the re-encoded message equals the payload byte for byte exactly when the payload is canonical and has no
unknown fields (published files are canonical; a non-canonical payload just takes the walk).

:func:`points_xyz` / :func:`decode_points` read the repeated ``MapPoint`` fields (polylines, polygons:
~20,000 points per scenario) columnar instead of through one protobuf accessor per coordinate, from the raw
element encodings that :func:`repeated_encodings` (from parsed messages) or :func:`scenario_encodings` (from
the record's bytes, one parse for the whole scenario) return; the ``ObjectState`` rows of the tracks are
read the same way.
"""

from __future__ import annotations

import functools
import itertools
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf import message as _message
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.unknown_fields import UnknownFieldSet

from rotr_data.errors import InputError
from rotr_data.formats.womd import scenario_pb2

Scenario = scenario_pb2.Scenario

WIRE_NAMES = {0: "varint", 1: "fixed64", 2: "length-delimited", 3: "start-group", 4: "end-group", 5: "fixed32"}
_FIXED64 = {FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FIXED64, FieldDescriptor.TYPE_SFIXED64}
_FIXED32 = {FieldDescriptor.TYPE_FLOAT, FieldDescriptor.TYPE_FIXED32, FieldDescriptor.TYPE_SFIXED32}
_LEN = {FieldDescriptor.TYPE_STRING, FieldDescriptor.TYPE_BYTES, FieldDescriptor.TYPE_MESSAGE}


def enum_names(enum: Any) -> dict[int, str]:
    """Value -> name of a generated protobuf enum (e.g. ``scenario_pb2.ObjectType``)."""
    return {v.number: v.name for v in enum.DESCRIPTOR.values}


def enum_name(names: dict[int, str], value: int, enum: str) -> str:
    """The name of ``value`` in ``names`` (from :func:`enum_names`), else ``<enum>_<value>``."""
    return names.get(int(value), f"{enum}_{int(value)}")


def expected_wire_types(field: FieldDescriptor) -> set[int]:
    """Wire types a parser accepts for ``field`` (repeated scalars may come packed or unpacked)."""
    if field.type in _LEN:
        return {2}
    if field.type == FieldDescriptor.TYPE_GROUP:
        return {3}
    base = 1 if field.type in _FIXED64 else 5 if field.type in _FIXED32 else 0
    if field.is_repeated:
        return {base, 2}
    return {base}


def parse_scenario(payload: bytes, *, where: str) -> tuple[Any, dict[str, int]]:
    """Parse one serialized ``Scenario``.

    Args:
        payload: the record's bytes.
        where: locator for messages, e.g. ``"file.tfrecord: record 3 at byte offset 1234"``.

    Returns:
        ``(scenario, unknown_counts)``; ``unknown_counts`` maps ``"Message.number"`` to how many
        unknown fields with that number were skipped (empty for a file matching the ``.proto``).

    Raises:
        InputError: not a decodable ``Scenario`` (cut or garbled bytes), or a declared field with a wrong
            wire type (names the message path and the field).
    """
    msg = Scenario()
    try:
        msg.ParseFromString(payload)
    except _message.DecodeError as exc:
        raise InputError(f"{where}: not a decodable Scenario proto: {exc}") from None
    msg.DiscardUnknownFields()
    # Without unknown fields, a canonically encoded payload (every published file) is exactly the encoding of
    # what was parsed. Conversely, if the encoding of the known fields equals the payload, parsing the payload
    # gave nothing else, so it had no unknown fields. One encode and a byte compare; anything else (unknown
    # fields, or a valid but non-canonical payload) takes the walk below.
    if msg.SerializeToString() == payload:
        return msg, {}
    # Slow path: re-parse with the unknown fields kept and walk every message.
    full = Scenario()
    full.ParseFromString(payload)
    counts: Counter[str] = Counter()
    _walk(full, "Scenario", counts, where)
    return msg, dict(sorted(counts.items()))


def _walk(msg: Any, path: str, counts: Counter[str], where: str) -> None:
    desc = msg.DESCRIPTOR
    for uf in UnknownFieldSet(msg):
        field = desc.fields_by_number.get(uf.field_number)
        if field is not None:
            want = " or ".join(WIRE_NAMES[w] for w in sorted(expected_wire_types(field)))
            if uf.wire_type in expected_wire_types(field):
                # Same wire type but rejected: cannot happen with the int32 enum fields of this .proto.
                raise InputError(f"{where}: {path}.{field.name} (field {uf.field_number}) has a value the "
                                 f"parser rejected")
            raise InputError(f"{where}: {path}.{field.name} (field {uf.field_number}) has wire type "
                             f"{WIRE_NAMES.get(uf.wire_type, uf.wire_type)}, expected {want}")
        counts[f"{desc.name}.{uf.field_number}"] += 1
    for field, value in msg.ListFields():
        if field.type != FieldDescriptor.TYPE_MESSAGE:
            continue
        if field.is_repeated:
            for i, sub in enumerate(value):
                _walk(sub, f"{path}.{field.name}[{i}]", counts, where)
        else:
            _walk(value, f"{path}.{field.name}", counts, where)


# ------------------------------------------------------------------------------- MapPoint columns
# A MapPoint with x, y and z set serializes to 27 bytes: (tag, little-endian double) for fields 1, 2, 3 in
# number order (upb writes known fields in number order; proto2 writes a set field even when it is 0).
_POINT_WIRE = np.dtype([("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8"), ("tz", "u1"), ("z", "<f8")])
_POINT_TAGS = ((1 << 3) | 1, (2 << 3) | 1, (3 << 3) | 1)
_SHADOW_POOL = descriptor_pool.DescriptorPool()


@functools.cache
def _shadow_class(message_name: str, number: int) -> Any:
    """A message class whose only field is ``repeated bytes points = <number>``: parsing a serialized
    ``message_name`` into it yields the raw encoding of each element of that repeated message field (the
    message's other fields become unknown fields of the shadow and are ignored)."""
    name = f"{message_name.replace('.', '_')}_{number}"
    fd = descriptor_pb2.FileDescriptorProto(name=f"rotr_womd_shadow/{name}.proto", package="rotr.womd.shadow",
                                            syntax="proto2")
    fd.message_type.add(name=name).field.add(name="points", number=number, type=FieldDescriptor.TYPE_BYTES,
                                             label=FieldDescriptor.LABEL_REPEATED)
    _SHADOW_POOL.Add(fd)
    return message_factory.GetMessageClass(_SHADOW_POOL.FindMessageTypeByName(f"rotr.womd.shadow.{name}"))


def repeated_encodings(messages: Sequence[Any], field: str) -> tuple[list[bytes], np.ndarray]:
    """The wire encoding (payload, without tag and length) of every element of the repeated message field
    ``field`` of each of ``messages`` (all of one type), flattened in order, and offsets ``(len(messages) + 1,)``
    int64: message ``i`` owns ``encodings[offsets[i]:offsets[i + 1]]``.

    Each message is re-serialized (C) and parsed into a shadow message that declares the field as
    ``repeated bytes``: the elements come back as ``bytes`` without a Python object per sub-field. When the
    serialized scenario is at hand, :func:`scenario_encodings` gives the same lists without re-serializing.
    """
    if not len(messages):
        return [], np.zeros(1, dtype=np.int64)
    shadow = _shadow_class(messages[0].DESCRIPTOR.full_name, messages[0].DESCRIPTOR.fields_by_name[field].number)
    return flatten_encodings([shadow.FromString(m.SerializeToString()).points for m in messages])


def flatten_encodings(per_message: Sequence[Sequence[bytes]]) -> tuple[list[bytes], np.ndarray]:
    """Per-message lists of element encodings -> (one flat list, offsets ``(len(per_message) + 1,)``)."""
    offsets = np.zeros(len(per_message) + 1, dtype=np.int64)
    np.cumsum(np.fromiter(map(len, per_message), dtype=np.int64, count=len(per_message)), out=offsets[1:])
    return list(itertools.chain.from_iterable(per_message)), offsets


@functools.cache
def _scenario_shadow_class() -> Any:
    """``Scenario`` as far as the columnar readers need it, with each repeated ``ObjectState`` / ``MapPoint``
    field declared ``repeated bytes``: tracks (states), map features (the point fields of lanes, road lines,
    road edges, crosswalks, speed bumps, driveways). Same field numbers and the same ``feature_data`` oneof
    (so a payload that sets several members keeps the same one); everything else is unknown to it."""
    fd = descriptor_pb2.FileDescriptorProto(name="rotr_womd_shadow/scenario.proto", package="rotr.womd.shadow",
                                            syntax="proto2")
    rep, opt = FieldDescriptor.LABEL_REPEATED, FieldDescriptor.LABEL_OPTIONAL

    def message(name: str, fields: list[tuple[str, int, int, int, str]], oneof: str = "") -> None:
        m = fd.message_type.add(name=name)
        if oneof:
            m.oneof_decl.add(name=oneof)
        for fname, number, ftype, label, type_name in fields:
            f = m.field.add(name=fname, number=number, type=ftype, label=label)
            if type_name:
                f.type_name = f".rotr.womd.shadow.{type_name}"
            if oneof:
                f.oneof_index = 0

    msg_t, bytes_t = FieldDescriptor.TYPE_MESSAGE, FieldDescriptor.TYPE_BYTES
    message("TrackS", [("states", 3, bytes_t, rep, "")])
    message("LaneS", [("polyline", 8, bytes_t, rep, "")])
    message("LineS", [("polyline", 2, bytes_t, rep, "")])
    message("PolygonS", [("polygon", 1, bytes_t, rep, "")])
    message("FeatureS", [("lane", 3, msg_t, opt, "LaneS"), ("road_line", 4, msg_t, opt, "LineS"),
                         ("road_edge", 5, msg_t, opt, "LineS"), ("stop_sign", 7, bytes_t, opt, ""),
                         ("crosswalk", 8, msg_t, opt, "PolygonS"), ("speed_bump", 9, msg_t, opt, "PolygonS"),
                         ("driveway", 10, msg_t, opt, "PolygonS")], oneof="feature_data")
    message("ScenarioS", [("tracks", 2, msg_t, rep, "TrackS"), ("map_features", 8, msg_t, rep, "FeatureS")])
    _SHADOW_POOL.Add(fd)
    return message_factory.GetMessageClass(_SHADOW_POOL.FindMessageTypeByName("rotr.womd.shadow.ScenarioS"))


def scenario_encodings(payload: bytes) -> Any:
    """Parse a serialized ``Scenario`` (already accepted by :func:`parse_scenario`) into its shadow: per track
    ``tracks[i].states`` and per map feature ``map_features[i].<kind>.polyline`` / ``.polygon`` are lists of
    element encodings, index for index with the parsed ``Scenario`` (one C parse, ~0.5 ms for a scenario)."""
    return _scenario_shadow_class().FromString(payload)


def points_xyz(messages: Sequence[Any], field: str) -> tuple[np.ndarray, np.ndarray]:
    """The repeated ``MapPoint`` field ``field`` of each of ``messages`` (all of one message type), as one
    ``(P, 3)`` float64 array of (x, y, z) and offsets ``(len(messages) + 1,)`` int64: message ``i`` owns
    ``xyz[offsets[i]:offsets[i + 1]]``. See :func:`decode_points`."""
    return decode_points(*repeated_encodings(messages, field))


def decode_points(entries: Sequence[bytes], offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MapPoint encodings (:func:`repeated_encodings`, :func:`scenario_encodings`) -> ``(P, 3)`` float64
    (x, y, z) and the given offsets. Values are those of the protobuf accessors (an unset coordinate reads
    0.0).

    Columnar: points of exactly 27 bytes whose three tags are those of x, y, z (the layout of every point in
    the published files) are read at once through a numpy structured dtype; any other point (a coordinate
    unset, unknown fields) is parsed by protobuf on its own.
    """
    n = len(entries)
    sizes = np.fromiter(map(len, entries), dtype=np.int64, count=n)
    buf = b"".join(entries)
    xyz = np.zeros((n, 3))
    if n and np.all(sizes == _POINT_WIRE.itemsize):  # the usual case: a zero-copy view of the joined bytes
        fast = np.arange(n)
        rec = np.frombuffer(buf, dtype=_POINT_WIRE)
    else:
        fast = np.flatnonzero(sizes == _POINT_WIRE.itemsize)
        start = np.cumsum(sizes) - sizes
        raw = np.frombuffer(buf, dtype=np.uint8)
        rec = np.ascontiguousarray(raw[start[fast][:, None] + np.arange(_POINT_WIRE.itemsize)]).view(_POINT_WIRE)
        rec = rec.ravel()
    ok = (rec["tx"] == _POINT_TAGS[0]) & (rec["ty"] == _POINT_TAGS[1]) & (rec["tz"] == _POINT_TAGS[2])
    for k, name in enumerate(("x", "y", "z")):
        xyz[fast[ok], k] = rec[name][ok]
    slow = np.ones(n, dtype=bool)
    slow[fast[ok]] = False
    for i in np.flatnonzero(slow).tolist():
        p = scenario_pb2.MapPoint.FromString(entries[i])
        xyz[i] = (p.x, p.y, p.z)
    return xyz, np.asarray(offsets, dtype=np.int64)


__all__ = [
    "Scenario", "decode_points", "enum_name", "enum_names", "expected_wire_types", "flatten_encodings",
    "parse_scenario", "points_xyz",
    "repeated_encodings", "scenario_encodings", "scenario_pb2",
]

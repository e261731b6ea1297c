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
the parsed message carries unknown fields at all, detected in O(1) Python calls by comparing
``ByteSize()`` before and after ``DiscardUnknownFields()``.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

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
    size = msg.ByteSize()
    msg.DiscardUnknownFields()
    if msg.ByteSize() == size:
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


__all__ = ["Scenario", "expected_wire_types", "parse_scenario", "scenario_pb2"]

"""ROS 2 message definitions (``ros2msg`` text, :func:`parse_ros2msg`) and their compiled CDR plans
(:func:`compile_plan`): the ops that :mod:`rotr_data.ros2.cdr` runs to decode and encode (see its docstring)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from rotr_data.errors import InputError

SEPARATOR = "=" * 80

_PRIMS: dict[str, str] = {
    "bool": "?", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
    "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}
_STRINGS = ("string", "wstring")


# ----------------------------------------------------------------------------------------- parsing
@dataclass
class MsgField:
    """One field: ``base`` type name (primitive, ``string`` or ``pkg/Name``), array kind and size."""

    name: str
    base: str
    array: str = ""
    """``""`` scalar, ``"fixed"`` ``T[N]``, ``"seq"`` ``T[]`` / ``T[<=N]``."""
    length: int = 0


@dataclass
class MsgType:
    """A parsed message type: fields in order and constants ``name -> (type, value)``."""

    name: str
    fields: list[MsgField] = field(default_factory=list)
    constants: dict[str, tuple[str, int | float | str]] = field(default_factory=dict)


def _normalize(name: str, pkg: str) -> str:
    """``pkg/msg/Name`` and ``pkg/Name`` -> ``pkg/Name``; a bare ``Name`` is resolved in ``pkg``."""
    parts = name.split("/")
    if len(parts) == 3:
        return f"{parts[0]}/{parts[2]}"
    if len(parts) == 1:
        return "std_msgs/Header" if name == "Header" else f"{pkg}/{name}"
    return name


_FIELD_RE = re.compile(r"^([A-Za-z0-9_/]+)(<=\d+)?(\[(<=)?(\d*)\])?\s+([A-Za-z0-9_]+)(\s+.*)?$")
_CONST_RE = re.compile(r"^([A-Za-z0-9_/]+)\s+([A-Za-z0-9_]+)\s*=\s*(.*)$")


def _parse_value(base: str, text: str) -> int | float | str:
    text = text.strip()
    if base in _STRINGS:
        return text.strip("'\"")
    if base in ("float32", "float64"):
        return float(text)
    if base == "bool":
        return text.lower() in ("true", "1")
    return int(text, 0)


def parse_ros2msg(schema_name: str, text: str, *, source: str = "") -> dict[str, MsgType]:
    """Parse a concatenated ``ros2msg`` schema.

    Returns ``{type name "pkg/Name": MsgType}``; the main type is under the normalized
    ``schema_name``. Raises :class:`InputError` naming ``source`` and the schema on a syntax error.
    """
    main = _normalize(schema_name, schema_name.split("/")[0])
    blocks: list[tuple[str, list[str]]] = [(main, [])]
    for raw in text.splitlines():
        line = raw.strip()
        if line == SEPARATOR:
            continue
        if line.startswith("MSG:"):
            name = line[4:].strip()
            blocks.append((_normalize(name, name.split("/")[0]), []))
            continue
        blocks[-1][1].append(line)
    types: dict[str, MsgType] = {}
    for name, lines in blocks:
        pkg = name.split("/")[0]
        mt = MsgType(name)
        for line in lines:
            # A '#' starts a comment, except inside a string constant value.
            if not line or line.startswith("#"):
                continue
            m = _CONST_RE.match(line)
            if m and not m.group(1).endswith("]"):
                base = m.group(1)
                val = m.group(3)
                if base not in _STRINGS:
                    val = val.split("#", 1)[0]
                try:
                    mt.constants[m.group(2)] = (base, _parse_value(base, val))
                except ValueError:
                    raise InputError(
                        f"{source}: schema {schema_name!r}: bad constant in {name}: {line!r}"
                    ) from None
                continue
            m = _FIELD_RE.match(line.split("#", 1)[0].strip())
            if not m:
                raise InputError(f"{source}: schema {schema_name!r}: cannot parse line in {name}: {line!r}")
            base = m.group(1)
            if base not in _PRIMS and base not in _STRINGS:
                base = _normalize(base, pkg)
            f = MsgField(m.group(6), base)
            if m.group(3):
                if m.group(4) or not m.group(5):
                    f.array = "seq"
                else:
                    f.array, f.length = "fixed", int(m.group(5))
            mt.fields.append(f)
        types[name] = mt
    return types


# -------------------------------------------------------------------------------------- the plan
@dataclass
class _Align:
    align: int


@dataclass
class _Fixed:
    """A run of primitives at static offsets from a cursor that is ``known``-aligned."""

    dtype: np.dtype
    names: list[str]
    size: int


@dataclass
class _Str:
    path: str
    align4: bool
    """Whether the uint32 length needs a dynamic alignment first."""


@dataclass
class _Seq:
    path: str
    align4: bool
    elem: list
    """Element ops (may start with an ``_Align``)."""
    stride: int
    """> 0: elements are one ``_Fixed`` block ``stride`` bytes apart (after an initial align)."""
    first_align: int
    min_size: int
    """Lower bound of one element's size in bytes, to reject corrupt counts cheaply."""


def _ka_after(ka: int, off: int) -> int:
    """Known alignment (power of two) of ``start + off`` when ``start`` is ``ka``-aligned."""
    a = ka
    while a > 1 and off % a:
        a //= 2
    return a


class _Builder:
    def __init__(self, types: dict[str, MsgType], ka: int, source: str) -> None:
        self.types = types
        self.ops: list = []
        self.ka = ka
        self.source = source
        self.cur: list[tuple[str, str, int, tuple[int, ...]]] | None = None
        self.off = 0
        self.cur_ka = ka

    def close(self) -> None:
        if self.cur is not None:
            names = [c[0] for c in self.cur]
            dt = np.dtype(
                {
                    "names": names,
                    "formats": [(c[1], c[3]) if c[3] else c[1] for c in self.cur],
                    "offsets": [c[2] for c in self.cur],
                    "itemsize": self.off,
                }
            )
            self.ops.append(_Fixed(dt, names, self.off))
            self.ka = _ka_after(self.cur_ka, self.off)
            self.cur = None

    def prim(self, path: str, base: str, shape: tuple[int, ...]) -> None:
        fmt = _PRIMS[base]
        a = np.dtype(fmt).itemsize
        if self.cur is not None and a <= self.cur_ka:
            self.off = -(-self.off // a) * a
        else:
            self.close()
            if a > self.ka:
                self.ops.append(_Align(a))
                self.ka = a
            self.cur, self.off, self.cur_ka = [], 0, self.ka
        assert self.cur is not None
        self.cur.append((path, fmt, self.off, shape))
        self.off += a * int(np.prod(shape, dtype=np.int64)) if shape else a

    def _need4(self) -> bool:
        self.close()
        need = self.ka < 4
        return need

    def add_type(self, tname: str, prefix: str) -> None:
        mt = self.types.get(tname)
        if mt is None:
            raise InputError(f"{self.source} lacks the definition of {tname!r}")
        for f in mt.fields:
            self.add_field(f, prefix + f.name)

    def add_field(self, f: MsgField, path: str) -> None:
        if f.array == "fixed":
            if f.base in _PRIMS:
                self.prim(path, f.base, (f.length,))
            else:
                # Fixed arrays of strings / structs are rare: unroll them.
                for i in range(f.length):
                    self.add_field(MsgField(f.name, f.base), f"{path}.{i}")
            return
        if f.array == "seq":
            need = self._need4()
            elem, stride, first_align, min_size = compile_element(self.types, f.base, self.source)
            self.ops.append(_Seq(path, need, elem, stride, first_align, min_size))
            self.ka = 1
            return
        if f.base in _PRIMS:
            self.prim(path, f.base, ())
        elif f.base in _STRINGS:
            need = self._need4()
            self.ops.append(_Str(path, need))
            self.ka = 1
        else:
            self.add_type(f.base, path + ".")


def _compile(types: dict[str, MsgType], base: str, ka: int, source: str) -> tuple[list, int]:
    b = _Builder(types, ka, source)
    if base in _PRIMS:
        b.prim("", base, ())
    elif base in _STRINGS:
        b.ops.append(_Str("", ka < 4))
        b.ka = 1
    else:
        b.add_type(base, "")
    b.close()
    return b.ops, b.ka


def _min_size(ops: list) -> int:
    n = 0
    for op in ops:
        if isinstance(op, _Fixed):
            n += op.size
        elif isinstance(op, (_Str, _Seq)):
            n += 4
    return max(n, 1)


def compile_element(types: dict[str, MsgType], base: str, source: str) -> tuple[list, int, int, int]:
    """Compile a sequence element type; returns ``(ops, stride, first_align, min_size)``.

    An element starts right after the 4-aligned count or right after the previous element; its
    known start alignment is the fixed point of the two (recompiled until consistent).
    """
    ka = 4
    while True:
        ops, ka_end = _compile(types, base, ka, source)
        if ka_end >= ka or ka == 1:
            break
        ka = ka_end
    stride, first_align = 0, 1
    body = ops[1:] if ops and isinstance(ops[0], _Align) else ops
    if len(body) == 1 and isinstance(body[0], _Fixed):
        first_align = ops[0].align if isinstance(ops[0], _Align) else 1
        size = body[0].size
        if first_align > 1:
            stride = -(-size // first_align) * first_align
        elif size % ka == 0:
            stride = size
    return ops, stride, first_align, _min_size(ops)


@dataclass
class Plan:
    """Compiled layout of one message type from one schema."""

    schema_name: str
    types: dict[str, MsgType]
    main: str
    ops: list

    def constants_of(self, path: str) -> dict[str, tuple[str, int | float | str]]:
        """Constants of the struct type reached by dotted field ``path`` (``""`` = main type)."""
        t = self.main
        for part in [p for p in path.split(".") if p]:
            mt = self.types[t]
            f = next((f for f in mt.fields if f.name == part), None)
            if f is None:
                raise KeyError(path)
            t = f.base
        return self.types[t].constants

    def has_path(self, path: str) -> bool:
        try:
            self.constants_of(path)
        except KeyError:
            return False
        return True


def compile_plan(schema_name: str, text: str, *, source: str = "") -> Plan:
    """Parse and compile a ``ros2msg`` schema into a :class:`Plan` (top level starts 8-aligned)."""
    types = parse_ros2msg(schema_name, text, source=source)
    main = _normalize(schema_name, schema_name.split("/")[0])
    ops, _ = _compile(types, main, 8, f"{source}: schema {schema_name!r}")
    return Plan(schema_name, types, main, ops)

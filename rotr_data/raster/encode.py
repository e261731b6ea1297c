"""Dictionary encoding of string columns through the identity of their Python objects (the raster kernel's
ids: tracks, classes, signals), never converting them row by row."""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np
import pyarrow as pa


@dataclass
class _Encoded:
    """Distinct values of an object array and the code of every row (codes in first-appearance order, as
    pyarrow's ``dictionary_encode`` numbers them)."""

    codes: np.ndarray
    """int64 per row."""
    names: list[str | None]
    """The distinct values, by code."""
    first: np.ndarray
    """int64 per code: the first row holding it."""
    period: int = 0
    """When non-zero, the rows repeat their first ``period`` rows (``codes[k] == codes[k - period]``)."""

    @property
    def has_null(self) -> bool:
        return None in self.names


def _encode(values: np.ndarray) -> _Encoded:
    """Dictionary encoding of an object array of ``str`` (``None`` allowed).

    The canonical containers hold one Python object per distinct string (:mod:`rotr_data.canonical.containers`),
    so rows are first grouped by object identity -- a hash of the object pointers, no string conversion -- and
    only the distinct objects are compared as strings (equal strings held by different objects share a code).
    """
    v = np.ascontiguousarray(np.asarray(values, dtype=object))
    if not len(v):
        return _Encoded(np.zeros(0, np.int64), [], np.zeros(0, np.int64))
    # The pointers of the row objects: a read-only view of the array's own buffer (``v`` keeps them alive and
    # is not written while they are read).
    buf = (ctypes.c_char * (v.size * v.itemsize)).from_address(v.ctypes.data)
    ptr = np.frombuffer(buf, dtype=np.uintp)
    period = _period(ptr)
    # Rows repeating one run of objects (a signal table: every signal at every tick, in one order): the run is
    # grouped, and its codes repeated once they are final.
    obj_code, obj_first = _group_pointers(ptr[:period] if period else ptr)
    objs = v[obj_first]
    if not all(o is None or type(o) is str for o in objs.tolist()):  # anything else: as pyarrow reads it
        return _encode(np.asarray(pa.array(v, pa.string()).to_pylist(), dtype=object))
    lut = np.empty(len(objs), dtype=np.int64)
    code_of: dict[str | None, int] = {}
    names: list[str | None] = []
    first: list[int] = []
    for k in np.argsort(obj_first, kind="stable").tolist():  # objects in first-appearance order
        name = objs[k]
        c = code_of.get(name)
        if c is None:
            c = code_of[name] = len(names)
            names.append(name)
            first.append(int(obj_first[k]))
        lut[k] = c
    codes = lut[obj_code]
    if period:
        codes = np.tile(codes, -(-len(ptr) // period))[:len(ptr)]
    return _Encoded(codes, names, np.asarray(first, dtype=np.int64), period)


def _period(ptr: np.ndarray, max_period: int = 4096) -> int:
    """The period ``p`` of ``ptr`` when its rows repeat its first ``p`` rows exactly (``ptr[k] == ptr[k - p]``
    for every row ``k >= p``, at least two repeats), else 0. A few sampled rows are compared first, so most
    other inputs are told apart without a full pass."""
    n = len(ptr)
    hit = np.flatnonzero(ptr[1:min(n, max_period + 1)] == ptr[0])
    if not len(hit):
        return 0
    p = int(hit[0]) + 1
    if n < 2 * p:
        return 0
    probe = np.linspace(p, n - 1, 64).astype(np.intp)
    if not bool((ptr[probe] == ptr[probe % p]).all()):
        return 0
    return p if bool((ptr[p:] == ptr[:-p]).all()) else 0


_FIB = np.uint64(0x9E3779B97F4A7C15)
"""2^64 / golden ratio: the multiplier of the Fibonacci hashing of :func:`_group_pointers`."""


def _group_pointers(ptr: np.ndarray, bits: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Group equal values of ``ptr`` (uintp, non-zero): (group of every row, first row of every group).

    A direct-mapped hash table (Fibonacci hashing into ``2^bits`` slots; small, so it stays in cache), a handful
    of vector passes instead of a sort of every row: each slot keeps one of the pointers hashed to it, and the
    rows of the other pointers of a slot (few: an id column holds few distinct objects) are grouped by sorting
    just those rows; when they are many, the grouping starts again with a table of 2^16 slots."""
    n = len(ptr)
    h = (ptr >> np.uintp(4)).astype(np.uint64, copy=False)  # in place from here: one new array
    h *= _FIB
    h >>= np.uint64(64 - bits)
    slot = h.view(np.intp)
    table = np.zeros(1 << bits, dtype=np.uintp)
    table[slot] = ptr
    used = np.flatnonzero(table)
    lut = np.empty(1 << bits, dtype=np.intp)
    lut[used] = np.arange(len(used))
    code = lut[slot]
    n_groups = len(used)
    miss = np.flatnonzero(table[slot] != ptr)
    if len(miss) > n // 8 and bits < 16:
        return _group_pointers(ptr, 16)
    if len(miss):  # pointers not kept in their slot: never equal to a kept one
        _, inv = np.unique(ptr[miss], return_inverse=True)
        code[miss] = n_groups + inv.ravel()
        n_groups += int(inv.max()) + 1
    return code, _first_rows(code, n_groups)


def _first_rows(code: np.ndarray, n_groups: int) -> np.ndarray:
    """The first row of each group 0..n_groups-1 of ``code`` (every group occurs). Found over growing prefixes
    of the rows: a group seen in a prefix has its first row there, and an id column shows its few distinct
    values early, so most rows are never visited."""
    n = len(code)
    first = np.full(n_groups, n, dtype=np.int64)
    lo, hi = 0, min(n, 4 * n_groups + 64)
    while True:
        np.minimum.at(first, code[lo:hi], np.arange(lo, hi, dtype=np.int64))
        if hi == n or bool((first < n).all()):
            return first
        lo, hi = hi, min(n, 4 * hi)


def _codes(values: np.ndarray, table: dict[str, int], default: int, enc: _Encoded | None = None) -> np.ndarray:
    """Map string values to int codes through their distinct values (one dict lookup per distinct value);
    ``enc``: their :func:`_encode`, when the caller has it already."""
    if not len(values):
        return np.zeros(0, np.int64)
    enc = _encode(values) if enc is None else enc
    lut = np.array([table.get(u, default) if u is not None else default for u in enc.names], dtype=np.int64)
    return lut[enc.codes]

"""Reading and writing canonical tables and their JSON sidecars.

Writes are atomic (temporary file in the same folder, then ``os.replace``) and deterministic: Parquet
files are written with zstd, fixed row-group size, no creation timestamps beyond what pyarrow writes
constantly, and rows sorted by the spec's ``sort_by`` key.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rotr_data import safepath
from rotr_data.canonical.spec import META_EXTRA, META_TABLE, META_VERSION, TableSpec
from rotr_data.columnar import sorted_codes
from rotr_data.errors import InputError, SchemaError, with_filename

PARQUET_ROW_GROUP = 256 * 1024
ZSTD_LEVEL = 3


def current_umask() -> int:
    """The process umask (read by setting and restoring it: the only portable way)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def publish_file(tmp: str | Path, path: str | Path) -> None:
    """Give a finished temporary file the mode a plain ``open(path, "w")`` would (0666 minus the umask;
    ``mkstemp`` creates 0600) and move it onto ``path`` atomically. Every atomic writer ends here."""
    os.chmod(tmp, 0o666 & ~current_umask())
    os.replace(tmp, path)


@contextlib.contextmanager
def _temp_for(path: Path, tmp: str) -> Iterator[None]:
    """Remove the temporary file ``tmp`` of an atomic write of ``path`` when the write fails; an OS error (a full
    disk) comes out naming ``path``, the file the user knows, not the temporary."""
    try:
        yield
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        named = with_filename(exc, path)
        if named is exc:
            raise
        raise named from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (mode as for a normal file). Inside an
    output folder, never through a link (:mod:`rotr_data.safepath`)."""
    path = safepath.ensure_parent(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with _temp_for(path, tmp):
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        publish_file(tmp, path)


def canonical_json(obj: Any) -> bytes:
    """Deterministic JSON encoding (sorted keys, fixed separators, trailing newline)."""
    return (json.dumps(obj, sort_keys=True, indent=1, ensure_ascii=False, allow_nan=False) + "\n").encode()


def write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(Path(path), canonical_json(obj))


def read_json(path: Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: unreadable JSON: {exc}") from None


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def _numpy_sort_key(col: pa.ChunkedArray) -> np.ndarray | None:
    """An int64 key ordering like pyarrow's sort of ``col``, or None when pyarrow must sort it (nulls,
    floats with their NaN placement, other types). Strings become their sorted dictionary codes: codes follow
    UTF-8 byte order, the order pyarrow compares strings in, and equal strings share a code."""
    if col.null_count:
        return None
    if pa.types.is_integer(col.type):
        return col.to_numpy().astype(np.int64, copy=False) if col.type != pa.uint64() else None
    if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
        return sorted_codes(col)[0]
    return None


def is_lex_sorted(keys: list[np.ndarray]) -> bool:
    """Whether rows are in non-decreasing lexicographic order of ``keys`` (first key major), vectorized."""
    if not keys or len(keys[0]) < 2:
        return True
    tied = np.ones(len(keys[0]) - 1, dtype=bool)  # adjacent rows equal on every key so far
    for k in keys:
        a, b = k[:-1], k[1:]
        if np.any(tied & (b < a)):
            return False
        tied &= b == a
    return True


def sort_order(spec: TableSpec, table: pa.Table) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """``(permutation, keys)`` sorting ``table`` by ``spec.sort_by`` exactly as ``Table.sort_by`` does (a stable
    sort; ``np.lexsort`` is stable too), computed with numpy on int64 keys; the permutation is None when the
    rows are already in order (adapters mostly emit canonical order: then no row is moved). ``keys`` holds
    each numpy sort key in the returned order (string columns as sorted dictionary codes) for callers that
    group by them next, e.g. the track summary; it is empty when pyarrow had to sort."""
    if not spec.sort_by or table.num_rows == 0:
        return None, {}
    maybe = [_numpy_sort_key(table.column(k)) for k in spec.sort_by]
    keys = [k for k in maybe if k is not None]
    if len(keys) < len(maybe):
        order = pc_sort_indices(table, spec.sort_by)
        return (None if np.array_equal(order, np.arange(len(order))) else order), {}
    if is_lex_sorted(keys):
        return None, dict(zip(spec.sort_by, keys))
    order = np.lexsort(keys[::-1])  # lexsort's last key is the major one
    return order, {name: k[order] for name, k in zip(spec.sort_by, keys)}


def pc_sort_indices(table: pa.Table, sort_by: tuple[str, ...]) -> np.ndarray:
    """pyarrow's stable sort permutation (the general path: nulls, floats, other key types)."""
    return pc.sort_indices(table, sort_keys=[(k, "ascending") for k in sort_by]).to_numpy()


def sort_table(spec: TableSpec, table: pa.Table) -> pa.Table:
    """``table`` sorted by ``spec.sort_by`` (the same rows and order as ``table.sort_by``)."""
    order, _ = sort_order(spec, table)
    return table if order is None else table.take(pa.array(order))


def parquet_encodings(schema: pa.Schema) -> dict[str, Any]:
    """Per-column Parquet encodings: dictionaries for the string columns only (ids, classes: few distinct
    values), BYTE_STREAM_SPLIT for the float columns (positions, velocities, covariances: nearly every value
    distinct, where a dictionary is pure cost; split byte planes compress better under zstd). Measured on
    500k canonical track rows: writing about 6x and reading about 5x faster than dictionaries on every column,
    and a third smaller."""
    strings = [f.name for f in schema if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)
               or pa.types.is_dictionary(f.type)]
    floats = {f.name: "BYTE_STREAM_SPLIT" for f in schema if pa.types.is_floating(f.type)}
    return {"use_dictionary": strings, "column_encoding": floats}


def prepare_table(
    spec: TableSpec, table: pa.Table, *, source: str, sort: bool = True
) -> tuple[pa.Table, dict[str, np.ndarray]]:
    """Validate ``table`` against ``spec`` and sort it: the table :func:`write_table` writes, and the numpy
    sort keys in its row order (see :func:`sort_order`; empty when unsorted or sorted by pyarrow)."""
    table = spec.conform(table, source=source)
    keys: dict[str, np.ndarray] = {}
    if sort:
        order, keys = sort_order(spec, table)
        if order is not None:
            table = table.take(pa.array(order))
    return table, keys


def write_table(
    spec: TableSpec, table: pa.Table, path: Path, *, extra: dict[str, Any] | None = None, sort: bool = True
) -> int:
    """Validate ``table`` against ``spec``, sort it, and write it atomically as zstd Parquet.

    Returns the number of rows written.
    """
    table, _ = prepare_table(spec, table, source=str(path), sort=sort)
    return write_prepared(spec, table, path, extra=extra)


def write_prepared(spec: TableSpec, table: pa.Table, path: Path, *, extra: dict[str, Any] | None = None) -> int:
    """Write a table :func:`prepare_table` returned (validated, in order) atomically as zstd Parquet."""
    path = Path(path)
    table = table.replace_schema_metadata(spec.metadata(extra))
    safepath.ensure_parent(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    with _temp_for(path, tmp):
        pq.write_table(
            table,
            tmp,
            compression="zstd",
            compression_level=ZSTD_LEVEL,
            row_group_size=PARQUET_ROW_GROUP,
            write_statistics=True,
            store_schema=True,
            **parquet_encodings(table.schema),
        )
        publish_file(tmp, path)
    return table.num_rows


def read_table(
    spec: TableSpec, path: Path, *, columns: list[str] | None = None, dictionary_strings: bool = False
) -> pa.Table:
    """Read a canonical table, checking its table name and schema version, migrating old versions.

    ``dictionary_strings`` returns string columns dictionary-encoded, straight from Parquet's own
    dictionary pages: much faster for id and label columns, whose values repeat.
    """
    path = Path(path)
    try:
        pf = pq.ParquetFile(path)
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(f"{path}: not a readable Parquet file: {exc}") from None
    meta = pf.schema_arrow.metadata or {}
    name = meta.get(META_TABLE, b"").decode()
    if name != spec.name:
        raise SchemaError(f"{path}: expected a '{spec.name}' table, found {name or 'no rotr table tag'}")
    try:
        version = int(meta.get(META_VERSION, b"0"))
    except ValueError:
        raise SchemaError(f"{path}: unparseable schema version {meta.get(META_VERSION)!r}") from None
    if version != spec.version:
        table = spec.upgrade(pf.read(), version, source=str(path))
        table = spec.conform(table, source=str(path))
        return table.select(columns) if columns else table
    wanted = columns if columns is not None else spec.column_names
    dict_cols = [f.name for f in spec.fields if f.name in wanted and pa.types.is_string(f.type)] if dictionary_strings \
        else []
    try:
        if dict_cols:
            table = pq.ParquetFile(path, read_dictionary=dict_cols).read(columns=columns)
        else:
            table = pf.read(columns=columns)
        table.validate(full=True)  # strings that are not UTF-8 are not caught by the Parquet reader
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(f"{path}: corrupt Parquet data: {exc}") from None
    expected = spec.schema if columns is None else pa.schema([spec.schema.field(c) for c in columns])
    got = table.schema.remove_metadata()
    if dict_cols:
        got = pa.schema([pa.field(f.name, f.type.value_type if pa.types.is_dictionary(f.type) else f.type,
                                  nullable=f.nullable) for f in got])
    if not got.equals(expected):
        raise SchemaError(f"{path}: schema differs from '{spec.name}' v{spec.version}: "
                          f"{schema_difference(expected, got)}")
    spec.validate_values(table, source=str(path))
    return table


def schema_difference(expected: pa.Schema, got: pa.Schema) -> str:
    """One line naming what differs between two schemas: missing and unexpected columns, then type or
    nullability changes, then order (instead of dumping both schemas)."""
    exp = {f.name: f for f in expected}
    try:
        have = {f.name: f for f in got}
    except UnicodeDecodeError:  # a damaged file's column names
        return "column names are not valid UTF-8 (damaged file)"
    parts = []
    missing = [n for n in exp if n not in have]
    extra = [n for n in have if n not in exp]
    if missing:
        parts.append(f"missing column(s) {', '.join(missing)}")
    if extra:
        parts.append(f"unexpected column(s) {', '.join(extra)}")
    for n, f in exp.items():
        g = have.get(n)
        if g is None:
            continue
        if not g.type.equals(f.type):
            parts.append(f"column {n} has type {g.type}, expected {f.type}")
        elif g.nullable != f.nullable:
            parts.append(f"column {n} is {'nullable' if g.nullable else 'not nullable'}, expected "
                         f"{'nullable' if f.nullable else 'not nullable'}")
    if not parts and [f.name for f in got] != [f.name for f in expected]:
        parts.append("columns are in a different order than " + ", ".join(exp))
    return "; ".join(parts) or "field metadata differs"


def read_table_extra(path: Path) -> dict[str, Any]:
    """The JSON object stored under ``rotr.metadata`` in a canonical Parquet file, or ``{}``."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowInvalid) as exc:
        raise InputError(f"{path}: not a readable Parquet file: {exc}") from None
    raw = meta.get(META_EXTRA)
    try:
        return json.loads(raw) if raw else {}
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SchemaError(f"{path}: unreadable {META_EXTRA.decode()} metadata: {exc}") from None

"""Columnar helpers of the driver-side steps (cap, check): dictionary codes in sorted order and ranks within
runs, so that grouping is a sort, never a loop over groups or a Python list of the dataset; and per-log slices
of a table with their Arrow IPC form (how the driver hands each per-log task its rows)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc


def sorted_codes(col: pa.ChunkedArray | pa.Array) -> tuple[np.ndarray, pa.Array]:
    """Dictionary codes of a string column, renumbered so that code order is the values' sorted order
    (UTF-8 byte order, the order ``np.unique`` gives strings); returns (codes, sorted unique values)."""
    enc = pc.dictionary_encode(col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col)
    dic = enc.dictionary
    order = pc.sort_indices(dic).to_numpy()
    rank = np.empty(len(dic), dtype=np.int64)
    rank[order] = np.arange(len(dic), dtype=np.int64)
    return rank[enc.indices.to_numpy(zero_copy_only=False)], dic.take(pa.array(order))


def segment_rank(keys: np.ndarray) -> np.ndarray:
    """Position of each element within its run of equal ``keys`` (``keys`` sorted)."""
    n = len(keys)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    start = np.r_[True, keys[1:] != keys[:-1]]
    first = np.flatnonzero(start)
    run = np.cumsum(start) - 1
    return np.arange(n, dtype=np.int64) - first[run]


def log_slices(events: pa.Table, keep: Any = None) -> dict[str, pa.Table]:
    """``events`` (sorted by log, as ``events.parquet`` is) cut into one table per log, optionally filtered
    first (``keep``: a boolean mask). The driver reads the file once and hands each per-log task its slice,
    so no task reads the whole table."""
    if keep is not None:
        events = events.filter(keep)
    events = events.take(pc.sort_indices(events, [("log_id", "ascending")]))  # stable: file order within a log
    names = events.column("log_id").to_numpy(zero_copy_only=False)
    if not len(names):
        return {}
    starts = np.r_[0, np.flatnonzero(names[1:] != names[:-1]) + 1]
    ends = np.r_[starts[1:], len(names)]
    return {str(names[a]): events.slice(int(a), int(b - a)) for a, b in zip(starts, ends)}


def table_to_ipc(table: pa.Table) -> bytes:
    """A table as Arrow IPC stream bytes (how a per-log slice travels inside a task to a worker)."""
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table.combine_chunks())
    return sink.getvalue().to_pybytes()


def table_from_ipc(data: bytes) -> pa.Table:
    return pa.ipc.open_stream(pa.py_buffer(data)).read_all()

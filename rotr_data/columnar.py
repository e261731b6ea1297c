"""Columnar helpers of the driver-side steps (cap, check): dictionary codes in sorted order and ranks within
runs, so that grouping is a sort, never a loop over groups or a Python list of the dataset."""

from __future__ import annotations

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

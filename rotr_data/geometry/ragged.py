"""Ragged arrays: rows of different lengths held as one array of points plus offsets (row ``i`` is
``pts[off[i]:off[i + 1]]``), the columnar form of lists of polylines."""

from __future__ import annotations

from itertools import pairwise

import numpy as np


def expand_ranges(start: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flatten the index ranges ``[start[i], start[i] + count[i])``: (owner ``i``, index) per element, in order
    (the columnar form of ``for i: for j in range(start[i], start[i] + count[i])``)."""
    count = np.asarray(count)
    owner = np.repeat(np.arange(len(count)), count)
    shift = np.repeat(np.asarray(start) - (np.cumsum(count) - count), count)
    shift += np.arange(len(owner))
    return owner, shift


def split_rows(pts: np.ndarray, off: np.ndarray) -> list[np.ndarray]:
    """The rows of the ragged array (pts, off) as views (``np.split`` makes the same views, several times slower)."""
    return [pts[a:b] for a, b in pairwise(off.tolist())]


def take_rows(pts: np.ndarray, off: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``keep`` (indices) of the ragged array (pts, off), as a new (points, offsets) pair."""
    lens = off[keep + 1] - off[keep]
    new_off = np.zeros(len(keep) + 1, dtype=np.int64)
    np.cumsum(lens, out=new_off[1:])
    idx = np.arange(int(new_off[-1]), dtype=np.int64) + np.repeat(off[keep] - new_off[:-1], lens)
    return pts[idx], new_off

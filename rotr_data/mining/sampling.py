"""Track states at sample times: the nearest measured row within the tolerance, or the interpolation of the
two rows bracketing the sample time (see :mod:`rotr_data.mining.mine`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rotr_data.mining.config import NS, EventsConfig


@dataclass
class SampledStates:
    """States of (candidate, sample time) pairs, shape (C, S); ``valid`` False where no state was found."""

    valid: np.ndarray
    row: np.ndarray
    """Nearest row index into the log's tracks (-1 if none), int64 (C, S)."""
    x: np.ndarray
    y: np.ndarray


def sample_states(
    track_codes: np.ndarray, times_ns: np.ndarray, x: np.ndarray, y: np.ndarray, query_codes: np.ndarray,
    query_ns: np.ndarray, cfg: EventsConfig,
) -> SampledStates:
    """Vectorized nearest-row (or interpolated) lookup.

    ``track_codes``/``times_ns`` (N,) must be sorted by (code, time). ``query_codes`` (C,) and ``query_ns``
    (C, S) give the sample times per candidate.
    """
    c, s = query_ns.shape
    t_base = int(times_ns.min()) if len(times_ns) else 0
    span = int(max(times_ns.max() - t_base, query_ns.max() - t_base) if len(times_ns) else 1) + 2 * NS
    # A composite key (code, time) keeps one searchsorted for all tracks; times are shifted so that one
    # track's keys never reach the next track's.
    scale = np.int64(span)
    key = track_codes.astype(np.int64) * scale + (times_ns - t_base)
    q = (query_codes.astype(np.int64)[:, None] * scale + np.clip(query_ns - t_base, -NS, span - NS)).ravel()
    idx = np.searchsorted(key, q)
    lo = np.clip(idx - 1, 0, len(key) - 1)
    hi = np.clip(idx, 0, len(key) - 1)
    qc = np.repeat(query_codes.astype(np.int64), s)
    qt = query_ns.ravel()
    ok_lo = (track_codes[lo] == qc) & (idx > 0)
    ok_hi = (track_codes[hi] == qc) & (idx < len(key))
    d_lo = np.where(ok_lo, np.abs(qt - times_ns[lo]), np.iinfo(np.int64).max)
    d_hi = np.where(ok_hi, np.abs(times_ns[hi] - qt), np.iinfo(np.int64).max)
    tol = round(cfg.tolerance_s * NS)
    nearest = np.where(d_lo <= d_hi, lo, hi)
    d_near = np.minimum(d_lo, d_hi)
    valid = d_near <= tol
    row = np.where(valid, nearest, -1)
    xs = np.where(valid, x[np.clip(row, 0, None)], np.nan)
    ys = np.where(valid, y[np.clip(row, 0, None)], np.nan)
    if cfg.interpolate:
        gap = times_ns[hi] - times_ns[lo]
        bracket = ok_lo & ok_hi & (times_ns[lo] <= qt) & (qt <= times_ns[hi]) & (gap <= round(cfg.max_gap_s * NS))
        w = np.where(gap > 0, (qt - times_ns[lo]) / np.maximum(gap, 1), 0.0)
        xi = x[lo] + w * (x[hi] - x[lo])
        yi = y[lo] + w * (y[hi] - y[lo])
        use = bracket & ~valid
        xs = np.where(use, xi, xs)
        ys = np.where(use, yi, ys)
        row = np.where(use, nearest, row)
        valid = valid | bracket
    return SampledStates(valid.reshape(c, s), row.reshape(c, s), xs.reshape(c, s), ys.reshape(c, s))

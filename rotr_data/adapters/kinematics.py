"""Velocity / acceleration from positions: local quadratic least squares per track, shared by the adapters.

Per track, sorted by time, ``p(tau) = a + b tau + c tau^2`` is fitted by least squares to x and y over a
window of samples on the *actual* timestamps (``tau = t - t_i``, s). Velocity is ``b`` and acceleration
``2c`` at ``tau = 0``.

* **Causal** (the default, what every adapter uses): the window is the sample and the ``4k + 2`` before it
  (``W = min(4k + 3, samples so far)``), as a tracker estimates the state from what it has seen. A centred
  window reads ``k`` samples past ``t_i``: at an event's t0 that is future motion (0.3 s at 10 Hz for
  ``k = 3``) leaking into the target's t0 velocity and acceleration, and so into the constant-velocity and
  Linear baselines and every model input. The one-sided window is twice the centred one's span because a fit's
  end-point slope is noisier than its centre slope on the same samples: at 10 Hz with ``k = 3`` the velocity
  noise is 2.26 x the position noise per second (centred 7 samples: 1.89) and the acceleration noise 3.1 x
  per s^2 (centred: 21.8).
* **Centred** (``causal=False``): ``W = min(2k + 1, track length)`` samples around each sample, shifted at
  track starts/ends to stay inside the track (one-sided there). For offline smoothing only.
 2 samples give a line (velocity only), 1 sample
gives nothing (NaN). Covariances come from the fit: the residual (co)variance ``s_uv = sum r_u r_v / (W - p)``
(``p`` = 2 or 3 parameters) times the matching diagonal entry of ``(A^T A)^-1``; NaN without residual degrees
of freedom. They describe fit noise, not measurement bias.

Implementation: the normal equations are assembled from window moments ``sum u^j`` (j <= 4) and
``sum u^j x`` and solved in closed form (adjugate of the symmetric 3x3 / 2x2 matrix), residual sums from
the same moments: a handful of ``(N, W)`` array passes, no per-row matrix products.
"""

from __future__ import annotations

import numpy as np

CHUNK_ROWS = 16384
"""Rows per pass: keeps the ``(rows, 2k + 1)`` temporaries in cache."""
ACCELERATION_KEYS = ("ax", "ay", "acc_xx", "acc_xy", "acc_yy")
"""The outputs of :func:`smoothed_derivatives` that adapters with measured velocities use."""


def _bounds(group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: start and end (exclusive) of its group's run."""
    n = len(group)
    starts = np.r_[0, np.flatnonzero(group[1:] != group[:-1]) + 1]
    ends = np.r_[starts[1:], n]
    gid = np.repeat(np.arange(len(starts)), ends - starts)
    return starts[gid], ends[gid]


def smoothed_derivatives(
    t_ns: np.ndarray, xy: np.ndarray, group: np.ndarray, *, k: int = 3, causal: bool = True
) -> dict[str, np.ndarray]:
    """Velocity / acceleration by local quadratic least squares per group (track), on actual timestamps.

    Args:
        t_ns: ``(N,)`` int64 timestamps, ns.
        xy: ``(N, 2)`` float64 positions, m.
        group: ``(N,)`` integer group (track) codes. Rows must be sorted by (group, time), times strictly
            increasing within a group.
        k: half window of the centred fit, samples; the causal window has ``4k + 3`` samples.
        causal: fit each sample on itself and the samples before it only (see the module docstring).

    Returns:
        Dict of ``(N,)`` float64 arrays: ``vx, vy`` (m/s), ``ax, ay`` (m/s^2) and covariance entries
        ``vel_xx, vel_xy, vel_yy`` (m^2/s^2), ``acc_xx, acc_xy, acc_yy`` (m^2/s^4); NaN where the window
        cannot determine them (see the module docstring).
    """
    n = len(t_ns)
    keys = ("vx", "vy", "ax", "ay", "vel_xx", "vel_xy", "vel_yy", "acc_xx", "acc_xy", "acc_yy")
    # Every row is assigned by the chunk loop below: no fill needed.
    out = {key: np.empty(n) for key in keys}
    if n == 0:
        return out
    s_row, e_row = _bounds(np.asarray(group))
    # Contiguous coordinate columns (same dtype, same values) gather faster than xy[win, 0].
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    # Padding slots of short windows index the row itself, so their tau and offsets are exactly 0 without a
    # mask, except offsets of non-finite positions (x - x = NaN): only then are they masked.
    mask_xy = not bool(np.isfinite(xy).all())
    mask_t = not np.issubdtype(np.asarray(t_ns).dtype, np.integer)
    size = 4 * k + 3 if causal else 2 * k + 1
    offs = np.arange(size)
    for c0 in range(0, n, CHUNK_ROWS):
        sl = slice(c0, min(n, c0 + CHUNK_ROWS))
        idx = np.arange(sl.start, sl.stop)
        s, e = s_row[sl], e_row[sl]
        if causal:  # the sample and the ones before it: never a later one
            w = np.minimum(size, idx - s + 1)
            lo = idx - w + 1
        else:
            w = np.minimum(size, e - s)
            lo = np.clip(idx - k, s, e - w)
        win = lo[:, None] + offs[None, :]
        pad = None  # (rows, W) bool: slots beyond the window (only chunks with a short track have any)
        if int(w.min()) < size:
            pad = offs[None, :] >= w[:, None]
            win = np.where(pad, idx[:, None], win)
        part = _fit(t_ns, x, y, idx, win, pad if mask_t else None, pad if mask_xy else None, w)
        for key in keys:
            out[key][sl] = part[key]
    return out


def _fit(t_ns: np.ndarray, x: np.ndarray, y: np.ndarray, idx: np.ndarray, win: np.ndarray,
         pad_t: np.ndarray | None, pad_xy: np.ndarray | None, w: np.ndarray) -> dict[str, np.ndarray]:
    """The fit for the rows ``idx`` with windows ``win`` (see :func:`smoothed_derivatives`); ``pad_*`` mark
    the padding slots to zero where they are not exactly zero already."""
    out: dict[str, np.ndarray] = {}
    tau = (t_ns[win] - t_ns[idx, None]).astype(np.float64) * 1e-9
    if pad_t is not None:
        tau[pad_t] = 0.0
    # Scale tau to [-1, 1] per window so the normal equations stay well conditioned.
    h = np.abs(tau).max(axis=1)
    h = np.where(h > 0, h, 1.0)
    u = tau / h[:, None]  # 0 in padding slots, so it needs no validity weight
    u2 = u * u

    def dot(p: np.ndarray, q: np.ndarray) -> np.ndarray:  # row-wise sum of p * q, no temporary
        return np.einsum("nw,nw->n", p, q)

    m = [w.astype(np.float64), u.sum(1), dot(u, u), dot(u2, u), dot(u2, u2)]  # sum u^j, j = 0..4
    # Positions relative to the row's own: the moments then stay small and the residual sums exact.
    Xx = x[win] - x[idx, None]
    Xy = y[win] - y[idx, None]
    if pad_xy is not None:
        Xx[pad_xy] = 0.0
        Xy[pad_xy] = 0.0
    bx = [Xx.sum(1), dot(u, Xx), dot(u2, Xx)]
    by = [Xy.sum(1), dot(u, Xy), dot(u2, Xy)]
    sxx, sxy, syy = dot(Xx, Xx), dot(Xx, Xy), dot(Xy, Xy)
    with np.errstate(invalid="ignore", divide="ignore"):
        # Quadratic fit (W >= 3): A = [[m0 m1 m2] [m1 m2 m3] [m2 m3 m4]], inverse by the adjugate.
        q = w >= 3
        a, b, c, d, e, f = m[0], m[1], m[2], m[2], m[3], m[4]  # A = [[a b c] [b d e] [c e f]]
        C00, C01, C02 = d * f - e * e, c * e - b * f, b * e - c * d
        C11, C12, C22 = a * f - c * c, b * c - a * e, a * d - b * b
        det = a * C00 + b * C01 + c * C02
        inv = [[C00, C01, C02], [C01, C11, C12], [C02, C12, C22]]
        cx = [(inv[i][0] * bx[0] + inv[i][1] * bx[1] + inv[i][2] * bx[2]) / det for i in range(3)]
        cy = [(inv[i][0] * by[0] + inv[i][1] * by[1] + inv[i][2] * by[2]) / det for i in range(3)]
        dof3 = np.maximum(w - 3, 1)
        rxx = (sxx - sum(cx[i] * bx[i] for i in range(3))) / dof3
        ryy = (syy - sum(cy[i] * by[i] for i in range(3))) / dof3
        rxy = (sxy - sum(cx[i] * by[i] for i in range(3))) / dof3
        ok3 = q & (w > 3)
        g1, g2 = C11 / det / h**2, 4 * C22 / det / h**4
        # Linear fit (W == 2): A = [[m0 m1] [m1 m2]].
        lin = w == 2
        det2 = m[0] * m[2] - m[1] ** 2
        vx2 = (m[0] * bx[1] - m[1] * bx[0]) / det2
        vy2 = (m[0] * by[1] - m[1] * by[0]) / det2
    out["vx"] = np.where(q, cx[1] / h, np.where(lin, vx2 / h, np.nan))
    out["vy"] = np.where(q, cy[1] / h, np.where(lin, vy2 / h, np.nan))
    out["ax"] = np.where(q, 2 * cx[2] / h**2, np.nan)
    out["ay"] = np.where(q, 2 * cy[2] / h**2, np.nan)
    # Residual variances from moments can come out a hair below zero for exact fits: clip at 0.
    rxx, ryy = np.maximum(rxx, 0.0), np.maximum(ryy, 0.0)
    for key, r in (("xx", rxx), ("xy", rxy), ("yy", ryy)):
        out[f"vel_{key}"] = np.where(ok3, r * g1, np.nan)
        out[f"acc_{key}"] = np.where(ok3, r * g2, np.nan)
    return out



class RowLocator:
    """Record locators ``"<prefix><row>"`` built only for the rows asked for.

    ``quarantine_tracks`` indexes its ``record`` argument with the rejected rows only, so building one string
    per input row up front (most of which are never rejected) is wasted work on large inputs.
    """

    def __init__(self, prefix: str, rows: np.ndarray) -> None:
        self.prefix = prefix
        self.rows = np.asarray(rows, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: np.ndarray) -> np.ndarray:
        return np.char.add(self.prefix, self.rows[index].astype(str)).astype(object)

    def take(self, index: np.ndarray) -> RowLocator:
        return RowLocator(self.prefix, self.rows[index])


def grid_rows(
    rows: np.ndarray, track: np.ndarray, step: np.ndarray, t_ns: np.ndarray, x: np.ndarray, y: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The states ``rows`` of a (track, step) grid of states in (track, time) order: each row's track and step
    index, time (ns, ``t_ns`` per step), x and y (m), and the causal derivatives of those positions per track
    (:func:`smoothed_derivatives`, ``k=3``)."""
    tr_i, st_i = track[rows], step[rows]
    ts = t_ns[st_i]
    xs, ys = x[rows], y[rows]
    return tr_i, st_i, ts, xs, ys, smoothed_derivatives(ts, np.stack([xs, ys], axis=1), tr_i, k=3)


def shared_strings(codes: np.ndarray) -> np.ndarray:
    """Object array of ``str(code)`` with one Python string per distinct code (ids repeat on every row)."""
    uniq, inv = np.unique(codes, return_inverse=True)
    return uniq.astype(str).astype(object)[inv]


__all__ = ["ACCELERATION_KEYS", "RowLocator", "grid_rows", "shared_strings", "smoothed_derivatives"]

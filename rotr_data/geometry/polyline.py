"""Polylines (numpy only): arc lengths, resampling and interpolation, projection, normals, headings.

Points are ``(N, 2)`` or ``(N, 3)`` float64 arrays, metres; planar functions read the first two columns.
Packed forms (``packed_*``) take many polylines in one array with offsets: polyline ``i`` is
``xy[offsets[i]:offsets[i + 1]]``.
"""

from __future__ import annotations

import numpy as np

from rotr_data.geometry.se2 import unit, wrap_angle


def polyline_length(points: np.ndarray) -> float:
    """Planar (x, y) length of a polyline, m."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum())


def resample_polyline(points: np.ndarray, n: int) -> np.ndarray:
    """Resample a polyline to ``n`` points equally spaced in (planar) arc length.

    Args:
        points: ``(N, D)`` float64, ``N >= 1``.
        n: number of output points, ``>= 2``.

    Returns:
        ``(n, D)`` float64; every column (including z) is interpolated linearly in arc length.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 1:
        return np.repeat(p, n, axis=0)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))]
    if s[-1] <= 0.0:
        return np.repeat(p[:1], n, axis=0)
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s, p[:, d]) for d in range(p.shape[1])], axis=1)


def centerline_from_boundaries(left: np.ndarray, right: np.ndarray, *, min_points: int = 10) -> np.ndarray:
    """Centreline as the point-wise mean of both boundaries resampled to a common count.

    Both boundaries must run in the driving direction. The count is ``max(len(left), len(right), min_points)``
    so curved boundaries keep their detail. Returns ``(n, D)`` float64.
    """
    n = max(len(left), len(right), min_points)
    return 0.5 * (resample_polyline(left, n) + resample_polyline(right, n))


def lane_ring(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """The footprint ring of a lane, ``left + reversed(right)``, planar ``(L + R, 2)``."""
    return np.vstack([np.asarray(left)[:, :2], np.asarray(right)[::-1, :2]])


def arc_lengths(path: np.ndarray) -> np.ndarray:
    """Arc length (P,) at each vertex of ``path`` (P, 2), from 0 (``np.hypot`` of the steps, summed in order)."""
    seg = np.diff(path, axis=0)
    return np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])


def interp_arc(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (F, 2) at arc lengths s (F,) along ``path`` (P, 2) whose vertex arc lengths are ``cum``
    (:func:`arc_lengths`); clamped to the ends."""
    out = np.empty((len(s), 2))
    out[:, 0] = np.interp(s, cum, path[:, 0])
    out[:, 1] = np.interp(s, cum, path[:, 1])
    return out


def interp_path(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s (F,) along path (P, 2)."""
    cum = arc_lengths(path)
    return np.stack([np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])], -1)


def tangent(line: np.ndarray, s: np.ndarray, h: float, cum: np.ndarray | None = None) -> np.ndarray:
    """Unit tangents (N, 2) of polyline ``line`` at arc lengths s, by a central difference over ±h m (smooth
    across vertices). ``cum``: the line's vertex arc lengths, when known (:func:`arc_lengths`)."""
    if cum is None:
        cum = arc_lengths(line)
    n = len(s)
    q = interp_arc(line, cum, np.concatenate([s + h, s - h]))
    return unit(q[:n] - q[n:])


def clip_polyline(p: np.ndarray, length_m: float) -> np.ndarray:
    """The first ``length_m`` of polyline p (N, 2) (all of it when ``length_m`` <= 0 or longer than p)."""
    if length_m <= 0 or len(p) < 2:
        return p
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    if cum[-1] <= length_m:
        return p
    k = int(np.searchsorted(cum, length_m))  # cum[k-1] < length_m <= cum[k]
    f = (length_m - cum[k - 1]) / max(cum[k] - cum[k - 1], 1e-12)
    return np.concatenate([p[:k], (p[k - 1] + f * (p[k] - p[k - 1]))[None]])


def project_point(p: np.ndarray, line: np.ndarray) -> tuple[float, float]:
    """(arc length of the projection of p (2,) onto polyline (P, 2), distance), m: the nearest segment's."""
    a, b = line[:-1], line[1:]
    ab = b - a
    ln = np.hypot(ab[:, 0], ab[:, 1])
    u = np.clip(((p - a) * ab).sum(1) / np.maximum(ln ** 2, 1e-12), 0, 1)
    d = np.hypot(*(a + u[:, None] * ab - p).T)
    k = int(np.argmin(d))
    return float(np.concatenate([[0.0], np.cumsum(ln)])[k] + u[k] * ln[k]), float(d[k])


def project_points(pts: np.ndarray, line: np.ndarray) -> list[tuple[float, float]]:
    """:func:`project_point` of each point of pts (M, 2): (arc length, distance), with its arithmetic."""
    a, b = line[:-1], line[1:]
    ab = b - a
    ln = np.hypot(ab[:, 0], ab[:, 1])
    u = np.clip(((pts[:, None, :] - a) * ab).sum(-1) / np.maximum(ln ** 2, 1e-12), 0, 1)
    d = a + u[..., None] * ab - pts[:, None, :]
    d = np.hypot(d[..., 0], d[..., 1])
    k = np.argmin(d, 1)
    ar = np.arange(len(pts))
    s = np.concatenate([[0.0], np.cumsum(ln)])[k] + u[ar, k] * ln[k]
    return list(zip(s.tolist(), d[ar, k].tolist()))


def nearest_index(cl: np.ndarray, point: np.ndarray) -> tuple[int, float]:
    """Index of the polyline vertex nearest ``point`` (planar) and its distance, m."""
    d = np.hypot(*(np.asarray(cl)[:, :2] - np.asarray(point)[:2]).T)
    k = int(np.argmin(d))
    return k, float(d[k])


def unit_normals(cl: np.ndarray) -> np.ndarray:
    """``(N, 2)`` left-pointing unit normals of a polyline (``(N, >=2)``), from central differences."""
    xy = np.asarray(cl, dtype=np.float64)[:, :2]
    if len(xy) < 2:
        return np.tile([0.0, 1.0], (len(xy), 1))
    t = np.gradient(xy, axis=0)
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(norm > 1e-9, t / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def packed_unit_normals(xy: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """:func:`unit_normals` of many polylines packed in one array, in one pass (same values, bit for bit).

    ``xy`` is ``(P, >=2)``; polyline ``i`` is ``xy[offsets[i]:offsets[i + 1]]`` (``offsets`` ``(L + 1,)``,
    non-decreasing). Tangents are central differences inside a polyline and one-sided at its ends (as
    ``np.gradient``); a one-point polyline gets the normal (0, 1).
    """
    p = np.asarray(xy, dtype=np.float64)[:, :2]
    off = np.asarray(offsets, dtype=np.int64)
    n_pts = len(p)
    t = np.zeros((n_pts, 2))
    if n_pts >= 3:
        t[1:-1] = (p[2:] - p[:-2]) / 2.0
    first, last = off[:-1], off[1:] - 1
    multi = (last - first) >= 1
    f, e = first[multi], last[multi]
    t[f] = (p[f + 1] - p[f]) / 1.0  # np.gradient's one-sided edges, divided by the unit spacing as it does
    t[e] = (p[e] - p[e - 1]) / 1.0
    norm = np.sqrt(t[:, 0] * t[:, 0] + t[:, 1] * t[:, 1])[:, None]
    t = np.where(norm > 1e-9, t / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
    out = np.stack([-t[:, 1], t[:, 0]], axis=1)
    single = first[~multi][last[~multi] == first[~multi]]
    out[single] = (0.0, 1.0)
    return out


def offset_boundaries(
    cl: np.ndarray, half_left_m: np.ndarray, half_right_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Left and right boundaries ``(N, 3)``: the centreline moved by the half widths along its normals.

    ``cl`` is ``(N, 3)`` (z is copied); the half widths are ``(N,)`` metres, positive.
    """
    cl = np.asarray(cl, dtype=np.float64)
    n = unit_normals(cl)
    left, right = cl.copy(), cl.copy()
    left[:, :2] += n * np.asarray(half_left_m)[:, None]
    right[:, :2] -= n * np.asarray(half_right_m)[:, None]
    return left, right


def cross_line(cl: np.ndarray, index: int, half_left_m: float, half_right_m: float) -> np.ndarray:
    """``(2, 2)`` segment across a lane at centreline point ``index`` (from its right to its left edge)."""
    cl = np.asarray(cl, dtype=np.float64)
    n = unit_normals(cl)[index]
    p = cl[index, :2]
    return np.stack([p - n * half_right_m, p + n * half_left_m])


def turn_direction(cl: np.ndarray) -> str:
    """``straight`` / ``left`` / ``right`` / ``uturn`` from the heading change between the first and the
    last segment of a centreline (|change| <= 30 deg straight, > 150 deg uturn)."""
    xy = np.asarray(cl, dtype=np.float64)[:, :2]
    if len(xy) < 3:
        return "straight"
    d0, d1 = xy[1] - xy[0], xy[-1] - xy[-2]
    change = float(wrap_angle(np.array([np.arctan2(d1[1], d1[0]) - np.arctan2(d0[1], d0[0])]))[0])
    deg = np.degrees(change)
    if abs(deg) > 150:
        return "uturn"
    if deg > 30:
        return "left"
    if deg < -30:
        return "right"
    return "straight"


def packed_turn_directions(xy: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """:func:`turn_direction` of many polylines packed in one array (polyline ``i`` is
    ``xy[offsets[i]:offsets[i + 1]]``), as an object array of strings, in one pass."""
    p = np.asarray(xy, dtype=np.float64)[:, :2]
    off = np.asarray(offsets, dtype=np.int64)
    out = np.full(len(off) - 1, "straight", dtype=object)
    ok = np.flatnonzero(np.diff(off) >= 3)
    f, e = off[:-1][ok], off[1:][ok] - 1
    d0, d1 = p[f + 1] - p[f], p[e] - p[e - 1]
    deg = np.degrees(wrap_angle(np.arctan2(d1[:, 1], d1[:, 0]) - np.arctan2(d0[:, 1], d0[:, 0])))
    out[ok] = np.where(np.abs(deg) > 150, "uturn", np.where(deg > 30, "left", np.where(deg < -30, "right", "straight")))
    return out

"""Map geometry that sources without lane boundaries or intersection tags need (WOMD, ScenarioNet).

Everything here is *derived* by rotr, and the adapters say so in ``map.json`` warnings:

* :func:`offset_boundaries`: left/right lane boundaries by offsetting a centreline along its normals by
  per-point half widths (m).
* :func:`crossing_lanes`: lanes whose centreline crosses another lane's centreline away from both
  lanes' ends (junction movements cross; successive or merging lanes only touch at their ends).
* :func:`turn_direction`: the turn a junction lane makes, from the heading change between its first and
  last segment.
* :func:`cross_line`: a short line across a lane at one of its points (derived stop lines).
* :func:`cluster_intersections`: junction lanes -> intersection polygons (touching footprints are one
  intersection; polygon = closed union, as for AV2).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from rotr_data.canonical.containers import wrap_angle
from rotr_data.maps.geometry import exterior_ccw, lane_polygon
from rotr_data.maps.intersections import cluster_geometries, merge_polygon, smallest_id

DEFAULT_HALF_WIDTH_M = 1.8
"""Half lane width used where a source gives none (a 3.6 m lane, the US standard)."""


def linestrings(polylines: Sequence[np.ndarray]) -> np.ndarray:
    """Shapely LineStrings (planar) of several ``(N_i, >=2)`` polylines (each ``N_i >= 2``), in one call."""
    if not len(polylines):
        return np.zeros(0, dtype=object)
    coords = np.concatenate([np.asarray(p, dtype=np.float64)[:, :2] for p in polylines])
    idx = np.repeat(np.arange(len(polylines)), [len(p) for p in polylines])
    return shapely.linestrings(coords, indices=idx)


def unit_normals(cl: np.ndarray) -> np.ndarray:
    """``(N, 2)`` left-pointing unit normals of a polyline (``(N, >=2)``), from central differences."""
    xy = np.asarray(cl, dtype=np.float64)[:, :2]
    if len(xy) < 2:
        return np.tile([0.0, 1.0], (len(xy), 1))
    t = np.gradient(xy, axis=0)
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(norm > 1e-9, t / np.maximum(norm, 1e-12), np.array([1.0, 0.0]))
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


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


def crossing_lanes(centerlines: Sequence[np.ndarray], *, end_margin_m: float = 1.0) -> np.ndarray:
    """Boolean ``(L,)``: the lane's centreline crosses another lane's centreline more than
    ``end_margin_m`` (planar arc length) from both lanes' endpoints."""
    n = len(centerlines)
    out = np.zeros(n, dtype=bool)
    ok = [i for i, c in enumerate(centerlines) if len(c) >= 2]
    if len(ok) < 2:
        return out
    lines = linestrings([centerlines[i] for i in ok])
    length = shapely.length(lines)
    tree = shapely.STRtree(lines)
    a, b = tree.query(lines, predicate="intersects")
    keep = a < b
    a, b = a[keep], b[keep]
    if len(a) == 0:
        return out
    inter = shapely.intersection(lines[a], lines[b])
    parts, idx = shapely.get_parts(inter, return_index=True)
    pts = shapely.get_coordinates(parts)  # every vertex of points and of overlapping pieces
    counts = shapely.get_num_coordinates(parts)
    pair = np.repeat(idx, counts)
    pa_, pb_ = a[pair], b[pair]
    p = shapely.points(pts)
    da, db = shapely.line_locate_point(lines[pa_], p), shapely.line_locate_point(lines[pb_], p)
    good = ((da > end_margin_m) & (da < length[pa_] - end_margin_m)
            & (db > end_margin_m) & (db < length[pb_] - end_margin_m))
    hit = np.zeros(len(ok), dtype=bool)
    hit[pa_[good]] = True
    hit[pb_[good]] = True
    out[np.asarray(ok)[hit]] = True
    return out


def ray_exit_distance(points: np.ndarray, dirs: np.ndarray, ring: np.ndarray, *, reach_m: float) -> np.ndarray:
    """Distance along each ray ``points[i] + t * dirs[i]`` (unit ``dirs``) to its first crossing of the
    closed ``ring`` (``(M, 2)``, last point may repeat the first), capped at ``reach_m``; 0 when the ray
    meets no edge within reach. Vectorized over (points x edges); rays parallel to an edge ignore it."""
    p = np.asarray(points, dtype=np.float64)[:, None, :2]
    d = np.asarray(dirs, dtype=np.float64)[:, None, :2]
    r = np.asarray(ring, dtype=np.float64)[:, :2]
    if not np.array_equal(r[0], r[-1]):
        r = np.vstack([r, r[:1]])
    a, e = r[None, :-1], np.diff(r, axis=0)[None]
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    ap = a - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap[..., 0] * e[..., 1] - ap[..., 1] * e[..., 0]) / den
        u = (ap[..., 0] * d[..., 1] - ap[..., 1] * d[..., 0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 1e-6) & (u >= -1e-9) & (u <= 1 + 1e-9) & (t <= reach_m)
    best = np.where(hit, t, np.inf).min(axis=1)
    return np.where(np.isfinite(best), best, 0.0)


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


def cross_line(cl: np.ndarray, index: int, half_left_m: float, half_right_m: float) -> np.ndarray:
    """``(2, 2)`` segment across a lane at centreline point ``index`` (from its right to its left edge)."""
    cl = np.asarray(cl, dtype=np.float64)
    n = unit_normals(cl)[index]
    p = cl[index, :2]
    return np.stack([p - n * half_right_m, p + n * half_left_m])


def nearest_index(cl: np.ndarray, point: np.ndarray) -> tuple[int, float]:
    """Index of the centreline vertex nearest ``point`` (planar) and its distance, m."""
    d = np.hypot(*(np.asarray(cl)[:, :2] - np.asarray(point)[:2]).T)
    k = int(np.argmin(d))
    return k, float(d[k])


def cluster_intersections(
    lane_ids: Sequence[str], lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray], *, gap_m: float = 0.5,
    close_m: float = 0.5,
) -> list[tuple[str, np.ndarray, list[str]]]:
    """Group junction lanes whose footprints (``left + reversed(right)``) lie within ``gap_m`` of each other.

    Returns ``(intersection_id, polygon (K, 2) ccw, member lane ids)`` per cluster; the id is the smallest
    member lane id (:func:`rotr_data.maps.intersections.smallest_id`), so it is stable across runs.
    """
    polys = [lane_polygon(left, right) for left, right in zip(lefts, rights)]
    keep = [i for i, p in enumerate(polys) if not p.is_empty]
    out = []
    for members in cluster_geometries([polys[i] for i in keep], gap_m=gap_m):
        idx = [keep[m] for m in members]
        poly = merge_polygon([polys[i] for i in idx], close_m=close_m)
        if poly.is_empty:
            continue
        ids = [lane_ids[i] for i in idx]
        out.append((smallest_id(ids), exterior_ccw(poly), ids))
    return sorted(out, key=lambda r: r[0])


__all__ = [
    "DEFAULT_HALF_WIDTH_M",
    "cluster_intersections",
    "cross_line",
    "crossing_lanes",
    "linestrings",
    "nearest_index",
    "offset_boundaries",
    "ray_exit_distance",
    "turn_direction",
    "unit_normals",
]

"""Small polyline / polygon helpers for map adapters.

All inputs are numpy arrays of points, shape ``(N, 2)`` or ``(N, 3)``, float64, metres in the map frame.
Polygons are returned as open rings (first point not repeated), counter-clockwise, as the canonical
map tables expect.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry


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


def lane_polygon(left: np.ndarray, right: np.ndarray) -> Polygon:
    """Lane footprint ``left + reversed(right)`` (planar), repaired with ``make_valid`` if it self-intersects.

    A lane whose footprint is degenerate (zero area) yields an empty polygon.
    """
    ring = np.vstack([np.asarray(left)[:, :2], np.asarray(right)[::-1, :2]])
    if len(ring) < 3:
        return Polygon()
    poly = Polygon(ring)
    if not poly.is_valid:
        poly = largest_polygon(shapely.make_valid(poly))
    return poly


def lane_polygons(lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray]) -> list[Polygon]:
    """:func:`lane_polygon` of each (left, right) pair, the same polygons: built in one shapely call, validity
    tested in one, and only the invalid ones repaired (``make_valid`` in one call, then the largest part)."""
    n_ring = [len(lb) + len(rb) for lb, rb in zip(lefts, rights)]
    big = [i for i, k in enumerate(n_ring) if k >= 3]
    out: list[Polygon] = [Polygon()] * len(n_ring)  # immutable geometries: one empty polygon serves all
    if not big:
        return out
    coords = np.concatenate([x for i in big for x in (np.asarray(lefts[i])[:, :2], np.asarray(rights[i])[::-1, :2])])
    try:
        made = shapely.polygons(shapely.linearrings(coords, indices=np.repeat(np.arange(len(big)),
                                                                              [n_ring[i] for i in big])))
    except shapely.errors.GEOSException:  # a ring GEOS refuses: one by one, for the same error on the same lane
        return [lane_polygon(lb, rb) for lb, rb in zip(lefts, rights)]
    invalid = np.flatnonzero(~shapely.is_valid(made))
    if len(invalid):
        made[invalid] = [largest_polygon(g) for g in shapely.make_valid(made[invalid])]
    for j, i in enumerate(big):
        out[i] = made[j]
    return out


def largest_polygon(geom: BaseGeometry) -> Polygon:
    """The largest-area polygon inside ``geom`` (a Polygon, MultiPolygon or GeometryCollection)."""
    if isinstance(geom, Polygon):
        return geom
    polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon | MultiPolygon)]
    flat: list[Polygon] = []
    for g in polys:
        flat.extend(g.geoms if isinstance(g, MultiPolygon) else [g])
    if not flat:
        return Polygon()
    return max(flat, key=lambda g: g.area)


def polygons_of(geom: BaseGeometry) -> list[Polygon]:
    """All non-empty polygons in ``geom``, largest first (ties broken by centroid for determinism)."""
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    out: list[Polygon] = []
    for g in getattr(geom, "geoms", []):
        out.extend(polygons_of(g))
    return sorted(out, key=lambda g: (-round(g.area, 6), round(g.centroid.x, 6), round(g.centroid.y, 6)))


def exterior_ccw(poly: Polygon) -> np.ndarray:
    """Exterior ring of ``poly`` as ``(N, 2)`` float64, counter-clockwise, first point not repeated."""
    ring = shapely.geometry.polygon.orient(poly, sign=1.0).exterior
    xy = np.asarray(ring.coords, dtype=np.float64)[:, :2]
    if len(xy) > 1 and np.array_equal(xy[0], xy[-1]):
        xy = xy[:-1]
    return xy


def linestrings_of(lines: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Planar shapely LineStrings of the polylines (``(N_i, >=2)``) with at least 2 points, in one call, and
    the indices of those polylines."""
    which = np.array([i for i, p in enumerate(lines) if len(p) >= 2], dtype=np.int64)
    if not len(which):
        return np.zeros(0, dtype=object), which
    coords = np.concatenate([np.asarray(lines[i], dtype=np.float64)[:, :2] for i in which.tolist()])
    owner = np.repeat(np.arange(len(which)), [len(lines[i]) for i in which.tolist()])
    return shapely.linestrings(coords, indices=owner), which


def fractions_inside(lines: Sequence[np.ndarray], polys: Sequence[BaseGeometry]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`fraction_inside` of every (line, polygon) pair where it is not 0, as ``(line index, polygon index,
    fraction)`` arrays sorted by line, then polygon; the same values, bit for bit.

    Columnar: the lines are built in one call, the pairs that meet come from one ``STRtree`` query (exact
    ``intersects``: a pair that does not meet has fraction 0), their overlaps from one vectorized
    ``intersection`` and ``length``. Lines of fewer than 2 points or of zero length (fraction 0 or 1, from a
    point test) go through :func:`fraction_inside` itself.
    """
    poly_arr = np.empty(len(polys), dtype=object)
    poly_arr[:] = list(polys)
    geoms, which = linestrings_of(lines)
    length = shapely.length(geoms)
    good = length > 0.0
    li, pi, frac = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    if len(poly_arr) and good.any():
        g = np.flatnonzero(good)
        a, b = shapely.STRtree(poly_arr).query(geoms[g], predicate="intersects")
        inside = shapely.length(shapely.intersection(geoms[g][a], poly_arr[b])) / length[g][a]
        li.append(which[g][a])
        pi.append(b.astype(np.int64))
        frac.append(inside)
    odd = sorted(set(range(len(lines))) - set(which[good].tolist()))
    for i in odd if len(poly_arr) else ():
        for j, poly in enumerate(polys):
            f = fraction_inside(lines[i], poly)
            if f != 0.0:
                li.append(np.array([i]))
                pi.append(np.array([j]))
                frac.append(np.array([f]))
    line_i, poly_i, out = np.concatenate(li), np.concatenate(pi), np.concatenate(frac)
    keep = out != 0.0
    order = np.lexsort((poly_i[keep], line_i[keep]))
    return line_i[keep][order], poly_i[keep][order], out[keep][order]


def fraction_inside(line: np.ndarray, poly: BaseGeometry) -> float:
    """Fraction of the planar length of ``line`` (``(N, >=2)``) that lies inside ``poly``; 0 for empty lines."""
    p = np.asarray(line, dtype=np.float64)[:, :2]
    if len(p) < 2:
        return float(poly.covers(shapely.Point(p[0]))) if len(p) else 0.0
    ls = shapely.LineString(p)
    if ls.length <= 0.0:
        return float(poly.covers(shapely.Point(p[0])))
    return float(ls.intersection(poly).length / ls.length)

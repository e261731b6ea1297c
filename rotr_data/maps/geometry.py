"""Small polyline / polygon helpers for map adapters.

All inputs are numpy arrays of points, shape ``(N, 2)`` or ``(N, 3)``, float64, metres in the map frame.
Polygons are returned as open rings (first point not repeated), counter-clockwise, as the canonical
map tables expect.
"""

from __future__ import annotations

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


def fraction_inside(line: np.ndarray, poly: BaseGeometry) -> float:
    """Fraction of the planar length of ``line`` (``(N, >=2)``) that lies inside ``poly``; 0 for empty lines."""
    p = np.asarray(line, dtype=np.float64)[:, :2]
    if len(p) < 2:
        return float(poly.covers(shapely.Point(p[0]))) if len(p) else 0.0
    ls = shapely.LineString(p)
    if ls.length <= 0.0:
        return float(poly.covers(shapely.Point(p[0])))
    return float(ls.intersection(poly).length / ls.length)

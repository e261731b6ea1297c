"""Shapely polygons and linestrings of map geometry.

All inputs are numpy arrays of points, shape ``(N, 2)`` or ``(N, 3)``, float64, metres in the map frame.
Polygons are returned as open rings (first point not repeated), counter-clockwise, as the canonical
map tables expect.

* Lane footprints (``left + reversed(right)``, :func:`~rotr_data.geometry.polyline.lane_ring`):
  :func:`lane_polygon`, :func:`lane_polygons`.
* Repair: :func:`largest_polygon` of ``shapely.make_valid``, or :func:`make_valid_areas` (GEOS's own
  make-valid steps, vectorized over many polygons: the same polygons, bit for bit).
* Overlaps: :func:`fraction_inside`, :func:`fractions_inside`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from rotr_data.geometry.polyline import lane_ring


def lane_polygon(left: np.ndarray, right: np.ndarray) -> Polygon:
    """Lane footprint ``left + reversed(right)`` (planar), repaired with ``make_valid`` if it self-intersects.

    A lane whose footprint is degenerate (zero area) yields an empty polygon.
    """
    ring = lane_ring(left, right)
    if len(ring) < 3:
        return Polygon()
    poly = Polygon(ring)
    if not poly.is_valid:
        poly = largest_polygon(shapely.make_valid(poly))
    return poly


def lane_polygons(lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray], *, vectorized_repair: bool = False
                  ) -> list[Polygon]:
    """:func:`lane_polygon` of each (left, right) pair, the same polygons: built in one shapely call, validity
    tested in one, and only the invalid ones repaired: ``make_valid`` in one call, then the largest part, or
    (``vectorized_repair``) :func:`make_valid_areas`, then :func:`largest_polygons`."""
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
    if vectorized_repair:
        made[invalid] = largest_polygons(make_valid_areas(made[invalid]))
    elif len(invalid):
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


def largest_polygons(geoms: np.ndarray) -> np.ndarray:
    """:func:`largest_polygon` of each geometry (Polygons, the usual case, as they are)."""
    out = np.asarray(geoms, dtype=object).copy()
    other = np.flatnonzero(shapely.get_type_id(out) != shapely.GeometryType.POLYGON)
    for i in other.tolist():
        out[i] = largest_polygon(out[i])
    return out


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


def linestrings(polylines: Sequence[np.ndarray]) -> np.ndarray:
    """Shapely LineStrings (planar) of several ``(N_i, >=2)`` polylines (each ``N_i >= 2``), in one call."""
    return linestrings_of(polylines)[0]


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


def make_valid_areas(polygons: np.ndarray) -> np.ndarray:
    """The polygonal part ("area") of ``shapely.make_valid`` (GEOS's linework method) of each invalid polygon,
    bit for bit, with every step one vectorized shapely call over all of them instead of one ``make_valid``
    call each.

    GEOS's ``MakeValidPoly`` in the same steps: the boundary, noded by its union with its first point, gives
    the cut edges; then, until no area can be built from the cut edges that are left, ``area = area
    symdifference build_area(cut edges)`` (``area`` starts as the empty polygon) and the new area's boundary
    is removed from the cut edges. ``make_valid`` returns that area, plus the left-over cut edges and
    collapsed points as a collection when there are any; only the area is computed here (the lines and points
    never hold a polygon). Valid inputs are not special-cased (``make_valid`` returns those unchanged): pass
    invalid polygons only.
    """
    polys = np.asarray(polygons, dtype=object)
    n = len(polys)
    area = np.full(n, None, dtype=object)
    if n == 0:
        return area
    area[:] = [Polygon()] * n
    bound = shapely.boundary(polys)
    cut = shapely.union(bound, shapely.get_point(shapely.get_geometry(bound, 0), 0))
    act = np.flatnonzero(~shapely.is_empty(cut))
    while len(act):
        new = shapely.build_area(cut[act])
        built = ~shapely.is_empty(new)
        act, new = act[built], new[built]
        if not len(act):
            break
        area[act] = shapely.symmetric_difference(area[act], new)
        new_bound = shapely.boundary(new)
        # GEOS removes the new boundary from the cut edges (an expensive overlay) and goes on while an area
        # can be built from what is left. Where every cut segment is, exactly, a segment of the new boundary
        # (the usual case: build_area keeps the noded vertices), nothing that could hold an area is left.
        more = ~_segments_covered(cut[act], new_bound)
        act, new_bound = act[more], new_bound[more]
        cut[act] = shapely.difference(cut[act], new_bound)
        act = act[~shapely.is_empty(cut[act])]
    return area


def _segment_rows(lines: np.ndarray) -> np.ndarray:
    """Every segment of each linework geometry as a row (owner index, endpoints in sorted order), sorted by
    owner, then by a hash of the row's bits (equal rows are adjacent; cheaper than sorting on five float keys,
    and :func:`_segments_covered` compares the rows themselves, so a hash collision can only make it say
    "not known")."""
    parts, owner = shapely.get_parts(lines, return_index=True)
    xy, part = shapely.get_coordinates(parts, return_index=True)
    inside = np.flatnonzero(part[1:] == part[:-1])
    a, b = xy[inside], xy[inside + 1]
    swap = ((a[:, 0] > b[:, 0]) | ((a[:, 0] == b[:, 0]) & (a[:, 1] > b[:, 1])))[:, None]
    own = owner[part[inside]]
    rows = np.ascontiguousarray(np.hstack([own[:, None].astype(np.float64), np.where(swap, b, a),
                                           np.where(swap, a, b)]))
    bits = rows[:, 1:].view(np.uint64)
    h = bits[:, 0].copy()
    for k in range(1, 4):
        h ^= h >> np.uint64(29)
        h *= np.uint64(0x9E3779B97F4A7C15)  # wraps modulo 2**64, as intended
        h ^= bits[:, k]
    by_hash = np.argsort(h, kind="stable")
    return rows[by_hash[np.argsort(own[by_hash], kind="stable")]]  # two integer sorts: cheaper than lexsort


def _segments_covered(lines: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Boolean per pair: the segments of ``lines[i]`` are, coordinate for coordinate, those of ``by[i]`` (same
    multiset; then ``lines[i] - by[i]`` holds no line). False also where that is not known (the caller then
    computes the difference itself)."""
    rows, rows_by = _segment_rows(lines), _segment_rows(by)
    n = len(lines)
    own, own_by = rows[:, 0].astype(np.int64), rows_by[:, 0].astype(np.int64)
    count, count_by = np.bincount(own, minlength=n), np.bincount(own_by, minlength=n)
    same = count == count_by
    # With equal counts per owner, the owner-sorted rows of those owners line up one to one.
    a, b = rows[same[own]], rows_by[same[own_by]]
    bad = np.bincount(a[np.any(a != b, axis=1), 0].astype(np.int64), minlength=n)
    return same & (bad == 0)

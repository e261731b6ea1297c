"""Map geometry that sources without lane boundaries or intersection tags need (WOMD, ScenarioNet).

Everything here is *derived* by rotr, and the adapters say so in ``map.json`` warnings. The generic geometry
it rests on (normals, offsets, distances, turn directions, lane footprints) is :mod:`rotr_data.geometry`; what
is left here is the derivation itself:

* :data:`DEFAULT_HALF_WIDTH_M`: the half width of a lane where a source gives none;
* :func:`crossing_lanes`: lanes whose centreline crosses another lane's centreline away from both
  lanes' ends (junction movements cross; successive or merging lanes only touch at their ends);
* :func:`cluster_intersections`: junction lanes -> intersection polygons (touching footprints are one
  intersection; polygon = closed union, as for AV2). Self-intersecting footprints are repaired as
  ``largest_polygon(shapely.make_valid(...))`` does, by :func:`rotr_data.geometry.polygon.make_valid_areas`
  (GEOS's own make-valid steps, vectorized over all of them: the same polygons, bit for bit).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from rotr_data.geometry.polygon import exterior_ccw, lane_polygons, linestrings
from rotr_data.geometry.ragged import expand_ranges
from rotr_data.maps.intersections import cluster_geometries, merge_polygons, smallest_id

DEFAULT_HALF_WIDTH_M = 1.8
"""Half lane width used where a source gives none (a 3.6 m lane, the US standard)."""


def crossing_lanes(centerlines: Sequence[np.ndarray], *, end_margin_m: float = 1.0) -> np.ndarray:
    """Boolean ``(L,)``: the lane's centreline crosses another lane's centreline more than
    ``end_margin_m`` (planar arc length) from both lanes' endpoints: some vertex of their intersection lies
    beyond the margin on both (``shapely.line_locate_point``, strict inequalities).

    Two filters in front of that exact test, on sub-polylines of original vertices (no new coordinates, so
    shared or collinear geometry stays exactly shared):

    * Outer: each centreline from its last vertex before ``end_margin_m - 1e-6`` to its first vertex after
      ``length - end_margin_m + 1e-6`` holds every point the test can accept (the micrometre covers
      rounding). Pairs whose outer parts do not intersect (one prepared ``intersects`` per pair with
      overlapping bounding boxes) cannot pass: most candidate pairs are successors or merges meeting at an
      end, and they drop out here.
    * Inner: both centrelines simple and meeting only at isolated points (DE-9IM, no overlap), and their
      parts from the first vertex after ``end_margin_m + 1e-6`` to the last before
      ``length - end_margin_m - 1e-6`` intersect: then a point of their intersection lies beyond the margin
      on both (on a simple line it is located where it lies), so the pair passes without the test.

    Only the remaining pairs (overlaps, crossings near the margin) are intersected and located.
    """
    n = len(centerlines)
    out = np.zeros(n, dtype=bool)
    ok = np.array([i for i, c in enumerate(centerlines) if len(c) >= 2], dtype=np.int64)
    if len(ok) < 2:
        return out
    cls = [np.asarray(centerlines[i], dtype=np.float64)[:, :2] for i in ok.tolist()]
    outer, which = _trimmed_lines(cls, end_margin_m - 1e-6, outer=True)
    if len(which) < 2:
        return out
    a, b = shapely.STRtree(outer).query(outer)  # bounding boxes only
    keep = a < b
    a, b = a[keep], b[keep]
    shapely.prepare(outer)
    meet = shapely.intersects(outer[a], outer[b])
    a, b = which[a[meet]], which[b[meet]]
    if len(a) == 0:
        return out
    # Full centrelines, built only for the lanes of the remaining pairs.
    involved = np.unique(np.concatenate([a, b]))
    lines = np.zeros(len(cls), dtype=object)
    lines[involved] = linestrings([cls[i] for i in involved.tolist()])
    inner, inner_of = _trimmed_lines([cls[i] for i in involved.tolist()], end_margin_m + 1e-6, outer=False)
    slot = np.full(len(cls), -1)
    slot[involved[inner_of]] = np.arange(len(inner_of))
    simple = np.zeros(len(cls), dtype=bool)
    simple[involved] = shapely.is_simple(lines[involved])
    ia, ib = slot[a], slot[b]
    both = np.flatnonzero((ia >= 0) & (ib >= 0) & simple[a] & simple[b])
    both = both[shapely.relate_pattern(lines[a[both]], lines[b[both]], "0********")]
    shapely.prepare(inner)
    sure = np.zeros(len(a), dtype=bool)
    sure[both] = shapely.intersects(inner[ia[both]], inner[ib[both]])
    out[ok[a[sure]]] = True
    out[ok[b[sure]]] = True
    a, b = a[~sure], b[~sure]
    if len(a) == 0:
        return out
    length = np.zeros(len(cls))
    length[involved] = shapely.length(lines[involved])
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
    out[ok[hit]] = True
    return out


def _trimmed_lines(polylines: Sequence[np.ndarray], margin_m: float, *, outer: bool) -> tuple[np.ndarray, np.ndarray]:
    """Sub-polylines of ``(N >= 2, 2)`` polylines between planar arc lengths ``margin_m`` and
    ``length - margin_m``, made of original vertices only: ``outer`` from the last vertex at or before the
    start cut to the first at or after the end cut (covers that range), else from the first vertex at or
    after the start cut to the last at or before the end cut (inside it). Returns shapely LineStrings (one
    call) and the indices of the polylines that have one (at least 2 vertices)."""
    xy = np.concatenate(polylines)
    off = np.r_[0, np.cumsum([len(c) for c in polylines])]
    lane = np.repeat(np.arange(len(polylines)), np.diff(off))
    step = np.hypot(*np.diff(xy, axis=0).T)
    step[off[1:-1] - 1] = 0.0  # no step from one polyline's last point to the next one's first
    arc = np.r_[0.0, np.cumsum(step)]
    arc -= arc[off[:-1]][lane]  # arc length from the polyline's start, m
    length = arc[off[1:] - 1]
    # An offset per polyline makes the arc lengths one sorted key: cut positions for all at once.
    span = float(length.max()) + 1.0 + 2 * abs(margin_m)
    key = arc + lane * span
    base = np.arange(len(polylines)) * span
    if outer:
        lo = np.searchsorted(key, base + margin_m, side="right") - 1
        hi = np.searchsorted(key, base + length - margin_m, side="left")
    else:
        lo = np.searchsorted(key, base + margin_m, side="left")
        hi = np.searchsorted(key, base + length - margin_m, side="right") - 1
    lo, hi = np.maximum(lo, off[:-1]), np.minimum(hi, off[1:] - 1)
    which = np.flatnonzero((hi - lo >= 1) & (length > 2 * margin_m))
    owner, idx = expand_ranges(lo[which], hi[which] - lo[which] + 1)
    return shapely.linestrings(xy[idx], indices=owner), which


def cluster_intersections(
    lane_ids: Sequence[str], lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray], *, gap_m: float = 0.5,
    close_m: float = 0.5,
) -> list[tuple[str, np.ndarray, list[str]]]:
    """Group junction lanes whose footprints (``left + reversed(right)``) lie within ``gap_m`` of each other.

    Returns ``(intersection_id, polygon (K, 2) ccw, member lane ids)`` per cluster; the id is the smallest
    member lane id (:func:`rotr_data.maps.intersections.smallest_id`), so it is stable across runs.
    """
    polys = lane_polygons(lefts, rights, vectorized_repair=True)
    keep = [i for i, p in enumerate(polys) if not p.is_empty]
    out = []
    clusters = [[keep[m] for m in members] for members in cluster_geometries([polys[i] for i in keep], gap_m=gap_m)]
    merged = merge_polygons([[polys[i] for i in idx] for idx in clusters], close_m=close_m)
    for idx, poly in zip(clusters, merged):
        if poly.is_empty:
            continue
        ids = [lane_ids[i] for i in idx]
        out.append((smallest_id(ids), exterior_ccw(poly), ids))
    return sorted(out, key=lambda r: r[0])




__all__ = ["DEFAULT_HALF_WIDTH_M", "cluster_intersections", "crossing_lanes"]

"""Intersection (junction) derivation shared by the map adapters.

Two building blocks:

* :func:`cluster_geometries` groups geometries into connected components, where two geometries are
  linked when their planar distance is at most ``gap_m`` (``gap_m = 0`` means touching or overlapping).
  It uses a shapely ``STRtree`` (bounding-box candidates, then prepared intersects / distance tests) and a
  union-find, so it is ``O(N log N)``.
* :func:`merge_polygon` turns one cluster into one polygon: the union of its members, morphologically
  *closed* (buffer ``+close_m`` then ``-close_m``) so that slivers between lanes are filled; when that is
  still more than one polygon (members only touching at corners), the convex hull of the union is used.

Ids are derived from content only (:func:`smallest_id`) so they are stable across runs and across
re-orderings of the source file.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from rotr_data.geometry.polygon import polygons_of


def _find(parent: np.ndarray, i: int) -> int:
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        parent[i], i = root, parent[i]
    return root


def cluster_geometries(geoms: Sequence[BaseGeometry], *, gap_m: float = 0.0) -> list[list[int]]:
    """Connected components of ``geoms`` under "distance <= ``gap_m``".

    Args:
        geoms: shapely geometries in the map frame (m). Empty geometries form singleton clusters.
        gap_m: link distance, m.

    Returns:
        Clusters as sorted lists of indices into ``geoms``, ordered by their smallest index.
    """
    n = len(geoms)
    parent = np.arange(n)

    def link(left: np.ndarray, right: np.ndarray) -> None:
        for a, b in zip(left.tolist(), right.tolist()):
            ra, rb = _find(parent, a), _find(parent, b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)

    if n:
        arr = np.array(list(geoms), dtype=object)
        tree = shapely.STRtree(arr)
        if gap_m > 0:
            # Same links as tree.query(predicate="dwithin"), cheaper: candidates from the bounding boxes grown
            # by gap_m; overlapping pairs (most junction lanes) by a prepared intersects test; the exact
            # distance only for candidate pairs that are not linked by then (the components are the same
            # whatever the order in which links are found).
            full = ~shapely.is_empty(arr)
            x0, y0, x1, y1 = shapely.bounds(arr[full]).T
            left, right = tree.query(shapely.box(x0 - gap_m, y0 - gap_m, x1 + gap_m, y1 + gap_m))
            left = np.flatnonzero(full)[left]
            pair = left < right
            left, right = left[pair], right[pair]
            fresh = ~shapely.is_prepared(arr)
            shapely.prepare(arr[fresh])
            try:
                # Round 1: each geometry with its first candidate; round 2: only the pairs still in different
                # components (most pairs of a big junction are linked through others by then).
                first = np.r_[True, left[1:] != left[:-1]] if len(left) else np.zeros(0, dtype=bool)
                disjoint: list[tuple[np.ndarray, np.ndarray]] = []
                for round_ in (1, 2):
                    if round_ == 1:
                        sel = first
                    else:
                        roots = np.array([_find(parent, i) for i in range(n)])
                        sel = roots[left] != roots[right]
                    a, b = left[sel], right[sel]
                    hit = shapely.intersects(arr[a], arr[b])
                    link(a[hit], b[hit])
                    disjoint.append((a[~hit], b[~hit]))
                    left, right = left[~sel], right[~sel]
                # The exact distance for tested pairs that do not touch, when still in different components.
                left = np.concatenate([d[0] for d in disjoint])
                right = np.concatenate([d[1] for d in disjoint])
                roots = np.array([_find(parent, i) for i in range(n)])
                apart = roots[left] != roots[right]
                left, right = left[apart], right[apart]
                near = shapely.dwithin(arr[left], arr[right], gap_m)
                link(left[near], right[near])
            finally:
                shapely.destroy_prepared(arr[fresh])
        else:
            link(*tree.query(arr, predicate="intersects"))
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(_find(parent, i), []).append(i)
    return sorted((sorted(g) for g in groups.values()), key=lambda g: g[0])


def merge_polygon(geoms: Sequence[BaseGeometry], *, close_m: float = 0.5) -> Polygon:
    """One polygon covering ``geoms``: closed union, or the convex hull of the union if still disjoint.

    Holes are dropped (the canonical tables store exteriors only).
    """
    union = shapely.unary_union(list(geoms))
    if close_m > 0:
        union = union.buffer(close_m, join_style="mitre").buffer(-close_m, join_style="mitre")
    polys = polygons_of(union)
    if len(polys) == 1:
        return Polygon(polys[0].exterior)
    hull = shapely.convex_hull(shapely.unary_union(list(geoms)))
    return hull if isinstance(hull, Polygon) else Polygon()


def merge_polygons(groups: Sequence[Sequence[BaseGeometry]], *, close_m: float = 0.5) -> list[Polygon]:
    """:func:`merge_polygon` of each group, the same polygons bit for bit: the unions one GEOS call per group
    (as there), the closing buffers and the exteriors one vectorized call over all groups, so the fixed
    per-call Python cost of those steps is paid once per map rather than once per cluster."""
    if not groups:
        return []
    unions = np.empty(len(groups), dtype=object)
    unions[:] = [shapely.union_all(np.asarray(list(g), dtype=object)) for g in groups]
    closed = unions
    if close_m > 0:
        closed = shapely.buffer(shapely.buffer(unions, close_m, join_style="mitre"), -close_m, join_style="mitre")
    # A non-empty Polygon (the usual case) is its own only polygon: its exterior, as merge_polygon keeps.
    simple = (shapely.get_type_id(closed) == shapely.GeometryType.POLYGON) & ~shapely.is_empty(closed)
    out = np.empty(len(groups), dtype=object)
    out[simple] = shapely.polygons(shapely.get_exterior_ring(closed[simple]))
    for i in np.flatnonzero(~simple).tolist():
        polys = polygons_of(closed[i])
        if len(polys) == 1:
            out[i] = Polygon(polys[0].exterior)
        else:
            hull = shapely.convex_hull(unions[i])  # the same union merge_polygon recomputes there
            out[i] = hull if isinstance(hull, Polygon) else Polygon()
    return out.tolist()


def smallest_id(ids: Sequence[str]) -> str:
    """The smallest id, numerically when all ids are integers (``"9" < "10"``), else lexicographically."""
    if not ids:
        raise ValueError("smallest_id of an empty cluster")
    if all(i.lstrip("-").isdigit() for i in ids):
        return min(ids, key=int)
    return min(ids)

"""Intersection (junction) derivation shared by the map adapters.

Two building blocks:

* :func:`cluster_geometries` groups geometries into connected components, where two geometries are
  linked when their planar distance is at most ``gap_m`` (``gap_m = 0`` means touching or overlapping).
  It uses a shapely ``STRtree`` ``dwithin`` query and a union-find, so it is ``O(N log N)``.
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

from rotr_data.maps.geometry import polygons_of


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
    if n:
        tree = shapely.STRtree(list(geoms))
        if gap_m > 0:
            left, right = tree.query(list(geoms), predicate="dwithin", distance=gap_m)
        else:
            left, right = tree.query(list(geoms), predicate="intersects")
        for a, b in zip(left.tolist(), right.tolist()):
            ra, rb = _find(parent, a), _find(parent, b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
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


def smallest_id(ids: Sequence[str]) -> str:
    """The smallest id, numerically when all ids are integers (``"9" < "10"``), else lexicographically."""
    if not ids:
        raise ValueError("smallest_id of an empty cluster")
    if all(i.lstrip("-").isdigit() for i in ids):
        return min(ids, key=int)
    return min(ids)

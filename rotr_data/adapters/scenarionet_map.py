"""The map of a ScenarioNet scenario -> a canonical map (:func:`scenarionet_map`; every rule is in the
docstring of :mod:`rotr_data.adapters.scenarionet`)."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.adapters.derived_map import DEFAULT_HALF_WIDTH_M, cluster_intersections, crossing_lanes
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.containers import wrap_angle
from rotr_data.canonical.enums import IntersectionControl, IntersectionDerivation, MarkingType
from rotr_data.canonical.store import MapMeta, Projection, SourceFile, VectorMap
from rotr_data.errors import InputError
from rotr_data.geometry.distance import packed_ray_exit_distances, point_segment_distance
from rotr_data.geometry.polygon import exterior_ccw, largest_polygon, linestrings
from rotr_data.geometry.polyline import cross_line, nearest_index, packed_turn_directions, packed_unit_normals
from rotr_data.geometry.ragged import expand_ranges

HALF_WIDTH_CLIP_M = (0.75, 3.0)
CONNECTOR_SPEED_KMH = 100

SN_MARKING: dict[str, str] = {
    "ROAD_LINE_BROKEN_SINGLE_WHITE": "dashed", "ROAD_LINE_BROKEN_SINGLE_YELLOW": "dashed",
    "ROAD_LINE_BROKEN_DOUBLE_YELLOW": "dashed",
    "ROAD_LINE_SOLID_SINGLE_WHITE": "solid", "ROAD_LINE_SOLID_SINGLE_YELLOW": "solid",
    "ROAD_LINE_SOLID_DOUBLE_WHITE": "double_solid", "ROAD_LINE_SOLID_DOUBLE_YELLOW": "double_solid",
    "ROAD_LINE_PASSING_DOUBLE_YELLOW": "solid_dashed", "ROAD_LINE_UNKNOWN": "unknown",
}
"""ScenarioNet road line type -> MarkingType value (ROAD_EDGE_* and ``boundary_<n>``: curb)."""


def _third_is_heading(poly: np.ndarray) -> bool:
    if poly.shape[1] < 3 or len(poly) < 3:
        return False
    d = np.diff(poly[:, :2], axis=0)
    seg = np.arctan2(d[:, 1], d[:, 0])
    return bool(np.median(np.abs(wrap_angle(poly[:-1, 2] - seg))) < 0.05)

@dataclass
class _Features:
    """The scenario's map features sorted by kind (in key order), as :func:`_collect_features` reads them."""

    lane_keys: list[str] = field(default_factory=list)
    lane_feats: list[dict] = field(default_factory=list)
    cls: list[np.ndarray] = field(default_factory=list)  # centrelines (N, 3), z NaN where the column is heading
    polys: list[np.ndarray | None] = field(default_factory=list)  # lane polygons (M, 2), None without one
    markings: list[tuple[str, np.ndarray, str]] = field(default_factory=list)  # (marking, polyline, source name)
    rings: list[tuple[str, np.ndarray]] = field(default_factory=list)
    crosswalks: list[tuple[str, np.ndarray]] = field(default_factory=list)
    bumps: list[tuple[str, np.ndarray]] = field(default_factory=list)
    stop_signs: list[tuple[str, list[str], np.ndarray]] = field(default_factory=list)
    n_driveway: int = 0
    n_heading_col: int = 0
    n_other: Counter = field(default_factory=Counter)
    short_lanes: list[str] = field(default_factory=list)


class _Boundaries(NamedTuple):
    """Packed centrelines (lane k: ``cl_xyz[cl_off[k]:cl_off[k + 1]]``), boundaries, mean half widths (m)."""

    cl_xyz: np.ndarray
    cl_off: np.ndarray
    pt_lane: np.ndarray
    left: np.ndarray
    right: np.ndarray
    halves: np.ndarray


def _add_lane_feature(fs: _Features, key: Any, f: dict, dataset: str, where: str) -> None:
    pl = np.asarray(f.get("polyline", []), dtype=np.float64)
    if pl.ndim != 2 or pl.shape[1] < 2:
        raise InputError(f"{where}: lane polyline must be (N >= 2, 2 or 3), got shape {pl.shape}")
    if len(pl) < 2:  # a one-point lane (WOMD has them): no direction, no centreline; counted, not kept
        fs.short_lanes.append(str(key))
        return
    cl = np.full((len(pl), 3), np.nan)
    cl[:, :2] = pl[:, :2]
    if pl.shape[1] >= 3:
        if dataset == "nuscenes" or _third_is_heading(pl):
            fs.n_heading_col += 1
        else:
            cl[:, 2] = pl[:, 2]
    fs.lane_keys.append(str(key))
    fs.lane_feats.append(f)
    fs.cls.append(cl)
    pg = f.get("polygon")
    fs.polys.append(np.asarray(pg, dtype=np.float64)[:, :2] if pg is not None and len(pg) >= 3 else None)


def _collect_features(feats: dict, dataset: str, src: str) -> _Features:
    fs = _Features()
    for key in sorted(feats, key=str):
        f = feats[key]
        t = str(f.get("type", ""))
        where = f"{src}: map_features[{key}]"
        if t.startswith("LANE_"):
            _add_lane_feature(fs, key, f, dataset, where)
        elif t.startswith("ROAD_LINE_") or t.startswith("ROAD_EDGE_"):
            pl = np.asarray(f.get("polyline", []), dtype=np.float64)
            if pl.ndim != 2 or len(pl) < 2 or pl.shape[1] < 2:
                fs.n_other[f"{t} (fewer than 2 points)"] += 1
                continue
            is_edge = t.startswith("ROAD_EDGE_") or str(key).startswith("boundary_")
            fs.markings.append(("curb" if is_edge else SN_MARKING.get(t, "unknown"), pl[:, :2], t))
            if str(key).startswith("boundary_") and len(pl) >= 4 and np.allclose(pl[0, :2], pl[-1, :2]):
                fs.rings.append((str(key), pl[:, :2]))
        elif t == "CROSSWALK":
            fs.crosswalks.append((str(key), np.asarray(f.get("polygon", []), dtype=np.float64)))
        elif t == "SPEED_BUMP":
            fs.bumps.append((str(key), np.asarray(f.get("polygon", []), dtype=np.float64)))
        elif t == "STOP_SIGN":
            fs.stop_signs.append((str(key), [str(x) for x in np.ravel(f.get("lane", []))],
                                  np.asarray(f.get("position", [np.nan, np.nan]), dtype=np.float64).ravel()))
        elif t == "DRIVEWAY":
            fs.n_driveway += 1
        else:
            fs.n_other[t] += 1
    return fs


def _derive_boundaries(cls: list[np.ndarray], polys: list[np.ndarray | None], warnings: list[str]) -> _Boundaries:
    # All centrelines packed (lane k owns cl_xyz[cl_off[k]:cl_off[k + 1]]): the derivations below run over
    # every centreline point at once (one map per scenario, converted for every scenario).
    n_lanes = len(cls)
    n_pts = np.array([len(c) for c in cls], dtype=np.int64)
    cl_off = np.r_[0, np.cumsum(n_pts)]
    cl_xyz = np.concatenate(cls)
    n_cl = len(cl_xyz)
    pt_lane = np.repeat(np.arange(n_lanes), n_pts)
    normals = packed_unit_normals(cl_xyz, cl_off)  # = unit_normals per lane, bit for bit

    # Derived half widths: per centreline point and side, the distance along the normal to the lane polygon
    # outline (at most 3 m). (The plain distance to the outline would be ~0 at both ends, which lie on the
    # polygon's end edges.)
    reach = HALF_WIDTH_CLIP_M[1]
    has_poly = np.array([pg is not None for pg in polys], dtype=bool)
    poly_lanes = np.flatnonzero(has_poly)
    ring_slot = np.full(n_lanes, -1, dtype=np.int64)
    ring_slot[poly_lanes] = np.arange(len(poly_lanes))
    ring_xy = np.concatenate([polys[k] for k in poly_lanes.tolist()]) if len(poly_lanes) else np.zeros((0, 2))
    ring_off = np.r_[0, np.cumsum([len(polys[k]) for k in poly_lanes.tolist()])].astype(np.int64)
    on_poly = np.flatnonzero(has_poly[pt_lane])
    exit_l, exit_r = np.zeros(n_cl), np.zeros(n_cl)
    if len(on_poly):
        ring_of = ring_slot[pt_lane[on_poly]]
        exit_l[on_poly], exit_r[on_poly] = packed_ray_exit_distances(cl_xyz[on_poly], normals[on_poly], ring_of,
                                                                     ring_xy, ring_off, reach_m=reach)
    known = np.concatenate([exit_l[on_poly], exit_r[on_poly]])
    known = known[known > 0]
    default = float(np.median(np.clip(known, *HALF_WIDTH_CLIP_M))) if len(known) else DEFAULT_HALF_WIDTH_M
    n_default = int((~has_poly).sum())
    pt_poly = has_poly[pt_lane]
    half_l = np.clip(np.where(pt_poly & (exit_l > 0), exit_l, default), *HALF_WIDTH_CLIP_M)
    half_r = np.clip(np.where(pt_poly & (exit_r > 0), exit_r, default), *HALF_WIDTH_CLIP_M)
    halves = 0.5 * (half_l + half_r)
    # offset_boundaries for every lane at once (same arithmetic).
    left, right = cl_xyz.copy(), cl_xyz.copy()
    left[:, :2] += normals * half_l[:, None]
    right[:, :2] -= normals * half_r[:, None]
    warnings.append(f"lane boundaries derived from centrelines and lane polygons ({n_default} of {n_lanes} lanes "
                    f"without a polygon use the median half width {default:.2f} m)")
    return _Boundaries(cl_xyz, cl_off, pt_lane, left, right, halves)


def _marking_votes(markings: list[tuple[str, np.ndarray, str]], bd: _Boundaries, n_lanes: int) -> np.ndarray:
    """Per side and lane: the index into ``markings`` of the nearest line within 1 m of most boundary points,
    -1 none."""
    mark_of = np.full((2, n_lanes), -1, dtype=np.int64)
    if markings:
        # Query 2-point segments, not whole lines: the road outline is one line of ~1,500 vertices whose
        # bounding box covers everything, which makes a nearest query over whole lines very slow.
        seg_owner = np.concatenate([np.full(len(m[1]) - 1, i) for i, m in enumerate(markings)])
        a = np.concatenate([m[1][:-1] for m in markings])
        b = np.concatenate([m[1][1:] for m in markings])
        index = _SegmentIndex(a, b, seg_owner, 1.0)
        # Every 2nd point of each boundary (~2 m apart) is enough for the vote and halves the queries.
        sub = np.flatnonzero((np.arange(len(bd.cl_xyz)) - bd.cl_off[bd.pt_lane]) % 2 == 0)
        sub_lane = bd.pt_lane[sub]
        n_sub = np.bincount(sub_lane, minlength=n_lanes)
        # Both sides in one query: left points first, then right ones.
        q, m = index.nearest_owner(np.concatenate([bd.left[sub, :2], bd.right[sub, :2]]))
        right_side = q >= len(sub)
        for side, pick in ((0, ~right_side), (1, right_side)):
            mark_of[side] = _majority(sub_lane[q[pick] - side * len(sub)], m[pick], n_sub, len(markings))
    return mark_of


def _add_intersections(
    bldr: MapBuilder, fs: _Features, is_conn: np.ndarray, bd: _Boundaries, warnings: list[str]
) -> dict[str, str]:
    """Connector clusters (else crossing centrelines) -> intersections; returns lane id -> intersection id."""
    left, right, cl_off = bd.left, bd.right, bd.cl_off
    conn = np.flatnonzero(is_conn).tolist()
    derivation = IntersectionDerivation.LANE_FLAG.value
    if not conn:
        conn = np.flatnonzero(crossing_lanes(fs.cls)).tolist()
        derivation = IntersectionDerivation.JUNCTION_LANES.value
        warnings.append(f"no lane connectors: intersections from {len(conn)} lanes with crossing centrelines")
    clusters = cluster_intersections([fs.lane_keys[k] for k in conn],
                                     [left[cl_off[k]:cl_off[k + 1]] for k in conn],
                                     [right[cl_off[k]:cl_off[k + 1]] for k in conn])
    inter_of: dict[str, str] = {}
    for iid, _poly, members in clusters:
        for lid in members:
            inter_of[lid] = iid
    bldr.add_intersections([c[0] for c in clusters], [c[1] for c in clusters], [c[2] for c in clusters],
                           control=[IntersectionControl.UNKNOWN.value] * len(clusters),
                           derivation=[derivation] * len(clusters))
    if derivation == IntersectionDerivation.LANE_FLAG.value:
        warnings.append(f"intersections: {len(conn)} lane connectors (speed_limit_kmh == {CONNECTOR_SPEED_KMH}, "
                        f"no polygon) in {len(clusters)} clusters")
    return inter_of


def _add_lanes(
    bldr: MapBuilder, fs: _Features, bd: _Boundaries, mark_of: np.ndarray, is_conn: np.ndarray,
    inter_of: dict[str, str],
) -> None:
    """The lanes, as one columnar block (the same rows as one add_lane per lane)."""
    lane_keys, lane_feats, markings = fs.lane_keys, fs.lane_feats, fs.markings
    names = np.empty((len(markings) + 1, 2), dtype=object)  # row -1 (no marking): virtual
    names[:-1] = [(m[0], m[2]) for m in markings] if markings else np.zeros((0, 2), dtype=object)
    names[-1] = (MarkingType.VIRTUAL.value, "")
    left_names, right_names = names[mark_of[0]], names[mark_of[1]]
    nan = float("nan")
    kmh = np.array([nan if (v := _num(f.get("speed_limit_kmh"))) is None else v for f in lane_feats])
    mph = np.array([nan if (v := _num(f.get("speed_limit_mph"))) is None else v for f in lane_feats])
    with np.errstate(invalid="ignore"):
        speed = np.where(is_conn, nan, np.where(kmh > 0, kmh / 3.6, np.where(mph > 0, mph * 0.44704, nan)))
    is_inter = np.array([lid in inter_of for lid in lane_keys], dtype=bool)
    skipped = set(fs.short_lanes)
    cl_xyz, cl_off = bd.cl_xyz, bd.cl_off
    bldr.add_lanes(
        lane_keys, centerline=(cl_xyz, cl_off), left_boundary=(bd.left, cl_off), right_boundary=(bd.right, cl_off),
        lane_type=["bike" if str(f.get("type")) == "LANE_BIKE_LANE" else "vehicle" for f in lane_feats],
        left_marking=left_names[:, 0], right_marking=right_names[:, 0],
        left_marking_source=left_names[:, 1], right_marking_source=right_names[:, 1],
        successors=[[x for x in _ids(f.get("exit_lanes")) if x not in skipped] for f in lane_feats],
        predecessors=[[x for x in _ids(f.get("entry_lanes")) if x not in skipped] for f in lane_feats],
        left_neighbors=[_ids(f.get("left_neighbor")) for f in lane_feats],
        right_neighbors=[_ids(f.get("right_neighbor")) for f in lane_feats],
        turn_direction=np.where(is_inter, packed_turn_directions(cl_xyz, cl_off), "none"),
        is_intersection=is_inter, intersection_id=[inter_of.get(lid) for lid in lane_keys], speed_limit_mps=speed,
    )


def _add_drivable_areas(bldr: MapBuilder, rings: list[tuple[str, np.ndarray]], warnings: list[str]) -> None:
    """Drivable areas: outer rings only."""
    ring_polys = [Polygon(r) for _k, r in rings]
    ring_polys = [p if p.is_valid else largest_polygon(shapely.make_valid(p)) for p in ring_polys]
    n_holes = 0
    area_ids, area_polys = [], []
    for i, (rid, _r) in enumerate(rings):
        p = ring_polys[i]
        if p.is_empty:
            continue
        if any(j != i and not ring_polys[j].is_empty and ring_polys[j].area > p.area and ring_polys[j].contains(p)
               for j in range(len(rings))):
            n_holes += 1
            continue
        area_ids.append(rid)
        area_polys.append(exterior_ccw(p))
    bldr.add_drivable_areas(area_ids, area_polys)
    if n_holes:
        warnings.append(f"{n_holes} boundary rings lie inside another (holes of the drivable area; dropped)")


def _add_crosswalks_and_bumps(bldr: MapBuilder, fs: _Features, warnings: list[str]) -> None:
    for cid, pg in fs.crosswalks:
        if pg.ndim != 2 or len(pg) < 3:
            warnings.append(f"crosswalk {cid}: fewer than 3 points (skipped)")
            continue
        p = Polygon(pg[:, :2])
        p = p if p.is_valid else largest_polygon(shapely.make_valid(p))
        if not p.is_empty:
            bldr.add_crosswalk(cid, exterior_ccw(p))
    cl_lines = linestrings(fs.cls) if fs.bumps else np.zeros(0, dtype=object)  # only speed bumps need them
    for bid, pg in fs.bumps:
        if pg.ndim != 2 or len(pg) < 3:
            continue
        hit = shapely.intersects(cl_lines, Polygon(pg[:, :2]).buffer(0))
        bldr.add_road_line(f"speed_bump_{bid}", "speed_bump", np.vstack([pg[:, :2], pg[:1, :2]]),
                           [fs.lane_keys[k] for k in np.flatnonzero(hit)])


def _add_stop_lines(
    bldr: MapBuilder, fs: _Features, bd: _Boundaries, stop_points: dict[str, np.ndarray], warnings: list[str]
) -> None:
    """Stop lines across the lanes of stop signs and signals, at the lane point nearest to the sign."""
    cls, cl_off, halves = fs.cls, bd.cl_off, bd.halves
    index = {lid: k for k, lid in enumerate(fs.lane_keys)}

    def add(line_id: str, regulatory_id: str, lane: str, pos: np.ndarray) -> None:
        k = index[lane]
        j, _d = nearest_index(cls[k], pos)
        h = halves[cl_off[k] + j]
        bldr.add_road_line(line_id, "stop", cross_line(cls[k], j, h, h), [lane], regulatory_id=regulatory_id)

    dangling = 0
    for sid, lane_list, pos in fs.stop_signs:
        for lid in lane_list:
            if lid not in index or not np.all(np.isfinite(pos[:2])):
                dangling += 1
            else:
                add(f"stopsign_{sid}_{lid}", f"stopsign_{sid}", lid, pos)
    for lane, sp in sorted(stop_points.items()):
        if lane not in index:
            dangling += 1
        else:
            add(f"signal_{lane}", f"signal_{lane}", lane, sp)
    if dangling:
        warnings.append(f"{dangling} stop-sign / signal lane ids point outside the map (no stop line)")


def scenarionet_map(
    scn: dict, map_id: str, frame: str, dataset: str, stop_points: dict[str, np.ndarray], *, licence: str,
    provenance: str, sources: list[SourceFile], src: str,
) -> VectorMap:
    """The scenario's map features -> a canonical map (see the module docstring for every rule).

    Columnar over all lanes (one map per scenario, so this runs for every scenario): the centrelines are
    packed once; normals, the ray half widths (every centreline point against its own lane polygon), the
    boundaries and the marking votes are computed for all points at once; lanes go to the builder as one block.
    """
    feats = scn.get("map_features")
    if not isinstance(feats, dict) or not feats:
        raise InputError(f"{src}: no map_features")
    fs = _collect_features(feats, dataset, src)
    if not fs.lane_keys:
        raise InputError(f"{src}: the map has no LANE_* features")
    warnings: list[str] = []
    short_lanes = fs.short_lanes
    if short_lanes:
        warnings.append(f"{len(short_lanes)} lane polylines of fewer than 2 points skipped (map_features "
                        f"{', '.join(short_lanes[:5])}{' …' if len(short_lanes) > 5 else ''}); links to them dropped")
    if fs.n_heading_col:
        warnings.append(f"{fs.n_heading_col} lane polylines carry heading (rad) as their third column: dropped, "
                        "z unknown")
    bd = _derive_boundaries(fs.cls, fs.polys, warnings)
    mark_of = _marking_votes(fs.markings, bd, len(fs.cls))
    is_conn = np.array([pg is None and _num(f.get("speed_limit_kmh")) == CONNECTOR_SPEED_KMH
                        for f, pg in zip(fs.lane_feats, fs.polys)], dtype=bool)
    bldr = MapBuilder(map_id)
    inter_of = _add_intersections(bldr, fs, is_conn, bd, warnings)
    _add_lanes(bldr, fs, bd, mark_of, is_conn, inter_of)
    _add_drivable_areas(bldr, fs.rings, warnings)
    _add_crosswalks_and_bumps(bldr, fs, warnings)
    _add_stop_lines(bldr, fs, bd, stop_points, warnings)
    if fs.n_driveway:
        warnings.append(f"{fs.n_driveway} driveways not converted (no canonical table)")
    for t, c in sorted(fs.n_other.items()):
        warnings.append(f"{c} map features of type {t!r} not converted")
    meta = MapMeta(map_id=map_id, frame=frame, source_type="scenarionet_map", licence=licence, provenance=provenance,
                   projection=Projection(kind="none"), sources=sources, warnings=warnings)
    return bldr.build(meta)


class _SegmentIndex:
    """2-point segments ``a[i] -> b[i]`` for nearest-within-distance queries from many points (see
    :meth:`nearest_owner`). The tree holds the segments' bounding boxes grown by the query distance (plus a
    micrometre against rounding), so a point query finds every segment that can lie within the distance."""

    def __init__(self, a: np.ndarray, b: np.ndarray, owner: np.ndarray, max_distance_m: float) -> None:
        self.a, self.b, self.owner, self.r = a, b, owner, max_distance_m
        g = max_distance_m + 1e-6
        self.lo, self.hi = np.minimum(a, b) - g, np.maximum(a, b) + g
        self._lines: shapely.STRtree | None = None

    def _tree_candidates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pairs of :meth:`_candidates` by an STRtree box query (the general fallback)."""
        lo, hi = self.lo, self.hi
        tree = shapely.STRtree(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]))
        q, g = tree.query(shapely.points(xy))
        order = np.argsort(q, kind="stable")
        return q[order], g[order]

    def _candidates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point, segment) pairs, ascending by point: those whose grown segment box holds the point (bounds
        included), as an STRtree box query of the points gives. A uniform grid in numpy instead of that query:
        it needs one shapely Point per query point, whose creation alone costs more than this whole join."""
        lo, hi = self.lo, self.hi
        if not len(lo):
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):  # no grid over non-finite boxes
            return self._tree_candidates(xy)
        origin = lo.min(axis=0)
        # Cell side: about a grown segment box, so a box covers few cells and a cell holds few boxes.
        cell = max(float(np.median(np.max(hi - lo, axis=1))), 1e-3)
        c_lo = np.floor((lo - origin) / cell).astype(np.int64)
        c_hi = np.floor((hi - origin) / cell).astype(np.int64)
        n_y = int(c_hi[:, 1].max()) + 2
        span = c_hi - c_lo + 1
        n_cells = span[:, 0] * span[:, 1]
        if int(n_cells.sum()) > 64 * len(lo) + 100_000:  # a few huge segments: the tree bounds the work
            return self._tree_candidates(xy)
        seg, k = expand_ranges(np.zeros(len(lo), dtype=np.int64), n_cells)
        cx = c_lo[seg, 0] + k // span[seg, 1]
        cy = c_lo[seg, 1] + k % span[seg, 1]
        key = cx * n_y + cy
        by_key = np.argsort(key, kind="stable")
        key, seg = key[by_key], seg[by_key]
        pc = np.floor((xy - origin) / cell)
        inside = (pc[:, 0] >= 0) & (pc[:, 1] >= 0) & (pc[:, 1] < n_y) & (pc[:, 0] <= c_hi[:, 0].max())
        pk = np.where(inside, pc[:, 0] * n_y + pc[:, 1], -1).astype(np.int64)
        first = np.searchsorted(key, pk, side="left")
        count = np.searchsorted(key, pk, side="right") - first
        q, at = expand_ranges(first, count)
        g = seg[at]
        # The box test itself (bounds included, as the tree's): the same pairs as the STRtree query.
        px, py = xy[q, 0], xy[q, 1]
        hit = (px >= lo[g, 0]) & (px <= hi[g, 0]) & (py >= lo[g, 1]) & (py <= hi[g, 1])
        return q[hit], g[hit]

    def nearest_owner(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each point of ``xy`` with a segment within the distance: (point index, ``owner`` of its nearest
        segment), ascending by point, as ``STRtree(segments).query_nearest(max_distance, all_matches=False)``
        gives.

        GEOS's point-segment distance on the candidate pairs only
        (:func:`rotr_data.geometry.distance.point_segment_distance`, the distance ``query_nearest``
        compares, to the bit); a point whose minimal distance is shared by segments of different owners takes
        ``query_nearest``'s own pick (its choice among equals is the tree's traversal order), so the owners are
        exactly those of the tree query.
        """
        if not len(xy):
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        q, g = self._candidates(xy)
        a, b = self.a, self.b
        d = point_segment_distance(xy[q, 0], xy[q, 1], a[g, 0], a[g, 1], b[g, 0], b[g, 1])
        near = d <= self.r
        q, g, d = q[near], g[near], d[near]
        if not len(q):
            return q.astype(np.int64), q.astype(np.int64)
        start = np.flatnonzero(np.r_[True, q[1:] != q[:-1]])
        count = np.diff(np.r_[start, len(q)])
        at_min = d == np.repeat(np.minimum.reduceat(d, start), count)
        o = self.owner[g]
        lo = np.minimum.reduceat(np.where(at_min, o, np.iinfo(np.int64).max), start)
        hi = np.maximum.reduceat(np.where(at_min, o, -1), start)
        qs = q[start]
        tie = np.flatnonzero(lo != hi)
        if len(tie):
            if self._lines is None:
                self._lines = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
            ti, tg = self._lines.query_nearest(shapely.points(xy[qs[tie]]), max_distance=self.r, all_matches=False)
            lo[tie[ti]] = self.owner[tg]
        return qs.astype(np.int64), lo.astype(np.int64)


def _majority(lane: np.ndarray, mark: np.ndarray, n_points: np.ndarray, n_marks: int) -> np.ndarray:
    """Per lane, the mark met most often among its points' (``lane``, ``mark``) pairs (in point order), the one
    met first on a tie (as ``Counter.most_common``), kept when it covers at least half of the lane's
    ``n_points``; -1 otherwise."""
    out = np.full(len(n_points), -1, dtype=np.int64)
    if not len(lane):
        return out
    key, inv = np.unique(lane * n_marks + mark, return_inverse=True)
    cnt = np.bincount(inv)
    first = np.full(len(key), len(lane))
    np.minimum.at(first, inv, np.arange(len(lane)))
    order = np.lexsort((first, -cnt, key // n_marks))
    grp = key[order] // n_marks
    top = order[np.r_[True, grp[1:] != grp[:-1]]]
    k, m = key[top] // n_marks, key[top] % n_marks
    ok = cnt[top] * 2 >= n_points[k]
    out[k[ok]] = m[ok]
    return out


def _num(v: Any) -> float | None:
    try:
        return float(v) if v is not None else None
    except (TypeError, ValueError):
        return None


def _ids(v: Any) -> list[str]:
    if v is None:
        return []
    return [str(x) for x in np.ravel(np.asarray(v, dtype=object))]


__all__ = ["CONNECTOR_SPEED_KMH", "HALF_WIDTH_CLIP_M", "SN_MARKING", "scenarionet_map"]

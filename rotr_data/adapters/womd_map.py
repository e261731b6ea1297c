"""The map of a WOMD ``Scenario`` -> a canonical map (:func:`womd_map`; every rule is in the docstring of
:mod:`rotr_data.adapters.waymo_motion`)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.adapters.derived_map import DEFAULT_HALF_WIDTH_M, cluster_intersections, crossing_lanes
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.enums import IntersectionControl, IntersectionDerivation, MarkingType
from rotr_data.canonical.store import MapMeta, Projection, SourceFile, VectorMap
from rotr_data.errors import InputError
from rotr_data.formats.womd import decode_points, enum_name, enum_names, flatten_encodings, points_xyz, scenario_pb2
from rotr_data.geometry.distance import point_polyline_distances
from rotr_data.geometry.polygon import exterior_ccw, largest_polygon, linestrings
from rotr_data.geometry.polyline import nearest_index, packed_turn_directions, packed_unit_normals
from rotr_data.geometry.ragged import expand_ranges

FRAME = "womd/global"
MPH_TO_MPS = 0.44704
STOP_SIGN_START_M = 5.0
HALF_WIDTH_CLIP_M = (0.75, 3.0)

ROAD_LINE_NAMES = enum_names(scenario_pb2.RoadLineType)
ROAD_EDGE_NAMES = enum_names(scenario_pb2.RoadEdgeType)
LANE_TYPE_NAMES = enum_names(scenario_pb2.LaneType)

WOMD_LINE_MARKING: dict[str, str] = {
    "TYPE_BROKEN_SINGLE_WHITE": MarkingType.DASHED.value, "TYPE_BROKEN_SINGLE_YELLOW": MarkingType.DASHED.value,
    "TYPE_BROKEN_DOUBLE_YELLOW": MarkingType.DASHED.value,
    "TYPE_SOLID_SINGLE_WHITE": MarkingType.SOLID.value, "TYPE_SOLID_SINGLE_YELLOW": MarkingType.SOLID.value,
    "TYPE_SOLID_DOUBLE_WHITE": MarkingType.DOUBLE_SOLID.value,
    "TYPE_SOLID_DOUBLE_YELLOW": MarkingType.DOUBLE_SOLID.value,
    "TYPE_PASSING_DOUBLE_YELLOW": MarkingType.SOLID_DASHED.value,
    "TYPE_UNKNOWN": MarkingType.UNKNOWN.value,
}
"""WOMD road line type name -> MarkingType value; road edges are always ``curb``."""

WOMD_LANE_TYPE: dict[str, str] = {
    "TYPE_FREEWAY": "vehicle", "TYPE_SURFACE_STREET": "vehicle", "TYPE_BIKE_LANE": "bike", "TYPE_UNDEFINED": "other",
}


def _points(messages: list[Any], field: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rotr_data.formats.womd.points_xyz` of messages of possibly different types (road lines and
    road edges), in the given order."""
    kinds = [m.DESCRIPTOR.full_name for m in messages]
    if len(set(kinds)) <= 1:
        return points_xyz(messages, field)
    xyz = [np.zeros((0, 3))] * len(messages)
    for kind in dict.fromkeys(kinds):
        idx = [i for i, k in enumerate(kinds) if k == kind]
        pts, off = points_xyz([messages[i] for i in idx], field)
        for j, i in enumerate(idx):
            xyz[i] = pts[off[j]:off[j + 1]]
    counts = np.array([len(p) for p in xyz], dtype=np.int64)
    return np.concatenate(xyz), np.r_[0, np.cumsum(counts)]


def _group_medians(values: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """``np.median`` of ``values`` within each group ``0 .. n_groups - 1`` (NaN for an empty group), from one
    sort instead of one call per group; the same values (the middle one, or the mean of the middle two)."""
    # By value, then stably by group: numpy radix-sorts 16-bit keys, several times faster than a lexsort.
    by_value = np.argsort(values)
    key = group[by_value].astype(np.int16 if n_groups <= np.iinfo(np.int16).max else np.int64)
    v = values[by_value[np.argsort(key, kind="stable")]]
    count = np.bincount(group, minlength=n_groups)
    start = np.cumsum(count) - count
    med = np.full(n_groups, np.nan)
    has = count > 0
    lo, hi = (start + (count - 1) // 2)[has], (start + count // 2)[has]
    med[has] = (v[lo] + v[hi]) / 2  # odd count: lo == hi and (a + a) / 2 == a exactly
    return med



@dataclass
class _Features:
    """The scenario's map features by kind, each with its index in ``scn.map_features``."""

    kinds: list[str | None]
    lanes: dict[str, Any] = field(default_factory=dict)
    lane_at: dict[str, int] = field(default_factory=dict)  # lane id -> index in scn.map_features
    # road line / edge id -> (marking, source name, message, index)
    boundary_feats: dict[int, tuple[str, str, Any, int]] = field(default_factory=dict)
    crosswalks: list[tuple[str, Any, int]] = field(default_factory=list)
    bumps: list[tuple[str, Any, int]] = field(default_factory=list)
    stop_signs: list[tuple[str, list[str], np.ndarray]] = field(default_factory=list)
    n_driveway: int = 0


def _collect_features(scn: Any, where: str) -> _Features:
    fs = _Features(kinds=[f.WhichOneof("feature_data") for f in scn.map_features])
    for i, (f, kind) in enumerate(zip(scn.map_features, fs.kinds)):
        if kind == "lane":
            fs.lanes[str(f.id)], fs.lane_at[str(f.id)] = f.lane, i
        elif kind == "road_line":
            name = enum_name(ROAD_LINE_NAMES, f.road_line.type, "RoadLineType")
            fs.boundary_feats[int(f.id)] = (WOMD_LINE_MARKING.get(name, "unknown"), name, f.road_line, i)
        elif kind == "road_edge":
            fs.boundary_feats[int(f.id)] = (MarkingType.CURB.value, enum_name(ROAD_EDGE_NAMES, f.road_edge.type,
                                                                              "RoadEdgeType"), f.road_edge, i)
        elif kind == "crosswalk":
            fs.crosswalks.append((str(f.id), f.crosswalk, i))
        elif kind == "speed_bump":
            fs.bumps.append((str(f.id), f.speed_bump, i))
        elif kind == "stop_sign":
            p = f.stop_sign.position
            fs.stop_signs.append((str(f.id), [str(x) for x in f.stop_sign.lane],
                                  np.array([p.x, p.y, p.z], dtype=np.float64)))
        elif kind == "driveway":
            fs.n_driveway += 1
    if not fs.lanes:
        raise InputError(f"{where}: the scenario map has no lanes")
    return fs


class _PointReader:
    """Packed points of map feature messages: from the record's shadow parse (``encodings``) when it agrees
    with the parsed messages, else by re-serializing them."""

    def __init__(self, scn: Any, kinds: list[str | None], encodings: Any) -> None:
        shadow = encodings.map_features if encodings is not None else None
        if shadow is not None and len(shadow) != len(scn.map_features):
            shadow = None
        self.shadow, self.kinds = shadow, kinds

    def __call__(self, messages: list[Any], at: list[int], field: str) -> tuple[np.ndarray, np.ndarray]:
        """Packed points of ``messages`` (features ``at``): from the shadow parse when it agrees with the
        parsed messages (same point count each; a feature of another kind in the shadow has none), else by
        re-serializing them."""
        if self.shadow is not None:
            per = [getattr(getattr(self.shadow[i], self.kinds[i]), field) for i in at]
            if [len(x) for x in per] == [len(getattr(m, field)) for m in messages]:
                return decode_points(*flatten_encodings(per))
        return _points(messages, field)


class _Lanes(NamedTuple):
    """The lanes in id order, centrelines packed (lane k owns ``cl_off[k]:cl_off[k+1]``), with their derived
    half widths (m), normals and boundaries, and per lane side its (marking, source name)."""

    ids: list[str]
    msgs: list[Any]
    cl_xyz: np.ndarray
    cl_off: np.ndarray
    n_pts: np.ndarray
    bounds: list[tuple[int, int]]
    cls: list[np.ndarray]
    half_l: np.ndarray
    half_r: np.ndarray
    normals: np.ndarray
    left: np.ndarray
    right: np.ndarray
    marking: np.ndarray  # row 2 * lane + side: (marking, source name)

    def stop_line(self, lane_k: int, point_k: int) -> np.ndarray:
        """:func:`cross_line` at centreline point ``point_k`` of lane ``lane_k`` (same arithmetic)."""
        i = self.bounds[lane_k][0] + point_k
        p, nrm = self.cl_xyz[i, :2], self.normals[i]
        return np.stack([p - nrm * self.half_r[i], p + nrm * self.half_l[i]])


def _segment_rows(lane_msgs: list[Any]) -> np.ndarray:
    """One row per boundary segment, in file order: (lane, side, feature, first and last centreline index)."""
    return np.array([(k, side, seg.boundary_feature_id, seg.lane_start_index, seg.lane_end_index)
                     for k, ln in enumerate(lane_msgs)
                     for side, segs in ((0, ln.left_boundaries), (1, ln.right_boundaries)) for seg in segs],
                    dtype=np.int64).reshape(-1, 5)


def _side_markings(
    boundary_feats: dict[int, tuple[str, str, Any, int]], seg_rows: np.ndarray, use: np.ndarray, s_count: np.ndarray,
    n_lanes: int,
) -> np.ndarray:
    """Markings: per lane side, the (marking, source name) pair covering the most points, the first one met
    on a tie (as Counter.most_common); no segment -> virtual."""
    s_lane, s_side = seg_rows[:, 0], seg_rows[:, 1]
    pair_code: dict[tuple[str, str], int] = {}
    s_pair = np.array([pair_code.setdefault(boundary_feats[fid][:2], len(pair_code))
                       for fid in seg_rows[use, 2].tolist()], dtype=np.int64)
    marking = np.full((2 * n_lanes, 2), None, dtype=object)  # row 2 * lane + side: (marking, source name)
    marking[:] = (MarkingType.VIRTUAL.value, "")
    if len(use):
        n_pairs = len(pair_code)
        key, inv = np.unique((s_lane[use] * 2 + s_side[use]) * n_pairs + s_pair, return_inverse=True)
        first = np.full(len(key), len(use))
        np.minimum.at(first, inv, np.arange(len(use)))
        order = np.lexsort((first, -np.bincount(inv, weights=s_count), key // n_pairs))
        group = key[order] // n_pairs
        top = order[np.r_[True, group[1:] != group[:-1]]]
        pairs = np.empty((n_pairs, 2), dtype=object)
        pairs[:] = list(pair_code)
        marking[key[top] // n_pairs] = pairs[key[top] % n_pairs]
    return marking


def _filled_half_widths(half: np.ndarray, n_pts: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Half widths (side-major) with the unmeasured ones (NaN) filled by their lane side's median, else the
    median of all; clipped. Also the number filled and the overall default (m)."""
    n_lanes, n_cl = len(n_pts), len(half) // 2
    miss = np.isnan(half)
    known = half[~miss]
    default = float(np.median(np.clip(known, *HALF_WIDTH_CLIP_M))) if len(known) else DEFAULT_HALF_WIDTH_M
    group = np.tile(np.repeat(np.arange(n_lanes), n_pts), 2) + np.repeat([0, n_lanes], n_cl)  # side * L + lane
    fill = _group_medians(known, group[~miss], 2 * n_lanes)
    fill = np.where(np.isnan(fill), default, fill)
    return np.clip(np.where(miss, fill[group], half), *HALF_WIDTH_CLIP_M), int(miss.sum()), default


def _read_lanes(fs: _Features, read_points: _PointReader, where: str, warnings: list[str]) -> _Lanes:
    ids = sorted(fs.lanes, key=int)
    lane_msgs = [fs.lanes[i] for i in ids]
    # All centrelines packed; lane k owns cl_off[k]:cl_off[k+1].
    cl_xyz, cl_off = read_points(lane_msgs, [fs.lane_at[i] for i in ids], "polyline")
    n_pts = np.diff(cl_off)
    empty = np.flatnonzero(n_pts == 0)
    if len(empty):
        raise InputError(f"{where}: lane {ids[int(empty[0])]} has an empty polyline")
    bounds = list(zip(cl_off[:-1].tolist(), cl_off[1:].tolist()))
    cls = [cl_xyz[a:b] for a, b in bounds]
    n_lanes, n_cl = len(ids), len(cl_xyz)

    # Derived half widths and markings from the boundary segments. Per (side, centreline point): the last
    # segment covering it names the feature it is measured to (later segments overwrite earlier ones).
    bf = fs.boundary_feats
    fids = list(bf)
    line_xyz, line_off = read_points([bf[fid][2] for fid in fids], [bf[fid][3] for fid in fids], "polyline")
    line_of = {fid: k for k, fid in enumerate(fids) if line_off[k + 1] - line_off[k] >= 2}
    seg_rows = _segment_rows(lane_msgs)
    s_lane, s_side = seg_rows[:, 0], seg_rows[:, 1]
    s_first, s_last = np.maximum(seg_rows[:, 3], 0), np.minimum(seg_rows[:, 4], n_pts[s_lane] - 1)
    s_line = np.array([line_of.get(fid, -1) for fid in seg_rows[:, 2].tolist()], dtype=np.int64)
    use = np.flatnonzero((s_line >= 0) & (s_last >= s_first))  # segments naming a polyline, non-empty range
    s_count = s_last[use] - s_first[use] + 1
    covering = np.full(2 * n_cl, -1, dtype=np.int64)  # side-major: left half widths, then right ones
    owner, covered = expand_ranges(s_side[use] * n_cl + cl_off[s_lane[use]] + s_first[use], s_count)
    np.maximum.at(covering, covered, use[owner])  # the later segment wins where ranges overlap
    marking = _side_markings(bf, seg_rows, use, s_count, n_lanes)
    half = np.full(2 * n_cl, np.nan)
    measured = np.flatnonzero(covering >= 0)
    if len(measured):
        half[measured] = point_polyline_distances(cl_xyz[measured % n_cl, :2], s_line[covering[measured]],
                                                  line_xyz, line_off)
    half, n_default, default = _filled_half_widths(half, n_pts)
    half_l, half_r = half[:n_cl], half[n_cl:]
    normals = packed_unit_normals(cl_xyz, cl_off)
    left, right = cl_xyz.copy(), cl_xyz.copy()
    left[:, :2] += normals * half_l[:, None]
    right[:, :2] -= normals * half_r[:, None]
    warnings.append(f"lane boundaries derived by offsetting centrelines ({n_default} of "
                    f"{2 * n_cl} point half-widths defaulted; default {default:.2f} m)")
    return _Lanes(ids, lane_msgs, cl_xyz, cl_off, n_pts, bounds, cls, half_l, half_r, normals, left, right, marking)


def _add_stop_signs(bldr: MapBuilder, fs: _Features, ln: _Lanes, index: dict[str, int]) -> tuple[dict[str, str], int]:
    """Stop lines of the stop signs; returns lane -> stop sign id (lanes starting at the sign) and the number of
    sign lane ids outside the map."""
    stop_lanes: dict[str, str] = {}
    dangling_stop = 0
    for sid, lane_list, pos in fs.stop_signs:
        for lid in lane_list:
            if lid not in index:
                dangling_stop += 1
                continue
            cl = ln.cls[index[lid]]
            k, _dist = nearest_index(cl, pos)
            if float(np.hypot(*(cl[0, :2] - pos[:2]))) <= STOP_SIGN_START_M:
                stop_lanes.setdefault(lid, sid)
                k = 0
            bldr.add_road_line(f"stopsign_{sid}_{lid}", "stop", ln.stop_line(index[lid], k), [lid],
                               regulatory_id=f"stopsign_{sid}")
    return stop_lanes, dangling_stop


def _add_intersections(
    bldr: MapBuilder, fs: _Features, ln: _Lanes, index: dict[str, int], signal_lanes: set[str],
    stop_lanes: dict[str, str], warnings: list[str],
) -> dict[str, str]:
    """Junction lanes -> intersections with their control; returns lane id -> intersection id."""
    ids, bounds, left, right = ln.ids, ln.bounds, ln.left, ln.right
    crossing = crossing_lanes(ln.cls)
    cross_set = {ids[k] for k in np.flatnonzero(crossing)}
    junction = sorted(signal_lanes | set(stop_lanes) | cross_set, key=int)
    jk = [index[j] for j in junction]
    clusters = cluster_intersections(junction, [left[slice(*bounds[k])] for k in jk],
                                     [right[slice(*bounds[k])] for k in jk])
    inter_of: dict[str, str] = {}
    controls: list[str] = []
    for iid, _poly, members in clusters:
        mset = set(members)
        for lid in members:
            inter_of[lid] = iid
        entries = [m for m in members if not any(str(p) in mset for p in fs.lanes[m].entry_lanes)]
        if mset & signal_lanes:
            control = IntersectionControl.SIGNALIZED.value
        elif mset & set(stop_lanes):
            control = (IntersectionControl.ALL_WAY_STOP.value if entries and all(m in stop_lanes for m in entries)
                       else IntersectionControl.PRIORITY.value)
        else:
            control = IntersectionControl.UNKNOWN.value
        controls.append(control)
    # One columnar block: the polygons go straight into Arrow (see MapBuilder.add_intersections).
    bldr.add_intersections([c[0] for c in clusters], [c[1] for c in clusters], [c[2] for c in clusters],
                           control=controls, derivation=[IntersectionDerivation.JUNCTION_LANES.value] * len(clusters))
    warnings.append(f"intersections derived from junction lanes: {len(signal_lanes)} signal-controlled, "
                    f"{len(stop_lanes)} starting at a stop sign, {len(cross_set)} with crossing centrelines "
                    f"-> {len(junction)} lanes in {len(clusters)} intersections")
    return inter_of


def _add_lanes(bldr: MapBuilder, ln: _Lanes, index: dict[str, int], inter_of: dict[str, str]) -> dict[str, int]:
    """The lanes, as one columnar block; returns per link kind the number of ids outside the map."""
    ids, lane_msgs, cl_xyz, cl_off, marking = ln.ids, ln.msgs, ln.cl_xyz, ln.cl_off, ln.marking
    succ = [list(map(str, m.exit_lanes)) for m in lane_msgs]
    pred = [list(map(str, m.entry_lanes)) for m in lane_msgs]
    left_nb = [[str(nb.feature_id) for nb in m.left_neighbors] for m in lane_msgs]
    right_nb = [[str(nb.feature_id) for nb in m.right_neighbors] for m in lane_msgs]
    dangling = {"successors": sum(x not in index for v in succ for x in v),
                "predecessors": sum(x not in index for v in pred for x in v),
                "neighbors": sum(x not in index for v in left_nb + right_nb for x in v)}
    mph = np.array([m.speed_limit_mph for m in lane_msgs], dtype=np.float64)
    lane_types = [m.type for m in lane_msgs]
    lane_type_of = {t: WOMD_LANE_TYPE.get(enum_name(LANE_TYPE_NAMES, t, "LaneType"), "other") for t in set(lane_types)}
    is_inter = np.array([lid in inter_of for lid in ids], dtype=bool)
    bldr.add_lanes(
        ids, centerline=(cl_xyz, cl_off), left_boundary=(ln.left, cl_off), right_boundary=(ln.right, cl_off),
        lane_type=[lane_type_of[t] for t in lane_types],
        left_marking=marking[0::2, 0], right_marking=marking[1::2, 0],
        left_marking_source=marking[0::2, 1], right_marking_source=marking[1::2, 1],
        successors=succ, predecessors=pred, left_neighbors=left_nb, right_neighbors=right_nb,
        turn_direction=np.where(is_inter, packed_turn_directions(cl_xyz, cl_off), "none"),
        is_intersection=is_inter, intersection_id=[inter_of.get(lid) for lid in ids],
        speed_limit_mps=np.where(mph > 0, mph * MPH_TO_MPS, np.nan),
    )
    return dangling


def _add_signals(
    bldr: MapBuilder, fs: _Features, ln: _Lanes, index: dict[str, int], signal_lanes: set[str],
    stop_points: dict[str, np.ndarray],
) -> None:
    """Signals: association and stop lines at the stop points."""
    for lid in sorted(signal_lanes, key=int):
        k, _d = nearest_index(ln.cls[index[lid]], stop_points[lid])
        line_id = f"signal_{lid}"
        bldr.add_road_line(line_id, "stop", ln.stop_line(index[lid], k), [lid], regulatory_id=line_id)
        bldr.add_traffic_light_lane(line_id, lid, line_id)
        # WOMD controls the junction lane itself; the canonical association also names the approach lanes
        # that end at the stop line (their predecessors), as Lanelet2 maps do.
        for p in sorted({str(x) for x in fs.lanes[lid].entry_lanes if str(x) in index}, key=int):
            bldr.add_traffic_light_lane(line_id, p, line_id)


def _polygons(
    features: list[tuple[str, Any, int]], read_points: _PointReader, what: str, warnings: list[str]
) -> Iterator[tuple[str, np.ndarray]]:
    """(id, points (P, 3)) of each polygon feature, in order; one of fewer than 3 points is a warning instead."""
    xyz, off = read_points([m for _f, m, _i in features], [i for _f, _m, i in features], "polygon")
    for (fid, _m, _i), a, b in zip(features, off[:-1], off[1:]):
        poly = xyz[a:b]
        if len(poly) < 3:
            warnings.append(f"{what} {fid}: fewer than 3 points (skipped)")
            continue
        yield fid, poly


def _add_crosswalks(bldr: MapBuilder, fs: _Features, read_points: _PointReader, warnings: list[str]) -> None:
    for cid, poly in _polygons(fs.crosswalks, read_points, "crosswalk", warnings):
        p = Polygon(poly[:, :2])
        if not p.is_valid:
            p = largest_polygon(shapely.make_valid(p))
        if p.is_empty:
            warnings.append(f"crosswalk {cid}: degenerate polygon (skipped)")
            continue
        bldr.add_crosswalk(cid, exterior_ccw(p))


def _add_speed_bumps(
    bldr: MapBuilder, fs: _Features, ln: _Lanes, read_points: _PointReader, warnings: list[str]
) -> None:
    bumps, cl_xyz, cl_off, n_pts = fs.bumps, ln.cl_xyz, ln.cl_off, ln.n_pts
    if not bumps:
        return
    # Centreline bounding boxes first: only lanes whose box meets the bump's are tested exactly.
    cl_lo = np.minimum.reduceat(cl_xyz[:, :2], cl_off[:-1], axis=0)
    cl_hi = np.maximum.reduceat(cl_xyz[:, :2], cl_off[:-1], axis=0)
    for bid, poly in _polygons(bumps, read_points, "speed bump", warnings):
        outline = np.vstack([poly[:, :2], poly[:1, :2]])
        area = Polygon(poly[:, :2]).buffer(0)
        x0, y0, x1, y1 = area.bounds if not area.is_empty else (np.nan,) * 4
        near = np.flatnonzero((n_pts >= 2) & (cl_lo[:, 0] <= x1) & (cl_hi[:, 0] >= x0)
                              & (cl_lo[:, 1] <= y1) & (cl_hi[:, 1] >= y0))
        hit = near[shapely.intersects(linestrings([ln.cls[k] for k in near.tolist()]), area)] if len(near) else near
        bldr.add_road_line(f"speed_bump_{bid}", "speed_bump", outline, [ln.ids[k] for k in hit.tolist()])


def womd_map(
    scn: Any, map_id: str, stop_points: dict[str, np.ndarray], *, licence: str, provenance: str,
    sources: list[SourceFile], where: str, encodings: Any = None,
) -> VectorMap:
    """The scenario's map features -> a canonical map (see the module docstring for every rule).

    Columnar over all lanes (one map per scenario, so this runs once per record): polylines are read packed
    (from ``encodings``, the record's :func:`rotr_data.formats.womd.scenario_encodings`, when given, else
    by :func:`rotr_data.formats.womd.points_xyz`); half widths, normals and boundaries are computed for every
    centreline point at once; per-lane medians come from one sort; lanes go to the builder as one block.
    """
    fs = _collect_features(scn, where)
    read_points = _PointReader(scn, fs.kinds, encodings)
    warnings: list[str] = []
    ln = _read_lanes(fs, read_points, where, warnings)
    # Junction lanes.
    index = {lid: k for k, lid in enumerate(ln.ids)}
    signal_lanes = {lid for lid in stop_points if lid in index}
    dangling_sig = len(stop_points) - len(signal_lanes)
    bldr = MapBuilder(map_id)
    stop_lanes, dangling_stop = _add_stop_signs(bldr, fs, ln, index)
    inter_of = _add_intersections(bldr, fs, ln, index, signal_lanes, stop_lanes, warnings)
    dangling = _add_lanes(bldr, ln, index, inter_of)
    for what, count in dangling.items():
        if count:
            warnings.append(f"{count} {what} ids point outside the map (kept)")
    if dangling_stop:
        warnings.append(f"{dangling_stop} stop-sign lane ids point outside the map (no stop line)")
    if dangling_sig:
        warnings.append(f"{dangling_sig} signal lanes are not in the map (states kept, no stop line)")
    _add_signals(bldr, fs, ln, index, signal_lanes, stop_points)
    _add_crosswalks(bldr, fs, read_points, warnings)
    _add_speed_bumps(bldr, fs, ln, read_points, warnings)
    if fs.n_driveway:
        warnings.append(f"{fs.n_driveway} driveways not converted (no canonical table)")
    meta = MapMeta(map_id=map_id, frame=FRAME, source_type="waymo_motion_map", licence=licence,
                   provenance=provenance, projection=Projection(kind="none"), sources=sources, warnings=warnings)
    return bldr.build(meta)


__all__ = ["FRAME", "WOMD_LANE_TYPE", "WOMD_LINE_MARKING", "womd_map"]

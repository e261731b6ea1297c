"""Map geometry that sources without lane boundaries or intersection tags need (WOMD, ScenarioNet).

Everything here is *derived* by rotr, and the adapters say so in ``map.json`` warnings:

* :func:`offset_boundaries`: left/right lane boundaries by offsetting a centreline along its normals by
  per-point half widths (m); :func:`packed_unit_normals` gives the same normals for many polylines at once.
* :func:`point_polyline_distances`: exact planar distance from points to given polylines (the derived
  half widths of WOMD lanes), vectorized with bounding-box pruning.
* :func:`crossing_lanes`: lanes whose centreline crosses another lane's centreline away from both
  lanes' ends (junction movements cross; successive or merging lanes only touch at their ends).
* :func:`turn_direction`: the turn a junction lane makes, from the heading change between its first and
  last segment (:func:`packed_turn_directions` for many lanes at once).
* :func:`cross_line`: a short line across a lane at one of its points (derived stop lines).
* :func:`cluster_intersections`: junction lanes -> intersection polygons (touching footprints are one
  intersection; polygon = closed union, as for AV2). Self-intersecting footprints are repaired as
  ``largest_polygon(shapely.make_valid(...))`` does, by :func:`make_valid_areas` (GEOS's own make-valid steps,
  vectorized over all of them: the same polygons, bit for bit).
* :func:`ray_exit_distance`: distance along a ray to a ring (the derived half widths of ScenarioNet lanes);
  :func:`packed_ray_exit_distances` for many rays and rings at once, both ways.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.canonical.containers import wrap_angle
from rotr_data.maps.geometry import exterior_ccw, lane_polygon, largest_polygon
from rotr_data.maps.intersections import cluster_geometries, merge_polygons, smallest_id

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


def expand_ranges(start: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flatten the index ranges ``[start[i], start[i] + count[i])``: (owner ``i``, index) per element, in order
    (the columnar form of ``for i: for j in range(start[i], start[i] + count[i])``)."""
    count = np.asarray(count)
    owner = np.repeat(np.arange(len(count)), count)
    shift = np.repeat(np.asarray(start) - (np.cumsum(count) - count), count)
    shift += np.arange(len(owner))
    return owner, shift


class _SegmentGroups:
    """Runs of ``size`` consecutive segments of each polyline (the last run of a polyline may be shorter),
    with their bounding boxes and one vertex each (the start of their middle segment), coordinates float32
    relative to a local origin (they only bound distances: see :func:`point_polyline_distances`)."""

    def __init__(self, size: int, seg_off: np.ndarray, seg_box: tuple[np.ndarray, ...], a_idx: np.ndarray,
                 v32: np.ndarray) -> None:
        n_seg = np.diff(seg_off)
        per_line = -(-n_seg // size)
        self.off = np.r_[0, np.cumsum(per_line)]
        g_line, g_k = expand_ranges(np.zeros(len(n_seg), dtype=np.int64), per_line)
        self.seg = seg_off[:-1][g_line] + g_k * size
        self.count = np.minimum(size, seg_off[1:][g_line] - self.seg)
        self.box = tuple((np.minimum if k < 2 else np.maximum).reduceat(b, self.seg) if len(self.seg) else b[:0]
                         for k, b in enumerate(seg_box))
        rep = a_idx[self.seg + self.count // 2] if len(self.seg) else np.zeros(0, dtype=np.int64)
        self.rep_x, self.rep_y = v32[rep, 0], v32[rep, 1]


def _prune(px: np.ndarray, py: np.ndarray, count: np.ndarray, g: np.ndarray, groups: _SegmentGroups,
           slack_m: float) -> np.ndarray:
    """Which (point, group) pairs to keep: point ``i`` owns the next ``count[i]`` pairs (``count >= 1``), with
    its coordinates repeated in ``px, py``. A group's vertex distance bounds the point's answer from above,
    its box distance bounds the distance to its segments from below: groups farther than the smallest upper
    bound of their point (plus ``slack_m`` for float32 rounding) cannot hold its nearest point. In-place
    arithmetic: fewer temporaries to allocate (and page-fault in) per call."""
    ub = np.take(groups.rep_x, g)
    ub -= px
    ub *= ub
    uy = np.take(groups.rep_y, g)
    uy -= py
    uy *= uy
    ub += uy
    best = np.sqrt(np.minimum.reduceat(ub, np.cumsum(count) - count))
    best += np.float32(slack_m)
    best *= best
    lb = np.take(groups.box[0], g)
    lb -= px
    np.maximum(lb, np.subtract(px, np.take(groups.box[2], g), out=ub), out=lb)
    np.maximum(lb, 0, out=lb)
    lb *= lb
    dy = np.take(groups.box[1], g)
    dy -= py
    np.maximum(dy, np.subtract(py, np.take(groups.box[3], g), out=uy), out=dy)
    np.maximum(dy, 0, out=dy)
    dy *= dy
    lb += dy
    return lb <= np.repeat(best, count)


def _prune_blocks(box: tuple[np.ndarray, ...], b: np.ndarray, count: np.ndarray, g: np.ndarray,
                  groups: _SegmentGroups, slack_m: float) -> np.ndarray:
    """:func:`_prune` for blocks of points given by their bounding boxes ``box`` (xmin, ymin, xmax, ymax):
    block ``b[j]`` paired with group ``g[j]``, each block's pairs contiguous (``count`` per block, >= 1). The
    farthest box corner from a group vertex bounds the answer of every point in the block from above; the
    box-to-box distance bounds the distance of every point in the block to the group's segments from below."""
    x0, y0, x1, y1 = (np.take(c, b) for c in box)
    rx, ry = np.take(groups.rep_x, g), np.take(groups.rep_y, g)
    ux = np.maximum(np.abs(rx - x0), np.abs(rx - x1))
    uy = np.maximum(np.abs(ry - y0), np.abs(ry - y1))
    best = np.sqrt(np.minimum.reduceat(ux * ux + uy * uy, np.cumsum(count) - count)) + np.float32(slack_m)
    dx = np.maximum(np.maximum(np.take(groups.box[0], g) - x1, x0 - np.take(groups.box[2], g)), np.float32(0))
    dy = np.maximum(np.maximum(np.take(groups.box[1], g) - y1, y0 - np.take(groups.box[3], g)), np.float32(0))
    return dx * dx + dy * dy <= np.repeat(best * best, count)


def point_polyline_distances(
    points: np.ndarray, line_index: np.ndarray, vertices: np.ndarray, offsets: np.ndarray, *,
    chunk: int = 16, sub_chunk: int = 4, block: int = 6, slice_size: int = 4096,
) -> np.ndarray:
    """Planar distance (m) from each point to one polyline: ``points[q]`` to polyline ``line_index[q]``.

    Polyline ``l`` is ``vertices[offsets[l]:offsets[l + 1]]`` (``(V, >=2)``, at least 2 vertices each);
    the distance is the minimum over its segments with GEOS's point-segment arithmetic, so it equals
    ``shapely.distance(point, LineString)`` to the bit.

    Pruning, exact by construction: each polyline's segments are grouped in chunks of ``chunk`` and
    sub-chunks of ``sub_chunk`` consecutive segments. For each block of up to ``block`` consecutive points
    with the same polyline, then for each point, the groups whose bounding box is farther than the nearest
    group vertex cannot hold the nearest point and are dropped (bounds in float32 around a local origin, with
    a slack that covers their rounding); the remaining segments are measured with a cheap projection in
    float32, and only those within the slack of the cheapest (one or two) are measured GEOS's way in float64.
    Polylines sampled every ~0.5 m (WOMD) keep ~6 segments per point instead of all of them.
    """
    pts = np.asarray(points, dtype=np.float64)[:, :2]
    li = np.asarray(line_index, dtype=np.int64)
    v = np.asarray(vertices, dtype=np.float64)[:, :2]
    off = np.asarray(offsets, dtype=np.int64)
    if len(pts) == 0:
        return np.zeros(0)
    n_seg = np.maximum(np.diff(off) - 1, 0)
    if np.any(n_seg[li] < 1):
        raise ValueError("point_polyline_distances: every polyline needs at least 2 vertices")
    if chunk % sub_chunk:
        raise ValueError("point_polyline_distances: chunk must be a multiple of sub_chunk")
    seg_off = np.r_[0, np.cumsum(n_seg)]
    seg_line = np.repeat(np.arange(len(n_seg)), n_seg)
    a_idx = off[:-1][seg_line] + (np.arange(seg_off[-1]) - seg_off[:-1][seg_line])
    ax, ay, bx, by = v[a_idx, 0], v[a_idx, 1], v[a_idx + 1, 0], v[a_idx + 1, 1]
    # Bounds in float32 around a local origin: half the memory traffic; the slack (1 cm, more for maps
    # spanning tens of km) exceeds their rounding by orders of magnitude, so no needed group is dropped.
    origin = v.min(axis=0)
    v32 = (v - origin).astype(np.float32)
    p32 = (pts - origin).astype(np.float32)
    extent = float(max(v32.max(), np.abs(p32).max()))  # farthest coordinate from the origin, m
    slack_m = 1e-2 + 1e-5 * extent
    # float32 keeps ~7 digits: coordinates within 1e-7 * extent of their float64 values, distances nearly as
    # close; the final selection only needs to keep the true nearest segment, so a millimetre (more for
    # big extents) is still 10x the worst rounding.
    final_slack_m = 1e-3 + 1e-6 * extent
    a32, b32 = v32[a_idx], v32[a_idx + 1]
    sx32, sy32 = a32[:, 0].copy(), a32[:, 1].copy()
    gx32, gy32 = b32[:, 0] - sx32, b32[:, 1] - sy32
    inv_len2_32 = np.float32(1) / np.maximum(gx32 * gx32 + gy32 * gy32, np.float32(1e-30))
    seg_box = (np.minimum(a32[:, 0], b32[:, 0]), np.minimum(a32[:, 1], b32[:, 1]),
               np.maximum(a32[:, 0], b32[:, 0]), np.maximum(a32[:, 1], b32[:, 1]))
    chunks = _SegmentGroups(chunk, seg_off, seg_box, a_idx, v32)
    subs = _SegmentGroups(sub_chunk, seg_off, seg_box, a_idx, v32)
    sub_of_chunk = subs.off[:-1][seg_line[chunks.seg]] + (chunks.seg - seg_off[:-1][seg_line[chunks.seg]]) // sub_chunk
    subs_per_chunk = -(-chunks.count // sub_chunk)
    final_q: list[np.ndarray] = []
    final_seg: list[np.ndarray] = []
    # Points in slices: the temporaries of one slice stay small enough to be recycled by the allocator
    # instead of being page-faulted in afresh for every operation.
    for lo in range(0, len(pts), slice_size):
        p_32, lq = p32[lo:lo + slice_size], li[lo:lo + slice_size]
        px32, py32 = p_32[:, 0].copy(), p_32[:, 1].copy()
        n_q = len(p_32)
        # Level 1, per block of up to `block` consecutive points with the same polyline (neighbouring
        # centreline points have their answers in the same chunks): bounds from the block's bounding box hold
        # for each of its points (box-to-box distance below, farthest box corner to the group vertex above).
        new_run = np.r_[True, lq[1:] != lq[:-1]]
        run_start = np.flatnonzero(new_run)
        pos = np.arange(n_q) - run_start[np.cumsum(new_run) - 1]
        is_first = new_run | (pos % block == 0)
        blk_start = np.flatnonzero(is_first)
        blk_of = np.cumsum(is_first) - 1
        qx0, qy0 = np.minimum.reduceat(px32, blk_start), np.minimum.reduceat(py32, blk_start)
        qx1, qy1 = np.maximum.reduceat(px32, blk_start), np.maximum.reduceat(py32, blk_start)
        box = (qx0, qy0, qx1, qy1)
        count = np.diff(chunks.off)[lq[blk_start]]
        b, c = expand_ranges(chunks.off[:-1][lq[blk_start]], count)
        keep = _prune_blocks(box, b, count, c, chunks, slack_m)
        b, c = b[keep], c[keep]
        # Level 2, per block: the sub-chunks of its kept chunks (contiguous: both grids start at the
        # polyline's start).
        k, sc = expand_ranges(sub_of_chunk[c], subs_per_chunk[c])
        b = b[k]
        keep = _prune_blocks(box, b, np.bincount(b, minlength=len(blk_start)), sc, subs, slack_m)
        b, sc = b[keep], sc[keep]
        # Level 3, per point: its block's kept sub-chunks.
        kept = np.bincount(b, minlength=len(blk_start))
        q, k = expand_ranges((np.cumsum(kept) - kept)[blk_of], kept[blk_of])
        sc = sc[k]
        count = np.bincount(q, minlength=n_q)
        keep = _prune(np.take(px32, q), np.take(py32, q), count, sc, subs, slack_m)
        q, sc = q[keep], sc[keep]
        # Segments: a cheap projection distance in float32 first; GEOS's formula (float64, original
        # coordinates) only for those within the slack of each point's cheapest, among which is the segment
        # with GEOS's minimum (the float32 values are within far less than the slack of the exact ones).
        k, seg = expand_ranges(subs.seg[sc], subs.count[sc])
        q = q[k]
        count = np.bincount(q, minlength=n_q)
        wx = np.take(px32, q) - np.take(sx32, seg)
        wy = np.take(py32, q) - np.take(sy32, seg)
        gx, gy = np.take(gx32, seg), np.take(gy32, seg)
        t = wx * gx
        t += wy * gy
        t *= np.take(inv_len2_32, seg)
        np.clip(t, 0, 1, out=t)
        wx -= t * gx
        wy -= t * gy
        wx *= wx
        wy *= wy
        wx += wy
        d = np.sqrt(wx)
        near = d <= np.repeat(np.minimum.reduceat(d, np.cumsum(count) - count) + np.float32(2 * final_slack_m), count)
        final_q.append(q[near] + lo)
        final_seg.append(seg[near])
    # GEOS's formula on the few candidates of all slices at once; every point has at least one.
    q, seg = np.concatenate(final_q), np.concatenate(final_seg)
    d = point_segment_distance(np.take(pts[:, 0], q), np.take(pts[:, 1], q), np.take(ax, seg), np.take(ay, seg),
                                np.take(bx, seg), np.take(by, seg))
    count = np.bincount(q, minlength=len(pts))
    return np.minimum.reduceat(d, np.cumsum(count) - count)


def point_segment_distance(px: np.ndarray, py: np.ndarray, ax: np.ndarray, ay: np.ndarray, bx: np.ndarray,
                           by: np.ndarray) -> np.ndarray:
    """Distance from points to segments A-B, m, with GEOS's ``Distance::pointToSegment`` arithmetic
    operation for operation, so that the result is the one ``shapely.distance`` gives, to the bit."""
    ex, ey = bx - ax, by - ay
    len2 = ex * ex + ey * ey
    with np.errstate(invalid="ignore", divide="ignore"):
        r = ((px - ax) * ex + (py - ay) * ey) / len2
        s = ((ay - py) * ex - (ax - px) * ey) / len2
    da = np.sqrt((px - ax) ** 2 + (py - ay) ** 2)
    db = np.sqrt((px - bx) ** 2 + (py - by) ** 2)
    inner = np.abs(s) * np.sqrt(len2)
    degenerate = (ax == bx) & (ay == by)
    return np.where(degenerate | (r <= 0.0), da, np.where(r >= 1.0, db, inner))


_point_segment_distance = point_segment_distance  # the former private name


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


def packed_ray_exit_distances(points: np.ndarray, dirs: np.ndarray, ring_of: np.ndarray, rings: np.ndarray,
                              ring_offsets: np.ndarray, *, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`ray_exit_distance` for many rays at once, each against its own ring, along ``dirs`` and along
    ``-dirs`` (the same values as two :func:`ray_exit_distance` calls per ring, bit for bit).

    Ray ``i`` starts at ``points[i]`` along unit ``dirs[i]`` (and ``-dirs[i]``) and meets ring ``ring_of[i]``;
    ring ``r`` is ``rings[ring_offsets[r]:ring_offsets[r + 1]]`` (``(M_r >= 2, >=2)``, closed here when its
    last point is not its first, as :func:`ray_exit_distance` does). One flat (ray, edge) array instead of one
    call per ring, with the same arithmetic operation for operation. The opposite ray costs nothing more:
    with ``-d`` the denominator and the ray parameter are exactly negated and the edge parameter is exactly
    the same (IEEE negation, products and quotients are sign-symmetric, and ``b - a == -(a - b)``).
    """
    p = np.asarray(points, dtype=np.float64)[:, :2]
    d = np.asarray(dirs, dtype=np.float64)[:, :2]
    r = np.asarray(rings, dtype=np.float64)[:, :2]
    off = np.asarray(ring_offsets, dtype=np.int64)
    ring_of = np.asarray(ring_of, dtype=np.int64)
    if len(p) == 0:
        return np.zeros(0), np.zeros(0)
    first, last = off[:-1], off[1:] - 1
    closed = np.all(r[first] == r[last], axis=1)
    # Edge k of ring j: vertex a = first + k, b = the next vertex (the first one for the closing edge).
    n_edge = (last - first) + np.where(closed, 0, 1)
    e_ring, e_k = expand_ranges(np.zeros(len(n_edge), dtype=np.int64), n_edge)
    a_idx = first[e_ring] + e_k
    b_idx = np.where(a_idx == last[e_ring], first[e_ring], a_idx + 1)
    ax, ay = r[a_idx, 0], r[a_idx, 1]
    ex, ey = r[b_idx, 0] - ax, r[b_idx, 1] - ay
    edge_off = np.r_[0, np.cumsum(n_edge)]
    count = n_edge[ring_of]
    q, e = expand_ranges(edge_off[:-1][ring_of], count)
    dx, dy = d[q, 0], d[q, 1]
    ex, ey = ex[e], ey[e]
    den = dx * ey - dy * ex
    apx, apy = ax[e] - p[q, 0], ay[e] - p[q, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (apx * ey - apy * ex) / den
        u = (apx * dy - apy * dx) / den
    on_edge = (np.abs(den) > 1e-12) & (u >= -1e-9) & (u <= 1 + 1e-9)
    start = np.cumsum(count) - count
    out = []
    for tt in (t, -t):
        hit = on_edge & (tt > 1e-6) & (tt <= reach_m)
        best = np.minimum.reduceat(np.where(hit, tt, np.inf), start)
        out.append(np.where(np.isfinite(best), best, 0.0))
    return out[0], out[1]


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


def _lane_polygons(lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray]) -> list[Polygon]:
    """:func:`rotr_data.maps.geometry.lane_polygon` of each lane, built in one shapely call (the invalid ones
    repaired as it does)."""
    n_ring = [len(lb) + len(rb) for lb, rb in zip(lefts, rights)]
    big = [i for i, k in enumerate(n_ring) if k >= 3]
    if not big:
        return [Polygon() for _ in n_ring]
    coords = np.concatenate([x for i in big for x in (np.asarray(lefts[i])[:, :2], np.asarray(rights[i])[::-1, :2])])
    try:
        made = shapely.polygons(shapely.linearrings(coords, indices=np.repeat(np.arange(len(big)),
                                                                              [n_ring[i] for i in big])))
    except shapely.errors.GEOSException:  # a ring GEOS refuses: build them one by one (same error, same lane)
        return [lane_polygon(lb, rb) for lb, rb in zip(lefts, rights)]
    invalid = np.flatnonzero(~shapely.is_valid(made))
    made[invalid] = largest_polygons(make_valid_areas(made[invalid]))
    out: list[Polygon] = [Polygon()] * len(n_ring)  # immutable geometries: one empty polygon serves all
    for j, i in enumerate(big):
        out[i] = made[j]
    return out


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


def largest_polygons(geoms: np.ndarray) -> np.ndarray:
    """:func:`rotr_data.maps.geometry.largest_polygon` of each geometry (Polygons, the usual case, as they are)."""
    out = np.asarray(geoms, dtype=object).copy()
    other = np.flatnonzero(shapely.get_type_id(out) != shapely.GeometryType.POLYGON)
    for i in other.tolist():
        out[i] = largest_polygon(out[i])
    return out


def cluster_intersections(
    lane_ids: Sequence[str], lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray], *, gap_m: float = 0.5,
    close_m: float = 0.5,
) -> list[tuple[str, np.ndarray, list[str]]]:
    """Group junction lanes whose footprints (``left + reversed(right)``) lie within ``gap_m`` of each other.

    Returns ``(intersection_id, polygon (K, 2) ccw, member lane ids)`` per cluster; the id is the smallest
    member lane id (:func:`rotr_data.maps.intersections.smallest_id`), so it is stable across runs.
    """
    polys = _lane_polygons(lefts, rights)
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


__all__ = [
    "DEFAULT_HALF_WIDTH_M",
    "cluster_intersections",
    "cross_line",
    "crossing_lanes",
    "expand_ranges",
    "largest_polygons",
    "linestrings",
    "make_valid_areas",
    "nearest_index",
    "offset_boundaries",
    "packed_ray_exit_distances",
    "packed_turn_directions",
    "packed_unit_normals",
    "point_polyline_distances",
    "point_segment_distance",
    "ray_exit_distance",
    "turn_direction",
    "unit_normals",
]

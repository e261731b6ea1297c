"""Exact planar distances, vectorized (numpy only).

* :func:`point_polyline_distances`: from points to given polylines, equal to ``shapely.distance`` to the bit
  (GEOS's point-segment arithmetic), with bounding-box pruning;
* :func:`point_segment_distance`: GEOS's ``Distance::pointToSegment``, elementwise;
* :func:`ray_exit_distance`: distance along a ray to a ring; :func:`packed_ray_exit_distances` for many rays
  and rings at once, both ways.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rotr_data.geometry.ragged import expand_ranges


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



@dataclass
class _Segments:
    """The segments of the polylines of :func:`point_polyline_distances`: float64 endpoints (original
    coordinates), their float32 copies around a local origin for the bounds, and their groups."""

    ax: np.ndarray
    ay: np.ndarray
    bx: np.ndarray
    by: np.ndarray
    sx32: np.ndarray
    sy32: np.ndarray
    gx32: np.ndarray
    gy32: np.ndarray
    inv_len2_32: np.ndarray
    chunks: _SegmentGroups
    subs: _SegmentGroups
    sub_of_chunk: np.ndarray
    subs_per_chunk: np.ndarray
    slack_m: float
    final_slack_m: float


def _segments(v: np.ndarray, off: np.ndarray, n_seg: np.ndarray, pts: np.ndarray, chunk: int, sub_chunk: int
              ) -> tuple[_Segments, np.ndarray]:
    """The :class:`_Segments` of polylines (v, off) with ``n_seg`` segments each, and the float32 points."""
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
    return _Segments(ax, ay, bx, by, sx32, sy32, gx32, gy32, inv_len2_32, chunks, subs, sub_of_chunk,
                     subs_per_chunk, slack_m, final_slack_m), p32


def _kept_groups(sg: _Segments, px32: np.ndarray, py32: np.ndarray, lq: np.ndarray, block: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Levels 1-3 of the pruning for one slice of points (their polylines ``lq``): (point, sub-chunk) pairs."""
    chunks, subs, slack_m = sg.chunks, sg.subs, sg.slack_m
    n_q = len(px32)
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
    k, sc = expand_ranges(sg.sub_of_chunk[c], sg.subs_per_chunk[c])
    b = b[k]
    keep = _prune_blocks(box, b, np.bincount(b, minlength=len(blk_start)), sc, subs, slack_m)
    b, sc = b[keep], sc[keep]
    # Level 3, per point: its block's kept sub-chunks.
    kept = np.bincount(b, minlength=len(blk_start))
    q, k = expand_ranges((np.cumsum(kept) - kept)[blk_of], kept[blk_of])
    sc = sc[k]
    count = np.bincount(q, minlength=n_q)
    keep = _prune(np.take(px32, q), np.take(py32, q), count, sc, subs, slack_m)
    return q[keep], sc[keep]


def _near_segments(sg: _Segments, px32: np.ndarray, py32: np.ndarray, q: np.ndarray, sc: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The (point, segment) pairs of the kept sub-chunks whose cheap float32 distance is within the slack of
    each point's cheapest."""
    n_q = len(px32)
    # Segments: a cheap projection distance in float32 first; GEOS's formula (float64, original
    # coordinates) only for those within the slack of each point's cheapest, among which is the segment
    # with GEOS's minimum (the float32 values are within far less than the slack of the exact ones).
    k, seg = expand_ranges(sg.subs.seg[sc], sg.subs.count[sc])
    q = q[k]
    count = np.bincount(q, minlength=n_q)
    wx = np.take(px32, q) - np.take(sg.sx32, seg)
    wy = np.take(py32, q) - np.take(sg.sy32, seg)
    gx, gy = np.take(sg.gx32, seg), np.take(sg.gy32, seg)
    t = wx * gx
    t += wy * gy
    t *= np.take(sg.inv_len2_32, seg)
    np.clip(t, 0, 1, out=t)
    wx -= t * gx
    wy -= t * gy
    wx *= wx
    wy *= wy
    wx += wy
    d = np.sqrt(wx)
    near = d <= np.repeat(np.minimum.reduceat(d, np.cumsum(count) - count) + np.float32(2 * sg.final_slack_m), count)
    return q[near], seg[near]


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
    sg, p32 = _segments(v, off, n_seg, pts, chunk, sub_chunk)
    final_q: list[np.ndarray] = []
    final_seg: list[np.ndarray] = []
    # Points in slices: the temporaries of one slice stay small enough to be recycled by the allocator
    # instead of being page-faulted in afresh for every operation.
    for lo in range(0, len(pts), slice_size):
        p_32, lq = p32[lo:lo + slice_size], li[lo:lo + slice_size]
        px32, py32 = p_32[:, 0].copy(), p_32[:, 1].copy()
        q, sc = _kept_groups(sg, px32, py32, lq, block)
        q, seg = _near_segments(sg, px32, py32, q, sc)
        final_q.append(q + lo)
        final_seg.append(seg)
    # GEOS's formula on the few candidates of all slices at once; every point has at least one.
    q, seg = np.concatenate(final_q), np.concatenate(final_seg)
    d = point_segment_distance(np.take(pts[:, 0], q), np.take(pts[:, 1], q), np.take(sg.ax, seg),
                               np.take(sg.ay, seg), np.take(sg.bx, seg), np.take(sg.by, seg))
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


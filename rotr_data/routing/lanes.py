"""The lane machinery of the Rules follower (numpy only): the lane graph of a map, the lane match of a target,
and its joined route (``rules_route``), as the rasterize stage computes the route prior with it
(:mod:`rotr_data.routing.prior`) and ``rotr_model.baselines`` (the Rules baseline) re-exports it.

* Matched lane: the vehicle-lane centreline segment nearest the target's t0 position within 3 m whose direction
  agrees with the heading (direction of the t0 velocity) within 60° (``match_lane``; ``match_lanes`` for many
  targets at once).
* Lane path: from the matched lane, follow successors; at a fork take the successor whose chord (first → last
  centreline point) is best aligned with the t0 heading; past the last lane, extend straight.
* Join (``rules_route``): the predicted path starts exactly at the t0 position with the t0 heading and settles
  onto the lane path with a cubic Hermite lateral offset in the lane path's Frenet frame over the join length
  (``join_length``); the full description is ``rotr_model.baselines``' module docstring.

Nothing here depends on the driving side (``driving_side`` infers it from a map's geometry).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rotr_data.canonical import polylines_to_numpy
from rotr_data.geometry.polyline import arc_lengths as _path_cum
from rotr_data.geometry.polyline import interp_arc as _interp_cum
from rotr_data.geometry.polyline import interp_path
from rotr_data.geometry.polyline import project_point as _project
from rotr_data.geometry.se2 import unit as _unit
from rotr_data.geometry.se2 import wrap_pi as _wrap


@dataclass
class LaneGraph:
    """Vehicle lanes of one map as numpy polylines, plus their successors and stop lines."""

    ids: list[str]
    lines: list[np.ndarray]
    """Centreline (P, 2) m, map frame, per lane."""
    successors: list[list[int]]
    stops: list[list[tuple[np.ndarray, bool]]]
    """Per lane: (stop-line midpoint (2,), governed by a traffic light)."""
    seg_a: np.ndarray
    seg_b: np.ndarray
    seg_lane: np.ndarray
    seg_s: np.ndarray
    """Arc length at each segment's start along its lane."""
    memo: dict[Any, Any] = field(default_factory=dict, repr=False, compare=False)
    """What ``rules_route`` derives from the map alone (lane paths, their arc lengths, stop-line projections),
    kept across targets: the same values it would compute again."""


def lane_graph(lanes: Any, road_lines: Any, traffic_light_lanes: Any) -> LaneGraph:
    """Build from the canonical map tables (pyarrow: ``lanes``, ``road_lines``, ``traffic_light_lanes``)."""
    ids = lanes.column("lane_id").to_pylist()
    types = lanes.column("lane_type").to_pylist() if "lane_type" in lanes.column_names else ["vehicle"] * len(ids)
    pts, off = polylines_to_numpy(lanes.column("centerline"), 3)
    keep = [i for i, t in enumerate(types) if t in ("vehicle", "bus", "other")]
    pos = {ids[i]: j for j, i in enumerate(keep)}
    lines = [pts[off[i]: off[i + 1], :2] for i in keep]
    succ_all = lanes.column("successors").to_pylist()
    successors = [[pos[s] for s in succ_all[i] if s in pos] for i in keep]
    stops: list[list[tuple[np.ndarray, bool]]] = [[] for _ in keep]
    tl_lines = set(x for x in traffic_light_lanes.column("stop_line_id").to_pylist() if x) \
        if traffic_light_lanes.num_rows else set()
    tl_regs = set(traffic_light_lanes.column("signal_id").to_pylist()) if traffic_light_lanes.num_rows else set()
    if road_lines.num_rows:
        lp, loff = polylines_to_numpy(road_lines.column("polyline"), 2)
        for j, (kind, lid, lanes_of, reg) in enumerate(zip(
                road_lines.column("kind").to_pylist(), road_lines.column("line_id").to_pylist(),
                road_lines.column("lane_ids").to_pylist(), road_lines.column("regulatory_id").to_pylist())):
            if kind != "stop":
                continue
            mid = lp[loff[j]: loff[j + 1]].mean(0)
            is_tl = lid in tl_lines or (reg is not None and reg in tl_regs)
            for la in lanes_of or []:
                if la in pos:
                    stops[pos[la]].append((mid, is_tl))
    sa, sb, sl, ss = [], [], [], []
    for j, ln in enumerate(lines):
        if len(ln) < 2:
            continue
        sa.append(ln[:-1])
        sb.append(ln[1:])
        sl.append(np.full(len(ln) - 1, j))
        ss.append(_path_cum(ln)[:-1])  # arc length at each segment's start
    cat = (lambda x, d: np.concatenate(x) if x else np.zeros(d))  # noqa: E731
    return LaneGraph(ids=[ids[i] for i in keep], lines=lines, successors=successors, stops=stops,
                     seg_a=cat(sa, (0, 2)), seg_b=cat(sb, (0, 2)), seg_lane=cat(sl, (0,)).astype(np.int64),
                     seg_s=cat(ss, (0,)))


def driving_side(graph: LaneGraph) -> str:
    """``"right"`` or ``"left"``: the side of the road traffic keeps to on this map, inferred from geometry; ``""``
    when the map shows no two-way road. For the middle segment of each lane, the nearest centreline segment
    running the opposite way (within 150–180°) abreast of it (within 5 m along) and 1–8 m to one side is its
    oncoming neighbour: to its left in right-hand traffic, to its right in left-hand traffic. Majority vote."""
    if len(graph.seg_a) == 0:
        return ""
    mid = 0.5 * (graph.seg_a + graph.seg_b)
    d = graph.seg_b - graph.seg_a
    d = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    first = np.searchsorted(graph.seg_lane, np.arange(len(graph.lines)))
    last = np.searchsorted(graph.seg_lane, np.arange(len(graph.lines)), side="right")
    votes = 0
    for a, b in zip(first, last):
        if b <= a:
            continue
        k = (a + b - 1) // 2
        rel = mid - mid[k]
        along = rel @ d[k]
        lat = d[k, 0] * rel[:, 1] - d[k, 1] * rel[:, 0]  # + left
        opp = (d @ d[k] < np.cos(np.radians(150))) & (np.abs(along) < 5.0) & (np.abs(lat) > 1.0) \
            & (np.abs(lat) < 8.0)
        if opp.any():
            votes += 1 if lat[opp][np.argmin(np.abs(lat[opp]))] > 0 else -1
    return "" if votes == 0 else ("right" if votes > 0 else "left")


def _allclose2(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.allclose(a, b)`` (rtol 1e-5, atol 1e-8) of two points, in Python floats: the same answer."""
    return all(x == y or abs(x - y) <= 1e-8 + 1e-5 * abs(y) for x, y in zip(a.tolist(), b.tolist()))


JOIN_MIN_M = 5.0
"""Shortest join (m): about a car length, the least distance over which a slow car can turn back into a lane."""
JOIN_TIME_S = 2.5
"""Shortest join time (s): how long a driver takes to settle back onto the lane centre from a small offset
(a Hermite return from l₀ over T peaks at 6·|l₀|/T² lateral acceleration: 0.5 m/s² for 0.5 m in 2.5 s)."""
JOIN_LAT_ACC_MPS2 = 0.5
"""Peak lateral acceleration (m/s²) of the return: the gentle end of lane-keeping and lane-change manoeuvres
(lane changes peak at ~0.5–1.5 m/s²). A larger offset or angle to the lane takes longer (``join_time``)."""
JOIN_MAX_M = 60.0
"""Longest join (m), reached at 22 m/s; beyond it the lane ahead, not the t0 offset, decides where a car is."""
JOIN_MAX_ANGLE_DEG = 45.0
"""The heading's angle to the lane (deg) is clipped to this for the join's initial slope, so a target crossing
its lane steeply (matching accepts up to 60°) does not swing far off the lane."""
_LANE_BACK_M = 5.0  # straight extension before the matched lane, so a target just behind its start projects


def join_time(offset_m: float = 0.0, slope: float = 0.0, speed_mps: float = 0.0) -> float:
    """Join time T (s): the shortest return from lateral offset l₀ = ``offset_m`` (m) and initial slope
    l′₀ = ``slope`` (tan of the angle to the lane) at ``speed_mps`` whose lateral acceleration stays within
    ``JOIN_LAT_ACC_MPS2``, and at least ``JOIN_TIME_S``. The Hermite's l″ is extreme at its ends, where
    |l″|·L² ≤ 6·|l₀| + 4·|l′₀|·L; with L = v·T, v²·|l″| ≤ a holds for a·T² − 4·|l′₀|·v·T − 6·|l₀| ≥ 0."""
    a, m, v = JOIN_LAT_ACC_MPS2, abs(float(slope)), max(float(speed_mps), 0.0)
    t = (4 * m * v + np.sqrt(16 * m * m * v * v + 24 * a * abs(float(offset_m)))) / (2 * a)
    return max(JOIN_TIME_S, float(t))


def join_length(speed_mps: float, offset_m: float = 0.0, slope: float = 0.0) -> float:
    """Join length L = clip(``JOIN_MIN_M`` + T·|v₀|, ``JOIN_MIN_M``, ``JOIN_MAX_M``) (m) for a t0 speed (m/s),
    lateral offset (m) and initial slope, T = ``join_time`` (module docstring)."""
    v = max(float(speed_mps), 0.0)
    return float(np.clip(JOIN_MIN_M + join_time(offset_m, slope, v) * v, JOIN_MIN_M, JOIN_MAX_M))


def match_lane(graph: LaneGraph, p: np.ndarray, heading: float) -> tuple[int, float] | None:
    """(lane index, distance m) of the segment nearest p (2,) within 3 m whose direction agrees with
    ``heading`` (rad, map frame) within 60°; None when none does. Ties go to the first segment in map order."""
    if len(graph.seg_a) == 0:
        return None
    ab = graph.seg_b - graph.seg_a
    den = np.maximum((ab ** 2).sum(1), 1e-12)
    u = np.clip(((p - graph.seg_a) * ab).sum(1) / den, 0, 1)
    d = np.hypot(*(graph.seg_a + u[:, None] * ab - p).T)
    seg_dir = np.arctan2(ab[:, 1], ab[:, 0])
    ok = (d < 3.0) & (np.abs(_wrap(seg_dir - heading)) < np.radians(60))
    if not ok.any():
        return None
    k = np.flatnonzero(ok)[np.argmin(d[ok])]
    return int(graph.seg_lane[k]), float(d[k])


GRID_CELL_M = 20.0
"""Cell size (m) of the grid that finds the segments near a query (``match_lanes``)."""


def _segment_grid(graph: LaneGraph) -> tuple[np.ndarray, ...]:
    """The segments' directions ab, max(|ab|², 1e-12), headings (rad), and a grid of ``GRID_CELL_M`` cells
    listing every segment whose bounding box, grown by 3 m, reaches into the cell: sorted cell keys, the start
    of each cell's run in the segment list, and the list (memoized per graph)."""
    hit = graph.memo.get("segment_grid")
    if hit is None:
        a, b = graph.seg_a, graph.seg_b
        ab = b - a
        den = np.maximum((ab ** 2).sum(1), 1e-12)
        seg_dir = np.arctan2(ab[:, 1], ab[:, 0])
        margin = 3.0 + 1e-6  # the closest point lies in the box up to rounding
        lo = np.floor((np.minimum(a, b) - margin) / GRID_CELL_M).astype(np.int64)
        hi = np.floor((np.maximum(a, b) + margin) / GRID_CELL_M).astype(np.int64)
        ny = hi[:, 1] - lo[:, 1] + 1
        cnt = (hi[:, 0] - lo[:, 0] + 1) * ny
        seg = np.repeat(np.arange(len(a)), cnt)
        local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        key = _cell_key(lo[seg, 0] + local // ny[seg], lo[seg, 1] + local % ny[seg])
        order = np.argsort(key, kind="stable")
        keys, start = np.unique(key[order], return_index=True)
        hit = graph.memo["segment_grid"] = (ab, den, seg_dir, keys, np.append(start, len(key)), seg[order])
    return hit


def _cell_key(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """One int64 per grid cell (cell indices within ±2²⁰)."""
    return (cx + (1 << 20)) * (1 << 21) + (cy + (1 << 20))


def match_lanes(graph: LaneGraph, p: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``match_lane`` for many queries at once: p (Q, 2) m, heading (Q,) rad (map frame) -> lane index (Q,)
    int64 (−1: none) and distance (Q,) m (inf: none), equal to ``match_lane`` query by query (the same
    elementwise arithmetic; the same tie rule: the first segment in map order). Only the (query, segment)
    pairs whose segment's grown bounding box reaches into the query's grid cell are evaluated
    (``_segment_grid``: a segment farther away cannot be within 3 m)."""
    q = len(p)
    lane = np.full(q, -1, np.int64)
    dist = np.full(q, np.inf)
    if len(graph.seg_a) == 0 or q == 0:
        return lane, dist
    a = graph.seg_a
    ab, den, seg_dir, keys, start, segs = _segment_grid(graph)
    cell = np.floor(np.asarray(p, np.float64) / GRID_CELL_M).astype(np.int64)
    qk = _cell_key(cell[:, 0], cell[:, 1])
    pos = np.minimum(np.searchsorted(keys, qk), len(keys) - 1)
    found = keys[pos] == qk
    lo = np.where(found, start[pos], 0)
    cnt = np.where(found, start[pos + 1] - lo, 0)
    r = np.repeat(np.arange(q), cnt)
    if not len(r):
        return lane, dist
    k = segs[np.repeat(lo, cnt) + np.arange(len(r)) - np.repeat(np.cumsum(cnt) - cnt, cnt)]
    pr = p[r]
    u = np.clip(((pr - a[k]) * ab[k]).sum(1) / den[k], 0, 1)
    d = np.hypot(*(a[k] + u[:, None] * ab[k] - pr).T)
    ok = (d < 3.0) & (np.abs(_wrap(seg_dir[k] - heading[r])) < np.radians(60))
    r, k, d = r[ok], k[ok], d[ok]
    if not len(r):
        return lane, dist
    best = np.lexsort((k, d, r))  # per query: the nearest, then the first segment
    first = best[np.r_[True, r[best][1:] != r[best][:-1]]]
    lane[r[first]] = graph.seg_lane[k[first]]
    dist[r[first]] = d[first]
    return lane, dist


@dataclass
class RulesRoute:
    """The Rules follower's route for one target (module docstring: Join)."""

    path: np.ndarray
    """Joined path (P, 2) m, map frame: starts at the t0 position with the t0 heading, arc length 0 there."""
    lane_path: np.ndarray
    """The lane path's centreline (Q, 2) m, map frame, from 5 m before the matched lane, extended straight."""
    lane_s0: float
    """Arc length (m) of the t0 position's projection on ``lane_path``."""
    stops: list[tuple[np.ndarray, bool]]
    """Stop lines of the lanes of the path: (midpoint (2,), governed by a traffic light)."""
    dist_m: float
    """Distance from the t0 position to the matched lane's centreline."""
    offset_m: float
    """Signed lateral offset l₀ at t0 (positive: left of the lane direction)."""
    join_m: float
    """Join length L."""
    knots_lane: np.ndarray
    knots_path: np.ndarray
    """Arc lengths on ``lane_path`` and the matching arc lengths on ``path`` (increasing), to carry positions
    found on the centreline over to the joined path."""

    lane_cum: np.ndarray | None = None
    """Arc length at each vertex of ``lane_path`` (as ``interp_path`` computes it), shared by the routes on it."""
    stop_proj: dict[int, tuple[float, float]] | None = None
    """``_project`` of the stop lines onto ``lane_path`` by ``id`` of their midpoint, shared likewise."""

    def project(self, mid: np.ndarray) -> tuple[float, float]:
        """``_project(mid, lane_path)``: (arc length, distance) of a stop line's midpoint on the lane path."""
        if self.stop_proj is None:
            return _project(mid, self.lane_path)
        hit = self.stop_proj.get(id(mid))
        if hit is None:
            hit = self.stop_proj[id(mid)] = _project(mid, self.lane_path)
        return hit

    def lane_points(self, s: np.ndarray) -> np.ndarray:
        """``interp_path(lane_path, s)``."""
        if self.lane_cum is None:
            return interp_path(self.lane_path, s)
        return _interp_cum(self.lane_path, self.lane_cum, s)

    def path_arc(self, s_lane: np.ndarray | float) -> Any:
        """Arc length on ``path`` of the point abreast of arc length ``s_lane`` on ``lane_path``."""
        s = np.asarray(s_lane, np.float64)
        beyond = self.knots_path[-1] + (s - self.knots_lane[-1])
        return np.where(s > self.knots_lane[-1], beyond, np.interp(s, self.knots_lane, self.knots_path))

    def halt(self, tl_state: str, stops: list[tuple[np.ndarray, bool]] | None = None) -> float:
        """Arc length (m) along ``path`` to the first stop line where the Rules follower halts (as
        ``halt_distance``, with the lines located on the lane path). inf: none."""
        best = np.inf
        for mid, is_tl in (self.stops if stops is None else stops):
            if is_tl and tl_state != "stop":
                continue
            sl, dist = self.project(mid)
            if dist < 3.0 and sl - self.lane_s0 >= 0.5:
                best = min(best, float(self.path_arc(sl)))
        return best


def _route_start(graph: LaneGraph, lane: int) -> tuple[list[np.ndarray], np.ndarray, float]:
    """The start of a lane path from ``lane`` (memoized per graph): its pieces (5 m straight before the lane,
    the lane), their concatenation, and its length."""
    key = ("start", lane)
    hit = graph.memo.get(key)
    if hit is None:
        first = graph.lines[lane]
        d0 = first[1] - first[0]
        d0 = d0 / max(float(np.hypot(*d0)), 1e-9)
        pts = [first[:1] - d0 * _LANE_BACK_M, first]
        total = _LANE_BACK_M + float(np.hypot(*np.diff(first, axis=0).T).sum())
        hit = graph.memo[key] = (pts, np.concatenate(pts), total)
    return hit


def _chord_angle(graph: LaneGraph, lane: int) -> Any:
    """Direction (rad) of a lane's chord, first -> last centreline point (memoized per graph)."""
    key = ("chord", lane)
    hit = graph.memo.get(key)
    if hit is None:
        c = graph.lines[lane][-1] - graph.lines[lane][0]
        hit = graph.memo[key] = float(np.arctan2(c[1], c[0]))
    return hit


def _route_step(graph: LaneGraph, prev: int, cur: int) -> tuple[np.ndarray, float]:
    """The piece of lane ``cur`` appended after lane ``prev`` (without its first point where it starts where
    ``prev`` ends) and the length it adds (memoized per graph)."""
    key = ("step", prev, cur)
    hit = graph.memo.get(key)
    if hit is None:
        end = graph.lines[prev][-1:]
        piece = graph.lines[cur][1:] if _allclose2(graph.lines[cur][0], end[-1]) else graph.lines[cur]
        add = float(np.hypot(*np.diff(np.concatenate([end, piece]), axis=0).T).sum())
        hit = graph.memo[key] = (piece, add)
    return hit


def lane_sequence(graph: LaneGraph, lane: int, s0: float, heading: float, need: float) -> tuple[int, ...]:
    """The lanes of the lane path from ``lane`` (module docstring: Lane path) for a target projecting at arc
    length ``s0`` (m) on its start (``_route_start``) with ``heading`` (rad): successors are followed until the
    path reaches ``need`` m beyond s0 or ends."""
    succ, chord = _walk_tables(graph)
    steps = graph.memo.setdefault("step_lengths", {})
    total = _route_start(graph, lane)[2]
    seq = [lane]
    seen = {lane}
    cur = lane
    pi, two_pi = math.pi, 2 * math.pi
    while total - s0 < need:
        nxt, best = -1, math.inf
        for c in succ[cur]:  # the first of the best aligned (``_wrap`` in Python floats: the same values)
            if c not in seen:
                a = abs((chord[c] - heading + pi) % two_pi - pi)
                if nxt < 0 or a < best:
                    nxt, best = c, a
        if nxt < 0:
            break
        prev, cur = cur, nxt
        seen.add(cur)
        seq.append(cur)
        add = steps.get((prev, cur))
        if add is None:
            add = steps[(prev, cur)] = _route_step(graph, prev, cur)[1]
        total += add
    return tuple(seq)


def _walk_tables(graph: LaneGraph) -> tuple[list[list[int]], list[float]]:
    """Per lane: its successors with at least two centreline points, and its chord direction
    (``_chord_angle``, the same values: from its first segment's start to its last one's end), as Python lists
    for ``lane_sequence`` (memoized per graph)."""
    hit = graph.memo.get("walk")
    if hit is None:
        nl = len(graph.lines)
        first = np.searchsorted(graph.seg_lane, np.arange(nl))
        last = np.searchsorted(graph.seg_lane, np.arange(nl), side="right") - 1
        has = (last >= first).tolist()  # lanes of two points or more
        c = graph.seg_b[np.maximum(last, 0)] - graph.seg_a[np.minimum(first, max(len(graph.seg_a) - 1, 0))] \
            if len(graph.seg_a) else np.zeros((nl, 2))
        succ = [[x for x in graph.successors[j] if has[x]] for j in range(nl)]
        hit = graph.memo["walk"] = (succ, np.arctan2(c[:, 1], c[:, 0]).tolist())
    return hit


def lane_path_of(graph: LaneGraph, seq: tuple[int, ...], need: float
                 ) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, bool]], dict[int, tuple[float, float]]]:
    """The lane path (Q, 2) m of lanes ``seq`` (``lane_sequence``), extended straight by ``need`` + 1 m, its
    vertex arc lengths (Q,), the stop lines of its lanes and the memo of their projections onto it
    (``RulesRoute.stop_proj``), memoized per graph: every target on the same lanes shares them."""
    key = ("path", seq, need)
    shared = graph.memo.get(key)
    if shared is None:
        pts = _route_start(graph, seq[0])[0]
        stops = [x for ln in seq for x in graph.stops[ln]]
        lane_path = np.concatenate(pts + [_route_step(graph, a, b)[0] for a, b in itertools.pairwise(seq)])
        # extend straight beyond the last lane
        last = lane_path[-1] - lane_path[-2]
        last = last / max(float(np.hypot(*last)), 1e-9)
        lane_path = np.concatenate([lane_path, lane_path[-1:] + last * (need + 1.0)])
        shared = graph.memo[key] = (lane_path, _path_cum(lane_path), stops, {})
    return shared


def rules_route(graph: LaneGraph, p: np.ndarray, heading: float, length: float, *, speed: float,
                hit: tuple[int, float] | None = None) -> RulesRoute | None:
    """The joined route from p (2,) m with ``heading`` (rad) and ``speed`` (m/s, map frame), at least
    ``length`` m long; None when no lane matches (module docstring). ``hit``: the (lane, distance) that
    ``match_lane`` gives for (p, heading), when already found (``match_lanes`` for many targets at once)."""
    if hit is None:
        hit = match_lane(graph, p, heading)
    if hit is None:
        return None
    lane, dist = hit
    line0 = _route_start(graph, lane)[1]
    s0, _ = _project(p, line0)
    need = length + JOIN_MAX_M
    lane_path, cum, stops, proj = lane_path_of(graph, lane_sequence(graph, lane, s0, heading, need), need)
    stops = list(stops)
    # Frenet frame at the projection; one Newton step puts p abreast of s0 on the smoothed tangent
    h = 0.5
    # (points at s0 + h, s0 − h, s0: the tangent there and the point, in one interpolation)
    q = _interp_cum(lane_path, cum, np.array([s0 + h, s0 - h, s0]))
    t0 = _unit(q[:1] - q[1:2])[0]
    s0 = s0 + float((p - q[2]) @ t0)
    q = _interp_cum(lane_path, cum, np.array([s0 + h, s0 - h, s0]))
    c0 = q[2]
    t0 = _unit(q[:1] - q[1:2])[0]
    n0 = np.array([-t0[1], t0[0]])
    l0 = float((p - c0) @ n0)
    dpsi = float(_wrap(heading - np.arctan2(t0[1], t0[0])))
    dpsi = float(np.clip(dpsi, -np.radians(JOIN_MAX_ANGLE_DEG), np.radians(JOIN_MAX_ANGLE_DEG)))
    join = join_length(speed, l0, float(np.tan(dpsi)))
    after = lane_path[cum > s0 + join + 1e-6]
    if abs(l0) < 1e-9 and abs(dpsi) < 1e-9:  # on the centreline and aligned: the lane path itself
        # the centreline from the projection on (its vertices, so the geometry is the lane's own)
        path = np.concatenate([p[None, :].astype(np.float64), lane_path[cum > s0 + 1e-6]])
        knots_lane, knots_path = np.array([s0, s0 + 1.0]), np.array([0.0, 1.0])
        return RulesRoute(path, lane_path, s0, stops, dist, 0.0, join, knots_lane, knots_path, cum, proj)
    # sample the join densely at its start (so the first chord has the t0 heading), then every ≤ 0.5 m
    u = np.concatenate([[1e-4, 1e-3, 1e-2, 3e-2], np.linspace(0.05, 1.0, max(10, int(np.ceil(join / 0.5))))])
    blend_s = s0 + join * u
    ds = np.diff(np.concatenate([[s0], blend_s]))
    mid_s = blend_s - ds / 2
    # every point the join reads of the lane path in one interpolation: the tangents at blend_s and at the
    # midpoints (central differences), and the points at blend_s
    nb = len(blend_s)
    q = _interp_cum(lane_path, cum, np.concatenate([blend_s + h, blend_s - h, mid_s + h, mid_s - h, blend_s]))
    tan = _unit(q[:nb] - q[nb:2 * nb])
    nrm = np.stack([-tan[:, 1], tan[:, 0]], -1)
    h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
    # The centreline under the join: near its start the smoothed curve (integrated smoothed tangents, so a
    # polyline vertex near the projection does not bend the start), handing over to the polyline itself by
    # s = L (weight 1 − h00: zero slope at 0, so the start direction stays the smoothed tangent's).
    smooth = c0 + np.cumsum(_unit(q[2 * nb:3 * nb] - q[3 * nb:4 * nb]) * ds[:, None], axis=0)
    centre = h00[:, None] * smooth + (1 - h00)[:, None] * q[4 * nb:]
    base = centre + (h00 * l0)[:, None] * nrm
    w = (h10 * join)[:, None] * nrm  # the offset per unit initial slope l'(0)
    # l'(0): the slope whose first chord (p -> the first sample, 1e-4·L long) points along the (clipped)
    # heading: tan(dpsi)·(1 − κ·l0) to first order (κ: the smoothed centreline's curvature), solved exactly
    a = float(np.arctan2(t0[1], t0[0])) + dpsi
    hv = np.array([np.cos(a), np.sin(a)])
    cross = lambda x: float(x[0] * hv[1] - x[1] * hv[0])  # noqa: E731
    m0 = -cross(base[0] - p) / cross(w[0]) if abs(cross(w[0])) > 1e-12 else float(np.tan(dpsi))
    if not np.isfinite(m0) or abs(m0) > 2.0 or float((base[0] - p + m0 * w[0]) @ hv) <= 0.0:
        # a degenerate first chord: the first-order slope
        m0 = float(np.tan(dpsi))
    blend = base + m0 * w
    path = np.concatenate([p[None, :].astype(np.float64), blend, after])
    seg = np.hypot(*np.diff(path, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    knots_lane = np.concatenate([[s0], blend_s])
    knots_path = arc[: len(knots_lane)]
    return RulesRoute(path, lane_path, s0, stops, dist, l0, join, knots_lane, knots_path, cum, proj)

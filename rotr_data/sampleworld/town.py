"""Procedural geometry of the sample town: a perturbed grid of two-way streets.

Everything is in a local metric frame (x east, y north, metres) about :data:`ORIGIN_LATLON`. The town is
a grid of ``nx`` x ``ny`` nodes. Interior nodes are 4-way intersections, boundary nodes are T-junctions
and the four corners are plain bends (not intersections). One or more rows/columns are arterials with two
lanes per direction; all other streets have one lane per direction. Vehicles drive on the right.

The model built here is the single source of truth: :mod:`.osm` serialises it to Lanelet2 OSM and the
traffic simulation drives on exactly the same lanelets (same ids, same centre lines).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ORIGIN_LATLON: tuple[float, float] = (49.0069, 8.4037)
"""Geodetic origin (WGS84 lat, lon in degrees) of the local frame; local = UTM(lat, lon) - UTM(origin)."""

LANE_WIDTH = 3.5
"""Lane width, m."""
BOX_MARGIN = 2.0
"""Extra half-size of a junction box beyond the crossing road's half width, m (room for corner radii)."""
CROSSWALK_NEAR = 0.5
CROSSWALK_FAR = 3.5
"""A crosswalk spans [NEAR, FAR] m from the junction box edge, along each arm."""
STOP_SETBACK = 4.5
"""Stop lines sit this far (m) before the end of the approach lanelet (the box edge), before the crosswalk."""

# Sides / headings, clockwise: N, E, S, W.
DIRS = np.array([[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]])
TURN_STRAIGHT, TURN_LEFT, TURN_RIGHT = 0, 1, 2
TURN_NAMES = ("straight", "left", "right")

KIND_BEND, KIND_SIGNAL, KIND_STOP, KIND_PRIORITY = 0, 1, 2, 3
KIND_NAMES = ("bend", "signalized", "all_way_stop", "priority")


class _Ids:
    """Deterministic positive id allocator shared by all OSM primitives (one id space, as Lanelet2 wants)."""

    def __init__(self) -> None:
        self.next = 1

    def __call__(self) -> int:
        i = self.next
        self.next += 1
        return i


@dataclass
class Way:
    """An OSM way: ``nodes`` are point indices (``Town.points``), ``tags`` its OSM tags."""

    id: int
    nodes: list[int]
    tags: dict[str, str]


@dataclass
class Lanelet:
    """A Lanelet2 lanelet. ``left``/``right`` are way ids; a bound way may run against the driving direction
    (opposing lanes share the centre line; Lanelet2 orients bounds when it loads them). ``regulatory`` are
    regulatory element ids the lanelet references."""

    id: int
    left: int
    right: int
    tags: dict[str, str]
    regulatory: list[int] = field(default_factory=list)


@dataclass
class RegElem:
    """A regulatory element relation: ``members`` are (osm type, ref id, role)."""

    id: int
    tags: dict[str, str]
    members: list[tuple[str, int, str]]


@dataclass
class SimLane:
    """A drivable road lanelet as the simulator sees it.

    ``center`` (N, 2) float64 m: centre line in the local frame, from the start to the end of the lanelet.
    ``kind`` is "segment" (between junctions) or "connector" (inside a junction or bend).
    For a segment, ``junction`` is the junction it *enters* (index into ``Town.junctions``), ``arm`` the side
    of that junction it arrives from and ``stop_s`` the arc length of its stop line (NaN at bends).
    For a connector, ``junction`` is its junction, ``arm`` the arrival side, ``to_arm`` the exit side, ``turn``
    one of TURN_*; ``successors`` are SimLane indices.
    """

    lanelet_id: int
    kind: str
    center: np.ndarray
    speed_limit: float
    junction: int
    arm: int
    to_arm: int = -1
    turn: int = -1
    lane_index: int = 0
    n_lanes: int = 1
    stop_s: float = float("nan")
    successors: list[int] = field(default_factory=list)


@dataclass
class Crosswalk:
    """A crosswalk across arm ``arm`` of junction ``junction``; ``a``/``b`` (2,) are its curb-to-curb end
    points on the centre line, m; ``lanelet_id`` its crosswalk lanelet."""

    lanelet_id: int
    junction: int
    arm: int
    a: np.ndarray
    b: np.ndarray


@dataclass
class Junction:
    """A grid node. ``kind`` is KIND_*; ``area_id`` the ``intersection_area`` way id (0 for bends);
    ``arms`` the sides with a road; ``axis_of_arm[side]`` 0 for N/S, 1 for E/W; ``signal_groups[side]``
    the traffic_light regulatory element id of that approach (signalized only); ``major`` the sides of
    the priority road at a T-junction."""

    index: int
    grid: tuple[int, int]
    center: np.ndarray
    kind: int
    area_id: int
    half: tuple[float, float]
    arms: list[int]
    signal_groups: dict[int, int] = field(default_factory=dict)
    major: list[int] = field(default_factory=list)


@dataclass
class Town:
    """The whole town: OSM primitives plus the simulator's view of them."""

    points: list[tuple[float, float, float]]
    point_ids: list[int]
    ways: list[Way]
    lanelets: list[Lanelet]
    regelems: list[RegElem]
    lanes: list[SimLane]
    junctions: list[Junction]
    crosswalks: list[Crosswalk]
    origin: tuple[float, float] = ORIGIN_LATLON

    @property
    def intersections(self) -> list[Junction]:
        return [j for j in self.junctions if j.kind != KIND_BEND]


def _bezier(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray, n: int) -> np.ndarray:
    """Cubic Bezier from p0 (heading h0) to p3 (heading h3), ``n`` points; straight if headings agree."""
    d = p3 - p0
    if np.allclose(h0, h3):
        t = np.linspace(0.0, 1.0, n)[:, None]
        return p0 + t * d
    # Control lengths from the displacement along each heading: a quarter-ellipse-like 90 degree turn.
    c0 = 0.5523 * abs(float(d @ h0))
    c3 = 0.5523 * abs(float(d @ h3))
    p1 = p0 + c0 * h0
    p2 = p3 - c3 * h3
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2 + t**3 * p3


def build_town(seed: int, nx: int = 5, ny: int = 5, block_min: float = 120.0, block_max: float = 200.0) -> Town:
    """Build the town for ``seed`` (deterministic). ``nx``/``ny`` grid nodes, block lengths U(min, max) m."""
    rng = np.random.default_rng([seed, 0x70AD])
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(block_min, block_max, nx - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(block_min, block_max, ny - 1))])
    xs -= xs[-1] / 2
    ys -= ys[-1] / 2
    # Arterials (2 lanes per direction): one interior row and one interior column, more on big grids.
    n_art_r = 1 + (ny >= 7)
    n_art_c = 1 + (nx >= 7)
    art_rows = set(rng.choice(np.arange(1, ny - 1), size=min(n_art_r, max(ny - 2, 0)), replace=False).tolist())
    art_cols = set(rng.choice(np.arange(1, nx - 1), size=min(n_art_c, max(nx - 2, 0)), replace=False).tolist())
    lanes_row = [2 if j in art_rows else 1 for j in range(ny)]  # horizontal road on row j
    lanes_col = [2 if i in art_cols else 1 for i in range(nx)]  # vertical road on column i
    w = LANE_WIDTH

    ids = _Ids()
    points: list[tuple[float, float, float]] = []
    point_ids: list[int] = []

    def pt(x: float, y: float, z: float = 0.0) -> int:
        points.append((float(x), float(y), float(z)))
        point_ids.append(ids())
        return len(points) - 1

    ways: list[Way] = []

    def way(nodes: list[int], tags: dict[str, str]) -> int:
        wid = ids()
        ways.append(Way(wid, nodes, tags))
        return wid

    # ---- junctions -------------------------------------------------------------------------------------
    junctions: list[Junction] = []
    jidx = {}
    for j in range(ny):
        for i in range(nx):
            arms = []
            if j < ny - 1:
                arms.append(0)
            if i < nx - 1:
                arms.append(1)
            if j > 0:
                arms.append(2)
            if i > 0:
                arms.append(3)
            hx = lanes_col[i] * w + BOX_MARGIN  # half size along x = half width of the vertical road
            hy = lanes_row[j] * w + BOX_MARGIN
            interior = 0 < i < nx - 1 and 0 < j < ny - 1
            major: list[int] = []
            if len(arms) == 2:
                kind = KIND_BEND
            elif len(arms) == 3:
                # The stem of a T is the arm without an opposite; the through road has priority.
                stem = next(a for a in arms if (a + 2) % 4 not in arms)
                major = [a for a in arms if a != stem]
                stem_lanes = lanes_col[i] if stem in (0, 2) else lanes_row[j]
                kind = KIND_SIGNAL if stem_lanes > 1 else KIND_PRIORITY
            else:
                assert interior
                if lanes_col[i] > 1 or lanes_row[j] > 1:
                    kind = KIND_SIGNAL
                else:
                    kind = KIND_STOP if rng.random() < 0.85 else KIND_SIGNAL
            jn = Junction(len(junctions), (i, j), np.array([xs[i], ys[j]]), kind, 0, (hx, hy), arms, major=major)
            jidx[(i, j)] = jn.index
            junctions.append(jn)
    # Guarantee at least two all-way stops even on unlucky seeds (turn the first plain signals into stops).
    if sum(jn.kind == KIND_STOP for jn in junctions) < 2:
        for jn in junctions:
            i, j = jn.grid
            if len(jn.arms) == 4 and lanes_col[i] == 1 and lanes_row[j] == 1:
                jn.kind = KIND_STOP

    def extent(jn: Junction, side: int) -> float:
        return jn.half[1] if side in (0, 2) else jn.half[0]

    # ---- road segments: longitudinal lines per undirected edge --------------------------------------------
    # For an edge P->Q (Q on side s of P) the lines sit at lateral offsets o*w, o in -n..n, positive to the
    # right of P->Q; ways run P->Q. Lanes P->Q use offsets k,k+1; lanes Q->P use -k,-(k+1) (ways inverted).
    lanelets: list[Lanelet] = []
    seg_ll: dict[int, Lanelet] = {}
    lanes: list[SimLane] = []
    # (junction, side) -> list of approach SimLane indices (lane k order) / exit SimLane indices.
    approach: dict[tuple[int, int], list[int]] = {}
    exits: dict[tuple[int, int], list[int]] = {}
    # SimLane index -> (left end point, right end point) / (left start, right start) point indices.
    lane_ends: dict[int, tuple[int, int]] = {}
    lane_starts: dict[int, tuple[int, int]] = {}
    lane_nodes: dict[int, tuple[int, int, int, int]] = {}  # (left start, left end, right start, right end)

    def road_tags() -> dict[str, str]:
        return {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes",
                "participant:vehicle": "yes"}

    edges = []
    for j in range(ny):
        for i in range(nx):
            if i < nx - 1:
                edges.append((jidx[(i, j)], jidx[(i + 1, j)], 1, lanes_row[j]))
            if j < ny - 1:
                edges.append((jidx[(i, j)], jidx[(i, j + 1)], 0, lanes_col[i]))
    for p_i, q_i, s, n in edges:
        P, Q = junctions[p_i], junctions[q_i]
        u = DIRS[s]
        r = DIRS[(s + 1) % 4]
        a = P.center + u * extent(P, s)
        b = Q.center - u * extent(Q, (s + 2) % 4)
        line_way: dict[int, int] = {}
        line_pts: dict[int, tuple[int, int]] = {}
        for o in range(-n, n + 1):
            pa = pt(*(a + r * o * w))
            pb = pt(*(b + r * o * w))
            if abs(o) == n:
                tags = {"type": "road_border"}
            elif o == 0:
                tags = {"type": "line_thin", "subtype": "solid"}
            else:
                tags = {"type": "line_thin", "subtype": "dashed"}
            line_way[o] = way([pa, pb], tags)
            line_pts[o] = (pa, pb)
        limit = 50.0 / 3.6 if n > 1 else 40.0 / 3.6
        for direction in (1, -1):
            for k in range(n):
                ol, orr = direction * k, direction * (k + 1)
                tags = road_tags()
                tags["speed_limit"] = "50" if n > 1 else "40"
                ll = Lanelet(ids(), line_way[ol], line_way[orr], tags)
                lanelets.append(ll)
                seg_ll[ll.id] = ll
                if direction == 1:
                    start, end = a, b
                    ls, le = line_pts[ol]
                    rs, re = line_pts[orr]
                    dst, src, arm_at_dst, arm_at_src = q_i, p_i, (s + 2) % 4, s
                else:
                    start, end = b, a
                    le, ls = line_pts[ol]
                    re, rs = line_pts[orr]
                    dst, src, arm_at_dst, arm_at_src = p_i, q_i, s, (s + 2) % 4
                off = r * direction * (k + 0.5) * w
                center = np.stack([start + off, end + off])
                lane = SimLane(ll.id, "segment", center, limit, dst, arm_at_dst, lane_index=k, n_lanes=n)
                li = len(lanes)
                lanes.append(lane)
                approach.setdefault((dst, arm_at_dst), []).append(li)
                exits.setdefault((src, arm_at_src), []).append(li)
                lane_ends[li] = (le, re)
                lane_starts[li] = (ls, rs)
                lane_nodes[li] = (ls, le, rs, re)
    for v in approach.values():
        v.sort(key=lambda li: lanes[li].lane_index)
    for v in exits.values():
        v.sort(key=lambda li: lanes[li].lane_index)

    # ---- junction areas, connectors, stop lines, crosswalks, regulatory elements -------------------------
    regelems: list[RegElem] = []
    crosswalks: list[Crosswalk] = []
    for jn in junctions:
        c = jn.center
        hx, hy = jn.half
        if jn.kind != KIND_BEND:
            corners = [pt(c[0] - hx, c[1] - hy), pt(c[0] + hx, c[1] - hy), pt(c[0] + hx, c[1] + hy),
                       pt(c[0] - hx, c[1] + hy)]
            jn.area_id = way([*corners, corners[0]], {"type": "intersection_area", "area": "yes"})
        for a_side in jn.arms:
            app = approach[(jn.index, a_side)]
            n_in = len(app)
            h_in = (a_side + 2) % 4
            # Which movements each approach lane serves; 2-lane approaches may get a dedicated left lane.
            dedicated_left = n_in > 1 and rng.random() < 0.5
            for b_side in jn.arms:
                if b_side == a_side:
                    continue  # no U-turns
                h_out = b_side
                turn = TURN_STRAIGHT if h_out == h_in else (TURN_RIGHT if h_out == (h_in + 1) % 4 else TURN_LEFT)
                ex = exits[(jn.index, b_side)]
                n_out = len(ex)
                if turn == TURN_LEFT:
                    pairs = [(0, 0)]
                elif turn == TURN_RIGHT:
                    pairs = [(n_in - 1, n_out - 1)]
                else:
                    pairs = [(k, min(k, n_out - 1)) for k in range(n_in)]
                    if dedicated_left:
                        pairs = [(k, m) for k, m in pairs if k != 0]
                for k, m in pairs:
                    li_in, li_out = app[k], ex[m]
                    pl, pr = lane_ends[li_in]
                    ql, qr = lane_starts[li_out]
                    npts = 2 if turn == TURN_STRAIGHT else 9
                    hi, ho = DIRS[h_in], DIRS[h_out]
                    left_xy = _bezier(np.array(points[pl][:2]), hi, np.array(points[ql][:2]), ho, npts)
                    right_xy = _bezier(np.array(points[pr][:2]), hi, np.array(points[qr][:2]), ho, npts)
                    lnodes = [pl, *[pt(*p) for p in left_xy[1:-1]], ql]
                    rnodes = [pr, *[pt(*p) for p in right_xy[1:-1]], qr]
                    vt = {"type": "virtual"}
                    tags = road_tags()
                    if jn.kind != KIND_BEND:
                        tags["turn_direction"] = TURN_NAMES[turn]
                        tags["intersection_area"] = str(jn.area_id)
                    radius = max(abs(float((left_xy[-1] - left_xy[0]) @ hi)), 1.0)
                    limit = 40.0 / 3.6 if turn == TURN_STRAIGHT else min(float(np.sqrt(2.0 * (radius + 2.0))), 8.0)
                    tags["speed_limit"] = str(round(limit * 3.6))
                    ll = Lanelet(ids(), way(lnodes, dict(vt)), way(rnodes, dict(vt)), tags)
                    lanelets.append(ll)
                    center = 0.5 * (left_xy + right_xy)
                    lane = SimLane(ll.id, "connector", center, limit, jn.index, a_side, b_side, turn,
                                   lane_index=k, n_lanes=n_in, successors=[li_out])
                    lanes.append(lane)
                    lanes[li_in].successors.append(len(lanes) - 1)
        if jn.kind == KIND_BEND:
            continue
        # Stop lines and crosswalks per arm.
        arm_stop: dict[int, int] = {}
        lane_stop: dict[int, list[int]] = {}
        for a_side in jn.arms:
            app = approach[(jn.index, a_side)]
            n_in = len(app)
            u = DIRS[a_side]  # outward along the arm
            r_in = DIRS[(a_side + 3) % 4]  # right of the inbound driving direction (-u)
            e = extent(jn, a_side)
            base = c + u * (e + STOP_SETBACK)
            sl = way([pt(*(base)), pt(*(base + r_in * n_in * w))], {"type": "stop_line"})
            arm_stop[a_side] = sl
            lane_stop[a_side] = [
                way([pt(*(base + r_in * k * w)), pt(*(base + r_in * (k + 1) * w))], {"type": "stop_line"})
                for k in range(n_in)
            ]
            for li in app:
                lanes[li].stop_s = float(np.linalg.norm(lanes[li].center[-1] - lanes[li].center[0])) - STOP_SETBACK
            # Crosswalk across the whole arm (both directions), curb to curb plus a little sidewalk.
            n_out = len(exits[(jn.index, a_side)])
            lo, hi_ = -(n_out * w + 1.0), n_in * w + 1.0
            p_near, p_far = c + u * (e + CROSSWALK_NEAR), c + u * (e + CROSSWALK_FAR)
            # Walking along r_in, the left side is towards the junction: left bound = near edge.
            left = way([pt(*(p_near + r_in * lo)), pt(*(p_near + r_in * hi_))],
                       {"type": "line_thin", "subtype": "dashed"})
            right = way([pt(*(p_far + r_in * lo)), pt(*(p_far + r_in * hi_))],
                        {"type": "line_thin", "subtype": "dashed"})
            cw = Lanelet(ids(), left, right, {"type": "lanelet", "subtype": "crosswalk", "location": "urban",
                                              "one_way": "no", "participant:pedestrian": "yes"})
            lanelets.append(cw)
            mid = 0.5 * (CROSSWALK_NEAR + CROSSWALK_FAR)
            crosswalks.append(Crosswalk(cw.id, jn.index, a_side, c + u * (e + mid) + r_in * lo,
                                        c + u * (e + mid) + r_in * hi_))
        if jn.kind == KIND_SIGNAL:
            for a_side in jn.arms:
                u = DIRS[a_side]
                r_in = DIRS[(a_side + 3) % 4]
                n_in = len(approach[(jn.index, a_side)])
                base = c + u * (extent(jn, a_side) + STOP_SETBACK) + r_in * (n_in * w + 0.5)
                light = way([pt(*base, 5.0), pt(*(base - r_in * 0.6), 5.0)],
                            {"type": "traffic_light", "subtype": "red_yellow_green", "height": "1.2"})
                re = RegElem(ids(), {"type": "regulatory_element", "subtype": "traffic_light"},
                             [("way", light, "refers"), ("way", arm_stop[a_side], "ref_line")])
                regelems.append(re)
                jn.signal_groups[a_side] = re.id
                for li in approach[(jn.index, a_side)]:
                    seg_ll[lanes[li].lanelet_id].regulatory.append(re.id)
        elif jn.kind == KIND_STOP:
            members: list[tuple[str, int, str]] = []
            stop_lines: list[tuple[str, int, str]] = []
            signs: list[tuple[str, int, str]] = []
            for a_side in jn.arms:
                u = DIRS[a_side]
                r_in = DIRS[(a_side + 3) % 4]
                n_in = len(approach[(jn.index, a_side)])
                base = c + u * (extent(jn, a_side) + STOP_SETBACK) + r_in * (n_in * w + 1.0)
                sign = way([pt(*base, 2.0), pt(*(base + u * 0.01 - r_in * 0.6), 2.0)],
                           {"type": "traffic_sign", "subtype": "de206"})
                signs.append(("way", sign, "refers"))
                for k, li in enumerate(approach[(jn.index, a_side)]):
                    members.append(("relation", lanes[li].lanelet_id, "yield"))
                    stop_lines.append(("way", lane_stop[a_side][k], "ref_line"))
            re = RegElem(ids(), {"type": "regulatory_element", "subtype": "all_way_stop"},
                         members + stop_lines + signs)
            regelems.append(re)
            for a_side in jn.arms:
                for li in approach[(jn.index, a_side)]:
                    seg_ll[lanes[li].lanelet_id].regulatory.append(re.id)
        else:  # KIND_PRIORITY: T-junction, the stem yields
            stem = next(a for a in jn.arms if a not in jn.major)
            members = []
            for a_side in jn.arms:
                role = "right_of_way" if a_side in jn.major else "yield"
                members += [("relation", lanes[li].lanelet_id, role) for li in approach[(jn.index, a_side)]]
            members.append(("way", arm_stop[stem], "ref_line"))
            re = RegElem(ids(), {"type": "regulatory_element", "subtype": "right_of_way"}, members)
            regelems.append(re)
            for a_side in jn.arms:
                for li in approach[(jn.index, a_side)]:
                    seg_ll[lanes[li].lanelet_id].regulatory.append(re.id)
    return Town(points, point_ids, ways, lanelets, regelems, lanes, junctions, crosswalks)

"""A SUMO network as a Lanelet2 map, plus the index the simulation needs to publish signal states.

Conversion rules (all coordinates stay in the SUMO network's metric frame, which becomes the map's local
frame; ``local_x``/``local_y`` tags carry it exactly):

* **Lanes.** Every lane that admits passenger cars becomes a ``road`` lanelet. Its bounds are the lane shape
  offset by half the lane width; neighbouring lanes of one edge share the bound between them. Markings by
  adjacency: between lanes of one direction ``line_thin dashed``; the leftmost bound ``line_thin solid``
  where an opposite edge runs beside it (the centre line) and ``road_border`` otherwise; the rightmost bound
  ``road_border``. Speed limits come from the lane speed.
* **Junction connections.** Each connection between two road lanes becomes one lanelet over its internal
  lane(s) (a chain through an internal junction is merged), with ``virtual`` bounds that start at the
  incoming lanelet's end points and end at the outgoing lanelet's start points, so that Lanelet2's routing
  graph links them. At intersections it carries ``turn_direction`` from the connection's ``dir``
  (``s`` straight, ``l``/``L`` left, ``r``/``R`` right, ``t`` left; right in left-hand traffic) and
  ``intersection_area``.
* **Intersections** are junctions joining at least three roads (distinct neighbouring junctions over
  vehicle edges); their junction shape becomes an ``intersection_area`` polygon.
* **Signals.** A signal group is one traffic-light program's set of link indices whose state is the same in
  every phase. Each group becomes a ``traffic_light`` regulatory element whose id is the group id published
  on ``TrafficLightGroupArray``; its ``ref_line`` is the stop line at the end of each incoming lane and its
  ``refers`` a light pole beside it. Every connection lanelet references the group of its own link; an
  incoming lanelet references the group of its primary connection (straight, else the lowest link index),
  so a target's light is its own movement's light once it is in the junction. States are SUMO's signal
  characters: ``G``/``g`` green, ``y`` amber, ``r``/``u`` red, ``s`` red (stop, then go), ``o`` flashing amber,
  ``O`` off (unknown).
* **Right of way.** ``priority``/``priority_stop`` intersections get a ``right_of_way`` element (incoming
  lanelets whose primary connection is major are ``right_of_way``, the others ``yield``, with stop lines as
  ``ref_line``; a stop sign ``de206`` for ``priority_stop``); ``allway_stop`` an ``all_way_stop`` element with
  every incoming lanelet, its stop line and a stop sign. ``right_before_left`` junctions have no element
  (Lanelet2's default rule for an unsigned junction).
* **Crossings** become ``crosswalk`` lanelets.
* **Left-hand traffic** (a net written with ``--lefthand``): SUMO's lane 0 is then the leftmost lane (the
  kerb's), so the bounds are mirrored (the kerb is each lanelet's left bound, the centre line its right), a
  turnaround (``t``) is a ``right`` turn, and poles and signs stand on the left kerb.

Signal groups that cannot be mapped to road lanes (a program whose links are all pedestrian) are counted
in :attr:`NetIndex.warnings` and left out; the logs keep going.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyproj
import shapely

from .osm import Lanelet, LaneletDoc, RegElem, Way, utm_epsg
from .sumo import SumoError

INTERSECTION_TYPES = frozenset({
    "traffic_light", "traffic_light_right_on_red", "traffic_light_unregulated", "priority", "priority_stop",
    "right_before_left", "left_before_right", "allway_stop", "zipper", "unregulated",
})
CONTROL_OF_TYPE = {
    "traffic_light": "signalized", "traffic_light_right_on_red": "signalized",
    "traffic_light_unregulated": "signalized", "priority": "priority", "priority_stop": "priority",
    "allway_stop": "all_way_stop", "right_before_left": "uncontrolled", "left_before_right": "uncontrolled",
    "zipper": "priority", "unregulated": "uncontrolled",
}
UPSTREAM_LIGHT_M = 60.0
"""How far (m) upstream of its stop line a light governs the lanelets of a split approach."""
TURN_OF_DIR = {"s": "straight", "l": "left", "L": "left", "r": "right", "R": "right", "t": "left"}
TURN_OF_DIR_LEFTHAND = {**TURN_OF_DIR, "t": "right"}
"""A turnaround crosses the opposite traffic: to the left in right-hand traffic, to the right in left-hand."""
# SUMO signal character -> index into rotr_data.ros2.frames.TL_COLORS (0 unknown, 1 red, 2 amber, 3 green) and
# TL_STATUSES (2 solid on, 3 flashing).
_COLOR = {"G": 3, "g": 3, "y": 2, "Y": 2, "r": 1, "u": 1, "s": 1, "o": 2, "O": 0}
_STATUS = {"o": 3}


@dataclass
class SignalGroups:
    """Signal groups of the network (struct of arrays).

    * ``group_id`` (G,) int64: Lanelet2 ``traffic_light`` regulatory element id = published group id.
    * ``tls_id`` list[str] (G,): the SUMO traffic-light program.
    * ``link_index`` (G,) int64: a representative link index (all links of a group share its state).
    """

    group_id: np.ndarray
    tls_id: list[str]
    link_index: np.ndarray

    def colors(self, states: dict[str, str]) -> tuple[np.ndarray, np.ndarray]:
        """(color, status) index arrays (G,) uint8 for SUMO's ``getRedYellowGreenState`` strings per program."""
        ch = [states[t][k] if t in states and k < len(states[t]) else "O"
              for t, k in zip(self.tls_id, self.link_index.tolist())]
        return (np.array([_COLOR.get(c, 0) for c in ch], dtype=np.uint8),
                np.array([_STATUS.get(c, 2) for c in ch], dtype=np.uint8))


@dataclass
class NetIndex:
    """What the simulation and the tests need from a converted network."""

    doc: LaneletDoc
    signals: SignalGroups
    lane_lanelet: dict[str, int]
    """SUMO lane id (normal lanes) or first internal lane id of a connection -> lanelet id."""
    intersections: dict[str, str]
    """SUMO junction id -> control (signalized, priority, all_way_stop, uncontrolled)."""
    area_of_junction: dict[str, int]
    """SUMO junction id -> intersection_area way id."""
    road_edges: list[str]
    """Normal edges with at least one road lane (candidates for ego routes)."""
    warnings: list[str] = field(default_factory=list)


def _offset(xy: np.ndarray, d: float) -> np.ndarray:
    """Polyline ``xy`` (N, 2) offset by ``d`` m to the left (negative: right), mitred at the vertices."""
    seg = np.diff(xy, axis=0)
    ln = np.linalg.norm(seg, axis=1, keepdims=True)
    seg = seg / np.maximum(ln, 1e-9)
    nrm = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    vn = np.empty_like(xy)
    vn[0], vn[-1] = nrm[0], nrm[-1]
    if len(xy) > 2:
        m = nrm[:-1] + nrm[1:]
        m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-9)
        cosh = np.clip((m * nrm[1:]).sum(1, keepdims=True), 0.5, 1.0)  # mitre limit: 2x
        vn[1:-1] = m / cosh
    return xy + d * vn


def _valid_ring(xy: np.ndarray) -> np.ndarray:
    """A simple polygon ring (open, counter-clockwise) for a junction shape; SUMO's shapes of oddly angled
    junctions can self-intersect, and then their convex hull stands in."""
    poly = shapely.Polygon(xy)
    if not poly.is_valid or poly.area <= 0:
        poly = shapely.convex_hull(shapely.MultiPoint(xy))
    poly = shapely.geometry.polygon.orient(poly, 1.0)
    ring = np.asarray(poly.exterior.coords)[:-1, :2]
    return _dedupe(ring) if len(ring) > 3 else ring


def _dedupe(xy: np.ndarray) -> np.ndarray:
    keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 0.05]
    out = xy[keep]
    return out if len(out) >= 2 else xy[[0, -1]]


class _Builder:
    def __init__(self) -> None:
        self.next_id = 1
        self.points: list[tuple[float, float, float]] = []
        self.point_ids: list[int] = []
        self.ways: list[Way] = []
        self.lanelets: list[Lanelet] = []
        self.regelems: list[RegElem] = []

    def new_id(self) -> int:
        i = self.next_id
        self.next_id += 1
        return i

    def pt(self, x: float, y: float, z: float = 0.0) -> int:
        self.points.append((float(x), float(y), float(z)))
        self.point_ids.append(self.new_id())
        return len(self.points) - 1

    def way(self, nodes: list[int], tags: dict[str, str]) -> int:
        wid = self.new_id()
        self.ways.append(Way(wid, nodes, tags))
        return wid

    def line(self, xy: np.ndarray, tags: dict[str, str]) -> tuple[int, list[int]]:
        nodes = [self.pt(x, y) for x, y in xy]
        return self.way(nodes, tags), nodes


def _origin_of(net: object, fallback: tuple[float, float]) -> tuple[float, float]:
    """Geodetic origin whose UTM position is the net's (0, 0) (geo-referenced nets), else ``fallback``.

    The map's local frame is then UTM(lat, lon) - UTM(origin), which is the net's own frame exactly when the
    net is projected with the UTM zone of its origin (netconvert's default for OSM input; checked).
    """
    if not net.hasGeoProj():  # type: ignore[attr-defined]
        return fallback
    lon, lat = net.convertXY2LonLat(0.0, 0.0)  # type: ignore[attr-defined]
    off = net.getLocationOffset()  # type: ignore[attr-defined]
    tf = pyproj.Transformer.from_crs("EPSG:4326", f"EPSG:{utm_epsg(lat, lon)}", always_xy=True)
    e, n = tf.transform(lon, lat)
    if abs(e + float(off[0])) > 0.01 or abs(n + float(off[1])) > 0.01:
        raise SumoError("the network's projection is not the UTM zone of its origin; rotr cannot place its map")
    return float(lat), float(lon)


def is_lefthand(path: Path) -> bool:
    """Whether the SUMO network at ``path`` is for left-hand traffic (``lefthand="true"`` on its root)."""
    with open(path, "rb") as f:
        head = f.read(8192).decode("utf-8", errors="replace")
    m = re.search(r"<net\b[^>]*>", head)
    return bool(m and re.search(r'\blefthand="(true|1)"', m.group(0)))


def read_net(path: Path) -> object:
    """Parse a SUMO network with sumolib (internal lanes, signal programs); errors name the file."""
    import sumolib  # local: sumolib is heavy

    try:
        return sumolib.net.readNet(str(path), withInternal=True, withPrograms=True, withPedestrianConnections=True)
    except Exception as exc:
        raise SumoError(f"{path}: not a readable SUMO network: {exc}") from exc


def convert_net(path: Path, *, origin_lat_lon: tuple[float, float] = (49.0, 8.4),
                generator: str = "rotr sample city") -> NetIndex:
    """Convert the SUMO network at ``path`` into a Lanelet2 document and its signal index."""
    net = read_net(path)
    lefthand = is_lefthand(path)
    side = -1.0 if lefthand else 1.0  # +1: lane 0 is the rightmost (the kerb on the right)
    turn_of = TURN_OF_DIR_LEFTHAND if lefthand else TURN_OF_DIR
    b = _Builder()
    warnings: list[str] = []

    def is_road(lane: object) -> bool:
        return bool(lane.allows("passenger"))  # type: ignore[attr-defined]

    edges = sorted((e for e in net.getEdges(withInternal=False)), key=lambda e: e.getID())  # type: ignore[attr-defined]
    road_edges = [e for e in edges if e.getFunction() == "" and any(is_road(ln) for ln in e.getLanes())]
    if not road_edges:
        raise SumoError(f"{path}: the network has no road lanes for cars")
    pairs = {(e.getFromNode().getID(), e.getToNode().getID()) for e in road_edges}

    # ---- normal lanes ------------------------------------------------------------------------------------
    lane_ll: dict[str, int] = {}
    lane_ends: dict[str, tuple[int, int]] = {}  # lane -> (left end node, right end node)
    lane_starts: dict[str, tuple[int, int]] = {}
    lane_lanelet_obj: dict[str, Lanelet] = {}
    for e in road_edges:
        lanes = [ln for ln in sorted(e.getLanes(), key=lambda ln: ln.getIndex()) if is_road(ln)]
        shapes = [_dedupe(np.asarray(ln.getShape(), dtype=np.float64)[:, :2]) for ln in lanes]
        widths = [float(ln.getWidth()) for ln in lanes]
        bidi = (e.getToNode().getID(), e.getFromNode().getID()) in pairs
        # bounds[0] is the kerb's, bounds[-1] the centre side's (SUMO counts lanes from the kerb).
        bounds: list[np.ndarray] = [_offset(shapes[0], -side * 0.5 * widths[0])]
        for k in range(1, len(lanes)):
            lft = _offset(shapes[k - 1], side * 0.5 * widths[k - 1])
            rgt = _offset(shapes[k], -side * 0.5 * widths[k])
            bounds.append(0.5 * (lft + rgt) if len(lft) == len(rgt) else lft)
        bounds.append(_offset(shapes[-1], side * 0.5 * widths[-1]))
        ways: list[tuple[int, list[int]]] = []
        for k, bxy in enumerate(bounds):
            if k == 0:
                tags = {"type": "road_border"}
            elif k == len(bounds) - 1:
                tags = {"type": "line_thin", "subtype": "solid"} if bidi else {"type": "road_border"}
            else:
                tags = {"type": "line_thin", "subtype": "dashed"}
            ways.append(b.line(bxy, tags))
        for k, ln in enumerate(lanes):
            kmh = max(round(float(ln.getSpeed()) * 3.6), 5)
            tags = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes",
                    "participant:vehicle": "yes", "speed_limit": str(kmh)}
            lw, rw = (ways[k], ways[k + 1]) if lefthand else (ways[k + 1], ways[k])
            ll = Lanelet(b.new_id(), lw[0], rw[0], tags)
            b.lanelets.append(ll)
            lane_ll[ln.getID()] = ll.id
            lane_lanelet_obj[ln.getID()] = ll
            lane_starts[ln.getID()] = (lw[1][0], rw[1][0])
            lane_ends[ln.getID()] = (lw[1][-1], rw[1][-1])

    # ---- intersections -----------------------------------------------------------------------------------
    neighbours: dict[str, set[str]] = {}
    for e in road_edges:
        a, c = e.getFromNode().getID(), e.getToNode().getID()
        neighbours.setdefault(a, set()).add(c)
        neighbours.setdefault(c, set()).add(a)
    nodes = sorted(net.getNodes(), key=lambda n: n.getID())  # type: ignore[attr-defined]
    intersections: dict[str, str] = {}
    area_of: dict[str, int] = {}
    for nd in nodes:
        nid = nd.getID()
        if nd.getType() not in INTERSECTION_TYPES or len(neighbours.get(nid, ())) < 3:
            continue
        shape = np.asarray(nd.getShape(), dtype=np.float64)[:, :2] if nd.getShape() else np.zeros((0, 2))
        if len(shape) < 3:
            warnings.append(f"junction {nid}: no junction shape; not an intersection")
            continue
        shape = _valid_ring(shape)
        nodes_ = [b.pt(x, y) for x, y in shape]
        area_of[nid] = b.way([*nodes_, nodes_[0]], {"type": "intersection_area", "area": "yes"})
        intersections[nid] = CONTROL_OF_TYPE.get(nd.getType(), "unknown")

    # ---- connections -------------------------------------------------------------------------------------
    conn_ll: dict[tuple[str, str], int] = {}  # (from lane, to lane) -> lanelet id
    conn_of_lane: dict[str, list[object]] = {}
    for e in road_edges:
        for ln in sorted(e.getLanes(), key=lambda ln: ln.getIndex()):
            if ln.getID() not in lane_ll:
                continue
            for c in ln.getOutgoing():
                to = c.getToLane()
                if to.getID() not in lane_ll:
                    continue
                conn_of_lane.setdefault(ln.getID(), []).append(c)
    for lid in sorted(conn_of_lane):
        for c in sorted(conn_of_lane[lid], key=lambda c: (c.getToLane().getID(), c.getTLLinkIndex())):
            to_id = c.getToLane().getID()
            chain = []
            via = c.getViaLaneID()
            while via:
                vl = net.getLane(via)  # type: ignore[attr-defined]
                chain.append(np.asarray(vl.getShape(), dtype=np.float64)[:, :2])
                nxt = [o for o in vl.getOutgoing() if o.getViaLaneID() or o.getToLane().getID() == to_id]
                nxt_via = ""
                for o in nxt:
                    if o.getToLane().getID() == to_id and o.getViaLaneID() != via:
                        nxt_via = o.getViaLaneID()
                        break
                if nxt_via and len(chain) < 4:
                    via = nxt_via
                else:
                    break
            p_start = np.asarray(c.getFromLane().getShape()[-1], dtype=np.float64)[:2]
            p_end = np.asarray(c.getToLane().getShape()[0], dtype=np.float64)[:2]
            center = _dedupe(np.concatenate(chain)) if chain else np.stack([p_start, p_end])
            w = float(c.getFromLane().getWidth())
            lxy, rxy = _offset(center, 0.5 * w), _offset(center, -0.5 * w)
            ls, rs = lane_ends[lid]
            le, re_ = lane_starts[to_id]
            vt = {"type": "virtual"}
            lw = b.way([ls, *[b.pt(x, y) for x, y in lxy[1:-1]], le], dict(vt))
            rw = b.way([rs, *[b.pt(x, y) for x, y in rxy[1:-1]], re_], dict(vt))
            speed = float(net.getLane(c.getViaLaneID()).getSpeed()) if c.getViaLaneID() else \
                float(c.getToLane().getSpeed())  # type: ignore[attr-defined]
            tags = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes",
                    "participant:vehicle": "yes", "speed_limit": str(max(round(speed * 3.6), 5))}
            jid = c.getFrom().getToNode().getID()
            if jid in area_of:
                tags["turn_direction"] = turn_of.get(c.getDirection(), "straight")
                tags["intersection_area"] = str(area_of[jid])
            ll = Lanelet(b.new_id(), lw, rw, tags)
            b.lanelets.append(ll)
            conn_ll[(lid, to_id)] = ll.id
            if c.getViaLaneID():
                lane_ll.setdefault(c.getViaLaneID(), ll.id)

    ll_by_id = {ll.id: ll for ll in b.lanelets}

    def c_node(c: object) -> str:
        return c.getFrom().getToNode().getID()  # type: ignore[attr-defined]

    def primary(lid: str) -> object | None:
        cs = conn_of_lane.get(lid, [])
        if not cs:
            return None
        straight = [c for c in cs if c.getDirection() == "s"]
        return min(straight or cs, key=lambda c: (c.getTLLinkIndex(), c.getToLane().getID()))

    # ---- stop lines (incoming lanes of intersections and signals) ----------------------------------------
    stop_line: dict[str, int] = {}

    def stop_of(lid: str) -> int:
        if lid not in stop_line:
            ln = net.getLane(lid)  # type: ignore[attr-defined]
            xy = np.asarray(ln.getShape(), dtype=np.float64)[:, :2]
            w = float(ln.getWidth())
            lft, rgt = _offset(xy[-2:], 0.5 * w)[-1], _offset(xy[-2:], -0.5 * w)[-1]
            stop_line[lid] = b.way([b.pt(*lft), b.pt(*rgt)], {"type": "stop_line"})
        return stop_line[lid]

    # ---- traffic lights ----------------------------------------------------------------------------------
    g_ids: list[int] = []
    g_tls: list[str] = []
    g_link: list[int] = []
    for tls in sorted(net.getTrafficLights(), key=lambda t: t.getID()):  # type: ignore[attr-defined]
        progs = tls.getPrograms()
        if not progs:
            warnings.append(f"traffic light {tls.getID()}: no program; not published")
            continue
        prog = progs[sorted(progs)[0]]
        states = [ph.state for ph in prog.getPhases()]
        # link index -> road connections it controls
        links: dict[int, list[object]] = {}
        for cs in conn_of_lane.values():
            for c in cs:
                if c.getTLSID() == tls.getID() and c.getTLLinkIndex() >= 0:
                    links.setdefault(int(c.getTLLinkIndex()), []).append(c)
        if not links:
            warnings.append(f"traffic light {tls.getID()}: no signal group maps to a road lane; not published")
            continue
        columns: dict[str, list[int]] = {}
        for k in sorted(links):
            col = "".join(s[k] if k < len(s) else "O" for s in states)
            columns.setdefault(col, []).append(k)
        for ks in sorted(columns.values(), key=lambda ks: ks[0]):
            conns = [c for k in ks for c in links[k]]
            by_edge: dict[str, list[object]] = {}
            for c in conns:
                by_edge.setdefault(c.getFrom().getID(), []).append(c)
            # Lanelet2 allows one stop line per traffic_light element: one element (and one published group,
            # sharing the state) per approach edge of the SUMO signal group.
            for _edge_id, econns in sorted(by_edge.items()):
                in_lanes = sorted({c.getFromLane().getID() for c in econns},
                                  key=lambda lid: net.getLane(lid).getIndex())  # type: ignore[attr-defined]
                rid = b.new_id()
                g_ids.append(rid)
                g_tls.append(tls.getID())
                g_link.append(ks[0])
                ends = [lane_ends[lid] for lid in in_lanes]
                # Stop line from the right bound of the rightmost lane to the left bound of the leftmost
                # (in_lanes go from the kerb outwards: right to left, or left to right in left-hand traffic).
                p_r = b.points[ends[-1][1] if lefthand else ends[0][1]]
                p_l = b.points[ends[0][0] if lefthand else ends[-1][0]]
                sl = b.way([b.pt(p_r[0], p_r[1]), b.pt(p_l[0], p_l[1])], {"type": "stop_line"})
                d = np.array([p_l[0] - p_r[0], p_l[1] - p_r[1]])
                d = d / max(float(np.linalg.norm(d)), 1e-9)
                # The pole stands 1 m beyond the kerb: right of the stop line (left in left-hand traffic).
                base = np.array(p_l[:2]) + 1.6 * d if lefthand else np.array(p_r[:2]) - 1.0 * d
                pole = b.way([b.pt(base[0], base[1], 5.0), b.pt(base[0] - 0.6 * d[0], base[1] - 0.6 * d[1], 5.0)],
                             {"type": "traffic_light", "subtype": "red_yellow_green", "height": "1.2"})
                b.regelems.append(RegElem(rid, {"type": "regulatory_element", "subtype": "traffic_light"},
                                          [("way", pole, "refers"), ("way", sl, "ref_line")]))
                for c in econns:
                    cl = conn_ll.get((c.getFromLane().getID(), c.getToLane().getID()))
                    if cl is not None and rid not in ll_by_id[cl].regulatory:
                        ll_by_id[cl].regulatory.append(rid)
                for lid in in_lanes:
                    pc = primary(lid)
                    if pc is not None and pc.getTLSID() == tls.getID() and pc.getTLLinkIndex() in ks:
                        lane_lanelet_obj[lid].regulatory.append(rid)

    # ---- lights reach upstream: an approach split by a plain node (a turn-lane fork, an OSM way split) -------
    # The lanelets before the last one of an approach are governed by the same light, up to
    # UPSTREAM_LIGHT_M, as long as they lead only into that lane through a junction that is not an
    # intersection.
    # pred_of[L]: lanes whose primary (straight) connection at a plain node leads into L.
    pred_of: dict[str, list[str]] = {}
    for lid, cs in sorted(conn_of_lane.items()):
        if c_node(cs[0]) in intersections:
            continue
        pc = primary(lid)
        if pc is not None:
            pred_of.setdefault(pc.getToLane().getID(), []).append(lid)
    light_ids = set(g_ids)
    # A connection lanelet at a plain node leads into exactly one lane: it carries that lane's lights.
    plain_into: dict[str, list[int]] = {}
    for (src, dst), cl in sorted(conn_ll.items()):
        if c_node(conn_of_lane[src][0]) not in intersections:
            plain_into.setdefault(dst, []).append(cl)
    for lid in sorted(lane_lanelet_obj):
        lights = [r for r in lane_lanelet_obj[lid].regulatory if r in light_ids]
        if not lights:
            continue
        frontier, dist, seen = [lid], 0.0, {lid}
        while frontier and dist < UPSTREAM_LIGHT_M:
            nxt = []
            for q in frontier:
                for cl in plain_into.get(q, []):
                    for r in lights:
                        if r not in ll_by_id[cl].regulatory:
                            ll_by_id[cl].regulatory.append(r)
                for pl in pred_of.get(q, []):
                    if pl in seen or any(r in light_ids for r in lane_lanelet_obj[pl].regulatory):
                        continue
                    seen.add(pl)
                    lane_lanelet_obj[pl].regulatory.extend(lights)
                    nxt.append(pl)
            if not nxt:
                break
            dist += min(float(net.getLane(q).getLength()) for q in nxt)  # type: ignore[attr-defined]
            frontier = nxt

    # ---- right of way and all-way stops ------------------------------------------------------------------
    for nd in nodes:
        nid = nd.getID()
        typ = nd.getType()
        if nid not in intersections or typ not in ("priority", "priority_stop", "allway_stop"):
            continue
        inc = sorted(ln.getID() for e in nd.getIncoming() for ln in e.getLanes() if ln.getID() in lane_lanelet_obj)
        if not inc:
            continue
        sign_tags = {"type": "traffic_sign", "subtype": "de206"}
        if typ == "allway_stop":
            members: list[tuple[str, int, str]] = [("relation", lane_ll[lid], "yield") for lid in inc]
            members += [("way", stop_of(lid), "ref_line") for lid in inc]
            for lid in inc:
                xy = np.asarray(net.getLane(lid).getShape(), dtype=np.float64)[-2:, :2]  # type: ignore[attr-defined]
                p = _offset(xy, -side * (0.5 * float(net.getLane(lid).getWidth()) + 1.0))[-1]  # type: ignore[attr-defined]
                members.append(("way", b.way([b.pt(p[0], p[1], 2.0), b.pt(p[0] + 0.3, p[1] + 0.3, 2.0)],
                                             dict(sign_tags)), "refers"))
            rid = b.new_id()
            b.regelems.append(RegElem(rid, {"type": "regulatory_element", "subtype": "all_way_stop"}, members))
            for lid in inc:
                lane_lanelet_obj[lid].regulatory.append(rid)
            continue
        major, minor = [], []
        for lid in inc:
            pc = primary(lid)
            (major if pc is not None and pc.getState() == "M" else minor).append(lid)
        if not minor or not major:
            continue
        members = [("relation", lane_ll[lid], "right_of_way") for lid in major]
        members += [("relation", lane_ll[lid], "yield") for lid in minor]
        members += [("way", stop_of(lid), "ref_line") for lid in minor]
        if typ == "priority_stop":
            xy = np.asarray(net.getLane(minor[0]).getShape(), dtype=np.float64)[-2:, :2]  # type: ignore[attr-defined]
            p = _offset(xy, -side * 3.0)[-1]
            members.append(("way", b.way([b.pt(p[0], p[1], 2.0), b.pt(p[0] + 0.3, p[1] + 0.3, 2.0)],
                                         dict(sign_tags)), "refers"))
        rid = b.new_id()
        b.regelems.append(RegElem(rid, {"type": "regulatory_element", "subtype": "right_of_way"}, members))
        for lid in major + minor:
            lane_lanelet_obj[lid].regulatory.append(rid)

    # ---- crossings ---------------------------------------------------------------------------------------
    for e in sorted(net.getEdges(withInternal=True), key=lambda e: e.getID()):  # type: ignore[attr-defined]
        if e.getFunction() != "crossing":
            continue
        for ln in e.getLanes():
            xy = _dedupe(np.asarray(ln.getShape(), dtype=np.float64)[:, :2])
            w = float(ln.getWidth())
            left, _ = b.line(_offset(xy, 0.5 * w), {"type": "line_thin", "subtype": "dashed"})
            right, _ = b.line(_offset(xy, -0.5 * w), {"type": "line_thin", "subtype": "dashed"})
            b.lanelets.append(Lanelet(b.new_id(), left, right, {
                "type": "lanelet", "subtype": "crosswalk", "location": "urban", "one_way": "no",
                "participant:pedestrian": "yes"}))

    doc = LaneletDoc(b.points, b.point_ids, b.ways, b.lanelets, b.regelems,
                     _origin_of(net, origin_lat_lon), generator=generator)
    if not intersections:
        raise SumoError(f"{path}: the network has no junctions joining three or more roads")
    signals = SignalGroups(np.array(g_ids, dtype=np.int64), g_tls, np.array(g_link, dtype=np.int64))
    return NetIndex(doc, signals, lane_ll, intersections, area_of, [e.getID() for e in road_edges], warnings)


__all__ = ["NetIndex", "SignalGroups", "convert_net"]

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

from .net2lanelet_base import Conversion, c_node, dedupe, offset_line, valid_ring
from .net2lanelet_regulation import add_right_of_way, add_traffic_lights, extend_lights_upstream
from .osm import Lanelet, LaneletDoc, utm_epsg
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
    cv = Conversion(net, is_lefthand(path))
    road_edges = _road_edges(net, path)
    _add_lanes(cv, road_edges)
    _add_intersections(cv, road_edges)
    _add_connections(cv, road_edges)
    cv.ll_by_id = {ll.id: ll for ll in cv.b.lanelets}
    g_ids, g_tls, g_link = add_traffic_lights(cv)
    extend_lights_upstream(cv, set(g_ids))
    add_right_of_way(cv)
    _add_crossings(cv)
    b = cv.b
    doc = LaneletDoc(b.points, b.point_ids, b.ways, b.lanelets, b.regelems,
                     _origin_of(net, origin_lat_lon), generator=generator)
    if not cv.intersections:
        raise SumoError(f"{path}: the network has no junctions joining three or more roads")
    signals = SignalGroups(np.array(g_ids, dtype=np.int64), g_tls, np.array(g_link, dtype=np.int64))
    return NetIndex(doc, signals, cv.lane_ll, cv.intersections, cv.area_of, [e.getID() for e in road_edges],
                    cv.warnings)


def _is_road(lane: object) -> bool:
    return bool(lane.allows("passenger"))  # type: ignore[attr-defined]


def _road_edges(net: object, path: Path) -> list[object]:
    """The normal edges with at least one road lane, in id order; an error names ``path`` where none is."""
    edges = sorted((e for e in net.getEdges(withInternal=False)), key=lambda e: e.getID())  # type: ignore[attr-defined]
    road_edges = [e for e in edges if e.getFunction() == "" and any(_is_road(ln) for ln in e.getLanes())]
    if not road_edges:
        raise SumoError(f"{path}: the network has no road lanes for cars")
    return road_edges


def _add_lanes(cv: Conversion, road_edges: list[object]) -> None:
    """A ``road`` lanelet per road lane; neighbouring lanes of one edge share the bound between them."""
    pairs = {(e.getFromNode().getID(), e.getToNode().getID()) for e in road_edges}  # type: ignore[attr-defined]
    side, b = cv.side, cv.b
    for e in road_edges:
        lanes = [ln for ln in sorted(e.getLanes(), key=lambda ln: ln.getIndex()) if _is_road(ln)]  # type: ignore[attr-defined]
        shapes = [dedupe(np.asarray(ln.getShape(), dtype=np.float64)[:, :2]) for ln in lanes]
        widths = [float(ln.getWidth()) for ln in lanes]
        bidi = (e.getToNode().getID(), e.getFromNode().getID()) in pairs  # type: ignore[attr-defined]
        # bounds[0] is the kerb's, bounds[-1] the centre side's (SUMO counts lanes from the kerb).
        bounds: list[np.ndarray] = [offset_line(shapes[0], -side * 0.5 * widths[0])]
        for k in range(1, len(lanes)):
            lft = offset_line(shapes[k - 1], side * 0.5 * widths[k - 1])
            rgt = offset_line(shapes[k], -side * 0.5 * widths[k])
            bounds.append(0.5 * (lft + rgt) if len(lft) == len(rgt) else lft)
        bounds.append(offset_line(shapes[-1], side * 0.5 * widths[-1]))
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
            lw, rw = (ways[k], ways[k + 1]) if cv.lefthand else (ways[k + 1], ways[k])
            ll = Lanelet(b.new_id(), lw[0], rw[0], tags)
            b.lanelets.append(ll)
            cv.lane_ll[ln.getID()] = ll.id
            cv.lane_lanelet_obj[ln.getID()] = ll
            cv.lane_starts[ln.getID()] = (lw[1][0], rw[1][0])
            cv.lane_ends[ln.getID()] = (lw[1][-1], rw[1][-1])


def _add_intersections(cv: Conversion, road_edges: list[object]) -> None:
    """An ``intersection_area`` per junction joining at least three roads (see the module docstring)."""
    neighbours: dict[str, set[str]] = {}
    for e in road_edges:
        a, c = e.getFromNode().getID(), e.getToNode().getID()  # type: ignore[attr-defined]
        neighbours.setdefault(a, set()).add(c)
        neighbours.setdefault(c, set()).add(a)
    cv.nodes = sorted(cv.net.getNodes(), key=lambda n: n.getID())  # type: ignore[attr-defined]
    b = cv.b
    for nd in cv.nodes:
        nid = nd.getID()  # type: ignore[attr-defined]
        if nd.getType() not in INTERSECTION_TYPES or len(neighbours.get(nid, ())) < 3:  # type: ignore[attr-defined]
            continue
        shape = np.asarray(nd.getShape(), dtype=np.float64)[:, :2] if nd.getShape() else np.zeros((0, 2))  # type: ignore[attr-defined]
        if len(shape) < 3:
            cv.warnings.append(f"junction {nid}: no junction shape; not an intersection")
            continue
        shape = valid_ring(shape)
        nodes_ = [b.pt(x, y) for x, y in shape]
        cv.area_of[nid] = b.way([*nodes_, nodes_[0]], {"type": "intersection_area", "area": "yes"})
        cv.intersections[nid] = CONTROL_OF_TYPE.get(nd.getType(), "unknown")  # type: ignore[attr-defined]


def _add_connections(cv: Conversion, road_edges: list[object]) -> None:
    """A lanelet per connection between two road lanes, over its internal lane(s)."""
    for e in road_edges:
        for ln in sorted(e.getLanes(), key=lambda ln: ln.getIndex()):  # type: ignore[attr-defined]
            if ln.getID() not in cv.lane_ll:
                continue
            for c in ln.getOutgoing():
                to = c.getToLane()
                if to.getID() not in cv.lane_ll:
                    continue
                cv.conn_of_lane.setdefault(ln.getID(), []).append(c)
    for lid in sorted(cv.conn_of_lane):
        for c in sorted(cv.conn_of_lane[lid], key=lambda c: (c.getToLane().getID(), c.getTLLinkIndex())):  # type: ignore[attr-defined]
            _connection_lanelet(cv, lid, c)


def _via_chain(net: object, c: object, to_id: str) -> list[np.ndarray]:
    """The shapes of connection ``c``'s internal lanes into lane ``to_id`` (a chain through an internal
    junction, at most four)."""
    chain = []
    via = c.getViaLaneID()  # type: ignore[attr-defined]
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
    return chain


def _connection_lanelet(cv: Conversion, lid: str, c: object) -> None:
    """The lanelet of connection ``c`` from lane ``lid``: ``virtual`` bounds from the incoming lanelet's end
    points to the outgoing one's start points, so that Lanelet2's routing graph links them."""
    net, b = cv.net, cv.b
    to_id = c.getToLane().getID()  # type: ignore[attr-defined]
    chain = _via_chain(net, c, to_id)
    p_start = np.asarray(c.getFromLane().getShape()[-1], dtype=np.float64)[:2]  # type: ignore[attr-defined]
    p_end = np.asarray(c.getToLane().getShape()[0], dtype=np.float64)[:2]  # type: ignore[attr-defined]
    center = dedupe(np.concatenate(chain)) if chain else np.stack([p_start, p_end])
    w = float(c.getFromLane().getWidth())  # type: ignore[attr-defined]
    lxy, rxy = offset_line(center, 0.5 * w), offset_line(center, -0.5 * w)
    ls, rs = cv.lane_ends[lid]
    le, re_ = cv.lane_starts[to_id]
    vt = {"type": "virtual"}
    lw = b.way([ls, *[b.pt(x, y) for x, y in lxy[1:-1]], le], dict(vt))
    rw = b.way([rs, *[b.pt(x, y) for x, y in rxy[1:-1]], re_], dict(vt))
    speed = float(net.getLane(c.getViaLaneID()).getSpeed()) if c.getViaLaneID() else \
        float(c.getToLane().getSpeed())  # type: ignore[attr-defined]
    tags = {"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes",
            "participant:vehicle": "yes", "speed_limit": str(max(round(speed * 3.6), 5))}
    jid = c_node(c)
    if jid in cv.area_of:
        turn_of = TURN_OF_DIR_LEFTHAND if cv.lefthand else TURN_OF_DIR
        tags["turn_direction"] = turn_of.get(c.getDirection(), "straight")  # type: ignore[attr-defined]
        tags["intersection_area"] = str(cv.area_of[jid])
    ll = Lanelet(b.new_id(), lw, rw, tags)
    b.lanelets.append(ll)
    cv.conn_ll[(lid, to_id)] = ll.id
    if c.getViaLaneID():  # type: ignore[attr-defined]
        cv.lane_ll.setdefault(c.getViaLaneID(), ll.id)  # type: ignore[attr-defined]


def _add_crossings(cv: Conversion) -> None:
    """A ``crosswalk`` lanelet per crossing lane."""
    b = cv.b
    for e in sorted(cv.net.getEdges(withInternal=True), key=lambda e: e.getID()):  # type: ignore[attr-defined]
        if e.getFunction() != "crossing":
            continue
        for ln in e.getLanes():
            xy = dedupe(np.asarray(ln.getShape(), dtype=np.float64)[:, :2])
            w = float(ln.getWidth())
            left, _ = b.line(offset_line(xy, 0.5 * w), {"type": "line_thin", "subtype": "dashed"})
            right, _ = b.line(offset_line(xy, -0.5 * w), {"type": "line_thin", "subtype": "dashed"})
            b.lanelets.append(Lanelet(b.new_id(), left, right, {
                "type": "lanelet", "subtype": "crosswalk", "location": "urban", "one_way": "no",
                "participant:pedestrian": "yes"}))


__all__ = ["NetIndex", "SignalGroups", "convert_net"]

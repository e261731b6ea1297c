"""The regulatory elements of the SUMO -> Lanelet2 conversion (:mod:`.net2lanelet`): traffic lights (one per
approach edge of a signal group, reaching upstream over split approaches), right of way and all-way stops."""

from __future__ import annotations

import numpy as np

from .net2lanelet_base import Conversion, c_node, offset_line
from .osm import RegElem

UPSTREAM_LIGHT_M = 60.0
"""How far (m) upstream of its stop line a light governs the lanelets of a split approach."""


def add_traffic_lights(cv: Conversion) -> tuple[list[int], list[str], list[int]]:
    """A ``traffic_light`` element per approach edge of each signal group; (group ids, programs, link indices)."""
    net = cv.net
    g_ids: list[int] = []
    g_tls: list[str] = []
    g_link: list[int] = []
    for tls in sorted(net.getTrafficLights(), key=lambda t: t.getID()):  # type: ignore[attr-defined]
        groups = _signal_groups(cv, tls)
        for ks, links in groups:
            conns = [c for k in ks for c in links[k]]
            by_edge: dict[str, list[object]] = {}
            for c in conns:
                by_edge.setdefault(c.getFrom().getID(), []).append(c)  # type: ignore[attr-defined]
            # Lanelet2 allows one stop line per traffic_light element: one element (and one published group,
            # sharing the state) per approach edge of the SUMO signal group.
            for _edge_id, econns in sorted(by_edge.items()):
                rid = _light_element(cv, tls.getID(), ks, econns)
                g_ids.append(rid)
                g_tls.append(tls.getID())
                g_link.append(ks[0])
    return g_ids, g_tls, g_link


def _signal_groups(cv: Conversion, tls: object) -> list[tuple[list[int], dict[int, list[object]]]]:
    """The program's signal groups (link indices whose state is the same in every phase, by first index),
    each with the road connections of its links; none (and a warning) where nothing maps to a road lane."""
    tls_id = tls.getID()  # type: ignore[attr-defined]
    progs = tls.getPrograms()  # type: ignore[attr-defined]
    if not progs:
        cv.warnings.append(f"traffic light {tls_id}: no program; not published")
        return []
    prog = progs[sorted(progs)[0]]
    states = [ph.state for ph in prog.getPhases()]
    # link index -> road connections it controls
    links: dict[int, list[object]] = {}
    for cs in cv.conn_of_lane.values():
        for c in cs:
            if c.getTLSID() == tls_id and c.getTLLinkIndex() >= 0:  # type: ignore[attr-defined]
                links.setdefault(int(c.getTLLinkIndex()), []).append(c)  # type: ignore[attr-defined]
    if not links:
        cv.warnings.append(f"traffic light {tls_id}: no signal group maps to a road lane; not published")
        return []
    columns: dict[str, list[int]] = {}
    for k in sorted(links):
        col = "".join(s[k] if k < len(s) else "O" for s in states)
        columns.setdefault(col, []).append(k)
    return [(ks, links) for ks in sorted(columns.values(), key=lambda ks: ks[0])]


def _light_element(cv: Conversion, tls_id: str, ks: list[int], econns: list[object]) -> int:
    """The ``traffic_light`` element of one approach edge's connections ``econns`` of signal group ``ks``
    (stop line, pole), referenced by those connections and the lanes whose primary movement it is; its id."""
    net, b, lefthand = cv.net, cv.b, cv.lefthand
    in_lanes = sorted({c.getFromLane().getID() for c in econns},  # type: ignore[attr-defined]
                      key=lambda lid: net.getLane(lid).getIndex())  # type: ignore[attr-defined]
    rid = b.new_id()
    ends = [cv.lane_ends[lid] for lid in in_lanes]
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
        cl = cv.conn_ll.get((c.getFromLane().getID(), c.getToLane().getID()))  # type: ignore[attr-defined]
        if cl is not None and rid not in cv.ll_by_id[cl].regulatory:
            cv.ll_by_id[cl].regulatory.append(rid)
    for lid in in_lanes:
        pc = cv.primary(lid)
        if pc is not None and pc.getTLSID() == tls_id and pc.getTLLinkIndex() in ks:  # type: ignore[attr-defined]
            cv.lane_lanelet_obj[lid].regulatory.append(rid)
    return rid


def extend_lights_upstream(cv: Conversion, light_ids: set[int]) -> None:
    """Lights reach upstream over an approach split by a plain node (a turn-lane fork, an OSM way split).

    The lanelets before the last one of an approach are governed by the same light, up to
    :data:`UPSTREAM_LIGHT_M`, as long as they lead only into that lane through a junction that is not an
    intersection.
    """
    # pred_of[L]: lanes whose primary (straight) connection at a plain node leads into L.
    pred_of: dict[str, list[str]] = {}
    for lid, cs in sorted(cv.conn_of_lane.items()):
        if c_node(cs[0]) in cv.intersections:
            continue
        pc = cv.primary(lid)
        if pc is not None:
            pred_of.setdefault(pc.getToLane().getID(), []).append(lid)  # type: ignore[attr-defined]
    # A connection lanelet at a plain node leads into exactly one lane: it carries that lane's lights.
    plain_into: dict[str, list[int]] = {}
    for (src, dst), cl in sorted(cv.conn_ll.items()):
        if c_node(cv.conn_of_lane[src][0]) not in cv.intersections:
            plain_into.setdefault(dst, []).append(cl)
    for lid in sorted(cv.lane_lanelet_obj):
        lights = [r for r in cv.lane_lanelet_obj[lid].regulatory if r in light_ids]
        if lights:
            _spread_upstream(cv, lid, lights, light_ids, pred_of, plain_into)


def _spread_upstream(cv: Conversion, lid: str, lights: list[int], light_ids: set[int],
                     pred_of: dict[str, list[str]], plain_into: dict[str, list[int]]) -> None:
    """Lane ``lid``'s ``lights`` onto the lanelets upstream of it (breadth first, up to UPSTREAM_LIGHT_M)."""
    frontier, dist, seen = [lid], 0.0, {lid}
    while frontier and dist < UPSTREAM_LIGHT_M:
        nxt = []
        for q in frontier:
            for cl in plain_into.get(q, []):
                for r in lights:
                    if r not in cv.ll_by_id[cl].regulatory:
                        cv.ll_by_id[cl].regulatory.append(r)
            for pl in pred_of.get(q, []):
                if pl in seen or any(r in light_ids for r in cv.lane_lanelet_obj[pl].regulatory):
                    continue
                seen.add(pl)
                cv.lane_lanelet_obj[pl].regulatory.extend(lights)
                nxt.append(pl)
        if not nxt:
            break
        dist += min(float(cv.net.getLane(q).getLength()) for q in nxt)  # type: ignore[attr-defined]
        frontier = nxt


_SIGN_TAGS = {"type": "traffic_sign", "subtype": "de206"}


def add_right_of_way(cv: Conversion) -> None:
    """``right_of_way`` elements at priority intersections, ``all_way_stop`` elements at all-way stops."""
    stop_line: dict[str, int] = {}  # incoming lane -> its stop line, made once when first needed
    for nd in cv.nodes:
        nid = nd.getID()  # type: ignore[attr-defined]
        typ = nd.getType()  # type: ignore[attr-defined]
        if nid not in cv.intersections or typ not in ("priority", "priority_stop", "allway_stop"):
            continue
        inc = sorted(ln.getID() for e in nd.getIncoming()  # type: ignore[attr-defined]
                     for ln in e.getLanes() if ln.getID() in cv.lane_lanelet_obj)
        if not inc:
            continue
        if typ == "allway_stop":
            _all_way_stop(cv, inc, stop_line)
        else:
            _priority(cv, typ, inc, stop_line)


def _stop_of(cv: Conversion, stop_line: dict[str, int], lid: str) -> int:
    """The stop line at the end of lane ``lid`` (made on first use)."""
    if lid not in stop_line:
        b = cv.b
        ln = cv.net.getLane(lid)  # type: ignore[attr-defined]
        xy = np.asarray(ln.getShape(), dtype=np.float64)[:, :2]
        w = float(ln.getWidth())
        lft, rgt = offset_line(xy[-2:], 0.5 * w)[-1], offset_line(xy[-2:], -0.5 * w)[-1]
        stop_line[lid] = b.way([b.pt(*lft), b.pt(*rgt)], {"type": "stop_line"})
    return stop_line[lid]


def _all_way_stop(cv: Conversion, inc: list[str], stop_line: dict[str, int]) -> None:
    """One ``all_way_stop`` element: every incoming lanelet yields, with its stop line and a stop sign."""
    net, b = cv.net, cv.b
    members: list[tuple[str, int, str]] = [("relation", cv.lane_ll[lid], "yield") for lid in inc]
    members += [("way", _stop_of(cv, stop_line, lid), "ref_line") for lid in inc]
    for lid in inc:
        xy = np.asarray(net.getLane(lid).getShape(), dtype=np.float64)[-2:, :2]  # type: ignore[attr-defined]
        p = offset_line(xy, -cv.side * (0.5 * float(net.getLane(lid).getWidth()) + 1.0))[-1]  # type: ignore[attr-defined]
        members.append(("way", b.way([b.pt(p[0], p[1], 2.0), b.pt(p[0] + 0.3, p[1] + 0.3, 2.0)],
                                     dict(_SIGN_TAGS)), "refers"))
    rid = b.new_id()
    b.regelems.append(RegElem(rid, {"type": "regulatory_element", "subtype": "all_way_stop"}, members))
    for lid in inc:
        cv.lane_lanelet_obj[lid].regulatory.append(rid)


def _priority(cv: Conversion, typ: str, inc: list[str], stop_line: dict[str, int]) -> None:
    """One ``right_of_way`` element: lanes whose primary connection is major have the right of way, the others
    yield at their stop lines (behind a stop sign at a ``priority_stop``)."""
    b = cv.b
    major, minor = [], []
    for lid in inc:
        pc = cv.primary(lid)
        (major if pc is not None and pc.getState() == "M" else minor).append(lid)  # type: ignore[attr-defined]
    if not minor or not major:
        return
    members = [("relation", cv.lane_ll[lid], "right_of_way") for lid in major]
    members += [("relation", cv.lane_ll[lid], "yield") for lid in minor]
    members += [("way", _stop_of(cv, stop_line, lid), "ref_line") for lid in minor]
    if typ == "priority_stop":
        xy = np.asarray(cv.net.getLane(minor[0]).getShape(), dtype=np.float64)[-2:, :2]  # type: ignore[attr-defined]
        p = offset_line(xy, -cv.side * 3.0)[-1]
        members.append(("way", b.way([b.pt(p[0], p[1], 2.0), b.pt(p[0] + 0.3, p[1] + 0.3, 2.0)],
                                     dict(_SIGN_TAGS)), "refers"))
    rid = b.new_id()
    b.regelems.append(RegElem(rid, {"type": "regulatory_element", "subtype": "right_of_way"}, members))
    for lid in major + minor:
        cv.lane_lanelet_obj[lid].regulatory.append(rid)

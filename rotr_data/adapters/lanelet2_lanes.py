"""Lanelet2 lanelets as canonical lanes (:func:`read_lanes`), their topology (:func:`topology`) and the stop /
yield lines and signal associations of their regulatory elements (:func:`add_regulatory_lines`); the rules are
in the docstring of :mod:`rotr_data.adapters.lanelet2_osm`."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.enums import MarkingType
from rotr_data.geometry.polygon import lane_polygons

LANE_SUBTYPES: dict[str, str] = {
    "road": "vehicle", "highway": "vehicle", "play_street": "vehicle", "emergency_lane": "vehicle",
    "bus_lane": "bus", "bicycle_lane": "bike",
}
"""Lanelet subtype -> canonical lane_type; crosswalk lanelets go to the crosswalks table."""
_ROAD_TYPES = ("vehicle", "bus")
_MARKING_SUBTYPES = {
    "solid": MarkingType.SOLID, "dashed": MarkingType.DASHED, "solid_solid": MarkingType.DOUBLE_SOLID,
    "solid_dashed": MarkingType.SOLID_DASHED, "dashed_solid": MarkingType.DASHED_SOLID,
}
_STOP_SIGNS = ("de206", "usr1-1", "stop")
_CONTROLLING = ("traffic_light", "right_of_way", "all_way_stop")


def _xyz(ls: Iterable[Any]) -> np.ndarray:
    a = np.array([[p.x, p.y, p.z] for p in ls], dtype=np.float64)
    return a.reshape(-1, 3)


def _marking(ls: Any) -> tuple[str, str]:
    """(MarkingType value, source "type:subtype") of a lanelet bound (oriented as the lanelet uses it)."""
    typ, sub = _attr(ls, "type"), _attr(ls, "subtype")
    source = f"{typ}:{sub}" if sub else typ
    if typ in ("line_thin", "line_thick"):
        mt = _MARKING_SUBTYPES.get(sub, MarkingType.UNKNOWN)
        if ls.inverted() and mt in (MarkingType.SOLID_DASHED, MarkingType.DASHED_SOLID):
            mt = MarkingType.DASHED_SOLID if mt is MarkingType.SOLID_DASHED else MarkingType.SOLID_DASHED
    elif typ == "virtual":
        mt = MarkingType.VIRTUAL
    elif typ in ("road_border", "curbstone"):
        mt = MarkingType.CURB
    else:
        mt = MarkingType.UNKNOWN
    return mt.value, source


def _attr(el: Any, key: str, default: str = "") -> str:
    attrs = el.attributes
    if key not in attrs:  # lanelet2's AttributeMap has no .get()
        return default
    return str(attrs[key])


def _param(params: Any, role: str) -> list[Any]:
    """Members of a regulatory element with ``role`` (lanelet2's RuleParameterMap has no .get())."""
    return list(params[role]) if role in params else []


@dataclass
class _Lane:
    lid: str
    ll: Any
    lane_type: str
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    footprint: Polygon
    reg_ids: list[int]
    reg_subtypes: set[str]

    @cached_property
    def point_ids(self) -> frozenset[int]:
        """Ids of the points of both bounds (only the clustered intersection derivation needs them)."""
        return frozenset(p.id for p in self.ll.leftBound) | frozenset(p.id for p in self.ll.rightBound)


def _nearest_lines(ends: np.ndarray, lines: dict[str, np.ndarray]) -> list[str | None]:
    """For each centreline end (``(N, >=2)``), the id of the nearest of ``lines`` (ties: the smallest id as a
    string), None when there are no lines: one vectorized distance call per line."""
    if not lines or not len(ends):
        return [None] * len(ends)
    keys = sorted(lines)
    pts = shapely.points(np.asarray(ends, dtype=np.float64).reshape(len(ends), -1)[:, :2])
    dist = np.empty((len(keys), len(ends)))
    for k, key in enumerate(keys):
        line = lines[key]
        if len(line) > 1:
            dist[k] = shapely.distance(shapely.LineString(line[:, :2]), pts)
        else:  # one point: its planar distance as numpy computes it for one pair
            dist[k] = [float(np.linalg.norm(line[0, :2] - e[:2])) for e in ends]
    return [keys[i] for i in np.argmin(dist, axis=0).tolist()]


def _packed(polylines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Polylines ``(N_i, 3)`` as (points, offsets) for :meth:`MapBuilder.add_lanes`."""
    off = np.zeros(len(polylines) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in polylines], out=off[1:])
    return (np.concatenate(polylines) if off[-1] else np.zeros((0, 3))), off


def read_lanes(lmap: Any) -> tuple[dict[str, _Lane], list[tuple[str, Any]]]:
    """The road / bus / bicycle lanelets by id (ascending), and the crosswalk lanelets as (id, lanelet)."""
    lanes: dict[str, _Lane] = {}
    crosswalks: list[tuple[str, Any]] = []
    picked: list[tuple[Any, str, np.ndarray, np.ndarray]] = []  # (lanelet, lane_type, left, right)
    for ll in sorted(lmap.laneletLayer, key=lambda x: x.id):
        sub = _attr(ll, "subtype", "road")
        if sub == "crosswalk":
            crosswalks.append((str(ll.id), ll))
            continue
        if sub not in LANE_SUBTYPES:
            continue
        picked.append((ll, LANE_SUBTYPES[sub], _xyz(ll.leftBound), _xyz(ll.rightBound)))
    # All footprints in one shapely call (the per-lane constructor dominated this loop).
    footprints = lane_polygons([p[2] for p in picked], [p[3] for p in picked])
    for (ll, lane_type, left, right), footprint in zip(picked, footprints):
        regs = sorted(ll.regulatoryElements, key=lambda r: r.id)
        lanes[str(ll.id)] = _Lane(
            lid=str(ll.id), ll=ll, lane_type=lane_type, centerline=_xyz(ll.centerline), left=left, right=right,
            footprint=footprint, reg_ids=[r.id for r in regs], reg_subtypes={_attr(r, "subtype") for r in regs},
        )
    return lanes, crosswalks


_Links = dict[str, set[str]]


def _symmetric_neighbours(lanes: dict[str, _Lane], lefts: _Links, rights: _Links,
                          by_bound: dict[tuple[int, bool], list[tuple[str, str]]]) -> None:
    for entries in by_bound.values():
        # Same way in the same orientation: one lanelet's left bound is the other's right bound.
        for side_a, a in entries:
            for side_b, b in entries:
                if side_a == "left" and side_b == "right" and a != b:
                    lefts[a].add(b)
                    rights[b].add(a)
    for a in lanes:  # neighbour relations are symmetric; the routing graph may report only one side
        for b in list(lefts[a]):
            if b in rights:
                rights[b].add(a)
        for b in list(rights[a]):
            if b in lefts:
                lefts[b].add(a)


def topology(lanes: dict[str, _Lane], graph: Any) -> tuple[_Links, _Links, _Links, _Links]:
    """(successors, predecessors, left neighbours, right neighbours) per lane: the routing graph united with
    the geometric criterion (bicycle lanelets are not routable)."""
    start_key: dict[tuple[int, int], list[str]] = {}
    for lid, L in lanes.items():
        start_key.setdefault((L.ll.leftBound[0].id, L.ll.rightBound[0].id), []).append(lid)
    succ: _Links = {lid: set() for lid in lanes}
    pred: _Links = {lid: set() for lid in lanes}
    lefts: _Links = {lid: set() for lid in lanes}
    rights: _Links = {lid: set() for lid in lanes}
    by_bound: dict[tuple[int, bool], list[tuple[str, str]]] = {}
    for lid, L in lanes.items():
        for nxt in graph.following(L.ll):
            succ[lid].add(str(nxt.id))
        for nxt in start_key.get((L.ll.leftBound[-1].id, L.ll.rightBound[-1].id), []):
            succ[lid].add(nxt)
        for getter, dest in ((graph.lefts, lefts), (graph.adjacentLefts, lefts),
                             (graph.rights, rights), (graph.adjacentRights, rights)):
            dest[lid].update(str(x.id) for x in getter(L.ll))
        by_bound.setdefault((L.ll.leftBound.id, L.ll.leftBound.inverted()), []).append(("left", lid))
        by_bound.setdefault((L.ll.rightBound.id, L.ll.rightBound.inverted()), []).append(("right", lid))
    _symmetric_neighbours(lanes, lefts, rights, by_bound)
    for lid in lanes:
        succ[lid] = {s for s in succ[lid] if s in lanes and s != lid}
        for s in succ[lid]:
            pred[s].add(lid)
    return succ, pred, lefts, rights


def _regulatory_rows(
    lmap: Any, lanes: dict[str, _Lane]
) -> tuple[dict[str, dict[str, Any]], list[tuple[str, str, str | None]]]:
    """Road line rows (by line id) and traffic light lane rows (signal, lane, stop line) of the regulatory
    elements, in element id order."""
    regs = {r.id: r for r in lmap.regulatoryElementLayer}
    lanes_of_reg: dict[int, list[str]] = {}
    for lid, L in lanes.items():
        for rid in L.reg_ids:
            lanes_of_reg.setdefault(rid, []).append(lid)
    line_rows: dict[str, dict[str, Any]] = {}
    tl_rows: list[tuple[str, str, str | None]] = []
    for rid in sorted(regs):
        r = regs[rid]
        sub = _attr(r, "subtype")
        params = r.parameters
        ref_lines = {str(ls.id): _xyz(ls) for ls in (_param(params, "ref_line"))}
        if sub not in _CONTROLLING or not ref_lines:
            if sub == "traffic_light":
                tl_rows.extend((str(rid), lid, None) for lid in lanes_of_reg.get(rid, []))
            continue
        if sub == "right_of_way":
            refers = _param(params, "refers")
            is_stop = any(_attr(s, "subtype").lower() in _STOP_SIGNS for s in refers)
            kind = "stop" if is_stop else "yield"
            governed = [str(x.id) for x in _param(params, "yield") if str(x.id) in lanes]
        else:
            kind = "stop"
            governed = lanes_of_reg.get(rid, [])
        assign: dict[str, list[str]] = {k: [] for k in ref_lines}
        nearest = _nearest_lines(np.array([lanes[lid].centerline[-1] for lid in governed]).reshape(-1, 3), ref_lines)
        for lid, k in zip(governed, nearest):
            if k is not None:
                assign[k].append(lid)
            if sub == "traffic_light":
                tl_rows.append((str(rid), lid, k))
        for k, pts in ref_lines.items():
            row = line_rows.setdefault(k, dict(kind=kind, polyline=pts, lane_ids=set(), regulatory_id=str(rid)))
            if kind == "stop":
                row["kind"] = "stop"
            row["lane_ids"].update(assign[k])
    return line_rows, tl_rows


def add_regulatory_lines(bldr: MapBuilder, lmap: Any, lanes: dict[str, _Lane]) -> None:
    """Stop / yield lines of the regulatory elements and the free ``stop_line`` ways (lanes ending within 2 m),
    and the traffic light lane associations."""
    line_rows, tl_rows = _regulatory_rows(lmap, lanes)
    lane_ids = list(lanes)
    ends = shapely.points(np.array([L.centerline[-1, :2] for L in lanes.values()]).reshape(-1, 2))
    is_road = np.array([L.lane_type in _ROAD_TYPES for L in lanes.values()], dtype=bool)
    for ls in sorted(lmap.lineStringLayer, key=lambda x: x.id):
        if _attr(ls, "type") != "stop_line" or str(ls.id) in line_rows or len(ls) < 2:
            continue
        pts = _xyz(ls)
        near_lane = (shapely.distance(shapely.LineString(pts[:, :2]), ends) <= 2.0) & is_road
        near = {lane_ids[i] for i in np.flatnonzero(near_lane).tolist()}
        line_rows[str(ls.id)] = dict(kind="stop", polyline=pts, lane_ids=near, regulatory_id=None)
    for k in sorted(line_rows, key=int):
        row = line_rows[k]
        bldr.add_road_line(k, row["kind"], row["polyline"], sorted(row["lane_ids"], key=int), row["regulatory_id"])
    for sig, lid, stop in sorted(set(tl_rows), key=lambda t: (int(t[0]), int(t[1]))):
        bldr.add_traffic_light_lane(sig, lid, stop)


__all__ = ["LANE_SUBTYPES", "add_regulatory_lines", "read_lanes", "topology"]

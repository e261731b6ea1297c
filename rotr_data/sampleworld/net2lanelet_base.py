"""What the stages of the SUMO -> Lanelet2 conversion (:mod:`.net2lanelet`) share: polyline geometry, the
builder that hands out OSM ids in creation order, and the conversion's running state."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from .osm import Lanelet, RegElem, Way


def offset_line(xy: np.ndarray, d: float) -> np.ndarray:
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


def valid_ring(xy: np.ndarray) -> np.ndarray:
    """A simple polygon ring (open, counter-clockwise) for a junction shape; SUMO's shapes of oddly angled
    junctions can self-intersect, and then their convex hull stands in."""
    poly = shapely.Polygon(xy)
    if not poly.is_valid or poly.area <= 0:
        poly = shapely.convex_hull(shapely.MultiPoint(xy))
    poly = shapely.geometry.polygon.orient(poly, 1.0)
    ring = np.asarray(poly.exterior.coords)[:-1, :2]
    return dedupe(ring) if len(ring) > 3 else ring


def dedupe(xy: np.ndarray) -> np.ndarray:
    keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 0.05]
    out = xy[keep]
    return out if len(out) >= 2 else xy[[0, -1]]


class MapBuilder:
    """The map's primitives, with one OSM id space handed out in creation order (the ids are byte-pinned)."""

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


@dataclass
class Conversion:
    """A network being converted: the map so far and the SUMO -> map indexes that later stages read.

    ``net`` is the sumolib network; ``side`` is +1 where lane 0 is the rightmost (the kerb on the right),
    -1 in left-hand traffic.
    """

    net: object
    lefthand: bool
    b: MapBuilder = field(default_factory=MapBuilder)
    warnings: list[str] = field(default_factory=list)
    lane_ll: dict[str, int] = field(default_factory=dict)
    """SUMO lane id (and first internal lane of a connection) -> lanelet id."""
    lane_ends: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Normal lane -> (left end node, right end node) of its lanelet's bounds."""
    lane_starts: dict[str, tuple[int, int]] = field(default_factory=dict)
    lane_lanelet_obj: dict[str, Lanelet] = field(default_factory=dict)
    nodes: list[object] = field(default_factory=list)
    """The net's junctions in id order."""
    intersections: dict[str, str] = field(default_factory=dict)
    area_of: dict[str, int] = field(default_factory=dict)
    conn_ll: dict[tuple[str, str], int] = field(default_factory=dict)
    """(from lane, to lane) -> connection lanelet id."""
    conn_of_lane: dict[str, list[object]] = field(default_factory=dict)
    """Normal road lane -> its connections into road lanes."""
    ll_by_id: dict[int, Lanelet] = field(default_factory=dict)
    """Lanelet id -> lanelet, of the road and connection lanelets."""

    @property
    def side(self) -> float:
        return -1.0 if self.lefthand else 1.0

    def primary(self, lid: str) -> object | None:
        """The primary connection of lane ``lid``: straight, else the lowest link index."""
        cs = self.conn_of_lane.get(lid, [])
        if not cs:
            return None
        straight = [c for c in cs if c.getDirection() == "s"]  # type: ignore[attr-defined]
        return min(straight or cs, key=lambda c: (c.getTLLinkIndex(), c.getToLane().getID()))  # type: ignore[attr-defined]


def c_node(c: object) -> str:
    """The junction a connection crosses."""
    return c.getFrom().getToNode().getID()  # type: ignore[attr-defined]

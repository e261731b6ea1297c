"""Lanelet2 OSM maps -> canonical map.

Loading
    The map is loaded with ``lanelet2.io.loadRobust`` and a ``UtmProjector`` about ``origin`` (default:
    the mean node lat/lon rounded to 3 decimals). lanelet2 subtracts the origin's UTM coordinates in the
    origin's zone, so ``x = E - E0, y = N - N0`` with ``(E0, N0)`` the pyproj ``EPSG:326zz``/``327zz``
    coordinates of the origin; that is what ``MapMeta.projection`` records. z is the node ``ele`` (0 when
    absent). When the nodes carry Autoware ``local_x``/``local_y`` tags, those are used instead
    (``Projection(kind="local_xy")``); z then comes from ``ele``/``local_z`` when present.

Before loading, the XML is pre-scanned (``xml.etree``) for dangling references:
    * a way referencing a missing node, a lanelet whose ``left``/``right`` way is missing (or that has
      not exactly one of each), a lanelet without a left/right member -> :class:`MapError` naming the ids;
    * a member of a regulatory element / multipolygon / other relation that is missing, or a lanelet's
      ``regulatory_element`` membership pointing to a missing relation -> the member is dropped and a
      counted warning goes to ``MapMeta.warnings`` (unambiguous repair);
    * an ``intersection_area`` way that is not closed -> closed (warning); one that self-intersects ->
      ``shapely.make_valid``, accepted only if that gives one polygon (warning), else :class:`MapError`.
    Remaining ``loadRobust`` errors are raised as :class:`MapError` (their text names the element id).

Tables
    * lanes: lanelets with subtype road, highway, play_street, emergency_lane (``vehicle``), bus_lane
      (``bus``), bicycle_lane (``bike``). walkway / stairs / rail / other subtypes are not lanes.
      Centreline = ``lanelet.centerline``; markings from the boundary line type (``line_thin`` /
      ``line_thick`` + solid / dashed / solid_dashed / dashed_solid / solid_solid; ``virtual`` -> virtual;
      ``road_border`` / ``curbstone`` -> curb; else unknown), source kept as ``"type:subtype"``. A bound
      stored against the lanelet direction swaps solid_dashed / dashed_solid (these are relative to the
      way direction). Successors / predecessors: vehicle routing graph (Germany rules) united with
      lanelet2's own geometric criterion (end points of both bounds == start points of the next) so that
      bicycle lanelets, which are not routable for vehicles, still get topology. Neighbours: routing graph
      ``lefts``/``adjacentLefts`` (and right) united with "shares the bound in the same orientation".
      ``turn_direction`` tag; speed limit from the traffic rules when the lanelet has a speed_limit
      regulatory element, else NaN.
    * crosswalks: crosswalk lanelets, polygon ``left + reversed(right)``.
    * road_lines: ``ref_line`` of traffic_light and all_way_stop elements -> ``stop``; ``ref_line`` of a
      right_of_way element -> ``yield`` (it is where the yield lanelets wait), unless the element also
      refers to a stop sign (de206 / us R1-1 ``stop``) -> ``stop``. A line used by several elements is
      ``stop`` if any says so. Other ``stop_line`` ways -> ``stop`` with the lanes whose centreline ends
      within 2 m. lane_ids: the lanelets of the element (yield lanelets for right_of_way) whose
      centreline end is nearest to that line.
    * traffic_light_lanes: every lanelet that references a traffic_light element; stop_line_id = the
      element's ref_line nearest to the lanelet's centreline end.
    * drivable_areas: ``unary_union`` of the footprints of vehicle/bus lanes, one row per resulting
      polygon exterior (holes dropped), ids ``da_<k>`` largest first.
    * intersections: see :func:`derive_intersections`.
"""

from __future__ import annotations

import math
import pyexpat
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import lanelet2
import numpy as np
import pyproj
import shapely
from lanelet2 import traffic_rules
from lanelet2.io import Origin
from lanelet2.projection import UtmProjector
from shapely.geometry import Polygon

from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.enums import IntersectionControl, IntersectionDerivation, MarkingType, TurnDirection
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.store import MapMeta, Projection, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError, MapError
from rotr_data.geometry.polygon import exterior_ccw, fractions_inside, lane_polygons, polygons_of
from rotr_data.maps.intersections import cluster_geometries, merge_polygons, smallest_id

SOURCE_TYPE = "lanelet2_osm"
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
_TURNS = {"straight": TurnDirection.STRAIGHT, "left": TurnDirection.LEFT, "right": TurnDirection.RIGHT,
          "uturn": TurnDirection.UTURN, "u_turn": TurnDirection.UTURN}
_STOP_SIGNS = ("de206", "usr1-1", "stop")
_CONTROLLING = ("traffic_light", "right_of_way", "all_way_stop")

# Junction clustering parameters (m); see derive_intersections.
APPROACH_RADIUS_M = 3.0
APPROACH_REACH_M = 10.0
CLUSTER_GAP_M = 2.0
MIN_CROSSING_OVERLAP_M2 = 1.0
MEMBER_FRACTION = 0.5
_QUAD_SEGS = 16
"""Segments per quarter circle of the round buffers: ``BaseGeometry.buffer``'s default (the vectorized
``shapely.buffer`` defaults to 8, which gives other polygons)."""


# ---------------------------------------------------------------------------------------- pre-scan
@dataclass
class _Scan:
    """What the XML pre-scan learnt: origin candidates, local_xy use and intersection_area ways."""

    mean_latlon: tuple[float, float] | None
    local_xy: bool
    intersection_areas: dict[int, list[int]] = field(default_factory=dict)
    """intersection_area way id -> node ids (closed: first == last)."""
    warnings: list[str] = field(default_factory=list)
    repaired_xml: bytes | None = None


def _tags(el: ET.Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in el.findall("tag")}


def _int(el: ET.Element, key: str, path: Path) -> int:
    """An integer attribute (id, ref), or MapError naming the element."""
    v = el.get(key)
    try:
        return int(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise MapError(f"{path}: {el.tag} {el.get('id', '?')!s}: attribute {key}={v!r} is not an integer") from None


def _finite(el: ET.Element, key: str, value: str | None, path: Path) -> float:
    try:
        x = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        x = float("nan")
    if not np.isfinite(x):
        raise MapError(f"{path}: {el.tag} {el.get('id', '?')}: {key}={value!r} is not a finite number")
    return x


class _NeedsFullScanError(Exception):
    """The quick pre-scan met something that the full pre-scan must report or repair."""


def _prescan(path: Path) -> _Scan:
    """Parse the OSM XML, raise on unrepairable dangling references, repair the rest (see module doc).

    A map without defects (the usual case) is checked by :func:`_prescan_clean` in one expat pass and a few
    bulk checks; a map with any defect goes through :func:`_prescan_full` on the ``xml.etree`` tree, one
    element at a time, which names the first bad element and repairs what it can.
    """
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot parse OSM XML: {exc}") from None
    try:
        return _prescan_clean(data)
    except (_NeedsFullScanError, ValueError, TypeError, OverflowError, LookupError, pyexpat.ExpatError):
        pass
    try:
        tree = ET.parse(path)
    except (OSError, ET.ParseError, LookupError, ValueError) as exc:  # LookupError: unknown XML encoding
        raise InputError(f"{path}: cannot parse OSM XML: {exc}") from None
    return _prescan_full(path, tree.getroot())


_Record = list[Any]
"""One OSM element of :func:`_osm_records`: ``[kind, id, ...]``, its tags last (dict, the last value of a key wins)."""


def _osm_records(data: bytes) -> tuple[list[_Record], list[_Record], list[_Record]]:
    """The nodes ``[kind, id, lat, lon, tags]``, ways ``[kind, id, nd refs, tags]`` and relations ``[kind, id,
    members (type, ref, role), tags]`` of an OSM document, in document order, attribute values as strings (None
    when absent), from one expat pass without building a tree.

    They are what ``xml.etree`` gives for ``root.iter("node")`` etc. and their ``tag`` / ``nd`` / ``member``
    children: elements are matched anywhere by their plain name (the namespace separator makes a namespaced
    name another name, as in ``xml.etree``), children only directly below their element.
    """
    nodes: list[_Record] = []
    ways: list[_Record] = []
    rels: list[_Record] = []
    stack: list[_Record | None] = []  # per open element: its record, None for the other elements
    push, pop = stack.append, stack.pop

    def start(name: str, attrs: dict[str, str]) -> None:
        if name == "tag":
            if stack and (parent := stack[-1]) is not None:
                parent[-1][attrs.get("k", "")] = attrs.get("v", "")
            push(None)
        elif name == "nd":
            if stack and (parent := stack[-1]) is not None and parent[0] == "way":
                parent[2].append(attrs.get("ref"))
            push(None)
        elif name == "member":
            if stack and (parent := stack[-1]) is not None and parent[0] == "relation":
                parent[2].append((attrs.get("type"), attrs.get("ref"), attrs.get("role")))
            push(None)
        elif name == "node":
            rec = ["node", attrs.get("id"), attrs.get("lat"), attrs.get("lon"), {}]
            nodes.append(rec)
            push(rec)
        elif name == "way":
            rec = ["way", attrs.get("id"), [], {}]
            ways.append(rec)
            push(rec)
        elif name == "relation":
            rec = ["relation", attrs.get("id"), [], {}]
            rels.append(rec)
            push(rec)
        else:
            push(None)

    parser = pyexpat.ParserCreate(namespace_separator="}")  # xml.etree's separator
    parser.StartElementHandler = start
    parser.EndElementHandler = lambda name: pop()
    parser.Parse(data, True)
    return nodes, ways, rels


def _prescan_clean(data: bytes) -> _Scan:
    """What :func:`_prescan_full` returns for a map it neither rejects nor repairs, computed from one expat pass
    (:func:`_osm_records`) and bulk checks (``map(int, ...)``, ``map(float, ...)``, set tests) instead of
    per-element checks on a tree; raises :class:`_NeedsFullScanError` (or the ``ValueError`` / ``TypeError`` of
    a bad number, or expat's error) as soon as anything would make :func:`_prescan_full` raise, warn or modify
    the tree. A document with a DTD goes to the full scan (entities and default attributes are the tree
    parser's business)."""
    if b"<!DOCTYPE" in data:
        raise _NeedsFullScanError
    node_el, way_el, rel_el = _osm_records(data)
    # int()/float() of the attribute strings, as _int/_finite do; a bad one raises here (-> the full scan).
    nodes = dict(zip(map(int, [n[1] for n in node_el]), node_el))
    ways = dict(zip(map(int, [w[1] for w in way_el]), way_el))
    rels = dict(zip(map(int, [r[1] for r in rel_el]), rel_el))
    node_list = list(nodes.values())
    lat_s = [n[2] for n in node_list]
    lon_s = [n[3] for n in node_list]
    lats = np.array(list(map(float, [v for v in lat_s if v is not None])), dtype=np.float64)
    lons = np.array(list(map(float, [v for v in lon_s if v is not None])), dtype=np.float64)
    if not (np.isfinite(lats).all() and np.isfinite(lons).all()):
        raise _NeedsFullScanError
    node_tags = [n[4] for n in node_list]
    values = [tg[k] for tg in node_tags for k in ("local_x", "local_y", "local_z", "ele") if k in tg]
    if not np.isfinite(np.array(list(map(float, values)), dtype=np.float64)).all():
        raise _NeedsFullScanError
    if (len(lats) and np.abs(lats).max() > 90) or (len(lons) and np.abs(lons).max() > 180):
        raise _NeedsFullScanError
    n_local = sum(1 for tg in node_tags if "local_x" in tg and "local_y" in tg)
    if 0 < n_local < len(nodes) or (n_local == 0 and len(lats) < len(nodes)):
        raise _NeedsFullScanError
    mean = (float(np.mean(lats)), float(np.mean(lons))) if len(lats) else None

    way_refs = {wid: list(map(int, w[2])) for wid, w in ways.items()}
    if not nodes.keys() >= {r for refs in way_refs.values() for r in refs}:
        raise _NeedsFullScanError
    pools: dict[str, dict[int, _Record]] = {"node": nodes, "way": ways, "relation": rels}
    for rel in rels.values():
        members = rel[2]
        refs = list(map(int, [m[1] for m in members]))
        if rel[3].get("type", "") == "lanelet":
            roles = [m[2] for m in members]
            for role in ("left", "right"):
                if roles.count(role) != 1:
                    raise _NeedsFullScanError
                k = roles.index(role)
                if members[k][0] != "way" or refs[k] not in ways or len(way_refs[refs[k]]) < 2:
                    raise _NeedsFullScanError
            if any(ref not in pools.get(m[0] or "", {}) for m, ref, role in zip(members, refs, roles)
                   if role not in ("left", "right")):
                raise _NeedsFullScanError
        elif any(ref not in pools.get(m[0] or "", {}) for m, ref in zip(members, refs)):
            raise _NeedsFullScanError

    areas: dict[int, list[int]] = {}
    for wid in sorted(ways):
        if ways[wid][3].get("type") != "intersection_area":
            continue
        refs = way_refs[wid]
        if len(set(refs)) < 3 or refs[0] != refs[-1]:
            raise _NeedsFullScanError
        areas[wid] = refs
    return _Scan(mean_latlon=mean, local_xy=n_local > 0, intersection_areas=areas)


def _prescan_full(path: Path, root: ET.Element) -> _Scan:
    """The pre-scan element by element: raises naming the first bad element, repairs and counts the rest."""
    nodes = {_int(n, "id", path): n for n in root.iter("node")}
    ways = {_int(w, "id", path): w for w in root.iter("way")}
    rels = {_int(r, "id", path): r for r in root.iter("relation")}
    warnings: list[str] = []
    modified = False

    # Numbers are checked here, naming the node, rather than failing later inside lanelet2 or numpy.
    lats = [_finite(n, "lat", n.get("lat"), path) for n in nodes.values() if n.get("lat") is not None]
    lons = [_finite(n, "lon", n.get("lon"), path) for n in nodes.values() if n.get("lon") is not None]
    for n in nodes.values():
        tags = _tags(n)
        for key in ("local_x", "local_y", "local_z", "ele"):
            if key in tags:
                _finite(n, key, tags[key], path)
    if (lats and max(abs(x) for x in lats) > 90) or (lons and max(abs(x) for x in lons) > 180):
        raise MapError(f"{path}: node latitudes/longitudes outside [-90, 90] x [-180, 180]")
    mean = (float(np.mean(lats)), float(np.mean(lons))) if lats else None
    n_local = sum(1 for n in nodes.values() if {"local_x", "local_y"} <= _tags(n).keys())
    if 0 < n_local < len(nodes):
        bad = min(i for i, n in nodes.items() if not {"local_x", "local_y"} <= _tags(n).keys())
        raise MapError(f"{path}: {n_local} of {len(nodes)} nodes have local_x/local_y, node {bad} has not")
    if n_local == 0 and len(lats) < len(nodes):
        bad = min(i for i, n in nodes.items() if n.get("lat") is None or n.get("lon") is None)
        raise MapError(f"{path}: node {bad} has no lat/lon")

    for wid in sorted(ways):
        for nd in ways[wid].findall("nd"):
            ref = _int(nd, "ref", path)
            if ref not in nodes:
                raise MapError(f"{path}: way {wid} references missing node {ref}")

    dropped: dict[str, int] = {}
    for rid in sorted(rels):
        rel = rels[rid]
        rtype = _tags(rel).get("type", "")
        if rtype == "lanelet":
            for role in ("left", "right"):
                mem = [m for m in rel.findall("member") if m.get("role") == role]
                if len(mem) != 1:
                    raise MapError(f"{path}: lanelet {rid} has {len(mem)} '{role}' members, expected 1")
                ref = _int(mem[0], "ref", path)
                if mem[0].get("type") != "way" or ref not in ways:
                    raise MapError(f"{path}: lanelet {rid}: {role} way {ref} is missing")
                if len(ways[ref].findall("nd")) < 2:
                    raise MapError(f"{path}: lanelet {rid}: {role} way {ref} has fewer than 2 nodes")
        for m in list(rel.findall("member")):
            ref, mtype = _int(m, "ref", path), m.get("type")
            if rtype == "lanelet" and m.get("role") in ("left", "right"):
                continue
            pool = {"node": nodes, "way": ways, "relation": rels}.get(mtype or "", {})
            if ref not in pool:
                rel.remove(m)
                modified = True
                key = f"{rtype or 'relation'} members"
                dropped[key] = dropped.get(key, 0) + 1
    for key, count in sorted(dropped.items()):
        warnings.append(f"{count} {key} referencing missing elements dropped")

    areas: dict[int, list[int]] = {}
    n_closed = 0
    for wid in sorted(ways):
        w = ways[wid]
        if _tags(w).get("type") != "intersection_area":
            continue
        refs = [_int(nd, "ref", path) for nd in w.findall("nd")]
        if len(set(refs)) < 3:
            raise MapError(f"{path}: intersection_area way {wid} has fewer than 3 distinct nodes")
        if refs[0] != refs[-1]:
            refs.append(refs[0])
            n_closed += 1
        areas[wid] = refs
    if n_closed:
        warnings.append(f"{n_closed} unclosed intersection_area ways closed")
    repaired = ET.tostring(root, encoding="utf-8", xml_declaration=True) if modified else None
    return _Scan(mean_latlon=mean, local_xy=n_local > 0, intersection_areas=areas, warnings=warnings,
                 repaired_xml=repaired)


def utm_crs(lat: float, lon: float) -> str:
    """EPSG code of the WGS84 UTM zone containing (lat, lon), e.g. ``EPSG:32632``."""
    zone = math.floor((lon + 180.0) / 6.0) % 60 + 1
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


def _load(path: Path, scan: _Scan, origin: tuple[float, float]) -> lanelet2.core.LaneletMap:
    projector = UtmProjector(Origin(origin[0], origin[1]))
    if scan.repaired_xml is not None:
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / path.name
            p.write_bytes(scan.repaired_xml)
            lmap, errors = lanelet2.io.loadRobust(str(p), projector)
    else:
        lmap, errors = lanelet2.io.loadRobust(str(path), projector)
    if errors:
        raise MapError(f"{path}: lanelet2 could not load {len(errors)} element(s): " + "; ".join(errors[:5]))
    return lmap


# ---------------------------------------------------------------------------------------- helpers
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


PROJECTOR_INFO = "map_projector_info.yaml"
ANCHOR_TOLERANCE_M = 0.5
"""Largest deviation of a node's (projected lat/lon - local_x/local_y) from the map's median shift for
the nodes' lat/lon to anchor the local frame."""


def _declared_origin(path: Path) -> tuple[float, float] | None:
    """The ``map_origin`` of an Autoware ``map_projector_info.yaml`` beside the map (LocalCartesianUTM)."""
    import yaml

    p = path.with_name(PROJECTOR_INFO)
    if not p.is_file():
        return None
    try:
        doc = yaml.safe_load(p.read_text())
        if doc.get("projector_type") not in ("LocalCartesianUTM", "LocalCartesian"):
            return None
        o = doc["map_origin"]
        lat, lon = float(o["latitude"]), float(o["longitude"])
    except (OSError, yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{p}: unreadable map projector info: {exc}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise InputError(f"{p}: map_origin ({lat}, {lon}) is not a valid latitude/longitude")
    return lat, lon


def _local_frame(path: Path, origin: tuple[float, float], shift: np.ndarray, frame_id: str | None
                 ) -> tuple[Projection, str, str]:
    """Projection, frame name and an optional warning for a map in its own ``local_x``/``local_y`` frame.

    The frame is anchored to UTM (``Projection.crs`` + ``origin_easting_m``/``origin_northing_m``: local =
    UTM - origin), so that maps of one place unify whatever their file names, from, in this order:

    1. an Autoware ``map_projector_info.yaml`` beside the map (``LocalCartesianUTM`` with ``map_origin``:
       the declared origin);
    2. the nodes' own lat/lon, when (projected lat/lon - local x/y) is one constant shift within
       :data:`ANCHOR_TOLERANCE_M` (a map whose lat/lon are placeholders is not anchored).

    ``frame_id`` (``ingest.map_frame_id``) declares the identity of an unanchored local frame; without
    one, the frame is named after the file and only compares equal to itself.
    """
    crs = utm_crs(*origin)
    tf = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    e0, n0 = tf.transform(origin[1], origin[0])
    declared = _declared_origin(path)
    note = ""
    anchor: tuple[float, float, float, float] | None = None  # lat, lon, easting, northing
    fit = None
    if len(shift):
        med = np.median(shift, axis=0)
        if np.abs(shift - med).max() <= ANCHOR_TOLERANCE_M:
            fit = (float(e0 + med[0]), float(n0 + med[1]))
    if declared is not None:
        crs = utm_crs(*declared)
        tf = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        de, dn = tf.transform(declared[1], declared[0])
        anchor = (declared[0], declared[1], float(de), float(dn))
        if fit is not None and utm_crs(*origin) == crs and max(abs(fit[0] - de), abs(fit[1] - dn)) > 1.0:
            note = (f"{PROJECTOR_INFO}: its map_origin disagrees with the nodes' lat/lon by "
                    f"{max(abs(fit[0] - de), abs(fit[1] - dn)):.1f} m; using the declared origin")
    elif fit is not None:
        lon, lat = tf.transform(fit[0], fit[1], direction="INVERSE")
        anchor = (float(lat), float(lon), fit[0], fit[1])
    if anchor is not None:
        proj = Projection(kind="local_xy", origin_lat_deg=round(anchor[0], 9), origin_lon_deg=round(anchor[1], 9),
                          origin_alt_m=0.0, crs=crs, origin_easting_m=round(anchor[2], 3),
                          origin_northing_m=round(anchor[3], 3))
    else:
        proj = Projection(kind="local_xy")
    frame = f"local/{frame_id}" if frame_id else f"lanelet2_local/{path.stem}"
    return proj, frame, note


# ---------------------------------------------------------------------------------------- main
def ingest_lanelet2(
    path: Path,
    *,
    map_id: str | None = None,
    origin: tuple[float, float] | None = None,
    licence: str = "unknown",
    provenance: str = "",
    frame_id: str | None = None,
) -> VectorMap:
    """Read a Lanelet2 OSM map into a canonical :class:`VectorMap` (metric frame, m).

    Args:
        path: the ``.osm`` file.
        map_id: canonical map id; default ``lanelet2_<file stem>`` made safe.
        origin: (lat, lon) of the projection origin, degrees; default the mean node lat/lon rounded to
            3 decimals. Ignored when the nodes carry ``local_x``/``local_y``.
        licence, provenance: carried into ``MapMeta``.
        frame_id: declared identity of the map's local frame (``local_x``/``local_y`` maps): maps with the
            same ``frame_id`` are one metric frame (see :func:`_local_frame`).

    Raises:
        InputError: unreadable file. MapError: dangling references that cannot be repaired, lanelet2
        load errors, or a map without lanes.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    scan = _prescan(path)
    if origin is None:
        if scan.mean_latlon is None:
            raise MapError(f"{path}: map has no nodes")
        origin = (round(scan.mean_latlon[0], 3), round(scan.mean_latlon[1], 3))
    lmap = _load(path, scan, origin)
    warnings = list(scan.warnings)

    if scan.local_xy:
        # Overwrite the projected coordinates before any centreline is computed (lanelet2 caches them).
        # Before that, pt.x/pt.y are the nodes' lat/lon projected about ``origin``: their offset from
        # local_x/local_y anchors the local frame geodetically when it is one constant shift.
        shift = []
        for pt in lmap.pointLayer:
            a = pt.attributes
            lx, ly = float(a["local_x"]), float(a["local_y"])
            shift.append((pt.x - lx, pt.y - ly))
            pt.x, pt.y = lx, ly
            if "local_z" in a:
                pt.z = float(a["local_z"])
            elif "ele" in a:
                pt.z = float(a["ele"])
        projection, frame, note = _local_frame(path, origin, np.asarray(shift, dtype=np.float64), frame_id)
        if note:
            warnings.append(note)
    else:
        crs = utm_crs(*origin)
        e0, n0 = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(origin[1], origin[0])
        projection = Projection(kind="utm", origin_lat_deg=origin[0], origin_lon_deg=origin[1], origin_alt_m=0.0,
                                crs=crs, origin_easting_m=float(e0), origin_northing_m=float(n0))
        frame = f"utm/{crs}/{origin[0]:.6f},{origin[1]:.6f}"
    map_id = safe_id(map_id or f"lanelet2_{path.stem}")

    rules = traffic_rules.create(traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle)
    graph = lanelet2.routing.RoutingGraph(lmap, rules)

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
    if not lanes:
        raise MapError(f"{path}: map has no road/bus/bicycle lanelets")

    # Topology: routing graph united with the geometric criterion (bicycle lanelets are not routable).
    start_key: dict[tuple[int, int], list[str]] = {}
    for lid, L in lanes.items():
        start_key.setdefault((L.ll.leftBound[0].id, L.ll.rightBound[0].id), []).append(lid)
    succ: dict[str, set[str]] = {lid: set() for lid in lanes}
    pred: dict[str, set[str]] = {lid: set() for lid in lanes}
    lefts: dict[str, set[str]] = {lid: set() for lid in lanes}
    rights: dict[str, set[str]] = {lid: set() for lid in lanes}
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
    for lid in lanes:
        succ[lid] = {s for s in succ[lid] if s in lanes and s != lid}
        for s in succ[lid]:
            pred[s].add(lid)

    # Regulatory elements.
    regs = {r.id: r for r in lmap.regulatoryElementLayer}
    lanes_of_reg: dict[int, list[str]] = {}
    for lid, L in lanes.items():
        for rid in L.reg_ids:
            lanes_of_reg.setdefault(rid, []).append(lid)

    bldr = MapBuilder(map_id)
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

    # Intersections.
    tagged_polys = _tagged_areas(path, lmap, scan, warnings)
    inters = derive_intersections(lanes, tagged_polys, succ)
    inter_of: dict[str, str] = {}
    for iid, poly, members, control, derivation in inters:
        for lid in members:
            inter_of[lid] = iid
        bldr.add_intersection(iid, exterior_ccw(poly), members, control=control, derivation=derivation)

    # Lanes, columnar: the polylines go to Arrow packed, not as nested Python lists.
    marks = [(_marking(L.ll.leftBound), _marking(L.ll.rightBound)) for L in lanes.values()]
    bldr.add_lanes(
        lane_ids, centerline=_packed([L.centerline for L in lanes.values()]),
        left_boundary=_packed([L.left for L in lanes.values()]),
        right_boundary=_packed([L.right for L in lanes.values()]),
        lane_type=[L.lane_type for L in lanes.values()],
        left_marking=[m[0][0] for m in marks], right_marking=[m[1][0] for m in marks],
        left_marking_source=[m[0][1] for m in marks], right_marking_source=[m[1][1] for m in marks],
        successors=[sorted(succ[lid], key=int) for lid in lane_ids],
        predecessors=[sorted(pred[lid], key=int) for lid in lane_ids],
        left_neighbors=[sorted(lefts[lid] & lanes.keys(), key=int) for lid in lane_ids],
        right_neighbors=[sorted(rights[lid] & lanes.keys(), key=int) for lid in lane_ids],
        turn_direction=[_TURNS.get(_attr(L.ll, "turn_direction").lower(), TurnDirection.NONE).value
                        for L in lanes.values()],
        is_intersection=[lid in inter_of for lid in lane_ids], intersection_id=[inter_of.get(lid) for lid in lane_ids],
        speed_limit_mps=[_speed_limit_mps(rules, L.ll) if L.ll.speedLimits() else float("nan")
                         for L in lanes.values()],
    )
    cw_polys = lane_polygons([_xyz(ll.leftBound) for _, ll in crosswalks],
                             [_xyz(ll.rightBound) for _, ll in crosswalks])
    for (cid, _), poly in zip(crosswalks, cw_polys):
        if poly.is_empty:
            warnings.append(f"crosswalk lanelet {cid} is degenerate (skipped)")
            continue
        bldr.add_crosswalk(cid, exterior_ccw(poly))
    road = [L.footprint for L in lanes.values() if L.lane_type in _ROAD_TYPES and not L.footprint.is_empty]
    for k, poly in enumerate(polygons_of(shapely.unary_union(road))):
        bldr.add_drivable_area(f"da_{k}", exterior_ccw(Polygon(poly.exterior)))

    meta = MapMeta(map_id=map_id, frame=frame, source_type=SOURCE_TYPE, licence=licence, provenance=provenance,
                   projection=projection, sources=[SourceFile(path=str(path), sha256=sha256_file(path))],
                   warnings=warnings)
    return bldr.build(meta)


def _speed_limit_mps(rules: Any, ll: Any) -> float:
    """Speed limit of ``ll`` from the traffic rules, m/s (lanelet2 returns km/h as a float)."""
    v = rules.speedLimit(ll).speedLimit
    try:
        return float(v) / 3.6
    except TypeError:
        return float("nan")


def _tagged_areas(path: Path, lmap: Any, scan: _Scan, warnings: list[str]) -> dict[str, Polygon]:
    """intersection_area polygons (from polygonLayer and the pre-scanned ways), repaired if needed."""
    rings: dict[str, np.ndarray] = {}
    for poly in lmap.polygonLayer:
        if _attr(poly, "type") == "intersection_area":
            rings[str(poly.id)] = _xyz(poly)
    for wid, refs in scan.intersection_areas.items():
        if str(wid) not in rings:
            rings[str(wid)] = np.array([[lmap.pointLayer[r].x, lmap.pointLayer[r].y, 0.0] for r in refs])
    out: dict[str, Polygon] = {}
    fixed = 0
    for pid in sorted(rings, key=int):
        poly = Polygon(rings[pid][:, :2])
        if not poly.is_valid:
            parts = polygons_of(shapely.make_valid(poly))
            if len(parts) != 1:
                raise MapError(f"{path}: intersection_area {pid} self-intersects into {len(parts)} parts")
            poly = parts[0]
            fixed += 1
        out[pid] = poly
    if fixed:
        warnings.append(f"{fixed} self-intersecting intersection_area polygons repaired with make_valid")
    return out


def _control(subtypes: set[str], *, mapped: bool = False) -> str:
    if "traffic_light" in subtypes:
        return IntersectionControl.SIGNALIZED.value
    if "all_way_stop" in subtypes:
        return IntersectionControl.ALL_WAY_STOP.value
    if "right_of_way" in subtypes:
        return IntersectionControl.PRIORITY.value
    if mapped:
        # A mapped junction (intersection_area) without signals or signs: Lanelet2's default rule for an
        # unsigned junction (right before left), i.e. uncontrolled.
        return IntersectionControl.UNCONTROLLED.value
    return IntersectionControl.UNKNOWN.value


def derive_intersections(
    lanes: dict[str, _Lane], tagged: dict[str, Polygon], succ: dict[str, set[str]]
) -> list[tuple[str, Polygon, list[str], str, str]]:
    """Intersections as ``(id, polygon, member lane ids, control, derivation)``, sorted by id.

    Tagged (Autoware ``intersection_area`` polygons present): id = polygon id; members = lanelets tagged
    ``intersection_area=<id>`` plus lanes whose centreline lies >= 50 % inside; derivation ``tagged``.

    Clustered (no tagged polygon in the map). Seeds:
        (a) footprints of lanes with a ``turn_direction`` tag;
        (b) for lanes referencing a traffic_light / right_of_way / all_way_stop element (approach lanes,
            the junction starts at their *end*): a disc of ``APPROACH_RADIUS_M`` about the centreline end,
            united with the footprints of the lane's successors (transitively) clipped to a disc of
            ``APPROACH_REACH_M`` about that end (stop lines are often a few metres before the conflict area);
        (c) footprints of vehicle/bus lanes whose footprint overlaps (>= ``MIN_CROSSING_OVERLAP_M2``) the
            footprint of another vehicle/bus lane sharing no point with it (crossing lanes; successors,
            neighbours, forks and merges share points and are excluded).
    Seeds within ``CLUSTER_GAP_M`` of each other form one cluster. Polygon = union of the seeds, closed
    by ``CLUSTER_GAP_M`` (buffer out, buffer in), or its convex hull when that is still not one polygon.
    Members = lanes whose centreline lies >= ``MEMBER_FRACTION`` inside the polygon (a lane inside two
    polygons goes to the one covering more of it). Clusters without members are dropped (e.g. a signal
    at a mid-block pedestrian crossing). id = smallest member lane id; derivation ``clustered``.

    Control (both): from the regulatory elements of the member lanes and of the lanes whose centreline
    ends inside the polygon (the approaches): traffic_light -> signalized, else all_way_stop, else
    right_of_way -> priority, else unknown.

    Columnar: the lane-in-polygon fractions of all (lane, polygon) pairs that meet come from one STRtree
    query and one vectorized overlay (:func:`rotr_data.geometry.polygon.fractions_inside`), the approach ends
    inside each grown polygon from one ``covers`` query, the crossing overlaps and the cluster polygons from
    vectorized calls; the results are those of the per-pair tests, bit for bit.
    """
    lids = list(lanes)
    lane_list = list(lanes.values())
    cand: dict[str, list[tuple[float, str]]] = {}  # lane -> [(fraction, polygon key)]
    polys: dict[str, Polygon] = {}
    tags = [""] * len(lids)
    derivation = IntersectionDerivation.TAGGED.value
    if tagged:
        polys = dict(tagged)
        tags = [_attr(L.ll, "intersection_area") for L in lane_list]
        for lid, tag in zip(lids, tags):
            if tag in polys:
                cand.setdefault(lid, []).append((2.0, tag))  # tag beats geometry
    else:
        derivation = IntersectionDerivation.CLUSTERED.value
        seeds = _cluster_seeds(lanes, succ)
        clusters = cluster_geometries(seeds, gap_m=CLUSTER_GAP_M)
        merged = merge_polygons([[seeds[i] for i in members] for members in clusters], close_m=CLUSTER_GAP_M)
        for k, poly in enumerate(merged):
            if not poly.is_empty:
                polys[f"c{k}"] = poly
    keys = list(polys)
    line_i, poly_i, frac = fractions_inside([L.centerline for L in lane_list], list(polys.values()))
    for i, j, f in zip(line_i.tolist(), poly_i.tolist(), frac.tolist()):
        if f >= MEMBER_FRACTION and keys[j] != tags[i]:
            cand.setdefault(lids[i], []).append((f, keys[j]))
    members_of: dict[str, list[str]] = {pid: [] for pid in polys}
    for lid in sorted(cand, key=int):
        best = max(cand[lid], key=lambda fp: (fp[0], fp[1]))
        members_of[best[1]].append(lid)
    kept = [k for k, pid in enumerate(keys) if members_of[pid] or tagged]
    # The approaches: lanes whose centreline ends in the polygon grown by 1 m, all pairs in one query.
    poly_arr = np.empty(len(kept), dtype=object)
    poly_arr[:] = [polys[keys[k]] for k in kept]
    ends = shapely.points(np.array([L.centerline[-1, :2] for L in lane_list]).reshape(-1, 2))
    area_i, end_i = shapely.STRtree(ends).query(shapely.buffer(poly_arr, 1.0, quad_segs=_QUAD_SEGS),
                                                predicate="covers")
    approach: list[set[int]] = [set() for _ in kept]
    for a, e in zip(area_i.tolist(), end_i.tolist()):
        approach[a].add(e)
    index_of = {lid: i for i, lid in enumerate(lids)}
    out = []
    for a, k in enumerate(kept):
        pid = keys[k]
        members = members_of[pid]
        subtypes: set[str] = set()
        for i in approach[a] | {index_of[lid] for lid in members}:
            subtypes |= lane_list[i].reg_subtypes
        iid = pid if tagged else smallest_id(members)
        out.append((iid, polys[pid], members, _control(subtypes, mapped=bool(tagged)), derivation))
    return sorted(out, key=lambda r: (int(r[0]) if r[0].lstrip("-").isdigit() else r[0]))


def _cluster_seeds(lanes: dict[str, _Lane], succ: dict[str, set[str]]) -> list[Any]:
    """The seeds (a), (b), (c) of :func:`derive_intersections`, in its order: per lane (a) then (b), then (c)."""
    lane_list = list(lanes.values())
    approach = [L for L in lane_list if L.reg_subtypes & set(_CONTROLLING)]
    end_pts = shapely.points(np.array([L.centerline[-1, :2] for L in approach]).reshape(-1, 2))
    discs = dict(zip((L.lid for L in approach),
                     shapely.buffer(end_pts, APPROACH_RADIUS_M, quad_segs=_QUAD_SEGS).tolist()))
    reaches = dict(zip((L.lid for L in approach),
                       shapely.buffer(end_pts, APPROACH_REACH_M, quad_segs=_QUAD_SEGS).tolist()))
    seeds: list[Any] = []
    for L in lane_list:
        if _attr(L.ll, "turn_direction") and not L.footprint.is_empty:
            seeds.append(L.footprint)
        if L.lid in discs:
            # The junction starts at the approach's end (its stop line); its successors run into it,
            # often via short lanelets before the conflict area, so they are included up to a radius.
            parts = [discs[L.lid]]
            reach = reaches[L.lid]
            frontier, seen = sorted(succ.get(L.lid, ())), {L.lid}
            while frontier:  # successors, transitively, while they reach into the disc
                nxt: list[str] = []
                for s in frontier:
                    if s in seen or s not in lanes or not lanes[s].footprint.intersects(reach):
                        continue
                    seen.add(s)
                    parts.append(lanes[s].footprint.intersection(reach))
                    nxt.extend(sorted(succ.get(s, ())))
                frontier = nxt
            seeds.append(shapely.unary_union(parts))
    # (c) Crossing lanes: overlapping footprint pairs (one query) that share no point, overlaps in one call.
    road = [L for L in lane_list if L.lane_type in _ROAD_TYPES and not L.footprint.is_empty]
    fps = np.empty(len(road), dtype=object)
    fps[:] = [L.footprint for L in road]
    a_idx, b_idx = shapely.STRtree(fps).query(fps, predicate="intersects")
    pair = a_idx < b_idx
    a_idx, b_idx = a_idx[pair], b_idx[pair]
    apart = np.array([not (road[a].point_ids & road[b].point_ids) for a, b in zip(a_idx.tolist(), b_idx.tolist())],
                     dtype=bool)
    a_idx, b_idx = a_idx[apart], b_idx[apart]
    big = shapely.area(shapely.intersection(fps[a_idx], fps[b_idx])) >= MIN_CROSSING_OVERLAP_M2
    crossing = set(a_idx[big].tolist()) | set(b_idx[big].tolist())
    seeds.extend(fps[i] for i in sorted(crossing))
    return seeds


__all__ = ["LANE_SUBTYPES", "derive_intersections", "ingest_lanelet2", "utm_crs"]


# ------------------------------------------------------------------------------------------ adapter
def _ingest(req: IngestRequest) -> Iterator[Ingested]:
    yield Ingested(map=ingest_lanelet2(req.path, map_id=req.map_id, origin=req.origin, licence=req.licence,
                                       provenance=req.provenance, frame_id=req.frame_id))


def _is_osm(p: Path) -> bool:
    return p.is_file() and p.suffix == ".osm"


def _expand(p: Path) -> list[Path]:
    if not p.is_dir():
        return [p]
    files = sorted(p.rglob("*.osm"))
    if not files:
        raise InputError(f"{p}: no .osm files found for source type lanelet2")
    return files


ADAPTER = Adapter(
    name="lanelet2", detect=_is_osm, detect_rule="`*.osm` (a Lanelet2 map)", recipe="lanelet2",
    licence="unknown (set the licence of your map here)", ingest=_ingest, expand=_expand,
    find=lambda folder, entries: [q for q in entries if _is_osm(q)], maps_only=True,
)

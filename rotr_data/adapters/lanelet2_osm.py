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

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lanelet2
import numpy as np
import shapely
from lanelet2 import traffic_rules
from lanelet2.io import Origin
from lanelet2.projection import UtmProjector
from shapely.geometry import Polygon

from rotr_data.adapters.lanelet2_frame import local_frame, use_local_xy, utm_crs, utm_projection
from rotr_data.adapters.lanelet2_lanes import (
    _CONTROLLING,
    _ROAD_TYPES,
    LANE_SUBTYPES,
    _attr,
    _Lane,
    _marking,
    _packed,
    _xyz,
    add_regulatory_lines,
    read_lanes,
    topology,
)
from rotr_data.adapters.lanelet2_scan import Scan, prescan
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest, files_below
from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.enums import IntersectionControl, IntersectionDerivation, TurnDirection
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.store import MapMeta, Projection, SourceFile, VectorMap, safe_id
from rotr_data.errors import InputError, MapError
from rotr_data.geometry.polygon import exterior_ccw, fractions_inside, lane_polygons, polygons_of
from rotr_data.maps.intersections import cluster_geometries, merge_polygons, smallest_id

SOURCE_TYPE = "lanelet2_osm"
_TURNS = {"straight": TurnDirection.STRAIGHT, "left": TurnDirection.LEFT, "right": TurnDirection.RIGHT,
          "uturn": TurnDirection.UTURN, "u_turn": TurnDirection.UTURN}

# Junction clustering parameters (m); see derive_intersections.
APPROACH_RADIUS_M = 3.0
APPROACH_REACH_M = 10.0
CLUSTER_GAP_M = 2.0
MIN_CROSSING_OVERLAP_M2 = 1.0
MEMBER_FRACTION = 0.5
_QUAD_SEGS = 16
"""Segments per quarter circle of the round buffers: ``BaseGeometry.buffer``'s default (the vectorized
``shapely.buffer`` defaults to 8, which gives other polygons)."""




def _load(path: Path, scan: Scan, origin: tuple[float, float]) -> lanelet2.core.LaneletMap:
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



# ---------------------------------------------------------------------------------------- main
def _projection(
    path: Path, lmap: Any, scan: Scan, origin: tuple[float, float], frame_id: str | None, warnings: list[str]
) -> tuple[Projection, str]:
    """The map's projection and frame name; a ``local_x``/``local_y`` map's points take those coordinates."""
    if scan.local_xy:
        # Overwrite the projected coordinates before any centreline is computed (lanelet2 caches them).
        projection, frame, note = local_frame(path, origin, use_local_xy(lmap), frame_id)
        if note:
            warnings.append(note)
        return projection, frame
    return utm_projection(origin)


def _add_lanes(
    bldr: MapBuilder, lanes: dict[str, _Lane], links: tuple[dict[str, set[str]], ...], inter_of: dict[str, str],
    rules: Any,
) -> None:
    """The lanes, columnar: the polylines go to Arrow packed, not as nested Python lists."""
    succ, pred, lefts, rights = links
    lane_ids = list(lanes)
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


def _add_areas(
    bldr: MapBuilder, lanes: dict[str, _Lane], crosswalks: list[tuple[str, Any]], warnings: list[str]
) -> None:
    """Crosswalk lanelets and the drivable areas (the union of the road lane footprints)."""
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
            same ``frame_id`` are one metric frame (see :func:`rotr_data.adapters.lanelet2_frame.local_frame`).

    Raises:
        InputError: unreadable file. MapError: dangling references that cannot be repaired, lanelet2
        load errors, or a map without lanes.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    scan = prescan(path)
    if origin is None:
        if scan.mean_latlon is None:
            raise MapError(f"{path}: map has no nodes")
        origin = (round(scan.mean_latlon[0], 3), round(scan.mean_latlon[1], 3))
    lmap = _load(path, scan, origin)
    warnings = list(scan.warnings)
    projection, frame = _projection(path, lmap, scan, origin, frame_id, warnings)
    map_id = safe_id(map_id or f"lanelet2_{path.stem}")

    rules = traffic_rules.create(traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle)
    graph = lanelet2.routing.RoutingGraph(lmap, rules)
    lanes, crosswalks = read_lanes(lmap)
    if not lanes:
        raise MapError(f"{path}: map has no road/bus/bicycle lanelets")
    links = topology(lanes, graph)  # successors, predecessors, left and right neighbours
    bldr = MapBuilder(map_id)
    add_regulatory_lines(bldr, lmap, lanes)

    # Intersections.
    tagged_polys = _tagged_areas(path, lmap, scan, warnings)
    inters = derive_intersections(lanes, tagged_polys, links[0])
    inter_of: dict[str, str] = {}
    for iid, poly, members, control, derivation in inters:
        for lid in members:
            inter_of[lid] = iid
        bldr.add_intersection(iid, exterior_ccw(poly), members, control=control, derivation=derivation)
    _add_lanes(bldr, lanes, links, inter_of, rules)
    _add_areas(bldr, lanes, crosswalks, warnings)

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


def _tagged_areas(path: Path, lmap: Any, scan: Scan, warnings: list[str]) -> dict[str, Polygon]:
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


def _approaches(polygons: list[Polygon], lane_list: list[_Lane]) -> list[set[int]]:
    """Per polygon, the lanes (indices) whose centreline ends in it grown by 1 m, all pairs in one query."""
    poly_arr = np.empty(len(polygons), dtype=object)
    poly_arr[:] = polygons
    ends = shapely.points(np.array([L.centerline[-1, :2] for L in lane_list]).reshape(-1, 2))
    area_i, end_i = shapely.STRtree(ends).query(shapely.buffer(poly_arr, 1.0, quad_segs=_QUAD_SEGS),
                                                predicate="covers")
    approach: list[set[int]] = [set() for _ in polygons]
    for a, e in zip(area_i.tolist(), end_i.tolist()):
        approach[a].add(e)
    return approach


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
    approach = _approaches([polys[keys[k]] for k in kept], lane_list)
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


ADAPTER = Adapter(
    name="lanelet2", detect=_is_osm, detect_rule="`*.osm` (a Lanelet2 map)", recipe="lanelet2",
    licence="unknown (set the licence of your map here)", ingest=_ingest,
    expand=files_below("lanelet2", ".osm", lambda p: sorted(p.rglob("*.osm"))), maps_only=True,
)

"""Argoverse 2 vector maps (``log_map_archive_*.json``) -> canonical map, shared by every AV2 adapter.

The sensor-log archives (``rotr_data.adapters.av2_sensor``) and the motion-forecasting archives
(``rotr_data.adapters.av2_motion``) have one schema: ``lane_segments``, ``pedestrian_crossings`` and
``drivable_areas``, each a dict keyed by the string id, points as ``{"x", "y", "z"}`` in the city frame (m).
Motion-forecasting lane segments also carry a ``centerline`` (z = 0); sensor-log ones do not.

Mapping
    * lanes: centreline from the file when present, else the mean of both boundaries resampled to a common
      point count (:func:`rotr_data.geometry.polyline.centerline_from_boundaries`); ``lane_type`` VEHICLE /
      BIKE / BUS -> vehicle / bike / bus (else other); markings by :data:`AV2_MARKING_MAP`; successors,
      predecessors and same-direction neighbours (ids outside the cropped map are kept and counted in
      ``MapMeta.warnings``; neighbour ids of opposite-direction lanes are dropped and counted).
    * crosswalks: ``edge1 + reversed(edge2)``.
    * drivable areas: ``area_boundary`` (open ring, closed implicitly; a self-intersecting one is repaired
      with ``make_valid``, largest part, counted).
    * intersections: connected clusters of ``is_intersection`` lane polygons (``derivation = lane_flag``,
      ``control = unknown``: AV2 maps carry no signal or sign data).
    * road_lines, traffic_light_lanes: empty (not in AV2 maps).

City codes
    :data:`AV2_CITY_CODES` maps the motion-forecasting ``city`` names to the three-letter codes of the
    sensor-log archive names, so that both datasets name the same city frame (``av2/<CODE>_city``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from rotr_data.canonical.builder import MapBuilder
from rotr_data.canonical.enums import IntersectionControl, IntersectionDerivation, MarkingType
from rotr_data.canonical.io import sha256_file
from rotr_data.canonical.store import MapMeta, Projection, SourceFile, VectorMap
from rotr_data.errors import InputError, MapError
from rotr_data.geometry.polygon import exterior_ccw, lane_polygon, largest_polygon
from rotr_data.geometry.polyline import centerline_from_boundaries
from rotr_data.maps.intersections import cluster_geometries, merge_polygon, smallest_id

AV2_CITY_CODES: dict[str, str] = {
    "austin": "ATX", "detroit": "DTW", "miami": "MIA", "palo-alto": "PAO", "palo alto": "PAO",
    "pittsburgh": "PIT", "washington-dc": "WDC", "washington dc": "WDC", "dearborn": "DTW",
}
"""AV2 motion-forecasting ``city`` -> the city code used in sensor-log map names (frame ``av2/<CODE>_city``)."""


def city_frame(city: str) -> tuple[str, str]:
    """``(code, frame)`` of an AV2 city name (``"austin"`` -> ``("ATX", "av2/ATX_city")``); an unknown
    name is kept upper-cased, so its frame is still distinct and stable."""
    code = AV2_CITY_CODES.get(city.strip().lower(), re.sub(r"[^A-Za-z0-9]", "_", city.strip()).upper() or "UNKNOWN")
    return code, f"av2/{code}_city"


AV2_MARKING_MAP: dict[str, str] = {
    "SOLID_WHITE": MarkingType.SOLID.value, "SOLID_YELLOW": MarkingType.SOLID.value,
    "SOLID_BLUE": MarkingType.SOLID.value,
    "DASHED_WHITE": MarkingType.DASHED.value, "DASHED_YELLOW": MarkingType.DASHED.value,
    "DOUBLE_DASH_WHITE": MarkingType.DASHED.value, "DOUBLE_DASH_YELLOW": MarkingType.DASHED.value,
    "DOUBLE_SOLID_WHITE": MarkingType.DOUBLE_SOLID.value, "DOUBLE_SOLID_YELLOW": MarkingType.DOUBLE_SOLID.value,
    "SOLID_DASH_WHITE": MarkingType.SOLID_DASHED.value, "SOLID_DASH_YELLOW": MarkingType.SOLID_DASHED.value,
    "DASH_SOLID_WHITE": MarkingType.DASHED_SOLID.value, "DASH_SOLID_YELLOW": MarkingType.DASHED_SOLID.value,
    # AV2 "NONE" means no paint: a logical boundary (mostly inside intersections).
    "NONE": MarkingType.VIRTUAL.value,
    "UNKNOWN": MarkingType.UNKNOWN.value,
}
"""AV2 lane mark type -> MarkingType value (double dashed lines are reported as dashed)."""

_MAP_NAME = re.compile(r"^log_map_archive_(?P<log>.+)____(?P<city>[A-Z]+)_city_(?P<n>\d+)\.json$")

def _pts(obj: list[dict[str, float]], where: str) -> np.ndarray:
    try:
        a = np.array([[p["x"], p["y"], p.get("z", np.nan)] for p in obj], dtype=np.float64)
    except (KeyError, TypeError) as exc:
        raise MapError(f"{where}: malformed point list: {exc}") from None
    if a.ndim != 2 or len(a) == 0 or not np.all(np.isfinite(a[:, :2])):
        raise MapError(f"{where}: empty or non-finite point list")
    return a


def map_id_from_filename(name: str) -> tuple[str, str]:
    """``log_map_archive_<log>____<CITY>_city_<n>.json`` -> (``av2_<CITY>_city_<n>``, ``av2/<CITY>_city``)."""
    m = _MAP_NAME.match(name)
    if m is None:
        raise InputError(f"{name}: map file name does not match log_map_archive_<log>____<CITY>_city_<n>.json")
    return f"av2_{m['city']}_city_{m['n']}", f"av2/{m['city']}_city"


def _read_lanes(path: Path, segs: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The lane segments by id (numeric ids ascending): source dict, boundaries and centreline (None if absent)."""
    lanes: dict[str, dict[str, Any]] = {}
    for key in sorted(segs, key=lambda s: int(s) if s.lstrip("-").isdigit() else s):
        s = segs[key]
        lid = str(s.get("id", key))
        where = f"{path.name}: lane_segment {lid}"
        left = _pts(s.get("left_lane_boundary", []), where + " left_lane_boundary")
        right = _pts(s.get("right_lane_boundary", []), where + " right_lane_boundary")
        cl = _pts(s["centerline"], where + " centerline") if s.get("centerline") else None
        lanes[lid] = dict(src=s, left=left, right=right, cl=cl)
    return lanes


def _heading(lane: dict[str, Any]) -> np.ndarray:
    # Start -> end of the boundary midpoints: robust enough for the straight-ish neighbour pairs.
    v = (lane["left"][-1, :2] + lane["right"][-1, :2]) - (lane["left"][0, :2] + lane["right"][0, :2])
    return v / (np.linalg.norm(v) or 1.0)


def _add_intersections(bldr: MapBuilder, lanes: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Clusters of ``is_intersection`` lanes -> intersections; returns lane id -> intersection id."""
    is_int = {lid: bool(L["src"].get("is_intersection", False)) for lid, L in lanes.items()}
    inter_of: dict[str, str] = {}
    int_ids = [lid for lid in lanes if is_int[lid]]
    polys = [lane_polygon(lanes[i]["left"], lanes[i]["right"]) for i in int_ids]
    clusters = cluster_geometries(polys, gap_m=0.05)  # 5 cm: map points are rounded to 1 cm
    for members in clusters:
        ids = [int_ids[i] for i in members]
        iid = smallest_id(ids)
        poly = merge_polygon([polys[i] for i in members], close_m=0.25)
        if poly.is_empty:
            continue
        for lid in ids:
            inter_of[lid] = iid
        bldr.add_intersection(iid, exterior_ccw(poly), ids, control=IntersectionControl.UNKNOWN.value,
                              derivation=IntersectionDerivation.LANE_FLAG.value)
    return inter_of


def _add_lanes(
    bldr: MapBuilder, lanes: dict[str, dict[str, Any]], inter_of: dict[str, str], warnings: list[str]
) -> None:
    """One lane row per segment; same-direction neighbours only; dangling and opposite ids counted."""
    dangling = {"successors": 0, "predecessors": 0, "neighbors": 0}
    opposite = 0
    for lid, L in lanes.items():
        s = L["src"]
        succ = [str(x) for x in s.get("successors") or []]
        pred = [str(x) for x in s.get("predecessors") or []]
        dangling["successors"] += sum(x not in lanes for x in succ)
        dangling["predecessors"] += sum(x not in lanes for x in pred)
        nbrs: dict[str, list[str]] = {}
        for side in ("left", "right"):
            nid = s.get(f"{side}_neighbor_id")
            nbrs[side] = []
            if nid is None:
                continue
            nid = str(nid)
            if nid not in lanes:
                dangling["neighbors"] += 1
                nbrs[side].append(nid)
            elif float(_heading(L) @ _heading(lanes[nid])) > 0.0:
                nbrs[side].append(nid)
            else:
                opposite += 1
        cl = L["cl"]
        if cl is None:
            cl = centerline_from_boundaries(L["left"], L["right"])
        lm, rm = str(s.get("left_lane_mark_type", "UNKNOWN")), str(s.get("right_lane_mark_type", "UNKNOWN"))
        ltype = str(s.get("lane_type", "")).lower()
        bldr.add_lane(
            lid, centerline=cl, left_boundary=L["left"], right_boundary=L["right"],
            lane_type=ltype if ltype in ("vehicle", "bike", "bus") else "other",
            left_marking=AV2_MARKING_MAP.get(lm, MarkingType.UNKNOWN.value),
            right_marking=AV2_MARKING_MAP.get(rm, MarkingType.UNKNOWN.value),
            left_marking_source=lm, right_marking_source=rm, successors=succ, predecessors=pred,
            left_neighbors=nbrs["left"], right_neighbors=nbrs["right"],
            is_intersection=lid in inter_of, intersection_id=inter_of.get(lid),
        )
    for what, count in dangling.items():
        if count:
            warnings.append(f"{count} {what} ids point outside the cropped map (kept)")
    if opposite:
        warnings.append(f"{opposite} neighbour ids refer to opposite-direction lanes (dropped)")


def _add_crosswalks(bldr: MapBuilder, path: Path, crossings: dict[str, Any]) -> None:
    for key in sorted(crossings, key=str):
        c = crossings[key]
        cid = str(c.get("id", key))
        e1 = _pts(c.get("edge1", []), f"{path.name}: pedestrian_crossing {cid} edge1")
        e2 = _pts(c.get("edge2", []), f"{path.name}: pedestrian_crossing {cid} edge2")
        poly = lane_polygon(e1, e2)
        if poly.is_empty:
            raise MapError(f"{path.name}: pedestrian_crossing {cid} is degenerate")
        bldr.add_crosswalk(cid, exterior_ccw(poly))


def ingest_av2_map(
    path: Path,
    *,
    licence: str = "CC BY-NC-SA 4.0 (Argoverse 2 terms of use)",
    provenance: str = "",
    map_id: str | None = None,
    frame: str | None = None,
) -> VectorMap:
    """Read an AV2 ``log_map_archive_*.json`` (sensor or motion-forecasting map) into a canonical map.

    Lanes: centreline from the file if present, else the mean of both boundaries resampled to a common
    point count. Neighbours are kept only when they run in the same direction (the AV2 neighbour fields
    may point across a yellow line to an opposite lane); ids absent from the cropped file are kept and
    counted. Intersections: connected components (touching/overlapping) of the ``left +
    reversed(right)`` polygons of ``is_intersection`` lanes; polygon = their closed union
    (:func:`rotr_data.maps.intersections.merge_polygon`); id = the smallest lane id of the cluster.

    ``map_id`` / ``frame`` default to what the sensor-log file name says (:func:`map_id_from_filename`);
    motion-forecasting archives (``log_map_archive_<scenario_id>.json``) do not name their city, so their
    adapter passes both (from the scenario's ``city`` and ``map_id``).
    """
    path = Path(path)
    if map_id is None or frame is None:
        named_id, named_frame = map_id_from_filename(path.name)
        map_id, frame = map_id or named_id, frame or named_frame
    try:
        obj: dict[str, Any] = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read map JSON: {exc}") from None
    for key in ("lane_segments", "drivable_areas", "pedestrian_crossings"):
        if not isinstance(obj.get(key), dict):
            raise MapError(f"{path}: missing top-level '{key}'")
    segs = obj["lane_segments"]
    if not segs:
        raise MapError(f"{path}: map has no lane segments")

    lanes = _read_lanes(path, segs)
    warnings: list[str] = []
    bldr = MapBuilder(map_id)
    # Intersections first so that lane rows can carry their intersection id.
    inter_of = _add_intersections(bldr, lanes)
    _add_lanes(bldr, lanes, inter_of, warnings)
    _add_crosswalks(bldr, path, obj["pedestrian_crossings"])
    n_da_fixed = 0
    for key in sorted(obj["drivable_areas"], key=str):
        d = obj["drivable_areas"][key]
        aid = str(d.get("id", key))
        ring = _pts(d.get("area_boundary", []), f"{path.name}: drivable_area {aid}")
        poly = Polygon(ring[:, :2])  # shapely closes the ring implicitly (AV2 rings are open)
        if not poly.is_valid:
            poly = largest_polygon(shapely.make_valid(poly))
            n_da_fixed += 1
        if poly.is_empty:
            raise MapError(f"{path.name}: drivable_area {aid} is degenerate")
        bldr.add_drivable_area(aid, exterior_ccw(poly))
    if n_da_fixed:
        warnings.append(f"{n_da_fixed} self-intersecting drivable areas repaired with make_valid (largest part)")

    meta = MapMeta(
        map_id=map_id, frame=frame, source_type="av2_map", licence=licence, provenance=provenance,
        projection=Projection(kind="none"), sources=[SourceFile(path=str(path), sha256=sha256_file(path))],
        warnings=warnings,
    )
    return bldr.build(meta)


__all__ = ["AV2_CITY_CODES", "AV2_MARKING_MAP", "city_frame", "ingest_av2_map", "map_id_from_filename"]

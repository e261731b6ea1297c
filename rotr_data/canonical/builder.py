"""Row-wise builder for canonical maps.

Maps hold hundreds to tens of thousands of elements, so adapters append Python rows here and convert
once; the hot per-frame paths (tracks) use the struct-of-arrays containers instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from rotr_data.canonical import tables as T
from rotr_data.canonical.store import MapMeta, VectorMap


def _pts(points: Any, dim: int) -> list[list[float]]:
    """Points as a list of ``dim``-vectors; missing z is filled with NaN (unknown), extra dims dropped."""
    a = np.asarray(points, dtype=np.float64)
    if a.size == 0:
        return []
    a = a.reshape(len(a), -1)
    if a.shape[1] < dim:
        a = np.hstack([a, np.full((len(a), dim - a.shape[1]), np.nan)])
    return a[:, :dim].tolist()


class MapBuilder:
    """Collects map rows; :meth:`build` returns a validated :class:`VectorMap`."""

    def __init__(self, map_id: str) -> None:
        self.map_id = map_id
        self.rows: dict[str, list[dict[str, Any]]] = {name: [] for name in T.MAP_TABLES}

    def add_lane(
        self,
        lane_id: str,
        *,
        centerline: Any,
        left_boundary: Any,
        right_boundary: Any,
        lane_type: str = "vehicle",
        left_marking: str = "unknown",
        right_marking: str = "unknown",
        left_marking_source: str = "",
        right_marking_source: str = "",
        successors: Sequence[str] = (),
        predecessors: Sequence[str] = (),
        left_neighbors: Sequence[str] = (),
        right_neighbors: Sequence[str] = (),
        turn_direction: str = "none",
        is_intersection: bool = False,
        intersection_id: str | None = None,
        speed_limit_mps: float = float("nan"),
    ) -> None:
        self.rows["lanes"].append(
            dict(
                map_id=self.map_id, lane_id=lane_id, lane_type=lane_type,
                centerline=_pts(centerline, 3), left_boundary=_pts(left_boundary, 3),
                right_boundary=_pts(right_boundary, 3), left_marking=left_marking,
                right_marking=right_marking, left_marking_source=left_marking_source,
                right_marking_source=right_marking_source, successors=list(successors),
                predecessors=list(predecessors), left_neighbors=list(left_neighbors),
                right_neighbors=list(right_neighbors), turn_direction=turn_direction,
                is_intersection=is_intersection, intersection_id=intersection_id,
                speed_limit_mps=speed_limit_mps,
            )
        )

    def add_crosswalk(self, crosswalk_id: str, polygon: Any) -> None:
        self.rows["crosswalks"].append(dict(map_id=self.map_id, crosswalk_id=crosswalk_id, polygon=_pts(polygon, 2)))

    def add_road_line(
        self, line_id: str, kind: str, polyline: Any, lane_ids: Sequence[str] = (), regulatory_id: str | None = None
    ) -> None:
        self.rows["road_lines"].append(
            dict(map_id=self.map_id, line_id=line_id, kind=kind, polyline=_pts(polyline, 2),
                 lane_ids=list(lane_ids), regulatory_id=regulatory_id)
        )

    def add_drivable_area(self, area_id: str, polygon: Any) -> None:
        self.rows["drivable_areas"].append(dict(map_id=self.map_id, area_id=area_id, polygon=_pts(polygon, 2)))

    def add_intersection(
        self, intersection_id: str, polygon: Any, lane_ids: Sequence[str], *, control: str, derivation: str
    ) -> None:
        poly = np.asarray(polygon, dtype=np.float64)[:, :2]
        cx, cy = _centroid(poly)
        self.rows["intersections"].append(
            dict(map_id=self.map_id, intersection_id=intersection_id, polygon=poly.tolist(),
                 lane_ids=sorted(lane_ids), control=control, derivation=derivation,
                 centroid_x_m=cx, centroid_y_m=cy)
        )

    def add_traffic_light_lane(self, signal_id: str, lane_id: str, stop_line_id: str | None = None) -> None:
        self.rows["traffic_light_lanes"].append(
            dict(map_id=self.map_id, signal_id=signal_id, lane_id=lane_id, stop_line_id=stop_line_id)
        )

    def build(self, meta: MapMeta) -> VectorMap:
        tabs = {}
        for name, spec in T.MAP_TABLES.items():
            rows = self.rows[name]
            tab = pa.Table.from_pylist(rows, schema=spec.schema) if rows else spec.schema.empty_table()
            tabs[name] = spec.conform(tab, source=f"map {self.map_id}")
        return VectorMap(meta=meta, **tabs)


def _centroid(poly: np.ndarray) -> tuple[float, float]:
    """Area centroid of a simple polygon (falls back to the vertex mean when degenerate)."""
    x, y = poly[:, 0], poly[:, 1]
    xs, ys = np.roll(x, -1), np.roll(y, -1)
    cross = x * ys - xs * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-9:
        return float(x.mean()), float(y.mean())
    return float(((x + xs) * cross).sum() / (6 * area)), float(((y + ys) * cross).sum() / (6 * area))

"""Row-wise builder for canonical maps.

Maps hold hundreds to tens of thousands of elements, so adapters append Python rows here and convert
once; the hot per-frame paths (tracks) use the struct-of-arrays containers instead.

Adapters that already hold all lanes as packed numpy arrays (one map per scenario, converted thousands of
times) add them with :meth:`MapBuilder.add_lanes` instead: the polylines go to Arrow without a Python
list per point. The rows are the same as one :meth:`MapBuilder.add_lane` call per lane, in call order.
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
        # Columnar blocks per table, each with the number of rows added before it (keeps the call order).
        self._blocks: dict[str, list[tuple[int, pa.Table]]] = {name: [] for name in T.MAP_TABLES}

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

    def add_lanes(
        self,
        lane_ids: Sequence[str],
        *,
        centerline: tuple[np.ndarray, np.ndarray],
        left_boundary: tuple[np.ndarray, np.ndarray],
        right_boundary: tuple[np.ndarray, np.ndarray],
        lane_type: Sequence[str],
        left_marking: Sequence[str],
        right_marking: Sequence[str],
        left_marking_source: Sequence[str],
        right_marking_source: Sequence[str],
        successors: Sequence[Sequence[str]],
        predecessors: Sequence[Sequence[str]],
        left_neighbors: Sequence[Sequence[str]],
        right_neighbors: Sequence[Sequence[str]],
        turn_direction: Sequence[str],
        is_intersection: Sequence[bool] | np.ndarray,
        intersection_id: Sequence[str | None],
        speed_limit_mps: Sequence[float] | np.ndarray,
    ) -> None:
        """Many lanes at once, columnar: the same rows as :meth:`add_lane` per lane, in order.

        Each polyline column is packed as ``(points (P, D), offsets (N + 1,))``: lane ``i`` owns
        ``points[offsets[i]:offsets[i + 1]]`` (x, y, z; a missing z reads NaN, as in :meth:`add_lane`).
        Every other argument has one entry per lane.
        """
        n = len(lane_ids)
        cols: dict[str, Any] = {
            "map_id": pa.array([self.map_id] * n, pa.string()), "lane_id": pa.array(list(lane_ids), pa.string()),
            "lane_type": pa.array(list(lane_type), pa.string()),
        }
        for name, (points, offsets) in (("centerline", centerline), ("left_boundary", left_boundary),
                                        ("right_boundary", right_boundary)):
            off = np.asarray(offsets, dtype=np.int64)
            if len(off) != n + 1:
                raise ValueError(f"add_lanes: {name} has {len(off) - 1} polylines for {n} lanes")
            cols[name] = _packed_polylines(points, off, 3)
        for name, values in (("left_marking", left_marking), ("right_marking", right_marking),
                             ("left_marking_source", left_marking_source),
                             ("right_marking_source", right_marking_source), ("turn_direction", turn_direction),
                             ("intersection_id", intersection_id)):
            cols[name] = pa.array(list(values), pa.string())
        for name, lists in (("successors", successors), ("predecessors", predecessors),
                            ("left_neighbors", left_neighbors), ("right_neighbors", right_neighbors)):
            cols[name] = pa.array([list(v) for v in lists], T.LANES.schema.field(name).type)
        cols["is_intersection"] = pa.array(np.asarray(is_intersection, dtype=bool))
        cols["speed_limit_mps"] = pa.array(np.asarray(speed_limit_mps, dtype=np.float64)).cast(pa.float32())
        lengths = {name: len(c) for name, c in cols.items()}
        if set(lengths.values()) != {n}:
            raise ValueError(f"add_lanes: columns of different lengths for {n} lanes: {lengths}")
        # Cast to the spec's types here (float32 speed limit, field names) so that the blocks and the row-wise
        # tables concatenate; build() validates the whole table once.
        table = pa.Table.from_arrays([cols[f.name] if cols[f.name].type.equals(f.type) else cols[f.name].cast(f.type)
                                      for f in T.LANES.schema], schema=T.LANES.schema)
        self._blocks["lanes"].append((len(self.rows["lanes"]), table))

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

    def add_drivable_areas(self, area_ids: Sequence[str], polygons: Sequence[np.ndarray]) -> None:
        """Many drivable areas at once, columnar: the same rows as :meth:`add_drivable_area` per area, in order;
        the (large) polygons are packed straight into Arrow instead of through nested Python lists."""
        n = len(area_ids)
        if not n:
            return
        if len(polygons) != n:
            raise ValueError(f"add_drivable_areas: {len(polygons)} polygons for {n} areas")
        polys = [np.asarray(p, dtype=np.float64).reshape(len(p), -1) for p in polygons]
        off = np.zeros(n + 1, dtype=np.int64)
        np.cumsum([len(p) for p in polys], out=off[1:])
        spec = T.DRIVABLE_AREAS.schema
        cols = {"map_id": pa.array([self.map_id] * n, pa.string()), "area_id": pa.array(list(area_ids), pa.string()),
                "polygon": _packed_polylines(np.concatenate(polys) if off[-1] else np.zeros((0, 2)), off, 2)}
        table = pa.Table.from_arrays([cols[f.name] if cols[f.name].type.equals(f.type) else cols[f.name].cast(f.type)
                                      for f in spec], schema=spec)
        self._blocks["drivable_areas"].append((len(self.rows["drivable_areas"]), table))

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

    def add_intersections(
        self, intersection_ids: Sequence[str], polygons: Sequence[np.ndarray], lane_ids: Sequence[Sequence[str]], *,
        control: Sequence[str], derivation: Sequence[str],
    ) -> None:
        """Many intersections at once, columnar: the same rows as :meth:`add_intersection` per intersection, in
        order (one argument entry per intersection). The polygons are packed straight into Arrow: derived
        intersection polygons carry hundreds of vertices each, and nested Python lists of them cost more than
        the rest of the table."""
        n = len(intersection_ids)
        if not n:
            return
        polys = [np.asarray(p, dtype=np.float64).reshape(len(p), -1)[:, :2] for p in polygons]
        if len(polys) != n:
            raise ValueError(f"add_intersections: {len(polys)} polygons for {n} intersections")
        centroids = [_centroid(p) for p in polys]
        off = np.zeros(n + 1, dtype=np.int64)
        np.cumsum([len(p) for p in polys], out=off[1:])
        spec = T.INTERSECTIONS.schema
        cols: dict[str, Any] = {
            "map_id": pa.array([self.map_id] * n, pa.string()),
            "intersection_id": pa.array(list(intersection_ids), pa.string()),
            "polygon": _packed_polylines(np.concatenate(polys), off, 2),
            "lane_ids": pa.array([sorted(v) for v in lane_ids], spec.field("lane_ids").type),
            "control": pa.array(list(control), pa.string()), "derivation": pa.array(list(derivation), pa.string()),
            "centroid_x_m": pa.array([c[0] for c in centroids], pa.float64()),
            "centroid_y_m": pa.array([c[1] for c in centroids], pa.float64()),
        }
        lengths = {name: len(c) for name, c in cols.items()}
        if set(lengths.values()) != {n}:
            raise ValueError(f"add_intersections: columns of different lengths for {n} intersections: {lengths}")
        table = pa.Table.from_arrays([cols[f.name] if cols[f.name].type.equals(f.type) else cols[f.name].cast(f.type)
                                      for f in spec], schema=spec)
        self._blocks["intersections"].append((len(self.rows["intersections"]), table))

    def add_traffic_light_lane(self, signal_id: str, lane_id: str, stop_line_id: str | None = None) -> None:
        self.rows["traffic_light_lanes"].append(
            dict(map_id=self.map_id, signal_id=signal_id, lane_id=lane_id, stop_line_id=stop_line_id)
        )

    def build(self, meta: MapMeta) -> VectorMap:
        tabs = {}
        for name, spec in T.MAP_TABLES.items():
            rows = self.rows[name]
            pieces, done = [], 0
            for before, block in self._blocks[name]:
                if before > done:
                    pieces.append(pa.Table.from_pylist(rows[done:before], schema=spec.schema))
                pieces.append(block)
                done = before
            if done < len(rows):
                pieces.append(pa.Table.from_pylist(rows[done:], schema=spec.schema))
            tab = ((pa.concat_tables(pieces).combine_chunks() if len(pieces) > 1 else pieces[0]) if pieces
                   else spec.schema.empty_table())
            tabs[name] = spec.conform(tab, source=f"map {self.map_id}")
        return VectorMap(meta=meta, **tabs)


def _packed_polylines(points: Any, offsets: np.ndarray, dim: int) -> pa.Array:
    """``list<fixed_size_list<float64, dim>>`` from packed points ``(P, D)`` and offsets ``(N + 1,)``, as
    :func:`_pts` per row would give (missing coordinates NaN, extra ones dropped), without Python lists."""
    a = np.asarray(points, dtype=np.float64).reshape(len(points), -1) if len(points) else np.zeros((0, dim))
    if a.shape[1] < dim:
        a = np.hstack([a, np.full((len(a), dim - a.shape[1]), np.nan)])
    flat = np.ascontiguousarray(a[int(offsets[0]):int(offsets[-1]), :dim]).ravel()
    values = pa.FixedSizeListArray.from_arrays(pa.array(flat), dim)
    return pa.ListArray.from_arrays(pa.array(offsets - offsets[0], pa.int32()), values)


def _centroid(poly: np.ndarray) -> tuple[float, float]:
    """Area centroid of a simple polygon (falls back to the vertex mean when degenerate)."""
    x, y = poly[:, 0], poly[:, 1]
    # The next vertex of each (np.roll(x, -1), the same values): slicing skips roll's per-call overhead,
    # which dominates for the few-hundred-vertex polygons of a map.
    xs, ys = np.concatenate((x[1:], x[:1])), np.concatenate((y[1:], y[:1]))
    cross = x * ys - xs * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-9:
        return float(x.mean()), float(y.mean())
    return float(((x + xs) * cross).sum() / (6 * area)), float(((y + ys) * cross).sum() / (6 * area))

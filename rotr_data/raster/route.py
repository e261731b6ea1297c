"""The route prior columns of the shards (schema v2, :func:`rotr_data.shards.route_columns`), computed per log in
the rasterize stage, so that training and evaluation read them instead of the canonical maps.

The values are those of ``rotr_model.context.RoutePrior`` (the Rules baseline's lane path resampled every 2 m,
the route features and the halt distances), for a chunk of events at once: the headings from the stored-precision
kinematics and t0 target box (:func:`rotr_data.routing.prior.headings`), every event's lane match in one batched
pass, then the joins and resampling of all of them as arrays (:func:`rotr_data.routing.prior.route_prior_batch`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pyarrow as pa

from rotr_data.routing.lanes import LaneGraph, lane_graph
from rotr_data.routing.prior import headings, route_prior_batch

CHUNK_EVENTS = 256
"""Events whose route prior is computed in one batched pass (their encoded rows wait for it)."""


def route_inputs(r: Any) -> SimpleNamespace:
    """What the route prior reads of an :class:`~rotr_data.raster.render.EventRaster`: its kinematics, history,
    map transform and t0 dynamic layer (a copy, so the raster itself can go)."""
    return SimpleNamespace(t0_vel=r.t0_vel, history_xy=r.history_xy, history_valid=r.history_valid,
                           map_from_raster=r.map_from_raster, layers=np.array(r.layers[-1:]))


GRAPH_CACHE_MAPS = 8
"""Lane graphs kept per process (the logs a worker rasterizes on one map share its graph and its memo of lane
paths, ``rotr_data.routing.lanes.LaneGraph.memo``)."""
_GRAPHS: dict[str, LaneGraph] = {}


def map_key(vmap: Any) -> str:
    """A digest of the map tables the lane graph is built from: the cache key of :func:`map_graph`."""
    h = hashlib.sha256()
    for t in (vmap.lanes, vmap.road_lines, vmap.traffic_light_lanes):
        sink = pa.BufferOutputStream()
        with pa.ipc.new_stream(sink, t.schema) as w:
            w.write_table(t)
        h.update(sink.getvalue())
    return h.hexdigest()


def map_dir_key(map_dir: Path) -> str:
    """A cheaper cache key for a map read from ``map_dir``: its path and each file's name, size and mtime (a map
    rewritten in place gets a new key)."""
    files = sorted((p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in Path(map_dir).iterdir() if p.is_file())
    return json.dumps([str(Path(map_dir).resolve()), files])


def map_graph(vmap: Any, key: str | None = None) -> LaneGraph:
    """The lane graph (:func:`~rotr_data.routing.lanes.lane_graph`) of canonical map ``vmap``, cached per process by
    ``key`` (default: its tables' digest, :func:`map_key`; :data:`GRAPH_CACHE_MAPS` maps, least recently used
    dropped)."""
    key = key or map_key(vmap)
    g = _GRAPHS.pop(key, None)
    if g is None:
        g = lane_graph(vmap.lanes, vmap.road_lines, vmap.traffic_light_lanes)
    _GRAPHS[key] = g
    while len(_GRAPHS) > GRAPH_CACHE_MAPS:
        del _GRAPHS[next(iter(_GRAPHS))]
    return g


class LogRoutePrior:
    """The route prior columns of the events of one log, on its map ``vmap`` (canonical tables)."""

    def __init__(self, vmap: Any, extent_m: float, map_key: str | None = None) -> None:
        self.vmap = vmap
        self.map_key = map_key
        """The cache key of the map's lane graph (:func:`map_graph`)."""
        self.info = SimpleNamespace(extent_m=float(extent_m))
        self._graph: LaneGraph | None = None

    def graph(self) -> LaneGraph:
        if self._graph is None:
            self._graph = map_graph(self.vmap, self.map_key)
        return self._graph

    def columns(self, rasters: list[Any], tl_states: list[str]) -> dict[str, np.ndarray]:
        """``route_xy`` (E, 41, 2) float32, ``route_feat`` (E, 8) float32, ``route_halt_m`` (E, 2) float64 of
        the events of ``rasters`` (:class:`~rotr_data.raster.render.EventRaster` or :func:`route_inputs`) with
        their ``tl_state``."""
        if not rasters:
            return {"route_xy": np.zeros((0, 41, 2), np.float32), "route_feat": np.zeros((0, 8), np.float32),
                    "route_halt_m": np.zeros((0, 2))}

        # The kinematics at the precision the shards store them: the values a loader gives a model.
        batch = {
            "t0_vel": np.stack([np.asarray(r.t0_vel, "<f4") for r in rasters]),
            "history_xy": np.stack([np.asarray(r.history_xy, "<f4") for r in rasters]),
            "history_valid": np.stack([np.asarray(r.history_valid, bool) for r in rasters]),
            "layers": np.stack([r.layers[-1:] for r in rasters]),  # headings reads the t0 target bits only
        }
        m = np.stack([np.asarray(r.map_from_raster, "<f8") for r in rasters]).astype(np.float64)
        u, known = headings(batch, self.info)
        vel = batch["t0_vel"].astype(np.float64)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        xy, feat, halt = route_prior_batch(self.graph(), m, u, known, speed, [t or "" for t in tl_states])
        return {"route_xy": xy, "route_feat": feat, "route_halt_m": halt}

"""The route prior columns of the shards (schema v2, :func:`rotr_data.shards.route_columns`), computed per log in
the rasterize stage, so that training and evaluation read them instead of the canonical maps.

The values are those of ``rotr_model.context.RoutePrior`` (the Rules baseline's lane path resampled every 2 m,
the route features and the halt distances), for a chunk of events at once: the headings from the stored-precision
kinematics and t0 target box (``rotr_model.context.headings``), every event's lane match in one batched pass
(``rotr_model.baselines.match_lanes``), then each event's join and resampling (``route_prior_batch``). The Rules
geometry lives in ``rotr_model`` (numpy only, no torch), as the predictions format of ``rotr_data.schema_docs``.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

CHUNK_EVENTS = 256
"""Events whose route prior is computed in one batched pass (their encoded rows wait for it)."""


def route_inputs(r: Any) -> SimpleNamespace:
    """What the route prior reads of an :class:`~rotr_data.raster.render.EventRaster`: its kinematics, history,
    map transform and t0 dynamic layer (a copy, so the raster itself can go)."""
    return SimpleNamespace(t0_vel=r.t0_vel, history_xy=r.history_xy, history_valid=r.history_valid,
                           map_from_raster=r.map_from_raster, layers=np.array(r.layers[-1:]))


class LogRoutePrior:
    """The route prior columns of the events of one log, on its map ``vmap`` (canonical tables)."""

    def __init__(self, vmap: Any, extent_m: float) -> None:
        self.vmap = vmap
        self.info = SimpleNamespace(extent_m=float(extent_m))
        self._graph: Any = None

    def graph(self) -> Any:
        if self._graph is None:
            from rotr_model.baselines import lane_graph

            self._graph = lane_graph(self.vmap.lanes, self.vmap.road_lines, self.vmap.traffic_light_lanes)
        return self._graph

    def columns(self, rasters: list[Any], tl_states: list[str]) -> dict[str, np.ndarray]:
        """``route_xy`` (E, 41, 2) float32, ``route_feat`` (E, 8) float32, ``route_halt_m`` (E, 2) float64 of
        the events of ``rasters`` (:class:`~rotr_data.raster.render.EventRaster` or :func:`route_inputs`) with
        their ``tl_state``."""
        from rotr_model.context import headings, route_prior_batch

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

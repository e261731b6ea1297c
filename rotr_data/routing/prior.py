"""The route prior of an event (numpy only), as the rasterize stage stores it in the shards (schema v2,
:func:`rotr_data.shards.route_columns`) and ``rotr_model.context`` computes it from the canonical maps for v1
shards: the Rules follower's joined path (:func:`rotr_data.routing.lanes.rules_route`) resampled every
``ROUTE_STEP_M`` for ``ROUTE_POINTS`` points, the route features and the halt distances (their meaning:
``rotr_model.context``'s module docstring).

:func:`route_prior_one` computes one event; :func:`route_prior_batch` the events of one map at once, equal to it
event by event, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rotr_data.raster.spec import DYN_TARGET_SHIFT
from rotr_data.routing import lanes
from rotr_data.shards import ROUTE_FEATURES, ROUTE_POINTS, ROUTE_STEP_M

ROUTE_LENGTH_M = ROUTE_STEP_M * (ROUTE_POINTS - 1)


def _pixel_xy(flat: np.ndarray, w: int, res: float, extent: float) -> np.ndarray:
    """Flat r·W + c pixel indices -> raster-frame centres (N, 2) m (``rotr_data.raster.spec`` convention)."""
    r, c = flat // w, flat % w
    return np.stack([-extent / 2 + (c + 0.5) * res, extent / 2 - (r + 0.5) * res], -1)


def headings(batch: dict, info: Any, to_numpy: Callable[[Any], np.ndarray] = np.asarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """Unit heading (B, 2) in the raster frame and whether its sign is known (B,) float: the direction of the t0
    velocity when the target moves (≥ 0.5 m/s); else that of its history displacement when that is ≥ 0.5 m; else
    the long axis of its t0 box (the target bit of the t0 dynamic layer ``batch["layers"][:, -1]``), sign
    unknown. ``batch``: ``t0_vel``, ``history_xy``, ``history_valid`` (and ``layers``), raster frame;
    ``info.extent_m``: the raster extent (m); ``to_numpy``: how a batch value becomes an array."""

    vel = to_numpy(batch["t0_vel"]).astype(np.float64)
    b = len(vel)
    u = np.zeros((b, 2))
    known = np.ones(b)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    moving = speed >= 0.5
    u[moving] = vel[moving] / speed[moving, None]
    hx = to_numpy(batch["history_xy"]).astype(np.float64)
    hv = to_numpy(batch["history_valid"]).astype(bool)
    first = np.argmax(hv, 1)
    disp = -hx[np.arange(b), first]  # t0 is the origin
    dn = np.hypot(disp[:, 0], disp[:, 1])
    use_hist = ~moving & hv.any(1) & (dn >= 0.5)
    u[use_hist] = disp[use_hist] / dn[use_hist, None]
    rest = np.flatnonzero(~moving & ~use_hist)
    known[rest] = 0.0
    u[rest] = (1.0, 0.0)
    if len(rest) and "layers" in batch:
        layers = to_numpy(batch["layers"])
        w = layers.shape[-1]
        extent = float(info.extent_m)
        res = extent / w
        for i in rest:  # few events: stopped, with no history displacement
            pix = np.flatnonzero((layers[i, -1].reshape(-1) >> DYN_TARGET_SHIFT) & 1)
            if len(pix) < 2:
                continue
            p = _pixel_xy(pix, w, res, extent)
            p = p - p.mean(0)
            _, evecs = np.linalg.eigh(p.T @ p)
            u[i] = evecs[:, -1]
    return u, known


def route_prior_one(graph: Any, m: np.ndarray, u: np.ndarray, known: bool, speed: float, tl: str,
                    hit: tuple[float, int, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The route prior of one event on lane graph ``graph`` (``RoutePrior._one``; ``tl``: the event's
    ``tl_state``). ``hit``: the lane match already found for it, (heading sign, lane, distance) (lane −1: none),
    as :func:`route_prior_batch` finds it for many events at once; None: matched here."""
    r, t = m[:2, :2], m[:2, 2]
    s = np.arange(ROUTE_POINTS) * ROUTE_STEP_M
    feat = np.zeros(ROUTE_FEATURES, np.float32)
    feat[1] = 1.0
    u_map = r @ u
    best = None
    if hit is None:
        for sign in ((1.0,) if known else (1.0, -1.0)):
            h = float(np.arctan2(sign * u_map[1], sign * u_map[0]))
            route = lanes.rules_route(graph, t.copy(), h, ROUTE_LENGTH_M + 5.0, speed=speed)
            if route is not None and (best is None or route.dist_m < best.dist_m):
                best = route
    elif hit[1] >= 0:
        sign = hit[0]
        h = float(np.arctan2(sign * u_map[1], sign * u_map[0]))
        best = lanes.rules_route(graph, t.copy(), h, ROUTE_LENGTH_M + 5.0, speed=speed, hit=(int(hit[1]), hit[2]))
    if best is None:
        return (s[:, None] * u[None, :]).astype(np.float32), feat, np.full(2, np.inf)
    route = best
    xy = ((lanes.interp_path(route.path, s) - t) @ r).astype(np.float32)  # map -> raster: Rᵀ (p − t)
    feat[0] = 1.0
    d_stop, kind = np.inf, ""
    for mid, is_tl in route.stops:
        sl, dist = route.project(mid)
        if dist < 3.0 and sl - route.lane_s0 >= 0.5:
            d = float(route.path_arc(sl))
            if d < d_stop:
                d_stop, kind = d, ("tl" if is_tl else "sign")
    # where the Rules follower halts: at a red light (kept apart: it needs the dynamic group) or a stop sign
    halt = np.array([route.halt(tl, [x for x in route.stops if x[1]]),
                     route.halt(tl, [x for x in route.stops if not x[1]])])
    if np.isfinite(d_stop):
        feat[1] = min(d_stop, 50.0) / 50.0
        feat[2] = float(kind == "tl" and tl == "stop")
        feat[3] = float(kind == "sign")
        feat[4] = float(kind == "tl" and tl in ("go", "yield"))
    # the road's heading change ahead, along the centreline from the projection (not the join)
    lane_xy = route.lane_points(route.lane_s0 + s)
    seg = np.diff(lane_xy, axis=0)
    ang = np.arctan2(seg[:, 1], seg[:, 0])
    a0 = ang[0]
    for j, (s_m, col) in enumerate(((15.0, 5), (30.0, 6))):
        k = min(int(s_m / ROUTE_STEP_M), len(ang) - 1)
        d = np.arctan2(np.sin(ang[k] - a0), np.cos(ang[k] - a0))
        feat[col] = np.sin(d)
        if j == 1:
            feat[7] = 1.0 - np.cos(d)
    return xy, feat, halt


def route_prior_batch(graph: Any, m: np.ndarray, u: np.ndarray, known: np.ndarray, speed: np.ndarray,
                      tl: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`route_prior_one` for the events of one map at once, equal to it event by event: every event's
    lane match (both heading signs where the sign is unknown) in one batched pass
    (:func:`~rotr_data.routing.lanes.match_lanes`), then each event's join and resampling. m (E, 3, 3), u (E, 2),
    known (E,), speed (E,) m/s, tl (E,) -> route_xy (E, ROUTE_POINTS, 2) float32, route features
    (E, ROUTE_FEATURES) float32, halt distances (E, 2) m (``RoutePrior.batch``)."""
    e = len(m)
    xy = np.zeros((e, ROUTE_POINTS, 2), np.float32)
    feat = np.zeros((e, ROUTE_FEATURES), np.float32)
    halt = np.full((e, 2), np.inf)
    if e == 0:
        return xy, feat, halt
    # the queries: each event's heading, and the reversed one where its sign is unknown (as route_prior_one)
    who, sign, h = [], [], []
    for i in range(e):
        u_map = m[i, :2, :2] @ u[i]
        for sg in ((1.0,) if known[i] else (1.0, -1.0)):
            who.append(i)
            sign.append(sg)
            h.append(float(np.arctan2(sg * u_map[1], sg * u_map[0])))
    who_a = np.asarray(who)
    lane, dist = lanes.match_lanes(graph, m[who_a, :2, 2], np.asarray(h))
    hits: list[tuple[float, int, float]] = [(1.0, -1, np.inf)] * e
    for j, i in enumerate(who):  # the nearer lane; a tie keeps the first sign (route_prior_one: strictly nearer)
        if lane[j] >= 0 and (hits[i][1] < 0 or dist[j] < hits[i][2]):
            hits[i] = (sign[j], int(lane[j]), float(dist[j]))
    for i in range(e):
        xy[i], feat[i], halt[i] = route_prior_one(graph, m[i], u[i], bool(known[i]), float(speed[i]), tl[i],
                                                  hit=hits[i])
    return xy, feat, halt

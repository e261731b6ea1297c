"""The route prior of an event (numpy only), as the rasterize stage stores it in the shards (schema v2,
:func:`rotr_data.shards.route_columns`) and ``rotr_model.context`` computes it from the canonical maps for v1
shards: the Rules follower's joined path (:func:`rotr_data.routing.lanes.rules_route`) resampled every
``ROUTE_STEP_M`` for ``ROUTE_POINTS`` points, the route features and the halt distances (their meaning:
``rotr_model.context``'s module docstring).

:func:`route_prior_one` computes one event; :func:`route_prior_batch` the events of one map at once, equal to it
event by event, bit for bit. How the batched pass keeps every bit: elementwise operations round alike in any array
shape; the sums of two products stay reductions along the last axis of length 2 and the cumulative sums run along
each row (sequential, as on one event's array); each dot product of two 2-vectors is a stacked ``matmul`` (one
BLAS dot per row, as ``a @ b``, whose multiply-adds may be fused, which an elementwise ``a·b`` sum would not
reproduce); interpolation is ``np.interp`` per row; the join's sample parameters are computed once per sample
count, as ``rules_route`` computes them; a target on its lane's centreline and aligned with it is left to
``route_prior_one``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from rotr_data.geometry.polyline import project_points
from rotr_data.geometry.se2 import unit, wrap_pi
from rotr_data.raster.spec import DYN_TARGET_SHIFT, pixel_to_world
from rotr_data.routing import lanes
from rotr_data.shards import ROUTE_FEATURES, ROUTE_POINTS, ROUTE_STEP_M

ROUTE_LENGTH_M = ROUTE_STEP_M * (ROUTE_POINTS - 1)


def _pixel_xy(flat: np.ndarray, w: int, res: float, extent: float) -> np.ndarray:
    """Flat r·W + c pixel indices -> raster-frame centres (N, 2) m (:func:`rotr_data.raster.spec.pixel_to_world`;
    ``res`` is ``extent / w``)."""
    return pixel_to_world(flat // w, flat % w, extent, w)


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
        # few events (stopped, with no history displacement): their target pixels in one pass, then the long
        # axis of each (one eigh for all)
        target = (np.asarray(layers[rest, -1]).reshape(len(rest), -1) & (1 << DYN_TARGET_SHIFT)) != 0
        ev, pix = np.nonzero(target)  # (a boolean mask: nonzero is much faster on it than on the bytes)
        ends = np.searchsorted(ev, np.arange(len(rest) + 1)).tolist()
        xy_all = _pixel_xy(pix, w, res, extent)
        cov, who = [], []
        for j, i in enumerate(rest.tolist()):
            if ends[j + 1] - ends[j] < 2:
                continue
            p = xy_all[ends[j]:ends[j + 1]]
            p = p - p.sum(0) / len(p)  # p.mean(0), without its Python overhead
            cov.append(p.T @ p)
            who.append(i)
        if cov:
            u[who] = np.linalg.eigh(np.stack(cov))[1][:, :, -1]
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


_H_M = 0.5
"""The step (m) of the central differences for the join's tangents (``rules_route``'s h)."""


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products (N,) of a, b (N, 2), each as ``a[i] @ b[i]`` rounds it: one BLAS dot per row
    (a stacked matmul), which may fuse its multiply-adds, so an elementwise sum of products can differ."""
    return (np.ascontiguousarray(a)[:, None, :] @ np.ascontiguousarray(b)[:, :, None])[:, 0, 0]


# np.interp's C loop without its Python wrapper (an iscomplexobj check and a dispatch per call): the same function,
# so the same bits; the wrapper was a tenth of the batched pass (about 9,000 calls per 1,000 events).
_INTERP = getattr(getattr(np, "_core", np).multiarray, "interp", None) or np.interp


def _interp_rows(xp: np.ndarray, fp: np.ndarray, n: np.ndarray, rows: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``np.interp`` along many polylines: the values (R, Q, D) at x (R, Q) along polyline ``rows[r]`` of knots
    xp (K, P) (the first ``n[k]`` of row k) with values fp (K, P, D), one ``np.interp`` per row and value (its
    C loop is faster than the same arithmetic over padded arrays)."""
    nl = n.tolist()
    fpt = np.ascontiguousarray(np.moveaxis(fp, -1, 1))  # (K, D, P): each value's knots contiguous
    out = np.empty((len(rows), fp.shape[-1], x.shape[1]))
    for r, k in enumerate(rows.tolist()):
        c = xp[k, :nl[k]]
        for d in range(fp.shape[-1]):
            out[r, d] = _INTERP(x[r], c, fpt[k, d, :nl[k]])
    return np.moveaxis(out, 1, 2)


def _start_segments(graph: lanes.LaneGraph, lane: int) -> tuple[np.ndarray, ...]:
    """The segments of the start of a lane path from ``lane`` (``_route_start``) as ``_project`` computes them:
    starts a, directions ab, lengths ln, max(ln², 1e-12), vertex arc lengths (memoized per graph)."""
    key = ("start_segments", lane)
    hit = graph.memo.get(key)
    if hit is None:
        line = lanes._route_start(graph, lane)[1]
        a, b = line[:-1], line[1:]
        ab = b - a
        ln = np.hypot(ab[:, 0], ab[:, 1])
        hit = graph.memo[key] = (a, ab, ln, np.maximum(ln ** 2, 1e-12), np.concatenate([[0.0], np.cumsum(ln)]))
    return hit


def _pad(rows: list[np.ndarray], fill: float = 0.0) -> np.ndarray:
    """Rows (n_k, ...) stacked into (K, max n_k, ...), ``fill`` after each row's end."""
    out = np.full((len(rows), max(len(r) for r in rows), *rows[0].shape[1:]), fill, np.float64)
    for k, r in enumerate(rows):
        out[k, :len(r)] = r
    return out


_JOIN_SAMPLES: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _join_samples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rules_route``'s join parameters u (4 + n,) for ``n`` evenly spaced samples and the Hermite basis
    h00(u), h10(u) there, computed as it computes them (cached)."""
    hit = _JOIN_SAMPLES.get(n)
    if hit is None:
        u = np.concatenate([[1e-4, 1e-3, 1e-2, 3e-2], np.linspace(0.05, 1.0, n)])
        hit = _JOIN_SAMPLES[n] = (u, 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u)
    return hit


def route_prior_batch(graph: Any, m: np.ndarray, u: np.ndarray, known: np.ndarray, speed: np.ndarray,
                      tl: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`route_prior_one` for the events of one map at once, equal to it event by event, bit for bit: every
    event's lane match (both heading signs where the sign is unknown) in one batched pass
    (:func:`~rotr_data.routing.lanes.match_lanes`), then the joins and resampling of all matched events as
    padded arrays (``rules_route``'s and ``route_prior_one``'s arithmetic, step by step; per event only the
    walk along the lane successors and one ``np.interp`` per polyline and coordinate). m (E, 3, 3), u (E, 2),
    known (E,), speed (E,) m/s, tl (E,) -> route_xy (E, ROUTE_POINTS, 2) float32, route features
    (E, ROUTE_FEATURES) float32, halt distances (E, 2) m (``RoutePrior.batch``)."""
    e = len(m)
    xy = np.zeros((e, ROUTE_POINTS, 2), np.float32)
    feat = np.zeros((e, ROUTE_FEATURES), np.float32)
    halt = np.full((e, 2), np.inf)
    if e == 0:
        return xy, feat, halt
    m = np.asarray(m, np.float64)
    u = np.asarray(u, np.float64)
    speed = np.asarray(speed, np.float64)
    # the queries: each event's heading, and the reversed one where its sign is unknown (as route_prior_one)
    u_map = (m[:, :2, :2] @ u[:, :, None])[:, :, 0]
    two = ~np.asarray(known, bool)
    who = np.repeat(np.arange(e), np.where(two, 2, 1))
    sign = np.ones(len(who))
    sign[1:][who[1:] == who[:-1]] = -1.0
    h = np.arctan2(sign * u_map[who, 1], sign * u_map[who, 0])
    lane, dist = lanes.match_lanes(graph, m[who, :2, 2], h)
    best = np.full(e, -1)  # the chosen query per event: the nearer lane; a tie keeps the first sign
    for j, i in enumerate(who.tolist()):
        if lane[j] >= 0 and (best[i] < 0 or dist[j] < dist[best[i]]):
            best[i] = j
    s = np.arange(ROUTE_POINTS) * ROUTE_STEP_M
    feat[:, 1] = 1.0
    none = best < 0
    xy[none] = (s[None, :, None] * u[none][:, None, :]).astype(np.float32)  # no lane: the ray along the heading
    ev = np.flatnonzero(~none)
    if not len(ev):
        return xy, feat, halt
    q_of = best[ev]
    for i in _join_batch(graph, m[ev], h[q_of], lane[q_of], speed[ev], [tl[i] for i in ev], s, xy, feat, halt,
                         ev).tolist():
        j = int(best[i])
        xy[i], feat[i], halt[i] = route_prior_one(graph, m[i], u[i], bool(known[i]), float(speed[i]), tl[i],
                                                  hit=(float(sign[j]), int(lane[j]), float(dist[j])))
    return xy, feat, halt


def _start_arc(graph: lanes.LaneGraph, p: np.ndarray, lane: np.ndarray) -> np.ndarray:
    """Arc length (N,) of each event's projection onto the start of its lane path (``_project`` onto
    ``_route_start``), the lanes' segments padded to the longest."""
    ar = np.arange(len(p))
    lanes_u, g = np.unique(lane, return_inverse=True)
    seg = [_start_segments(graph, int(k)) for k in lanes_u]
    a_, ab_, ln_, den_ = (_pad([x[j] for x in seg], 1.0) for j in range(4))
    cum_ = _pad([x[4] for x in seg])
    valid = np.arange(a_.shape[1])[None, :] < np.array([len(x[0]) for x in seg])[:, None]
    uu = np.clip(((p[:, None, :] - a_[g]) * ab_[g]).sum(-1) / den_[g], 0, 1)
    dd = a_[g] + uu[..., None] * ab_[g] - p[:, None, :]
    dd = np.where(valid[g], np.hypot(dd[..., 0], dd[..., 1]), np.inf)
    k = np.argmin(dd, 1)
    return cum_[g, k] + uu[ar, k] * ln_[g, k]


def _shared_paths(graph: lanes.LaneGraph, lane: np.ndarray, s0: np.ndarray, hd: np.ndarray
                  ) -> tuple[list[tuple[Any, ...]], np.ndarray]:
    """The lanes ahead (per event: the walk along the successors) and their lane paths (``lane_path_of``),
    shared where equal: the distinct ones and the index of each event's."""
    need = ROUTE_LENGTH_M + 5.0 + lanes.JOIN_MAX_M
    paths: dict[int, int] = {}
    shared: list[tuple[Any, ...]] = []
    ki = np.empty(len(lane), np.int64)
    for r, (ln0, s00, h0) in enumerate(zip(lane.tolist(), s0.tolist(), hd.tolist())):
        sh = lanes.lane_path_of(graph, lanes.lane_sequence(graph, ln0, s00, h0, need), need)
        ki[r] = paths.setdefault(id(sh), len(shared))
        if ki[r] == len(shared):
            shared.append(sh)
    return shared, ki


def _frenet(paths: tuple[np.ndarray, ...], p: np.ndarray, s0: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The Frenet frame at the projection after one Newton step (``rules_route``): s0, the centre point c0,
    the lateral offset l0 and the tangent's direction psi (rad). ``paths``: (arc lengths, points, counts,
    index per event) of the padded lane paths."""
    lcum, lp, lnum, ki = paths
    hm = _H_M
    q = _interp_rows(lcum, lp, lnum, ki, np.stack([s0 + hm, s0 - hm, s0], 1))
    t0 = unit(q[:, 0] - q[:, 1])
    s0 = s0 + _dot(p - q[:, 2], t0)
    q = _interp_rows(lcum, lp, lnum, ki, np.stack([s0 + hm, s0 - hm, s0], 1))
    c0 = q[:, 2]
    t0 = unit(q[:, 0] - q[:, 1])
    l0 = _dot(p - c0, np.stack([-t0[:, 1], t0[:, 0]], -1))
    return s0, c0, l0, np.arctan2(t0[:, 1], t0[:, 0])


def _join_lengths(hd: np.ndarray, psi: np.ndarray, speed: np.ndarray, l0: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The clipped heading angle to the lane dpsi (rad), its slope tan(dpsi) and ``join_length``, elementwise."""
    lim = np.radians(lanes.JOIN_MAX_ANGLE_DEG)
    dpsi = np.clip(wrap_pi(hd - psi), -lim, lim)
    slope = np.tan(dpsi)
    v = np.maximum(speed, 0.0)
    mabs = np.abs(slope)
    acc = lanes.JOIN_LAT_ACC_MPS2
    t_j = (4 * mabs * v + np.sqrt(16 * mabs * mabs * v * v + 24 * acc * np.abs(l0))) / (2 * acc)
    join = np.clip(lanes.JOIN_MIN_M + np.maximum(lanes.JOIN_TIME_S, t_j) * v, lanes.JOIN_MIN_M, lanes.JOIN_MAX_M)
    return dpsi, slope, join


def _initial_slope(base: np.ndarray, w: np.ndarray, p: np.ndarray, hv: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """l'(0) per event: the slope whose first chord points along the (clipped) heading ``hv``, else the
    first-order slope (``rules_route``)."""
    def cross(x: np.ndarray) -> np.ndarray:
        return x[:, 0] * hv[:, 1] - x[:, 1] * hv[:, 0]

    cw = cross(w[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        m0 = np.where(np.abs(cw) > 1e-12, -cross(base[:, 0] - p) / cw, slope)
    bad = ~np.isfinite(m0) | (np.abs(m0) > 2.0)
    m0 = np.where(bad, 0.0, m0)
    bad |= _dot(base[:, 0] - p + m0[:, None] * w[:, 0], hv) <= 0.0
    return np.where(bad, slope, m0)


def _join_points(paths: tuple[np.ndarray, ...], p: np.ndarray, s0: np.ndarray, c0: np.ndarray, l0: np.ndarray,
                 psi: np.ndarray, dpsi: np.ndarray, slope: np.ndarray, join: np.ndarray, s: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The join's samples (``rules_route``, padded to the longest: u = 1 beyond a row's end): their points
    (N, W, 2), their arc lengths on the lane path (N, W), their count per event (N,), and the centreline
    ahead of the projection at arc lengths s (N, len(s), 2)."""
    lcum, lp, lnum, ki = paths
    hm = _H_M
    nlin = np.maximum(10, np.ceil(join / 0.5).astype(np.int64))
    smp = [_join_samples(int(x)) for x in nlin]
    u_ = _pad([x[0] for x in smp], 1.0)
    h00 = _pad([x[1] for x in smp])
    h10 = _pad([x[2] for x in smp])
    w_nb = u_.shape[1]
    blend_s = s0[:, None] + join[:, None] * u_
    ds = np.diff(np.concatenate([s0[:, None], blend_s], 1), axis=1)
    mid_s = blend_s - ds / 2
    # every point the join reads of the lane path in one interpolation, and the centreline ahead (features)
    q = _interp_rows(lcum, lp, lnum, ki, np.concatenate(
        [blend_s + hm, blend_s - hm, mid_s + hm, mid_s - hm, blend_s, s0[:, None] + s[None, :]], 1))
    qb = [q[:, j * w_nb:(j + 1) * w_nb] for j in range(5)]
    tan = unit(qb[0] - qb[1])
    nrm = np.stack([-tan[..., 1], tan[..., 0]], -1)
    smooth = c0[:, None, :] + np.cumsum(unit(qb[2] - qb[3]) * ds[..., None], axis=1)
    centre = h00[..., None] * smooth + (1 - h00)[..., None] * qb[4]
    base = centre + (h00 * l0[:, None])[..., None] * nrm
    w = (h10 * join[:, None])[..., None] * nrm
    a = psi + dpsi
    m0 = _initial_slope(base, w, p, np.stack([np.cos(a), np.sin(a)], -1), slope)
    return base + m0[:, None, None] * w, blend_s, 4 + nlin, q[:, 5 * w_nb:]


def _joined_path(paths: tuple[np.ndarray, ...], p: np.ndarray, blend: np.ndarray, nb: np.ndarray,
                 thr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The joined paths, padded (repeating each last point): t0 position, the join, the lane path's vertices
    beyond arc length ``thr``; their point counts and vertex arc lengths."""
    lcum, lp, lnum, ki = paths
    n = len(p)
    ar = np.arange(n)
    w_nb = blend.shape[1]
    after = np.empty(n, np.int64)
    thr_l = thr.tolist()
    ln_l = lnum.tolist()
    for r, kk in enumerate(ki.tolist()):
        after[r] = np.searchsorted(lcum[kk, :ln_l[kk]], thr_l[r], side="right")
    plen = 1 + nb + lnum[ki] - after
    col = np.minimum(np.arange(plen.max())[None, :], plen[:, None] - 1)
    src = np.concatenate([p, blend.reshape(-1, 2), lp.reshape(-1, 2)])
    nbc = nb[:, None]
    idx = np.where(col == 0, ar[:, None], np.where(
        col <= nbc, n + ar[:, None] * w_nb + col - 1,
        n + n * w_nb + ki[:, None] * lp.shape[1] + after[:, None] + col - 1 - nbc))
    path = src[idx]
    dp = np.diff(path, axis=1)
    arc = np.concatenate([np.zeros((n, 1)), np.cumsum(np.hypot(dp[..., 0], dp[..., 1]), axis=1)], 1)
    return path, plen, arc


def _stops_ahead(shared: list[tuple[Any, ...]], ki: np.ndarray, s0: np.ndarray) -> tuple[list[int], list[float],
                                                                                          list[bool]]:
    """The stop lines ahead of each event on its lane path (located on it; the lines not yet located, at
    once): (event row, arc length on the lane path, governed by a traffic light) per line."""
    for lane_path, _, stops, proj in shared:
        todo = [mid for mid, _ in stops if id(mid) not in proj]
        if todo:
            for mid, hit in zip(todo, project_points(np.array(todo), lane_path)):
                proj[id(mid)] = hit
    pr, sl, is_tl = [], [], []
    s0l = s0.tolist()
    for r, kk in enumerate(ki.tolist()):
        _, _, stops, proj = shared[kk]
        for mid, tl_line in stops:
            hit = proj[id(mid)]
            if hit[1] < 3.0 and hit[0] - s0l[r] >= 0.5:
                pr.append(r)
                sl.append(hit[0])
                is_tl.append(tl_line)
    return pr, sl, is_tl


def _stop_features(stops: tuple[list[int], list[float], list[bool]], knots: tuple[np.ndarray, np.ndarray, np.ndarray],
                   tl: list[str], ev: np.ndarray, feat: np.ndarray, halt: np.ndarray) -> None:
    """The stop-line features and halt distances of the events ``ev`` (written in place), the lines'
    positions carried to the joined path's arc length (``path_arc``): ``knots`` are the lane-path arc lengths
    of the join's start and samples (N, W + 1), the joined path's vertex arc lengths, the sample counts."""
    pr, sl, is_tl = stops
    if not pr:
        return
    kl, arc, nb = knots
    n = len(kl)
    pra, sla = np.array(pr), np.array(sl)
    kp = arc[:, :kl.shape[1], None]
    last_l, last_p = kl[pra, nb[pra]], kp[pra, nb[pra], 0]
    d_arc = np.where(sla > last_l, last_p + (sla - last_l),
                     _interp_rows(kl, kp, nb + 1, pra, sla[:, None])[:, 0, 0]).tolist()
    d_stop = [np.inf] * n
    kind = [""] * n
    halts = [[np.inf, np.inf] for _ in range(n)]
    for r, d, tl_line in zip(pr, d_arc, is_tl):
        if d < d_stop[r]:
            d_stop[r], kind[r] = d, ("tl" if tl_line else "sign")
        if not tl_line:
            halts[r][1] = min(halts[r][1], d)
        elif tl[r] == "stop":
            halts[r][0] = min(halts[r][0], d)
    halt[ev] = halts
    for r in set(pr):
        f = feat[ev[r]]
        f[1] = min(d_stop[r], 50.0) / 50.0
        f[2] = float(kind[r] == "tl" and tl[r] == "stop")
        f[3] = float(kind[r] == "sign")
        f[4] = float(kind[r] == "tl" and tl[r] in ("go", "yield"))


def _join_batch(graph: lanes.LaneGraph, m: np.ndarray, hd: np.ndarray, lane: np.ndarray, speed: np.ndarray,
                tl: list[str], s: np.ndarray, xy: np.ndarray, feat: np.ndarray, halt: np.ndarray, ev: np.ndarray
                ) -> np.ndarray:
    """The route prior of the matched events ``ev`` (rows of ``xy``, ``feat``, ``halt``, written in place):
    map transforms m (N, 3, 3), headings hd (N,) rad (map frame), matched lanes (N,), speeds (N,) m/s and
    ``tl_state`` (N,); ``rules_route`` then ``route_prior_one``, as arrays. Returns the events (of ``ev``) on
    their lane's centreline and aligned with it, whose rows the caller computes with ``route_prior_one``."""
    n = len(m)
    ar = np.arange(n)
    p = np.ascontiguousarray(m[:, :2, 2])
    s0 = _start_arc(graph, p, lane)
    shared, ki = _shared_paths(graph, lane, s0, hd)
    paths = (_pad([x[1] for x in shared]), _pad([x[0] for x in shared]), np.array([len(x[0]) for x in shared]), ki)
    s0, c0, l0, psi = _frenet(paths, p, s0)
    dpsi, slope, join = _join_lengths(hd, psi, speed, l0)
    blend, blend_s, nb, ahead = _join_points(paths, p, s0, c0, l0, psi, dpsi, slope, join, s)
    path, plen, arc = _joined_path(paths, p, blend, nb, s0 + join + 1e-6)
    pts = _interp_rows(arc, path, plen, ar, np.broadcast_to(s, (n, len(s))))
    xy[ev] = ((pts - p[:, None, :]) @ m[:, :2, :2]).astype(np.float32)  # map -> raster: Rᵀ (p − t)
    feat[ev, 0] = 1.0
    _stop_features(_stops_ahead(shared, ki, s0), (np.concatenate([s0[:, None], blend_s], 1), arc, nb), tl, ev,
                   feat, halt)
    # the road's heading change ahead, along the centreline from the projection (not the join)
    seg_l = np.diff(ahead, axis=1)
    ang = np.arctan2(seg_l[..., 1], seg_l[..., 0])
    a0 = ang[:, 0]
    for j, (s_m, c) in enumerate(((15.0, 5), (30.0, 6))):
        kk = min(int(s_m / ROUTE_STEP_M), ang.shape[1] - 1)
        d = np.arctan2(np.sin(ang[:, kk] - a0), np.cos(ang[:, kk] - a0))
        feat[ev, c] = np.sin(d)
        if j == 1:
            feat[ev, 7] = 1.0 - np.cos(d)
    # on the centreline and aligned, rules_route keeps the lane's own vertices: left to route_prior_one (rare)
    return ev[(np.abs(l0) < 1e-9) & (np.abs(dpsi) < 1e-9)]

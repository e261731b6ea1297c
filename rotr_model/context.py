"""Context inputs of the ``cpu`` recipe's head: features read from the input groups a model is given, and the
route prior. Departures from the paper (Hong et al. 2019 feed only the rasters); each is its own ModelConfig
flag and ablation row in ``bench/learn.py``.

Frames and units: everything is in the raster frame (m, m/s), origin at the target's t0 position, like
``future_xy``. Every feature is computed from the compact batch (``rotr_model.data``) and the dataset's
canonical maps (the route prior: by the rasterize stage, stored in the shards of schema v2, read from the
batch; from the maps here only for v1 shards); nothing comes from the future.

* **Heading** (target group): the unit direction of the t0 velocity when the target moves (≥ 0.5 m/s); else
  the direction of its history displacement when that is ≥ 0.5 m; else the long axis of its t0 box (the
  target bit of the stored dynamic layer), whose sign is unknown (``heading_known`` = 0).
* **Lead features** (other group, ``LEAD_FEATURES``, in this order: has lead, gap, lead speed, has follower,
  follower gap, closing speed, count within 15 m, then the four flow terms): from the other entities of the t0 frame
  (``others_index`` / ``others_state``, the same values as channels 7–13): the nearest one ahead of the target
  within a corridor 1.8 m either side of its heading (0.5–40 m), its gap (÷ 40 m; 1 when none), its velocity
  along the heading (÷ 10 m/s) and the closing speed; the nearest one behind (gap); how many others lie within
  15 m (÷ 10); and the traffic within 30 m: the mean speed of those moving with the target (within ~37° of its
  heading; ÷ 10 m/s) and their count (÷ 5), the count moving across it faster than 2 m/s (÷ 5), and the count
  standing (÷ 10). An entity is its t0 centre pixel; the state values are de-normalized with the dataset's
  scales first.
* **Route prior** (road and dynamic groups, ``RoutePrior``): the Rules baseline's path
  (``rotr_model.baselines.rules_route``: the matched lane and its successors, forks taken by the chord best
  aligned with the heading, joined from the target's t0 position and heading onto the centreline over a
  length that grows with the t0 speed, ``baselines.join_length``) resampled at ``ROUTE_STEP_M``
  (2 m) of arc length along the joined path from the target's t0 position (the raster origin: ``route_xy[0]``
  is (0, 0)) for ``ROUTE_POINTS`` points; a target whose box axis is its only heading tries both directions
  and keeps the better-matching lane (nearer centreline). Where no lane matches, a straight line along the
  heading. Route features (``ROUTE_FEATURES``): matched; the distance along the joined path to the first stop
  line ahead (÷ 50 m; 1 when none); whether that line is a light whose t0 state for the target's lane (the
  event's ``tl_state``, which the light masks of D show) is ``stop``, a stop sign, or a light showing
  go/yield; the lane's heading change at 15 m and 30 m along its centreline from the projection (sin) and
  1 − cos at 30 m (a property of the road ahead, so not changed by the join).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

# The route prior (numpy only) lives in the data package, where the rasterize stage computes it; its names stay
# available here.
from rotr_data.canonical import read_map
from rotr_data.routing.prior import ROUTE_LENGTH_M, _pixel_xy, route_prior_batch, route_prior_one  # noqa: F401
from rotr_data.routing.prior import headings as _headings
from rotr_data.shards import ROUTE_FEATURES, ROUTE_KEYS, ROUTE_POINTS, ROUTE_STEP_M
from rotr_model import baselines as B
from rotr_model.data import VECTOR_CHANNEL_PAIRS, to_numpy
from rotr_model.errors import UserError

LEAD_FEATURES = 11
CONTEXT_FEATURES = LEAD_FEATURES + ROUTE_FEATURES
CORRIDOR_HALF_M = 1.8
LEAD_RANGE_M = 40.0


SIGNED_ROUTE_FEATURES: tuple[int, ...] = (5, 6)
"""Route features (``rotr_model.context``, after the lead features) whose sign follows the turn direction: the
route's heading change at 15 m and 30 m (sin). A mirror negates them; every other context feature is
mirror invariant (the lead corridor is symmetric, the counts and speeds have no side)."""


def mirror_x(x: Any, targets: dict[str, Any], kin: Any, grid_cells: int, ctx: dict[str, Any] | None = None
             ) -> tuple[Any, dict[str, Any], Any, dict[str, Any] | None]:
    """Mirror a batch about the raster's y axis (x -> −x), exactly: pixel column c maps to W − 1 − c (the
    target's t0 position lies on the corner between the two middle columns), the x components of the vector
    channels, targets, kinematics and route prior are negated, and the signed route features too
    (:data:`SIGNED_ROUTE_FEATURES`). Right-hand traffic becomes left-hand traffic. Same inputs and validity as
    :func:`rotr_model.data.rotate90` (map-aligned rasters, grid centred on the target)."""
    import torch  # local: optional here (scoring a predictions file needs no torch)

    channels_last = x.dim() == 5 and x.stride(2) == 1 and x.shape[2] > 1
    x = torch.flip(x, dims=(-1,))
    x = x.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3) if channels_last else x.contiguous()
    for cx, _ in VECTOR_CHANNEL_PAIRS:
        x[:, :, cx] = -x[:, :, cx]
    sx = torch.tensor([-1.0, 1.0], dtype=targets["future_xy"].dtype, device=targets["future_xy"].device)
    t = dict(targets)
    t["future_xy"] = targets["future_xy"] * sx
    cell = targets["future_cell"]
    r, c = cell // grid_cells, cell % grid_cells
    t["future_cell"] = torch.where(cell >= 0, r * grid_cells + (grid_cells - 1 - c), cell)
    if kin is not None:
        kin = kin * torch.tensor([-1.0, 1.0, -1.0, 1.0], dtype=kin.dtype, device=kin.device)
    if ctx is not None:
        ctx = dict(ctx)
        ctx["route_xy"] = ctx["route_xy"] * sx.to(ctx["route_xy"].dtype)
        feat = ctx["feat"].clone()
        for j in SIGNED_ROUTE_FEATURES:
            feat[:, LEAD_FEATURES + j] = -feat[:, LEAD_FEATURES + j]
        ctx["feat"] = feat
    return x, t, kin, ctx


def headings(batch: dict, info: Any) -> tuple[np.ndarray, np.ndarray]:
    """Unit heading (B, 2) in the raster frame and whether its sign is known (B,) float (module docstring;
    :func:`rotr_data.routing.prior.headings` of the batch's values as arrays)."""
    return _headings(batch, info, to_numpy)


def lead_features(batch: dict, info: Any, u: np.ndarray) -> np.ndarray:
    """(B, LEAD_FEATURES) float32 from the other entities at t0 (module docstring)."""
    vel = to_numpy(batch["t0_vel"]).astype(np.float64)
    b = len(vel)
    out = np.zeros((b, LEAD_FEATURES), np.float32)
    out[:, 1] = 1.0
    out[:, 4] = 1.0
    if "others_index" not in batch or "layers" not in batch:  # a source without entity rasters
        return out
    layers_shape = to_numpy(batch["layers"]).shape
    t1, h, w = layers_shape[1:]
    t_last = t1 - 2  # others_index frames are 0..T-1, the last is t0
    oi = to_numpy(batch["others_index"]).astype(np.int64)
    if not len(oi):
        return out
    ob = to_numpy(batch["others_batch"]).astype(np.int64)
    st = to_numpy(batch["others_state"]).astype(np.float64)
    keep = oi // (h * w) == t_last
    oi, ob, st = oi[keep] % (h * w), ob[keep], st[keep]
    if not len(oi):
        return out
    scales = np.asarray(getattr(info, "scales", np.ones(14)), np.float64).reshape(-1)
    ov = st[:, :2] * (scales[7:9] if len(scales) >= 9 else 1.0)  # m/s
    extent = float(info.extent_m)
    p = _pixel_xy(oi, w, extent / w, extent)
    ub = u[ob]
    along = (p * ub).sum(1)
    lat = p[:, 1] * ub[:, 0] - p[:, 0] * ub[:, 1]
    v_along = (ov * ub).sum(1)
    speed_t = (vel * u).sum(1)
    dist = np.hypot(p[:, 0], p[:, 1])
    np.add.at(out[:, 6], ob, (dist < 15.0).astype(np.float32) / 10.0)
    # Traffic flow within 30 m: entities moving with the target, across it, or standing. Cross traffic moving
    # or the target's own stream standing is how the other agents show a light without the light masks.
    o_speed = np.hypot(ov[:, 0], ov[:, 1])
    cos = v_along / np.maximum(o_speed, 1e-9)
    near30 = dist < 30.0
    with_me = near30 & (o_speed > 0.5) & (cos > 0.8)
    across = near30 & (o_speed > 2.0) & (np.abs(cos) < 0.7)
    standing = near30 & (o_speed <= 0.5)
    n_with = np.zeros(b)
    np.add.at(n_with, ob[with_me], 1.0)
    v_with = np.zeros(b)
    np.add.at(v_with, ob[with_me], v_along[with_me])
    out[:, 7] = np.where(n_with > 0, v_with / np.maximum(n_with, 1), 0.0) / 10.0
    out[:, 8] = n_with / 5.0
    np.add.at(out[:, 9], ob[across], 1.0 / 5.0)
    np.add.at(out[:, 10], ob[standing], 1.0 / 10.0)
    for sign, col in ((1.0, 0), (-1.0, 3)):
        a = sign * along
        cor = (np.abs(lat) < CORRIDOR_HALF_M) & (a > 0.5) & (a < LEAD_RANGE_M)
        if not cor.any():
            continue
        gap = np.full(b, np.inf)
        np.minimum.at(gap, ob[cor], a[cor])
        has = np.isfinite(gap)
        out[has, col] = 1.0
        out[has, col + 1] = gap[has] / LEAD_RANGE_M
        if sign > 0:
            # the lead's velocity: mean over the entities within 1 m of the gap
            near = cor & (a <= gap[ob] + 1.0)
            vs = np.zeros(b)
            ns = np.zeros(b)
            np.add.at(vs, ob[near], v_along[near])
            np.add.at(ns, ob[near], 1.0)
            lv = np.where(ns > 0, vs / np.maximum(ns, 1), 0.0)
            out[has, 2] = lv[has] / 10.0
            # closing speed (positive: the gap shrinks), in slot 5 after the back group's two
            out[has, 5] = (speed_t[has] - lv[has]) / 10.0
    return out


class RoutePrior:
    """The Rules path of each event of one dataset, cached by event id (module docstring)."""

    def __init__(self, dataset_dir: str | Path | None) -> None:
        self.dataset_dir = Path(dataset_dir) if dataset_dir else None
        self._graphs: dict[str, Any] = {}
        self._cache: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._tl: dict[str, str] | None = None

    def _graph(self, map_id: str) -> Any:
        if map_id not in self._graphs:
            if self.dataset_dir is None:
                raise UserError("the route prior needs the dataset's canonical maps")
            mdir = self.dataset_dir / "canonical" / "maps" / map_id
            if not (mdir / "map.json").is_file():
                raise UserError(f"{mdir}: map {map_id!r} is missing (the route prior reads the canonical maps)")
            vm = read_map(mdir)
            self._graphs[map_id] = B.lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
        return self._graphs[map_id]

    def _tl_states(self) -> dict[str, str]:
        if self._tl is None:
            self._tl = B.load_tl_states(self.dataset_dir) if self.dataset_dir else {}
        return self._tl

    def batch(self, batch: dict, u: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """route_xy (B, ROUTE_POINTS, 2) float32 raster frame, route features (B, ROUTE_FEATURES) float32 and the
        distances (B, 2) m along the route to the first stop line where the Rules baseline halts: a light
        whose t0 state is ``stop``, and a stop sign (inf: none)."""
        ids = batch["event_id"]
        m = to_numpy(batch["map_from_raster"]).astype(np.float64)
        vel = to_numpy(batch["t0_vel"]).astype(np.float64)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        xy = np.zeros((len(ids), ROUTE_POINTS, 2), np.float32)
        feat = np.zeros((len(ids), ROUTE_FEATURES), np.float32)
        halt = np.full((len(ids), 2), np.inf)
        for i, eid in enumerate(ids):
            key = f"{batch['map_id'][i]}/{eid}"
            hit = self._cache.get(key)
            if hit is None:
                hit = self._one(batch["map_id"][i], eid, m[i], u[i], bool(known[i]), float(speed[i]))
                self._cache[key] = hit
            xy[i], feat[i], halt[i] = hit
        return xy, feat, halt

    def _one(self, map_id: str, event_id: str, m: np.ndarray, u: np.ndarray, known: bool, speed: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One event: raster-frame map transform ``m`` (3, 3), unit heading ``u`` (2,) raster frame, whether
        its sign is known, t0 speed (m/s) -> (route_xy, route features, halt distances) (``batch``)."""
        return route_prior_one(self._graph(map_id), m, u, known, speed, self._tl_states().get(event_id, "") or "")


def context_inputs(source: Any, batch: dict, cfg: Any, device: Any, priors: dict | None = None
                   ) -> dict[str, Any] | None:
    """The context tensors a model of ``cfg`` needs for ``batch`` (None when it needs none): ``feat``
    (B, CONTEXT_FEATURES) (zeros for the groups the model is not given) and ``route_xy`` (B, ROUTE_POINTS, 2).
    ``priors``: a cache of ``RoutePrior`` per dataset folder (so each event's path is computed once).

    The route prior of a model given the road comes from the batch's ``route_xy`` / ``route_feat`` /
    ``route_halt_m`` (shards of schema v2, computed by the rasterize stage: no canonical map is read here);
    for a batch without them (v1 shards: re-run ``rotr-data rasterize`` to add them) it is computed from the
    dataset's canonical maps as before, by ``RoutePrior``, the same values event by event. The lead features
    and the headings are computed from the batch (vectorized numpy, no map)."""
    import torch  # local: optional here (scoring a predictions file needs no torch)

    use_ctx = bool(getattr(cfg, "context", False))
    use_route = getattr(cfg, "residual", "none") == "route" or bool(getattr(cfg, "grid_prior", False))
    if not (use_ctx or use_route):
        return None
    groups = tuple(cfg.channels)
    u, known = headings(batch, source.info)
    feat = np.zeros((len(u), CONTEXT_FEATURES), np.float32)
    out: dict[str, Any] = {}
    if use_ctx and "other" in groups:
        feat[:, :LEAD_FEATURES] = lead_features(batch, source.info, u)
    stored = all(k in batch for k in ROUTE_KEYS)
    if "road" in groups and (stored or getattr(source, "dataset_dir", None) is not None):
        if stored:  # v2 shards: computed at rasterize time, the same values as RoutePrior's
            xy = to_numpy(batch["route_xy"]).astype(np.float32)
            rf = to_numpy(batch["route_feat"]).astype(np.float32)
            halt = to_numpy(batch["route_halt_m"]).astype(np.float64)
        else:  # v1 shards (or a source without them): from the canonical maps, event by event
            key = str(getattr(source, "dataset_dir", None))
            cache = priors if priors is not None else _PRIORS
            if key not in cache:
                cache[key] = RoutePrior(getattr(source, "dataset_dir", None))
            xy, rf, halt = cache[key].batch(batch, u, known)
        if "dynamic" not in groups:
            rf = rf.copy()
            rf[:, [2, 4]] = 0.0  # the light states are the dynamic group's
            halt = halt[:, 1]  # stop signs only: the light states are the dynamic group's
        else:
            halt = halt.min(1)
        if use_ctx:
            feat[:, LEAD_FEATURES:] = rf
    else:
        xy = (np.arange(ROUTE_POINTS)[None, :, None] * ROUTE_STEP_M * u[:, None, :]).astype(np.float32)
        halt = np.full(len(u), np.inf)
    vel = to_numpy(batch["t0_vel"]).astype(np.float64)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    out["feat"] = torch.from_numpy(feat).to(device)
    out["route_xy"] = torch.from_numpy(xy).to(device)
    out["route_s"] = torch.from_numpy(B.rules_arc(speed, halt, _steps(source.info)).astype(np.float32)).to(device)
    return out


def _steps(info: Any) -> np.ndarray:
    return np.arange(1, int(info.future_steps) + 1) * float(info.future_dt_s)


_PRIORS: dict[str, RoutePrior] = {}

"""Baselines without learning (Hong et al. 2019, Table 2 and a rule-based stand-in).

* ``linear``: the most recent velocity and acceleration held constant: x(t) = v·t + ½·a·t².
* ``cv``: constant velocity: x(t) = v·t.
* ``rules``: a rule-based lane follower (this is *not* the paper's closed-source "Industry" baseline): constant
  speed along a path that starts where the target is and joins the centreline of the matched lane, stopping at
  red lights and at stop lines.

  - Matched lane: the vehicle-lane centreline segment nearest the target's t0 position within 3 m whose
    direction agrees with the heading (direction of the t0 velocity) within 60°. No match, or speed < 0.5 m/s:
    falls back to constant velocity (which for a stopped target is standing still).
  - Lane path: from the matched lane, follow successors; at a fork take the successor whose chord
    (first → last centreline point) is best aligned with the t0 heading; past the last lane, extend straight.
  - Join (``rules_route``): the predicted path starts exactly at the t0 position with the t0 heading and
    settles onto the lane path. In the Frenet frame of the lane path (s: arc length along the centreline from
    the projection of the t0 position, m; l: signed lateral offset, m, positive to the left of the lane
    direction) the offset is the cubic Hermite l(s) = h₀₀(s/L)·l₀ + h₁₀(s/L)·L·l′₀ for 0 ≤ s ≤ L, 0 beyond:
    l(0) = l₀ (the t0 offset), l′(0) = l′₀ ≈ tan(Δψ)·(1 − κ·l₀) (Δψ: heading minus lane direction at the
    projection, clipped to ±``JOIN_MAX_ANGLE_DEG``; κ: the centreline's curvature there; l′₀ is solved so
    that the path's tangent at s = 0 is the heading exactly), l(L) = l′(L) = 0. The join length grows with speed:
    L = clip(``JOIN_MIN_M`` + T·|v₀|, ``JOIN_MIN_M``, ``JOIN_MAX_M``), the distance a driver covers while
    settling back into the lane, with T ≥ ``JOIN_TIME_S`` the shortest time whose return keeps the lateral
    acceleration v²·|l″| within ``JOIN_LAT_ACC_MPS2`` (``join_time``: 5 m, 2.5 s, 0.5 m/s², 60 m; a larger
    offset, or a target moving across its lane, is returned at the same gentle lateral acceleration).
    Map frame, m. A target on the centreline and aligned with it
    (l₀ = 0, Δψ = 0) gets the centreline itself.
  - Speed profile: arc lengths (``rules_arc``) are measured along the joined path, and stop lines are found on
    the lane path and carried over to the joined path's arc length.
  - Stops: the first stop line on the path (a ``road_lines`` row of kind ``stop`` governing a lane of the path;
    its position is the projection of the line's midpoint onto the lane path) at least 0.5 m ahead stops the
    target 1 m before it, decelerating uniformly, when the line belongs to a traffic light whose state for the
    target's lane at t0 is ``stop`` (the event's ``tl_state`` from ``DIR/events.parquet``), or when it belongs
    to no traffic light (a stop sign).

  Handedness: nothing here depends on the driving side. Matching takes the nearest lane that agrees with the
  heading, forks are chosen by angle, stop lines by position, and the join's offset is signed, so a mirrored
  (left-hand traffic) map gives the mirrored prediction (``tests/test_left_hand.py``). ``driving_side`` infers
  the side of a map from its geometry, for reports and checks.

  The lane graph, the lane match and the join (numpy only) are ``rotr_data.routing.lanes``, which the rasterize
  stage uses for the route prior; their names are re-exported here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from rotr_data.canonical import read_map
from rotr_data.geometry.polyline import project_point

# The lane machinery (numpy only) lives in the data package, where the rasterize stage computes the route prior
# with it; its names stay available here.
from rotr_data.routing.lanes import (  # noqa: F401
    JOIN_LAT_ACC_MPS2,
    JOIN_MAX_ANGLE_DEG,
    JOIN_MAX_M,
    JOIN_MIN_M,
    JOIN_TIME_S,
    LaneGraph,
    RulesRoute,
    driving_side,
    interp_path,
    join_length,
    join_time,
    lane_graph,
    match_lane,
    match_lanes,
    rules_route,
)
from rotr_model.data import to_numpy
from rotr_model.errors import UserError

BASELINES = ("linear", "cv", "rules")


def constant_velocity(vel: np.ndarray, steps_s: np.ndarray) -> np.ndarray:
    """vel (E, 2) m/s -> positions (E, F, 2) m (raster frame, origin at t0)."""
    return vel[:, None, :] * steps_s[None, :, None]


def linear(vel: np.ndarray, acc: np.ndarray, steps_s: np.ndarray) -> np.ndarray:
    """vel, acc (E, 2) -> positions (E, F, 2): v·t + ½·a·t²."""
    t = steps_s[None, :, None]
    return vel[:, None, :] * t + 0.5 * np.nan_to_num(acc)[:, None, :] * t ** 2


# --------------------------------------------------------------------------------------------- rules
def rules_path(graph: LaneGraph, p: np.ndarray, heading: float, length: float, *, speed: float
               ) -> tuple[np.ndarray, float, list[tuple[np.ndarray, bool]]] | None:
    """The joined path polyline (P, 2) (``rules_route``), the arc length of p on it (0: it starts at p), and
    the stop lines of its lanes; None when no lane matches."""
    r = rules_route(graph, p, heading, length, speed=speed)
    return None if r is None else (r.path, 0.0, r.stops)


def rules_one(graph: LaneGraph, p: np.ndarray, v: np.ndarray, tl_state: str, steps_s: np.ndarray
              ) -> np.ndarray | None:
    """Map-frame future positions (F, 2) of one target at p (2,) with velocity v (2,); None: no lane."""
    speed = float(np.hypot(*v))
    if speed < 0.5:
        return None
    heading = float(np.arctan2(v[1], v[0]))
    horizon = speed * float(steps_s[-1])
    r = rules_route(graph, p, heading, horizon + 5.0, speed=speed)
    if r is None:
        return None
    s = rules_arc(np.array([speed]), np.array([r.halt(tl_state)]), steps_s)[0]
    return interp_path(r.path, s)


def halt_distance(path: np.ndarray, s0: float, stops: list[tuple[np.ndarray, bool]], tl_state: str) -> float:
    """Arc length (m) from s0 along ``path`` to the first stop line where the Rules follower halts: a stop sign,
    or a light whose state for the target's lane at t0 is ``stop``; lines within 3 m of the path and ≥ 0.5 m
    ahead. inf: none. (``RulesRoute.halt`` does the same for a joined path, locating lines on its lane.)"""
    best = np.inf
    for mid, is_tl in stops:
        if is_tl and tl_state != "stop":
            continue
        sl, dist = project_point(mid, path)
        if dist < 3.0 and sl - s0 >= 0.5:
            best = min(best, sl - s0)
    return best


def rules_arc(speed: np.ndarray, halt_m: np.ndarray, steps_s: np.ndarray) -> np.ndarray:
    """The Rules follower's arc length (E, F) m along its path: constant speed, or a uniform deceleration to
    1 m before the halting stop line ``halt_m`` (E,) m ahead (inf: none) when the target would reach it within
    the horizon. Targets slower than 0.5 m/s keep constant speed."""
    sp = np.asarray(speed, np.float64)[:, None]
    t = steps_s[None, :]
    d = np.maximum(np.asarray(halt_m, np.float64) - 1.0, 0.0)[:, None]
    stop = (sp >= 0.5) & np.isfinite(d) & (d < sp * float(steps_s[-1]))
    with np.errstate(divide="ignore", invalid="ignore"):
        a = sp ** 2 / (2 * np.maximum(d, 1e-3))
        t_stop = sp / a
        dec = np.where(t < t_stop, sp * t - 0.5 * a * t ** 2, d)
    return np.where(stop, dec, sp * t)


def load_tl_states(dataset_dir: Path) -> dict[str, str]:
    """event_id -> tl_state from ``DIR/events.parquet`` (the split stage's output); {} if absent."""
    f = Path(dataset_dir) / "events.parquet"
    if not f.is_file():
        return {}
    t = pq.read_table(f, columns=["event_id", "tl_state"])
    return dict(zip(t.column("event_id").to_pylist(), t.column("tl_state").to_pylist()))


def rules(truth: Any, dataset_dir: Path | None, steps_s: np.ndarray, *,
          graphs: dict[str, LaneGraph] | None = None, tl_states: dict[str, str] | None = None) -> np.ndarray:
    """Rules baseline for every event of ``truth`` (evaluate.Truth) -> raster-frame positions (E, F, 2).

    Maps are read from ``DIR/canonical/maps/<map_id>`` (or given in ``graphs``); events without a matched lane
    get constant velocity."""
    graphs = dict(graphs or {})
    if tl_states is None:
        tl_states = load_tl_states(dataset_dir) if dataset_dir else {}
    m = to_numpy(truth.map_from_raster).astype(np.float64)
    vel = to_numpy(truth.t0_vel).astype(np.float64)
    out = constant_velocity(vel, steps_s)
    for i, (eid, mid) in enumerate(zip(truth.event_id, truth.map_id)):
        if mid not in graphs:
            if dataset_dir is None:
                raise UserError("the rules baseline needs the dataset's canonical maps")
            mdir = Path(dataset_dir) / "canonical" / "maps" / mid
            if not (mdir / "map.json").is_file():
                raise UserError(f"{mdir}: map {mid!r} of event {eid} is missing (rules baseline)")
            vm = read_map(mdir)
            graphs[mid] = lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
        r, t = m[i, :2, :2], m[i, :2, 2]
        fut = rules_one(graphs[mid], t.copy(), r @ vel[i], tl_states.get(eid, "") or "", steps_s)
        if fut is not None:
            out[i] = (fut - t) @ r  # map -> raster: Rᵀ (p − t)
    return out

"""Baselines without learning (Hong et al. 2019, Table 2 and a rule-based stand-in).

* ``linear``: the most recent velocity and acceleration held constant: x(t) = v·t + ½·a·t².
* ``cv``: constant velocity: x(t) = v·t.
* ``rules``: a rule-based lane follower (this is *not* the paper's closed-source "Industry" baseline): constant
  speed along the centreline of the matched lane, stopping at red lights and at stop lines.

  - Matched lane: the vehicle-lane centreline segment nearest the target's t0 position within 3 m whose
    direction agrees with the heading (direction of the t0 velocity) within 60°. No match, or speed < 0.5 m/s:
    falls back to constant velocity (which for a stopped target is standing still).
  - Path: from the projection onto that lane, follow successors; at a fork take the successor whose chord
    (first → last centreline point) is best aligned with the t0 heading; past the last lane, extend straight.
  - Stops: the first stop line on the path (a ``road_lines`` row of kind ``stop`` governing a lane of the path;
    its position is the projection of the line's midpoint onto the path) at least 0.5 m ahead stops the target
    1 m before it, decelerating uniformly, when the line belongs to a traffic light whose state for the
    target's lane at t0 is ``stop`` (the event's ``tl_state`` from ``DIR/events.parquet``), or when it belongs
    to no traffic light (a stop sign).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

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
@dataclass
class LaneGraph:
    """Vehicle lanes of one map as numpy polylines, plus their successors and stop lines."""

    ids: list[str]
    lines: list[np.ndarray]
    """Centreline (P, 2) m, map frame, per lane."""
    successors: list[list[int]]
    stops: list[list[tuple[np.ndarray, bool]]]
    """Per lane: (stop-line midpoint (2,), governed by a traffic light)."""
    seg_a: np.ndarray
    seg_b: np.ndarray
    seg_lane: np.ndarray
    seg_s: np.ndarray
    """Arc length at each segment's start along its lane."""


def lane_graph(lanes: Any, road_lines: Any, traffic_light_lanes: Any) -> LaneGraph:
    """Build from the canonical map tables (pyarrow: ``lanes``, ``road_lines``, ``traffic_light_lanes``)."""
    from rotr_data.canonical import polylines_to_numpy

    ids = lanes.column("lane_id").to_pylist()
    types = lanes.column("lane_type").to_pylist() if "lane_type" in lanes.column_names else ["vehicle"] * len(ids)
    pts, off = polylines_to_numpy(lanes.column("centerline"), 3)
    keep = [i for i, t in enumerate(types) if t in ("vehicle", "bus", "other")]
    pos = {ids[i]: j for j, i in enumerate(keep)}
    lines = [pts[off[i]: off[i + 1], :2] for i in keep]
    succ_all = lanes.column("successors").to_pylist()
    successors = [[pos[s] for s in succ_all[i] if s in pos] for i in keep]
    stops: list[list[tuple[np.ndarray, bool]]] = [[] for _ in keep]
    tl_lines = set(x for x in traffic_light_lanes.column("stop_line_id").to_pylist() if x) \
        if traffic_light_lanes.num_rows else set()
    tl_regs = set(traffic_light_lanes.column("signal_id").to_pylist()) if traffic_light_lanes.num_rows else set()
    if road_lines.num_rows:
        lp, loff = polylines_to_numpy(road_lines.column("polyline"), 2)
        for j, (kind, lid, lanes_of, reg) in enumerate(zip(
                road_lines.column("kind").to_pylist(), road_lines.column("line_id").to_pylist(),
                road_lines.column("lane_ids").to_pylist(), road_lines.column("regulatory_id").to_pylist())):
            if kind != "stop":
                continue
            mid = lp[loff[j]: loff[j + 1]].mean(0)
            is_tl = lid in tl_lines or (reg is not None and reg in tl_regs)
            for la in lanes_of or []:
                if la in pos:
                    stops[pos[la]].append((mid, is_tl))
    sa, sb, sl, ss = [], [], [], []
    for j, ln in enumerate(lines):
        if len(ln) < 2:
            continue
        seg = np.diff(ln, axis=0)
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))[:-1]])
        sa.append(ln[:-1])
        sb.append(ln[1:])
        sl.append(np.full(len(seg), j))
        ss.append(cum)
    cat = (lambda x, d: np.concatenate(x) if x else np.zeros(d))  # noqa: E731
    return LaneGraph(ids=[ids[i] for i in keep], lines=lines, successors=successors, stops=stops,
                     seg_a=cat(sa, (0, 2)), seg_b=cat(sb, (0, 2)), seg_lane=cat(sl, (0,)).astype(np.int64),
                     seg_s=cat(ss, (0,)))


def _wrap(a: np.ndarray | float) -> Any:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _project(p: np.ndarray, line: np.ndarray) -> tuple[float, float]:
    """(arc length of the projection of p onto polyline (P, 2), distance)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    ln = np.hypot(ab[:, 0], ab[:, 1])
    u = np.clip(((p - a) * ab).sum(1) / np.maximum(ln ** 2, 1e-12), 0, 1)
    d = np.hypot(*(a + u[:, None] * ab - p).T)
    k = int(np.argmin(d))
    return float(np.concatenate([[0.0], np.cumsum(ln)])[k] + u[k] * ln[k]), float(d[k])


def rules_path(graph: LaneGraph, p: np.ndarray, heading: float, length: float
               ) -> tuple[np.ndarray, float, list[tuple[np.ndarray, bool]]] | None:
    """Path polyline (P, 2) from the matched lane's start, the arc length of p on it, and the stop lines of its
    lanes; None when no lane matches."""
    if len(graph.seg_a) == 0:
        return None
    ab = graph.seg_b - graph.seg_a
    den = np.maximum((ab ** 2).sum(1), 1e-12)
    u = np.clip(((p - graph.seg_a) * ab).sum(1) / den, 0, 1)
    d = np.hypot(*(graph.seg_a + u[:, None] * ab - p).T)
    seg_dir = np.arctan2(ab[:, 1], ab[:, 0])
    ok = (d < 3.0) & (np.abs(_wrap(seg_dir - heading)) < np.radians(60))
    if not ok.any():
        return None
    k = np.flatnonzero(ok)[np.argmin(d[ok])]
    lane = int(graph.seg_lane[k])
    pts = [graph.lines[lane]]
    stops = list(graph.stops[lane])
    s0, _ = _project(p, graph.lines[lane])
    total = float(np.hypot(*np.diff(graph.lines[lane], axis=0).T).sum())
    seen = {lane}
    cur = lane
    while total - s0 < length:
        cands = [s for s in graph.successors[cur] if s not in seen and len(graph.lines[s]) >= 2]
        if not cands:
            break
        chords = [graph.lines[s][-1] - graph.lines[s][0] for s in cands]
        ang = [abs(_wrap(np.arctan2(c[1], c[0]) - heading)) for c in chords]
        cur = cands[int(np.argmin(ang))]
        seen.add(cur)
        pts.append(graph.lines[cur][1:] if np.allclose(graph.lines[cur][0], pts[-1][-1]) else graph.lines[cur])
        stops += graph.stops[cur]
        total += float(np.hypot(*np.diff(np.concatenate([pts[-2][-1:], pts[-1]]), axis=0).T).sum())
    path = np.concatenate(pts)
    # extend straight beyond the last lane
    last = path[-1] - path[-2] if len(path) >= 2 else np.array([np.cos(heading), np.sin(heading)])
    last = last / max(np.hypot(*last), 1e-9)
    path = np.concatenate([path, path[-1:] + last * (length + 1.0)])
    return path, s0, stops


def interp_path(path: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s (F,) along path (P, 2)."""
    seg = np.diff(path, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    return np.stack([np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])], -1)


def rules_one(graph: LaneGraph, p: np.ndarray, v: np.ndarray, tl_state: str, steps_s: np.ndarray
              ) -> np.ndarray | None:
    """Map-frame future positions (F, 2) of one target at p (2,) with velocity v (2,); None: no lane."""
    speed = float(np.hypot(*v))
    if speed < 0.5:
        return None
    heading = float(np.arctan2(v[1], v[0]))
    horizon = speed * float(steps_s[-1])
    res = rules_path(graph, p, heading, horizon + 5.0)
    if res is None:
        return None
    path, s0, stops = res
    halt = halt_distance(path, s0, stops, tl_state)
    s = rules_arc(np.array([speed]), np.array([halt]), steps_s)[0]
    return interp_path(path, s0 + s)


def halt_distance(path: np.ndarray, s0: float, stops: list[tuple[np.ndarray, bool]], tl_state: str) -> float:
    """Arc length (m) from s0 along ``path`` to the first stop line where the Rules follower halts: a stop sign,
    or a light whose state for the target's lane at t0 is ``stop``; lines within 3 m of the path and ≥ 0.5 m
    ahead. inf: none."""
    best = np.inf
    for mid, is_tl in stops:
        if is_tl and tl_state != "stop":
            continue
        sl, dist = _project(mid, path)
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
    import pyarrow.parquet as pq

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
    from rotr_model.data import to_numpy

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
            from rotr_data.canonical import read_map

            vm = read_map(mdir)
            graphs[mid] = lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
        r, t = m[i, :2, :2], m[i, :2, 2]
        fut = rules_one(graphs[mid], t.copy(), r @ vel[i], tl_states.get(eid, "") or "", steps_s)
        if fut is not None:
            out[i] = (fut - t) @ r  # map -> raster: Rᵀ (p − t)
    return out

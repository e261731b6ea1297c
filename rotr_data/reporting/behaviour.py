"""Behaviour figures of a built dataset: does its traffic carry the rules of the road?

Computed from persisted tables only (events before the cap in ``DIR/events/*.parquet``, the canonical
intersections, the t0 rows of the canonical tracks, ``stats/stats.json`` and the sample world's
``raw/world.json`` when present). ``rotr-data stats`` reports them and ``bench/bench_sample_city.py`` checks
them against the targets of the sample city.

Definitions (events before the cap):

* ``parked``: a ``stationary`` target whose t0 position is off every vehicle lane of its map: farther than
  ``PARKED_OFFSET_M`` (half a 3.5 m lane) from every vehicle-lane centreline point whose direction is within
  ``PARKED_HEADING_DEG`` of the target's heading (either way round for the heading, since a box's yaw is
  only defined up to the vehicle's facing). A car queued at a light stands on its lane's centreline, a
  parked car at the kerb or in a lot does not; the test reads only the canonical lanes, so it is the same
  for the sample world and every real map (left-hand traffic included). Events of a map without lanes (and
  events whose t0 state is not found) are never parked (``parked_unknown_events`` counts them);
* ``parked_share``: parked events over all events;
* ``stationary_share``: maneuver ``stationary`` (final displacement < 2 m) over the events that are not
  parked (the targets that wait in traffic); ``stationary_share_all``: the same over every event;
* ``moving_t0_speed_p50_mps``: median t0 speed of the non-stationary events;
* ``speed_moving_p50_mps``: median t0 speed of the targets faster than 0.5 m/s at t0;
* ``lane_change_share``: maneuver ``lane_change`` over the events that are not ``stationary`` (a standing
  target changes no lane, so the movers' manoeuvre mix compares across datasets whatever their share of parked
  and queued cars); ``lane_change_share_all``: over every event;
* ``stopped_move_off_share``: of the non-parked targets below 0.5 m/s at t0, those not stationary over the
  5 s (queues discharging; a parked car is not waiting to go); ``stopped_move_off_share_all``: over every
  stopped target;
* ``busiest_intersection_share``: events at the intersection that holds the most;
* ``turn_share``: maneuver ``left`` or ``right`` over the non-parked events; ``turn_share_all``: over every
  event;
* ``signal_approach_light_share``: of targets outside a signalized intersection's polygon whose heading
  points at its centroid (within 45°), those with a ``tl_state``;
* ``accel_abs_p50_mps2``: median acceleration magnitude at t0 (perception noise shows here);
* ``accel_abs_moving_p50_mps2``: the same over targets faster than 0.5 m/s at t0 (comparable across datasets
  whatever their share of parked vehicles);
* ``intersections_with_events``; ``controls``: events per control type and split (after the split);
* ``js_tl_state`` / ``js_maneuver``: train/test Jensen-Shannon divergence (``stats.json``);
* ``teleports``: from the sample world's ``world.json`` (SUMO's count).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

TARGETS: dict[str, tuple[str, float]] = {
    "stationary_share": ("<=", 0.35),
    "moving_t0_speed_p50_mps": (">=", 4.0),
    "stopped_move_off_share": (">=", 0.30),
    "busiest_intersection_share": ("<=", 0.10),
    "turn_share": (">=", 0.20),
    "signal_approach_light_share": (">=", 0.95),
    "js_tl_state": ("<=", 0.05),
    "js_maneuver": ("<=", 0.05),
    "intersections_with_events": (">=", 60),
    "teleports": ("<=", 0),
    "accel_abs_p50_mps2": ("<=", 0.25),
}
"""The sample city's targets (default build): figure -> (comparison, bound)."""

PARKED_OFFSET_M = 1.75
"""A stationary target this far from every direction-matching vehicle-lane centreline is parked (m)."""
PARKED_HEADING_DEG = 60.0
"""Heading tolerance of a matching lane (deg)."""
_LANE_STEP_M = 0.5
_CELL_M = 10.0


def _lane_points(out_dir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """map_id -> (points (N, 2) m, direction (N,) rad) of every vehicle-lane centreline, densified to 0.5 m."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for p in sorted((out_dir / "canonical" / "maps").glob("*/lanes.parquet")):
        t = pq.read_table(p, columns=["lane_type", "centerline"])
        pts, dirs = [], []
        for lt, cl in zip(t.column("lane_type").to_pylist(), t.column("centerline").to_pylist()):
            if lt not in ("vehicle", "bus") or not cl or len(cl) < 2:
                continue
            c = np.asarray(cl, dtype=float)[:, :2]
            seg = np.diff(c, axis=0)
            ln = np.hypot(seg[:, 0], seg[:, 1])
            for a, d, L in zip(c[:-1], seg, ln):
                if L <= 0:
                    continue
                k = max(int(np.ceil(L / _LANE_STEP_M)), 1)
                f = (np.arange(k) + 0.5) / k
                pts.append(a[None, :] + f[:, None] * d[None, :])
                dirs.append(np.full(k, np.arctan2(d[1], d[0])))
        if pts:
            out[p.parent.name] = (np.concatenate(pts), np.concatenate(dirs))
    return out


def off_lane(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, lanes: tuple[np.ndarray, np.ndarray],
             offset_m: float = PARKED_OFFSET_M, heading_deg: float = PARKED_HEADING_DEG) -> np.ndarray:
    """Per query (x, y, yaw), whether no lane point of ``lanes`` (points, directions) within ``offset_m``
    has a direction within ``heading_deg`` of ``yaw`` or of ``yaw + pi``. NaN queries are not off-lane."""
    pts, dirs = lanes
    key = np.floor(pts / _CELL_M).astype(np.int64)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, pts, dirs = key[order], pts[order], dirs[order]
    cells: dict[tuple[int, int], slice] = {}
    if len(key):
        brk = np.flatnonzero(np.any(np.diff(key, axis=0) != 0, axis=1)) + 1
        starts = np.concatenate([[0], brk])
        ends = np.concatenate([brk, [len(key)]])
        for s0, e0 in zip(starts, ends):
            cells[(int(key[s0, 0]), int(key[s0, 1]))] = slice(int(s0), int(e0))
    tol = np.radians(heading_deg)
    out = np.zeros(len(x), dtype=bool)
    for i in range(len(x)):
        if not (np.isfinite(x[i]) and np.isfinite(y[i]) and np.isfinite(yaw[i])):
            continue
        cx, cy = int(np.floor(x[i] / _CELL_M)), int(np.floor(y[i] / _CELL_M))
        idx = [cells[(a, b)] for a in (cx - 1, cx, cx + 1) for b in (cy - 1, cy, cy + 1) if (a, b) in cells]
        if not idx:
            out[i] = True
            continue
        p = np.concatenate([pts[s] for s in idx])
        d = np.concatenate([dirs[s] for s in idx])
        near = np.hypot(p[:, 0] - x[i], p[:, 1] - y[i]) <= offset_m
        dpsi = np.abs(np.arctan2(np.sin(d[near] - yaw[i]), np.cos(d[near] - yaw[i])))
        out[i] = not np.any((dpsi < tol) | (dpsi > np.pi - tol))
    return out


def _read_events(out_dir: Path) -> pa.Table:
    files = sorted((out_dir / "events").glob("*.parquet"))
    if not files:
        return pa.table({})
    return pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")


def _t0_states(out_dir: Path, ev: pa.Table, tol_ns: int = 60_000_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target (x, y, yaw) at t0 per event row, map frame (m, rad), from the canonical track row nearest to t0
    (within ``tol_ns``: some sources' event times are on a resampled grid, not the sweep times; NaN when not
    found)."""
    out = np.full((3, ev.num_rows), np.nan)
    logs = ev.column("log_id").to_numpy(zero_copy_only=False).astype(str)
    t0 = ev.column("t0_ns").to_numpy()
    tids = ev.column("track_id").to_numpy(zero_copy_only=False).astype(str)
    rows = np.arange(ev.num_rows)
    for lid in np.unique(logs):
        sel = rows[logs == lid]
        path = out_dir / "canonical" / "logs" / str(lid) / "tracks.parquet"
        if not path.exists():
            continue
        tr = pq.read_table(path, columns=["timestamp_ns", "track_id", "x_m", "y_m", "yaw_rad"])
        tt = tr.column("track_id").to_numpy(zero_copy_only=False).astype(str)
        ts = tr.column("timestamp_ns").to_numpy()
        vals = np.stack([tr.column(c).to_numpy(zero_copy_only=False).astype(float)
                         for c in ("x_m", "y_m", "yaw_rad")])
        order = np.lexsort((ts, tt))
        tt, ts, vals = tt[order], ts[order], vals[:, order]
        for r in sel:
            lo, hi = np.searchsorted(tt, tids[r], "left"), np.searchsorted(tt, tids[r], "right")
            if lo == hi:
                continue
            k = lo + int(np.argmin(np.abs(ts[lo:hi] - t0[r])))
            if abs(int(ts[k]) - int(t0[r])) <= tol_ns:
                out[:, r] = vals[:, k]
    return out[0], out[1], out[2]


def _intersections(out_dir: Path) -> pa.Table:
    parts = []
    for p in sorted((out_dir / "canonical" / "maps").glob("*/intersections.parquet")):
        t = pq.read_table(p, columns=["intersection_id", "control", "centroid_x_m", "centroid_y_m"]) \
            if "centroid_x_m" in pq.read_schema(p).names else None
        if t is None:
            continue
        mid = p.parent.name
        gid = pc.binary_join_element_wise(pa.array([mid] * t.num_rows, pa.string()),
                                     t.column("intersection_id").cast(pa.string()), "/")
        parts.append(pa.table({"intersection_id": gid, "control": t.column("control"),
                               "cx": t.column("centroid_x_m"), "cy": t.column("centroid_y_m")}))
    if not parts:
        return pa.table({"intersection_id": pa.array([], pa.string()), "control": pa.array([], pa.string()),
                         "cx": pa.array([], pa.float64()), "cy": pa.array([], pa.float64())})
    return pa.concat_tables(parts)


def _parked(out_dir: Path, ev: pa.Table, stationary: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
    """(parked, unknown, t0 states or None): parked events are stationary and off every direction-matching
    vehicle lane at t0; unknown ones have no t0 state on a map with lanes."""
    # Parked: stationary and off every direction-matching vehicle lane at t0.
    parked = np.zeros(ev.num_rows, dtype=bool)
    unknown = np.ones(ev.num_rows, dtype=bool)
    t0: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    lanes = _lane_points(out_dir)
    if stationary.any() and lanes:
        t0 = _t0_states(out_dir, ev)
        maps = ev.column("map_id").to_numpy(zero_copy_only=False).astype(str)
        for mid, lp in lanes.items():
            sel = np.flatnonzero(maps == mid)
            ok = sel[np.isfinite(t0[0][sel])]
            unknown[ok] = False
            st = ok[stationary[ok]]
            if len(st):
                parked[st] = off_lane(t0[0][st], t0[1][st], t0[2][st], lp)
    return parked, unknown, t0


def _signal_figures(out_dir: Path, ev: pa.Table, inter: np.ndarray, tl: np.ndarray,
                    t0: tuple[np.ndarray, np.ndarray, np.ndarray] | None, fig: dict[str, Any]) -> dict[str, str]:
    """Add the light-state figures of signalized approaches and the events per control type to ``fig``;
    returns the control type per intersection id."""
    # Light states on approaches to signalized intersections.
    it = _intersections(out_dir)
    ctrl = dict(zip(it.column("intersection_id").to_pylist(), it.column("control").to_pylist()))
    cxy = dict(zip(it.column("intersection_id").to_pylist(),
                   zip(it.column("cx").to_pylist(), it.column("cy").to_pylist())))
    control = np.array([ctrl.get(i, "unknown") for i in inter])
    sig = (control == "signalized") & (ev.column("distance_m").to_numpy(zero_copy_only=False) > 0)
    if sig.any():
        x0, y0, yaw = t0 if t0 is not None else _t0_states(out_dir, ev)
        c = np.array([cxy.get(i, (np.nan, np.nan)) for i in inter], dtype=float)
        bearing = np.arctan2(c[:, 1] - y0, c[:, 0] - x0)
        dpsi = np.abs(np.arctan2(np.sin(bearing - yaw), np.cos(bearing - yaw)))
        approach = sig & (dpsi < np.radians(45))
        fig["signal_approach_events"] = int(approach.sum())
        fig["signal_approach_light_share"] = float((tl[approach] != "").mean()) if approach.any() else None
    else:
        fig["signal_approach_events"] = 0
        fig["signal_approach_light_share"] = None
    fig["events_per_control"] = {str(k): int(v) for k, v in zip(*np.unique(control, return_counts=True))}
    return ctrl


def _split_and_world_figures(out_dir: Path, ctrl: dict[str, str], js: dict[str, Any] | None,
                             fig: dict[str, Any]) -> None:
    """Add the control types per split, the train/test divergences and the sample world's counts to ``fig``."""
    # After the split: control types per split.
    final = out_dir / "events.parquet"
    if final.exists():
        fe = pq.read_table(final, columns=["intersection_id", "split"])
        fc = np.array([ctrl.get(i, "unknown") for i in fe.column("intersection_id").to_pylist()])
        fs = fe.column("split").to_numpy(zero_copy_only=False).astype(str)
        fig["controls_per_split"] = {s: {str(k): int(v) for k, v in zip(*np.unique(fc[fs == s], return_counts=True))}
                                     for s in sorted(set(fs.tolist()))}
    stats = out_dir / "stats" / "stats.json"
    if js is None and stats.exists():
        js = json.loads(stats.read_text()).get("shift_js_divergence", {})
    if js is not None:
        fig["js_tl_state"] = js.get("tl_state")
        fig["js_maneuver"] = js.get("maneuver")
    world = out_dir / "raw" / "world.json"
    if world.exists():
        w = json.loads(world.read_text())
        fig["teleports"] = int(sum(n.get("teleports", 0) for n in w.get("networks", [])))
        fig["collisions"] = int(sum(n.get("collisions", 0) for n in w.get("networks", [])))


def behaviour_figures(out_dir: Path, js: dict[str, Any] | None = None,
                      log_ids: set[str] | None = None) -> dict[str, Any]:
    """The figures above for the dataset in ``out_dir`` (values are None where undefined).

    ``js`` is the train/test divergence table (``stats.json``'s ``shift_js_divergence``); read from
    ``stats/stats.json`` when not given. ``log_ids``: only the events of these logs (e.g. one real source of
    a pooled build).
    """
    out_dir = Path(out_dir)
    ev = _read_events(out_dir)
    if log_ids is not None and ev.num_rows:
        ev = ev.filter(pc.is_in(ev.column("log_id"), pa.array(sorted(log_ids), pa.string())))
    fig: dict[str, Any] = {"events_before_cap": ev.num_rows}
    if ev.num_rows == 0:
        return fig
    man = ev.column("maneuver").to_numpy(zero_copy_only=False).astype(str)
    speed = ev.column("speed_mps").to_numpy(zero_copy_only=False).astype(float)
    acc = ev.column("accel_mps2").to_numpy(zero_copy_only=False).astype(float)
    inter = ev.column("intersection_id").to_numpy(zero_copy_only=False).astype(str)
    tl = ev.column("tl_state").to_numpy(zero_copy_only=False).astype(str)
    stationary = man == "stationary"
    parked, unknown, t0 = _parked(out_dir, ev, stationary)
    fig["parked_share"] = float(parked.mean())
    fig["parked_unknown_events"] = int(unknown.sum())
    fig["stationary_share_all"] = float(stationary.mean())
    fig["stationary_share"] = float(stationary[~parked].mean()) if (~parked).any() else None
    fig["moving_t0_speed_p50_mps"] = float(np.median(speed[~stationary])) if (~stationary).any() else None
    moving = ~stationary
    fig["lane_change_share"] = float((man[moving] == "lane_change").mean()) if moving.any() else None
    fig["lane_change_share_all"] = float((man == "lane_change").mean())
    fast = speed >= 0.5
    fig["speed_moving_p50_mps"] = float(np.median(speed[fast])) if fast.any() else None
    stopped = speed < 0.5
    queued = stopped & ~parked
    fig["stopped_move_off_share"] = float((~stationary[queued]).mean()) if queued.any() else None
    fig["stopped_move_off_share_all"] = float((~stationary[stopped]).mean()) if stopped.any() else None
    _, counts = np.unique(inter, return_counts=True)
    fig["busiest_intersection_share"] = float(counts.max() / len(inter))
    fig["intersections_with_events"] = len(counts)
    turn = np.isin(man, ["left", "right"])
    fig["turn_share"] = float(turn[~parked].mean()) if (~parked).any() else None
    fig["turn_share_all"] = float(turn.mean())
    fig["accel_abs_p50_mps2"] = float(np.nanmedian(acc)) if np.isfinite(acc).any() else None
    mov = (speed >= 0.5) & np.isfinite(acc)
    fig["accel_abs_moving_p50_mps2"] = float(np.median(acc[mov])) if mov.any() else None
    fig["maneuver_counts"] = {str(k): int(v) for k, v in zip(*np.unique(man, return_counts=True))}
    ctrl = _signal_figures(out_dir, ev, inter, tl, t0, fig)
    _split_and_world_figures(out_dir, ctrl, js, fig)
    return fig


def check_targets(fig: dict[str, Any], targets: dict[str, tuple[str, float]] | None = None,
                  ) -> list[tuple[str, Any, str, bool]]:
    """(figure, value, target text, holds) per target."""
    out = []
    for k, (op, bound) in (targets or TARGETS).items():
        v = fig.get(k)
        ok = v is not None and (v <= bound if op == "<=" else v >= bound)
        out.append((k, v, f"{op} {bound:g}", bool(ok)))
    return out

"""Event mining: cut each log into non-overlapping windows and pick the target vehicles near
intersections (paper defaults: 7.5 s windows, 2.5 s of history at 2 Hz, 5 s of future at 1 Hz).

Sampling rule: a track's state at a sample time is the *nearest measured row* within
``tolerance_s`` (default ±50 ms); with ``interpolate: true`` the two rows bracketing the sample time
(each within ``max_gap_s``) are linearly interpolated instead. A track that restarts under the same id
after a gap simply has no state at the sample times inside the gap, so a window that needs them rejects
it as incomplete. Duplicate timestamps were already quarantined at ingest.

Candidates are all (window, track) pairs where the track has at least one row inside the window. Each
is accepted or rejected with exactly one reason, checked in this order: ``not_vehicle`` (class at the
row nearest t0), ``incomplete_history``, ``incomplete_future``, ``far_from_intersection`` (farther than
``radius_m`` from every intersection polygon at t0), or ``no_map`` instead of the distance test when the
log has no map (``map_id == ""``, e.g. a Lyft L5 scene ingested without ``--map``): such a log yields no
events, and every candidate that reaches the distance test is counted, not silently dropped. ``capped`` is
counted later by the split stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import shapely

from rotr_data.canonical.containers import Tracks
from rotr_data.canonical.enums import VEHICLE_CLASSES
from rotr_data.canonical.store import LogData, VectorMap, polylines_to_numpy
from rotr_data.errors import ConfigError
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.lights import traffic_light_states
from rotr_data.mining.maneuver import classify_maneuver
from rotr_data.mining.sampling import SampledStates, sample_states
from rotr_data.mining.schema import EVENTS, REJECT_REASONS, event_ids


@dataclass
class MinedEvents:
    """Events of one log and the funnel counts of its candidates."""

    table: pa.Table
    funnel: dict[str, int]
    """candidates, accepted and one count per rejection reason."""


def _intersection_geoms(vmap: VectorMap) -> tuple[np.ndarray, np.ndarray]:
    pts, off = polylines_to_numpy(vmap.intersections.column("polygon"), 2)
    polys = [shapely.Polygon(pts[off[i]:off[i + 1]]) for i in range(len(off) - 1)]
    polys = [p if p.is_valid else shapely.make_valid(p) for p in polys]
    ids = np.asarray(vmap.intersections.column("intersection_id").to_pylist(), dtype=object)
    return np.asarray(polys, dtype=object), ids


@dataclass
class _Windows:
    """A log's tracks sorted by (track, time) and its (window, track) candidate pairs."""

    order: np.ndarray
    """Row order of the sorted tracks (rows of ``log.tracks``)."""
    codes: np.ndarray
    """Track code per row of ``log.tracks`` (first-appearance order)."""
    codes_s: np.ndarray
    t_s: np.ndarray
    x_s: np.ndarray
    y_s: np.ndarray
    uniq_tracks: np.ndarray
    t0: np.ndarray
    """Prediction time per window (ns)."""
    cand_w: np.ndarray
    cand_code: np.ndarray


def _windows(tr: Tracks, cfg: EventsConfig) -> _Windows | None:
    """Cut the log into windows and list the candidates; None when the log is shorter than one window."""
    # Dictionary-encode track ids (first-appearance order): cheaper than sorting strings, and the
    # output does not depend on the code order (events are sorted by the table key on write).
    enc = pa.array(tr.track_id, pa.string()).dictionary_encode()
    uniq_tracks = np.asarray(enc.dictionary.to_pylist(), dtype=object)
    codes = enc.indices.to_numpy().astype(np.int64)
    order = np.lexsort((tr.timestamp_ns, codes))
    codes_s = codes[order]
    t_s = tr.timestamp_ns[order]
    x_s, y_s = tr.x_m[order], tr.y_m[order]

    t_start = int(t_s.min())
    t_end = int(t_s.max())
    win_ns = round(cfg.window_s * NS)
    n_win = max(0, (t_end - t_start - round((cfg.history_s + cfg.future_s) * NS)) // win_ns + 1)
    if n_win == 0:
        return None
    w_start = t_start + np.arange(n_win, dtype=np.int64) * win_ns
    t0 = w_start + round(cfg.history_s * NS)

    # Candidates: (window, track) pairs with at least one row inside the window.
    w_of_row = (t_s - t_start) // win_ns
    in_range = w_of_row < n_win
    pair = np.unique(w_of_row[in_range] * len(uniq_tracks) + codes_s[in_range])
    return _Windows(order, codes, codes_s, t_s, x_s, y_s, uniq_tracks, t0, pair // len(uniq_tracks),
                    pair % len(uniq_tracks))


def _nearest_intersection(polys: np.ndarray, x0: np.ndarray, y0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distance in m, index into ``polys``) of the intersection polygon nearest each point."""
    pts = shapely.points(x0, y0)
    tree = shapely.STRtree(polys)
    nearest_idx = tree.query_nearest(pts, all_matches=False, return_distance=True)
    (pi, gi), dist = nearest_idx
    d = np.full(len(x0), np.inf)
    g = np.zeros(len(x0), dtype=np.int64)
    d[pi] = dist
    g[pi] = gi
    return d, g


def _event_table(log: LogData, vmap: VectorMap, cfg: EventsConfig, w: _Windows, st: SampledStates,
                 n_h: int, keep: np.ndarray, kd: np.ndarray, kg: np.ndarray, rows_t0: np.ndarray,
                 e_t0: np.ndarray, e_track: np.ndarray, eids: np.ndarray, inter_ids: np.ndarray) -> pa.Table:
    """The events table of the accepted candidates ``keep``: kinematics at t0, maneuver, agents, light."""
    tr = log.tracks
    vx = tr.vx_mps[rows_t0].astype(np.float64)
    vy = tr.vy_mps[rows_t0].astype(np.float64)
    ax = tr.ax_mps2[rows_t0].astype(np.float64)
    ay = tr.ay_mps2[rows_t0].astype(np.float64)
    fx, fy = st.x[keep, n_h:], st.y[keep, n_h:]
    x0k, y0k = st.x[keep, n_h - 1], st.y[keep, n_h - 1]
    # Heading at t0 from the motion over the last history second when moving, else the box yaw.
    hx = x0k - st.x[keep, max(0, n_h - 3)]
    hy = y0k - st.y[keep, max(0, n_h - 3)]
    moved = np.hypot(hx, hy) > 0.5
    yaw0 = np.where(moved, np.arctan2(hy, hx), tr.yaw_rad[rows_t0])
    # That chord's direction is the heading at its midpoint, half its length behind t0.
    maneuver = classify_maneuver(x0k, y0k, yaw0, fx, fy, cfg, yaw0_lag_m=np.where(moved, np.hypot(hx, hy) / 2, 0.0))
    n_agents = _count_agents(tr, w.codes, e_t0, x0k, y0k, w.cand_code[keep], cfg)
    tl_state = traffic_light_states(log, vmap, x0k, y0k, yaw0, e_t0, cfg)
    # Longitudinal direction: the velocity when it is reliable, else the t0 heading (a stopped target's
    # velocity direction is noise); the sign then tells braking from speeding up.
    moving = np.hypot(vx, vy) > 0.5
    lon = np.where(moving, np.arctan2(vy, vx), yaw0)
    accel_lon = ax * np.cos(lon) + ay * np.sin(lon)
    map_id = log.meta.map_id
    return pa.table(
        {
            "event_id": pa.array(eids, pa.string()),
            "log_id": pa.array([log.meta.log_id] * len(keep), pa.string()),
            "map_id": pa.array([map_id] * len(keep), pa.string()),
            "intersection_id": pa.array([f"{map_id}/{i}" for i in inter_ids[kg]], pa.string()),
            "split": pa.array([""] * len(keep), pa.string()),
            "t0_ns": pa.array(e_t0, pa.int64()),
            "track_id": pa.array(e_track, pa.string()),
            "object_class": pa.array(tr.object_class[rows_t0], pa.string()),
            "distance_m": pa.array(kd.astype(np.float32)),
            "speed_mps": pa.array(np.hypot(vx, vy).astype(np.float32)),
            "accel_mps2": pa.array(np.hypot(ax, ay).astype(np.float32)),
            "accel_lon_mps2": pa.array(accel_lon.astype(np.float32)),
            "maneuver": pa.array(maneuver, pa.string()),
            "n_agents": pa.array(n_agents.astype(np.int32)),
            "tl_state": pa.array(tl_state, pa.string()),
            "licence": pa.array([log.meta.licence] * len(keep), pa.string()),
        }
    )


def mine_events(log: LogData, vmap: VectorMap | None, cfg: EventsConfig) -> MinedEvents:
    """Mine the events of one log against its map. Vectorized over tracks, windows and sample times.

    ``vmap=None`` (a log without a map): candidates are counted through the class and completeness checks,
    and those left are rejected as ``no_map``; no events.
    """
    tr: Tracks = log.tracks
    # ``no_map`` only appears in the funnel of a log without a map.
    funnel = {"candidates": 0, "accepted": 0,
              **{r: 0 for r in REJECT_REASONS if r != "no_map" or vmap is None}}
    if len(tr) == 0:
        return MinedEvents(EVENTS.schema.empty_table(), funnel)
    polys, inter_ids = _intersection_geoms(vmap) if vmap is not None else (np.zeros(0, dtype=object), None)
    if vmap is not None and len(polys) == 0:
        raise ConfigError(f"map {vmap.meta.map_id}: has no intersections, so log {log.meta.log_id} yields no events")
    w = _windows(tr, cfg)
    if w is None:
        return MinedEvents(EVENTS.schema.empty_table(), funnel)
    funnel["candidates"] = len(w.cand_w)

    hist = cfg.history_offsets_ns
    q = np.concatenate([hist, cfg.future_offsets_ns])[None, :] + w.t0[w.cand_w][:, None]
    st = sample_states(w.codes_s, w.t_s, w.x_s, w.y_s, w.cand_code, q, cfg)
    n_h = len(hist)
    # Class from the row nearest t0 among the rows of the pair inside the window (t0 itself when present).
    near_t0 = sample_states(w.codes_s, w.t_s, w.x_s, w.y_s, w.cand_code, w.t0[w.cand_w][:, None],
                            EventsConfig(**{**cfg.to_json(), "tolerance_s": cfg.window_s, "interpolate": False}))
    cls = tr.object_class[w.order[near_t0.row[:, 0]]]
    is_vehicle = np.isin(cls.astype(str), list(VEHICLE_CLASSES))
    hist_ok = st.valid[:, :n_h].all(axis=1)
    fut_ok = st.valid[:, n_h:].all(axis=1)

    reason = np.full(len(w.cand_w), -1)
    reason[~is_vehicle] = 0
    reason[(reason < 0) & ~hist_ok] = 1
    reason[(reason < 0) & ~fut_ok] = 2
    alive = np.flatnonzero(reason < 0)
    if vmap is None:
        for i, name in enumerate(REJECT_REASONS[:3]):
            funnel[name] = int((reason == i).sum())
        funnel["no_map"] = len(alive)
        return MinedEvents(EVENTS.schema.empty_table(), funnel)
    d, g = _nearest_intersection(polys, st.x[alive, n_h - 1], st.y[alive, n_h - 1])
    far = d > cfg.radius_m
    reason[alive[far]] = 3
    for i, name in enumerate(REJECT_REASONS[:4]):
        funnel[name] = int((reason == i).sum())

    keep = alive[~far]
    kd, kg = d[~far], g[~far]
    rows_t0 = w.order[st.row[keep, n_h - 1]]
    e_t0 = w.t0[w.cand_w[keep]]
    e_track = w.uniq_tracks[w.cand_code[keep]].astype(object)
    eids = event_ids(log.meta.log_id, e_t0, e_track)
    if cfg.targets_per_window == "one" and len(keep):
        # Deterministic: per window the target nearest an intersection; ties broken by event_id.
        win = w.cand_w[keep]
        sel_order = np.lexsort((eids.astype(str), kd, win))
        first = np.r_[True, win[sel_order][1:] != win[sel_order][:-1]]
        chosen = np.sort(sel_order[first])
        funnel["not_selected_one_per_window"] = int(len(keep) - len(chosen))
        keep, kd, kg, rows_t0, e_t0, e_track, eids = (
            keep[chosen], kd[chosen], kg[chosen], rows_t0[chosen], e_t0[chosen], e_track[chosen], eids[chosen]
        )
    funnel["accepted"] = len(keep)
    assert inter_ids is not None  # vmap is not None here
    table = _event_table(log, vmap, cfg, w, st, n_h, keep, kd, kg, rows_t0, e_t0, e_track, eids, inter_ids)
    return MinedEvents(EVENTS.conform(table, source=f"events of {log.meta.log_id}"), funnel)


def _count_agents(
    tr: Tracks, codes: np.ndarray, e_t0: np.ndarray, x0: np.ndarray, y0: np.ndarray, e_code: np.ndarray,
    cfg: EventsConfig,
) -> np.ndarray:
    """Other agents whose centre lies within the raster extent (square of ``raster_extent_m``) at t0.

    ``codes`` (N,) are integer track codes per row and ``e_code`` the target's code per event. One row per
    track within the sampling tolerance of t0 is counted.
    """
    if len(e_t0) == 0:
        return np.zeros(0, dtype=np.int64)
    tol = round(cfg.tolerance_s * NS)
    ord_t = np.argsort(tr.timestamp_ns, kind="stable")
    ts_sorted = tr.timestamp_ns[ord_t]
    out = np.zeros(len(e_t0), dtype=np.int64)
    half = cfg.raster_extent_m / 2
    times, inv = np.unique(e_t0, return_inverse=True)
    lo_all = np.searchsorted(ts_sorted, times - tol)
    hi_all = np.searchsorted(ts_sorted, times + tol + 1)
    for k in range(len(times)):
        rows = ord_t[lo_all[k]:hi_all[k]]
        _, first = np.unique(codes[rows], return_index=True)
        rows = rows[first]
        ev = np.flatnonzero(inv == k)
        inside = (np.abs(tr.x_m[rows][None, :] - x0[ev, None]) <= half) & (
            np.abs(tr.y_m[rows][None, :] - y0[ev, None]) <= half) & (codes[rows][None, :] != e_code[ev, None])
        out[ev] = inside.sum(axis=1)
    return out

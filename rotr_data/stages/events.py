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

import hashlib
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import pyarrow as pa
import shapely
from pydantic import Field, model_validator

from rotr_data.canonical.containers import Tracks, wrap_angle
from rotr_data.canonical.enums import VEHICLE_CLASSES
from rotr_data.canonical.spec import FieldSpec, TableSpec
from rotr_data.canonical.store import LogData, VectorMap, polylines_to_numpy
from rotr_data.configmodel import NonNegativeFloat, PositiveFloat, StrictConfig
from rotr_data.errors import ConfigError

NS = 1_000_000_000

MANEUVERS = ("straight", "left", "right", "uturn", "stationary", "lane_change")
REJECT_REASONS = ("not_vehicle", "incomplete_history", "incomplete_future", "far_from_intersection", "capped",
                  "no_map")

EVENTS = TableSpec(
    name="events",
    version=2,
    description="One row per (window, target): the prediction time t0 and the target vehicle. "
    "v2 added accel_lon_mps2 (v1 tables are migrated on read with it NaN).",
    sort_by=("log_id", "t0_ns", "track_id"),
    fields=(
        FieldSpec("event_id", pa.string(), "", "sha256(log_id, t0_ns, track_id)[:16] hex: stable, not a row number"),
        FieldSpec("log_id", pa.string(), "", "Log identifier"),
        FieldSpec("map_id", pa.string(), "", "Map identifier"),
        FieldSpec("intersection_id", pa.string(), "", "Nearest intersection (global id map_id/intersection_id)"),
        FieldSpec("split", pa.string(), "", "train, val or test; empty before the split stage"),
        FieldSpec("t0_ns", pa.int64(), "ns", "Prediction time (end of history)"),
        FieldSpec("track_id", pa.string(), "", "Target track id"),
        FieldSpec("object_class", pa.string(), "", "Target class at t0"),
        FieldSpec("distance_m", pa.float32(), "m", "Distance from the target centre to the intersection polygon at t0"),
        FieldSpec("speed_mps", pa.float32(), "m/s", "Target speed at t0"),
        FieldSpec("accel_mps2", pa.float32(), "m/s^2", "Target acceleration magnitude at t0 (NaN if unknown)"),
        FieldSpec("accel_lon_mps2", pa.float32(), "m/s^2",
                  "Signed longitudinal acceleration at t0: the acceleration along the direction of the velocity "
                  "(the t0 heading below 0.5 m/s); negative = braking; NaN if unknown (and in migrated v1 tables)"),
        FieldSpec("maneuver", pa.string(), "", "Maneuver derived from the future", allowed=MANEUVERS),
        FieldSpec("n_agents", pa.int32(), "", "Other agents within the raster extent at t0"),
        FieldSpec("tl_state", pa.string(), "", "Traffic-light state of the target's lane at t0; empty if none"),
        FieldSpec("licence", pa.string(), "", "Licence tag of the source log"),
    ),
    # v1 -> v2 added accel_lon_mps2; a v1 table lacks the velocity and acceleration vectors, so it is unknown.
    migrations={1: lambda t: t.append_column("accel_lon_mps2", pa.array(np.full(t.num_rows, np.nan, np.float32)))},
)


class EventsConfig(StrictConfig):
    """Event-mining settings (``events:`` in a recipe). Times in seconds, distances in metres.

    A strict model (:mod:`rotr_data.configmodel`): wrong types, unknown keys and impossible values are a
    :class:`ConfigError` naming the field and the value."""

    section: ClassVar[str] = "events"

    history_s: PositiveFloat = 2.5
    history_hz: PositiveFloat = 2.0
    future_s: PositiveFloat = 5.0
    future_hz: PositiveFloat = 1.0
    window_s: PositiveFloat = 7.5
    tolerance_s: PositiveFloat = 0.05
    interpolate: bool = False
    max_gap_s: PositiveFloat = 0.25
    """With ``interpolate``: the largest gap between the bracketing rows that may be bridged."""
    targets_per_window: Literal["all", "one"] = "all"
    """``all`` keeps every qualifying vehicle; ``one`` keeps the one nearest an intersection (ties: smallest
    event_id), reproducing the paper's density of about one event per window."""
    radius_m: PositiveFloat = 20.0
    raster_extent_m: PositiveFloat = 50.0
    stationary_m: NonNegativeFloat = 2.0
    turn_deg: Annotated[float, Field(gt=0, lt=180)] = 30.0
    uturn_deg: Annotated[float, Field(gt=0, le=180)] = 150.0
    lane_change_m: PositiveFloat = 2.5

    @model_validator(mode="after")
    def _consistent(self) -> EventsConfig:
        if self.history_s + self.future_s > self.window_s + 1e-9:
            raise ConfigError(
                f"events.history_s + events.future_s ({self.history_s} + {self.future_s}) exceeds events.window_s "
                f"({self.window_s})"
            )
        if abs(self.history_s * self.history_hz - round(self.history_s * self.history_hz)) > 1e-9:
            raise ConfigError("events.history_s * events.history_hz must be a whole number of frames, got "
                              f"{self.history_s} * {self.history_hz}")
        if abs(self.future_s * self.future_hz - round(self.future_s * self.future_hz)) > 1e-9:
            raise ConfigError("events.future_s * events.future_hz must be a whole number of steps, got "
                              f"{self.future_s} * {self.future_hz}")
        if self.uturn_deg <= self.turn_deg:
            raise ConfigError(f"events.uturn_deg ({self.uturn_deg}) must exceed events.turn_deg ({self.turn_deg})")
        return self

    @property
    def history_offsets_ns(self) -> np.ndarray:
        """Offsets of the history frames from t0, ascending, ending at 0 (ns). Default: 6 frames."""
        n = round(self.history_s * self.history_hz)
        return np.round(-np.arange(n, -1, -1) / self.history_hz * NS).astype(np.int64)

    @property
    def future_offsets_ns(self) -> np.ndarray:
        """Offsets of the future control points from t0 (ns). Default: 1 … 5 s."""
        n = round(self.future_s * self.future_hz)
        return np.round(np.arange(1, n + 1) / self.future_hz * NS).astype(np.int64)



def event_ids(log_id: str, t0_ns: np.ndarray, track_id: np.ndarray) -> np.ndarray:
    """Stable event ids: the first 16 hex digits of sha256("log_id|t0_ns|track_id")."""
    return np.array(
        [hashlib.sha256(f"{log_id}|{int(t)}|{k}".encode()).hexdigest()[:16] for t, k in zip(t0_ns, track_id)],
        dtype=object,
    )


@dataclass
class SampledStates:
    """States of (candidate, sample time) pairs, shape (C, S); ``valid`` False where no state was found."""

    valid: np.ndarray
    row: np.ndarray
    """Nearest row index into the log's tracks (-1 if none), int64 (C, S)."""
    x: np.ndarray
    y: np.ndarray


def sample_states(
    track_codes: np.ndarray, times_ns: np.ndarray, x: np.ndarray, y: np.ndarray, query_codes: np.ndarray,
    query_ns: np.ndarray, cfg: EventsConfig,
) -> SampledStates:
    """Vectorized nearest-row (or interpolated) lookup.

    ``track_codes``/``times_ns`` (N,) must be sorted by (code, time). ``query_codes`` (C,) and ``query_ns``
    (C, S) give the sample times per candidate.
    """
    c, s = query_ns.shape
    t_base = int(times_ns.min()) if len(times_ns) else 0
    span = int(max(times_ns.max() - t_base, query_ns.max() - t_base) if len(times_ns) else 1) + 2 * NS
    # A composite key (code, time) keeps one searchsorted for all tracks; times are shifted so that one
    # track's keys never reach the next track's.
    scale = np.int64(span)
    key = track_codes.astype(np.int64) * scale + (times_ns - t_base)
    q = (query_codes.astype(np.int64)[:, None] * scale + np.clip(query_ns - t_base, -NS, span - NS)).ravel()
    idx = np.searchsorted(key, q)
    lo = np.clip(idx - 1, 0, len(key) - 1)
    hi = np.clip(idx, 0, len(key) - 1)
    qc = np.repeat(query_codes.astype(np.int64), s)
    qt = query_ns.ravel()
    ok_lo = (track_codes[lo] == qc) & (idx > 0)
    ok_hi = (track_codes[hi] == qc) & (idx < len(key))
    d_lo = np.where(ok_lo, np.abs(qt - times_ns[lo]), np.iinfo(np.int64).max)
    d_hi = np.where(ok_hi, np.abs(times_ns[hi] - qt), np.iinfo(np.int64).max)
    tol = round(cfg.tolerance_s * NS)
    nearest = np.where(d_lo <= d_hi, lo, hi)
    d_near = np.minimum(d_lo, d_hi)
    valid = d_near <= tol
    row = np.where(valid, nearest, -1)
    xs = np.where(valid, x[np.clip(row, 0, None)], np.nan)
    ys = np.where(valid, y[np.clip(row, 0, None)], np.nan)
    if cfg.interpolate:
        gap = times_ns[hi] - times_ns[lo]
        bracket = ok_lo & ok_hi & (times_ns[lo] <= qt) & (qt <= times_ns[hi]) & (gap <= round(cfg.max_gap_s * NS))
        w = np.where(gap > 0, (qt - times_ns[lo]) / np.maximum(gap, 1), 0.0)
        xi = x[lo] + w * (x[hi] - x[lo])
        yi = y[lo] + w * (y[hi] - y[lo])
        use = bracket & ~valid
        xs = np.where(use, xi, xs)
        ys = np.where(use, yi, ys)
        row = np.where(use, nearest, row)
        valid = valid | bracket
    return SampledStates(valid.reshape(c, s), row.reshape(c, s), xs.reshape(c, s), ys.reshape(c, s))


def classify_maneuver(
    x0: np.ndarray, y0: np.ndarray, yaw0: np.ndarray, fx: np.ndarray, fy: np.ndarray, cfg: EventsConfig,
    yaw0_lag_m: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Maneuver per event from the future positions ``fx, fy`` (E, F) relative to the t0 pose.

    * ``stationary``: the final displacement is under ``stationary_m`` (2 m).
    * otherwise the heading change is taken from the path: the direction of the last future segment
      relative to the t0 heading, wrapped to (-180, 180] deg:
      ``uturn`` if |change| > ``uturn_deg`` (150), ``left`` if > ``turn_deg`` (30), ``right`` if < -30;
    * else ``lane_change`` if the final position lies more than ``lane_change_m`` (2.5 m) to the side of
      where a constant-curvature arc with the observed heading change ends, else ``straight``.

    The arc is the path of a car that follows its lane through a bend: it starts at the t0 position, has the
    path's arc length s (the summed segment lengths) and turns at the constant rate that matches the
    observed headings, so it ends at longitudinal s·sin(Δψ)/Δψ and lateral s·(1 − cos Δψ)/Δψ in the frame
    of its start heading. The side offset is measured along the normal of the arc's end heading. Measuring
    the offset in the t0 frame instead would call every bend a lane change: 50 m through a 20° bend ends
    8.6 m to the side. The test is map-free and mirror-symmetric (left-hand traffic swaps the signs only).

    A heading taken as the direction of a chord is the tangent at the chord's midpoint, so the observed
    change spans from ``yaw0_lag_m`` before t0 (half the chord that gave ``yaw0``; 0 when ``yaw0`` is the
    heading at t0) to the middle of the last future segment (of the whole path when the slow-segment
    fallback gives the final direction); the arc's curvature is that change over that arc length, and its
    start heading is ``yaw0`` turned by the curvature times ``yaw0_lag_m``. Without the lag a 25° bend
    sampled like a mined event (1 s history chord, 1 s future steps, 10 m/s) leaves a 0.9 m side offset.
    """
    dx, dy = fx - x0[:, None], fy - y0[:, None]
    disp = np.hypot(dx[:, -1], dy[:, -1])
    seg_x = fx[:, -1] - fx[:, -2] if fx.shape[1] > 1 else dx[:, -1]
    seg_y = fy[:, -1] - fy[:, -2] if fy.shape[1] > 1 else dy[:, -1]
    seg_len = np.hypot(seg_x, seg_y)
    # A slow final segment gives a noisy direction: fall back to the overall displacement direction.
    last_ok = seg_len > 0.5
    hx = np.where(last_ok, seg_x, dx[:, -1])
    hy = np.where(last_ok, seg_y, dy[:, -1])
    dyaw_rad = wrap_angle(np.arctan2(hy, hx) - yaw0)
    dyaw = np.degrees(dyaw_rad)
    # Arc length along the path, and the arc position where the final direction holds (a chord's midpoint).
    px = np.concatenate([x0[:, None], fx], axis=1)
    py = np.concatenate([y0[:, None], fy], axis=1)
    arc_m = np.hypot(np.diff(px, axis=1), np.diff(py, axis=1)).sum(axis=1)
    at_m = np.where(last_ok, arc_m - seg_len / 2, arc_m / 2)
    lag_m = np.broadcast_to(np.asarray(yaw0_lag_m, dtype=np.float64), x0.shape)
    span_m = lag_m + at_m
    curv = np.where(span_m > 1e-6, dyaw_rad / np.maximum(span_m, 1e-6), 0.0)
    head0 = yaw0 + curv * lag_m
    turn = curv * arc_m
    # s·sin(φ)/φ and s·(1 − cos φ)/φ, with their series near φ = 0 (a straight path).
    small = np.abs(turn) < 1e-4
    safe = np.where(small, 1.0, turn)
    lon_a = arc_m * np.where(small, 1 - turn ** 2 / 6, np.sin(safe) / safe)
    lat_a = arc_m * np.where(small, turn / 2, (1 - np.cos(safe)) / safe)
    c0, s0 = np.cos(head0), np.sin(head0)
    end_x = x0 + c0 * lon_a - s0 * lat_a
    end_y = y0 + s0 * lon_a + c0 * lat_a
    head_end = head0 + turn
    side_m = -(fx[:, -1] - end_x) * np.sin(head_end) + (fy[:, -1] - end_y) * np.cos(head_end)
    out = np.full(len(x0), "straight", dtype=object)
    out[np.abs(side_m) > cfg.lane_change_m] = "lane_change"
    out[dyaw > cfg.turn_deg] = "left"
    out[dyaw < -cfg.turn_deg] = "right"
    out[np.abs(dyaw) > cfg.uturn_deg] = "uturn"
    out[disp < cfg.stationary_m] = "stationary"
    return out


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
    hist = cfg.history_offsets_ns
    fut = cfg.future_offsets_ns
    n_win = max(0, (t_end - t_start - round((cfg.history_s + cfg.future_s) * NS)) // win_ns + 1)
    if n_win == 0:
        return MinedEvents(EVENTS.schema.empty_table(), funnel)
    w_start = t_start + np.arange(n_win, dtype=np.int64) * win_ns
    t0 = w_start + round(cfg.history_s * NS)

    # Candidates: (window, track) pairs with at least one row inside the window.
    w_of_row = (t_s - t_start) // win_ns
    in_range = w_of_row < n_win
    pair = np.unique(w_of_row[in_range] * len(uniq_tracks) + codes_s[in_range])
    cand_w = pair // len(uniq_tracks)
    cand_code = pair % len(uniq_tracks)
    funnel["candidates"] = len(pair)

    q = np.concatenate([hist, fut])[None, :] + t0[cand_w][:, None]
    st = sample_states(codes_s, t_s, x_s, y_s, cand_code, q, cfg)
    n_h = len(hist)
    # Class from the row nearest t0 among the rows of the pair inside the window (t0 itself when present).
    near_t0 = sample_states(codes_s, t_s, x_s, y_s, cand_code, t0[cand_w][:, None],
                            EventsConfig(**{**cfg.to_json(), "tolerance_s": cfg.window_s, "interpolate": False}))
    cls_row = order[near_t0.row[:, 0]]
    cls = tr.object_class[cls_row]
    is_vehicle = np.isin(cls.astype(str), list(VEHICLE_CLASSES))
    hist_ok = st.valid[:, :n_h].all(axis=1)
    fut_ok = st.valid[:, n_h:].all(axis=1)

    reason = np.full(len(pair), -1)
    reason[~is_vehicle] = 0
    reason[(reason < 0) & ~hist_ok] = 1
    reason[(reason < 0) & ~fut_ok] = 2
    alive = np.flatnonzero(reason < 0)
    if vmap is None:
        for i, name in enumerate(REJECT_REASONS[:3]):
            funnel[name] = int((reason == i).sum())
        funnel["no_map"] = len(alive)
        return MinedEvents(EVENTS.schema.empty_table(), funnel)
    x0 = st.x[alive, n_h - 1]
    y0 = st.y[alive, n_h - 1]
    pts = shapely.points(x0, y0)
    tree = shapely.STRtree(polys)
    nearest_idx = tree.query_nearest(pts, all_matches=False, return_distance=True)
    (pi, gi), dist = nearest_idx
    d = np.full(len(alive), np.inf)
    g = np.zeros(len(alive), dtype=np.int64)
    d[pi] = dist
    g[pi] = gi
    far = d > cfg.radius_m
    reason[alive[far]] = 3
    for i, name in enumerate(REJECT_REASONS[:4]):
        funnel[name] = int((reason == i).sum())

    keep = alive[~far]
    kd, kg = d[~far], g[~far]
    rows_t0 = order[st.row[keep, n_h - 1]]
    e_t0 = t0[cand_w[keep]]
    e_track = uniq_tracks[cand_code[keep]].astype(object)
    eids = event_ids(log.meta.log_id, e_t0, e_track)
    if cfg.targets_per_window == "one" and len(keep):
        # Deterministic: per window the target nearest an intersection; ties broken by event_id.
        w = cand_w[keep]
        sel_order = np.lexsort((eids.astype(str), kd, w))
        first = np.r_[True, w[sel_order][1:] != w[sel_order][:-1]]
        chosen = np.sort(sel_order[first])
        funnel["not_selected_one_per_window"] = int(len(keep) - len(chosen))
        keep, kd, kg, rows_t0, e_t0, e_track, eids = (
            keep[chosen], kd[chosen], kg[chosen], rows_t0[chosen], e_t0[chosen], e_track[chosen], eids[chosen]
        )
    funnel["accepted"] = len(keep)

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
    n_agents = _count_agents(tr, codes, e_t0, x0k, y0k, cand_code[keep], cfg)
    tl_state = _tl_states(log, vmap, x0k, y0k, yaw0, e_t0, cfg)
    # Longitudinal direction: the velocity when it is reliable, else the t0 heading (a stopped target's
    # velocity direction is noise); the sign then tells braking from speeding up.
    moving = np.hypot(vx, vy) > 0.5
    lon = np.where(moving, np.arctan2(vy, vx), yaw0)
    accel_lon = ax * np.cos(lon) + ay * np.sin(lon)
    map_id = log.meta.map_id
    table = pa.table(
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


def _tl_states(
    log: LogData, vmap: VectorMap, x0: np.ndarray, y0: np.ndarray, yaw0: np.ndarray, e_t0: np.ndarray,
    cfg: EventsConfig,
) -> np.ndarray:
    """State of the light governing the target's lane at t0 ('' when the lane has no light or none seen).

    The lane is the one whose centreline passes nearest (within 3 m) with a direction within 60 degrees
    of the target's heading. A light governs the lanes in ``traffic_light_lanes`` and, for junction lanes,
    the successors of those lanes. The state is the observation of that signal nearest t0 within twice
    the sampling tolerance. Vectorized: one STRtree query for all events, one sorted lookup for states.
    """
    out = np.full(len(e_t0), "", dtype=object)
    tll = vmap.traffic_light_lanes
    tl = log.traffic_lights
    if len(e_t0) == 0 or tll.num_rows == 0 or len(tl) == 0:
        return out
    approach: dict[str, str] = dict(zip(tll.column("lane_id").to_pylist(), tll.column("signal_id").to_pylist()))
    lane_signal = dict(approach)
    lanes = vmap.lanes
    lane_ids = lanes.column("lane_id").to_pylist()
    # Junction lanes take the light of their approach lane: one level only, from the map's association
    # (not from lanes filled in here), so an exit lane never inherits the light of the junction behind it.
    for lid, pr, inter in zip(lane_ids, lanes.column("predecessors").to_pylist(),
                              lanes.column("is_intersection").to_pylist()):
        if lid not in lane_signal and inter:
            for q in pr:
                if q in approach:
                    lane_signal[lid] = approach[q]
                    break
    pts, off = polylines_to_numpy(lanes.column("centerline"), 3)
    n_seg = np.maximum(np.diff(off) - 1, 0)
    seg_lane = np.repeat(np.arange(len(lane_ids)), n_seg)
    starts = np.repeat(off[:-1], n_seg) + (np.arange(n_seg.sum()) - np.repeat(np.cumsum(n_seg) - n_seg, n_seg))
    if len(starts) == 0:
        return out
    a, b = pts[starts, :2], pts[starts + 1, :2]
    seg_dir = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
    ev_idx, seg_idx = tree.query(shapely.points(x0, y0), predicate="dwithin", distance=3.0)
    if len(ev_idx) == 0:
        return out
    p = np.stack([x0[ev_idx], y0[ev_idx]], 1)
    ab = b[seg_idx] - a[seg_idx]
    u = np.clip(((p - a[seg_idx]) * ab).sum(1) / np.maximum((ab**2).sum(1), 1e-9), 0, 1)
    d = np.hypot(*(a[seg_idx] + u[:, None] * ab - p).T)
    ok = np.abs(wrap_angle(seg_dir[seg_idx] - yaw0[ev_idx])) < np.radians(60)
    ev_idx, seg_idx, d = ev_idx[ok], seg_idx[ok], d[ok]
    if len(ev_idx) == 0:
        return out
    order = np.lexsort((d, ev_idx))
    first = np.r_[True, ev_idx[order][1:] != ev_idx[order][:-1]]
    best_ev, best_seg = ev_idx[order][first], seg_idx[order][first]
    enc = pa.array(tl.signal_id, pa.string()).dictionary_encode()
    sig_code = {s: i for i, s in enumerate(enc.dictionary.to_pylist())}
    ev_sig = np.array([sig_code.get(lane_signal.get(lane_ids[seg_lane[k]], "\x01"), -1) for k in best_seg],
                      dtype=np.int64)
    has = ev_sig >= 0
    best_ev, ev_sig = best_ev[has], ev_sig[has]
    if len(best_ev) == 0:
        return out
    obs_sig = enc.indices.to_numpy().astype(np.int64)
    obs_t = tl.timestamp_ns
    order = np.lexsort((obs_t, obs_sig))
    t_min = min(int(obs_t.min()), int(e_t0.min()))
    span = max(int(obs_t.max()), int(e_t0.max())) - t_min + 1
    key_obs = obs_sig[order].astype(np.int64) * span + (obs_t[order] - t_min)
    key_q = ev_sig.astype(np.int64) * span + (e_t0[best_ev] - t_min)
    j = np.searchsorted(key_obs, key_q)
    lo, hi = np.clip(j - 1, 0, len(order) - 1), np.clip(j, 0, len(order) - 1)
    dlo = np.where(obs_sig[order][lo] == ev_sig, np.abs(obs_t[order][lo] - e_t0[best_ev]), np.iinfo(np.int64).max)
    dhi = np.where(obs_sig[order][hi] == ev_sig, np.abs(obs_t[order][hi] - e_t0[best_ev]), np.iinfo(np.int64).max)
    pick = np.where(dlo <= dhi, lo, hi)
    near = np.minimum(dlo, dhi) <= round(cfg.tolerance_s * NS) * 2
    out[best_ev[near]] = tl.state[order][pick[near]].astype(object)
    return out


# ------------------------------------------------------------------------------------- stage task
@dataclass(frozen=True)
class EventsTask:
    """Mine the events of one canonical log into ``DIR/events/<log_id>.parquet``."""

    dataset_dir: str
    log_id: str
    config: EventsConfig


def run_events_task(task: EventsTask) -> dict[str, Any]:
    """Pure stage function: canonical log + its map -> per-log events file and funnel counts."""
    from pathlib import Path

    from rotr_data.canonical.io import sha256_file, write_table
    from rotr_data.canonical.store import read_log, read_map

    root = Path(task.dataset_dir)
    log = read_log(root / "canonical" / "logs" / task.log_id)
    map_dir = root / "canonical" / "maps" / log.meta.map_id
    out = root / "events" / f"{task.log_id}.parquet"
    result: dict[str, Any] = {"log_id": task.log_id, "map_id": log.meta.map_id, "error": None}
    if not log.meta.map_id:
        mined = mine_events(log, None, task.config)
        rows = write_table(EVENTS, mined.table, out)
        result.update(funnel=mined.funnel, rows=rows, path=f"events/{task.log_id}.parquet", sha256=sha256_file(out),
                      hours=(log.meta.t_end_ns - log.meta.t_start_ns) / 3.6e12)
        return result
    if not (map_dir / "map.json").exists():
        result.update(error=f"log {task.log_id}: its map {log.meta.map_id!r} was not ingested", funnel=None)
        return result
    try:
        mined = mine_events(log, read_map(map_dir), task.config)
    except ConfigError as exc:
        result.update(error=str(exc), funnel=None)
        return result
    rows = write_table(EVENTS, mined.table, out)
    result.update(funnel=mined.funnel, rows=rows, path=f"events/{task.log_id}.parquet", sha256=sha256_file(out),
                  hours=(log.meta.t_end_ns - log.meta.t_start_ns) / 3.6e12)
    return result


# ------------------------------------------------------------------------------------- plan / reduce
def plan_events(ctx: Any) -> Any:
    """One task per ingested log (the manifest's ingest stage, not the folder listing: a rebuild into an
    existing DIR may leave canonical folders of logs that are no longer inputs)."""
    from rotr_data.canonical.store import list_logs
    from rotr_data.errors import InputError
    from rotr_data.journal import files_unchanged, log_input_files, log_inputs_digest, task_key
    from rotr_data.manifest import read_manifest  # local: rotr_data.manifest imports this module
    from rotr_data.stages.base import Plan, TaskBatch

    d = ctx.dataset_dir
    cfg = ctx.recipe.events
    manifest = read_manifest(d)
    ingested = manifest.stages.ingest.logs if manifest.stages.ingest else None
    log_ids = ([lg.log_id for lg in ingested] if ingested is not None
               else [p.name for p in list_logs(d / "canonical")])
    if not log_ids:
        raise InputError(f"{d}: no canonical logs to mine events from")
    tasks = [EventsTask(str(d), lg, cfg) for lg in log_ids]
    # An events task reads its canonical log and map: their output digests (from the ingest entry) key it.
    keys = [task_key("events", t, dataset_dir=d, inputs=[log_inputs_digest(manifest, t.log_id)]) for t in tasks]
    batch = TaskBatch("events", run_events_task, tasks, keys, "mine events",
                      valid=lambda r: isinstance(r, dict) and (not r.get("path") or files_unchanged(d, [r])),
                      inputs=[log_input_files(manifest, t.log_id) for t in tasks])
    return Plan([batch], {"config": cfg})


def reduce_events(ctx: Any, plan: Any, results: list[list[Any]]) -> Any:
    """Per-log results -> ``events/funnel.json`` and the ``stages.events`` entry."""
    from rotr_data.canonical.io import sha256_file, write_json
    from rotr_data.stages.base import StageOutcome

    d = ctx.dataset_dir
    res = results[0]
    errors = sorted({r["error"] for r in res if r["error"]})
    ok = [r for r in res if not r["error"]]
    total: dict[str, int] = {}
    for r in ok:
        for k, v in r["funnel"].items():
            total[k] = total.get(k, 0) + int(v)
    funnel = {"total": dict(sorted(total.items())), "per_log": {r["log_id"]: r["funnel"] for r in ok}}
    write_json(d / "events" / "funnel.json", funnel)
    entry = {"config": plan.state["config"].to_json(), "logs": ok, "errors": errors,
             "funnel": {"path": "events/funnel.json", "sha256": sha256_file(d / "events" / "funnel.json")}}
    if not ok:
        return StageOutcome(entry, errors=errors, fatal=f"{d}: no log yielded events: {'; '.join(errors)}")
    no_map = sorted(r["log_id"] for r in ok if r["funnel"].get("no_map"))
    warns = [f"log {lg}: no map, so its {funnel['per_log'][lg]['no_map']} candidate(s) that reached the "
             "intersection test were rejected as no_map (give one with --map)" for lg in no_map]
    fatal = None
    if not any(r["rows"] for r in ok):
        fatal = (f"{d}: no events found (funnel {funnel['total']})"
                 + (f"; {len(no_map)} log(s) have no map: pass --map MAP.osm" if no_map else ""))
    return StageOutcome(entry, warns, errors, fatal=fatal)


# ------------------------------------------------------------------------------------- per-log slices
def log_slices(events: pa.Table, keep: Any = None) -> dict[str, pa.Table]:
    """``events`` (sorted by log, as ``events.parquet`` is) cut into one table per log, optionally filtered
    first (``keep``: a boolean mask). The driver reads the file once and hands each per-log task its slice,
    so no task reads the whole table."""
    import pyarrow.compute as pc

    if keep is not None:
        events = events.filter(keep)
    events = events.take(pc.sort_indices(events, [("log_id", "ascending")]))  # stable: file order within a log
    names = events.column("log_id").to_numpy(zero_copy_only=False)
    if not len(names):
        return {}
    starts = np.r_[0, np.flatnonzero(names[1:] != names[:-1]) + 1]
    ends = np.r_[starts[1:], len(names)]
    return {str(names[a]): events.slice(int(a), int(b - a)) for a, b in zip(starts, ends)}


def table_to_ipc(table: pa.Table) -> bytes:
    """A table as Arrow IPC stream bytes (how a per-log slice travels inside a task to a worker)."""
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as w:
        w.write_table(table.combine_chunks())
    return sink.getvalue().to_pybytes()


def table_from_ipc(data: bytes) -> pa.Table:
    return pa.ipc.open_stream(pa.py_buffer(data)).read_all()

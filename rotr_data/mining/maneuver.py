"""Maneuver labels of mined events from their future positions (map-free)."""

from __future__ import annotations

import numpy as np

from rotr_data.canonical.containers import wrap_angle
from rotr_data.mining.config import EventsConfig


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

"""Maneuver labels on bends: following a curved lane is ``straight``, leaving it sideways is ``lane_change``."""

from __future__ import annotations

import numpy as np
import pytest
from eventlib import make_log, make_tracks, square_map

from rotr_data.mining.config import EventsConfig
from rotr_data.mining.maneuver import classify_maneuver
from rotr_data.mining.mine import mine_events

SPEED_MPS = 10.0
T0_S = 2.5  # the first window's t0 (2.5 s of history)


def lane_path(t_s: np.ndarray, bend_deg: float, lat_m: np.ndarray | float = 0.0,
              x0_m: float = 140.0) -> np.ndarray:
    """Positions (N, 2) at ``t_s`` of a car at 10 m/s on a lane whose heading turns by ``bend_deg`` over the 5 s
    after t0 (constant curvature, the history included), ``lat_m`` to the left of the lane centreline."""
    curv = np.radians(bend_deg) / (SPEED_MPS * 5.0)  # 1/m
    s = SPEED_MPS * (t_s - T0_S)  # arc length from the t0 position
    head = curv * s
    if abs(curv) < 1e-12:
        x, y = s, np.zeros_like(s)
    else:
        x, y = np.sin(head) / curv, (1 - np.cos(head)) / curv
    lat = np.broadcast_to(np.asarray(lat_m, dtype=float), s.shape)
    return np.stack([x0_m + x - np.sin(head) * lat, y + np.cos(head) * lat], axis=1)


def lane_change_offset(t_s: np.ndarray, width_m: float) -> np.ndarray:
    """A smooth move of ``width_m`` sideways between t0 + 1 s and t0 + 4 s."""
    u = np.clip((t_s - T0_S - 1.0) / 3.0, 0.0, 1.0)
    return width_m * (1 - np.cos(np.pi * u)) / 2


def mined_label(xy: np.ndarray, t_s: np.ndarray, *, mirror: bool = False) -> str:
    sign = -1.0 if mirror else 1.0
    rows = [("c", float(t), sign * float(x), float(y), "vehicle") for t, (x, y) in zip(t_s, xy)]
    vmap = square_map(centres=((sign * 150.0, 0.0),), half=40)
    res = mine_events(make_log(make_tracks(rows)), vmap, EventsConfig())
    labels = res.table.column("maneuver").to_pylist()
    assert len(labels) == 1
    return str(labels[0])


T_S = np.arange(0, 7.5 + 1e-9, 0.1)


@pytest.mark.parametrize("bend_deg", [25.0, -25.0, 15.0])
def test_following_a_curved_lane_is_straight(bend_deg: float) -> None:
    # 50 m through a 25° bend ends 10.8 m to the side of the t0 heading: once labelled a lane change.
    xy = lane_path(T_S, bend_deg)
    assert mined_label(xy, T_S) == "straight"
    assert mined_label(xy, T_S, mirror=True) == "straight"


@pytest.mark.parametrize(("bend_deg", "width_m"),
                         [(0.0, 3.5), (0.0, -3.5), (25.0, 3.5), (25.0, -3.5), (-20.0, 3.5), (-20.0, -3.5)])
def test_a_lane_change_is_a_lane_change_on_straight_and_curved_roads(bend_deg: float, width_m: float) -> None:
    xy = lane_path(T_S, bend_deg, lane_change_offset(T_S, width_m))
    assert mined_label(xy, T_S) == "lane_change"
    assert mined_label(xy, T_S, mirror=True) == "lane_change"


def test_the_arc_starts_with_the_heading_at_t0_not_at_the_history_chord() -> None:
    # The t0 heading of a mined event is the direction of the last history second: on a bend that is the
    # heading half a chord behind t0. With a 0.5 m threshold the arc must still fit the bend.
    cfg = EventsConfig(lane_change_m=0.5)
    t = np.array([T0_S - 1.0, T0_S, *(T0_S + np.arange(1, 6))])
    xy = lane_path(t, 25.0)
    chord = xy[1] - xy[0]
    yaw0 = np.array([np.arctan2(chord[1], chord[0])])
    lag = np.array([np.hypot(*chord) / 2])
    args = (xy[1:2, 0], xy[1:2, 1], yaw0, xy[None, 2:, 0], xy[None, 2:, 1], cfg)
    assert classify_maneuver(*args, yaw0_lag_m=lag)[0] == "straight"
    assert classify_maneuver(*args)[0] == "lane_change"  # ignoring the lag leaves 0.9 m


def test_labels_are_mirror_symmetric() -> None:
    # Bends, lane changes both ways, turns and speeds: a mirror swaps left and right and keeps the rest.
    rng = np.random.default_rng(0)
    t = np.array([T0_S - 1.0, T0_S, *(T0_S + np.arange(1, 6))])
    x0, y0, yaw0, fx, fy = [], [], [], [], []
    for _ in range(300):
        bend = rng.uniform(-60, 60)
        xy = lane_path(t, bend, lane_change_offset(t, rng.choice([0.0, 3.5, -3.5])) + rng.normal(0, 0.3, len(t)))
        xy = xy * rng.uniform(0.2, 1.5)
        chord = xy[1] - xy[0]
        x0.append(xy[1, 0]), y0.append(xy[1, 1]), yaw0.append(np.arctan2(chord[1], chord[0]))
        fx.append(xy[2:, 0]), fy.append(xy[2:, 1])
    x0a, y0a, yaw0a, fxa, fya = map(np.asarray, (x0, y0, yaw0, fx, fy))
    lag = np.full(len(x0a), 2.0)
    cfg = EventsConfig()
    lab = classify_maneuver(x0a, y0a, yaw0a, fxa, fya, cfg, yaw0_lag_m=lag)
    lab_m = classify_maneuver(-x0a, y0a, np.pi - yaw0a, -fxa, fya, cfg, yaw0_lag_m=lag)
    swap = {"left": "right", "right": "left"}
    assert {"left", "right", "straight", "lane_change"} <= set(lab)
    assert [swap.get(x, x) for x in lab] == list(lab_m)

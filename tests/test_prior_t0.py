"""The Rules path and the route prior start where the target is (rotr_model.baselines.rules_route, Join)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from rotr_model import baselines as B
from rotr_model import context as C


def _graph(stop_x: float | None = 40.0, curve: bool = False) -> B.LaneGraph:
    """One lane along +x from (0, 0) to (100, 0) (or a quarter circle of radius 50 m turning left from (0, 0)
    with ``curve``), a stop line across it at ``stop_x`` governed by light ``tl1``."""
    if curve:
        a = np.linspace(0.0, np.pi / 2, 200)
        line = [[50.0 * np.sin(x), 50.0 * (1 - np.cos(x)), 0.0] for x in a]
    else:
        line = [[float(x), 0.0, 0.0] for x in range(0, 101)]
    lanes = pa.table({"lane_id": ["a"], "lane_type": ["vehicle"],
                      "centerline": pa.array([line], pa.list_(pa.list_(pa.float64(), 3))),
                      "successors": [[]]})
    pl = pa.list_(pa.list_(pa.float64(), 2))
    if stop_x is None:
        road_lines = pa.table({"line_id": pa.array([], pa.string()), "kind": pa.array([], pa.string()),
                               "polyline": pa.array([], pl), "lane_ids": pa.array([], pa.list_(pa.string())),
                               "regulatory_id": pa.array([], pa.string())})
        tll = pa.table({"signal_id": pa.array([], pa.string()), "lane_id": pa.array([], pa.string()),
                        "stop_line_id": pa.array([], pa.string())})
    else:
        road_lines = pa.table({"line_id": ["s"], "kind": ["stop"],
                               "polyline": pa.array([[[stop_x, -2.0], [stop_x, 2.0]]], pl),
                               "lane_ids": [["a"]], "regulatory_id": ["tl1"]})
        tll = pa.table({"signal_id": ["tl1"], "lane_id": ["a"], "stop_line_id": ["s"]})
    return B.lane_graph(lanes, road_lines, tll)


def _heading(path: np.ndarray) -> float:
    d = path[1] - path[0]
    return float(np.arctan2(d[1], d[0]))


@pytest.mark.parametrize("curve", [False, True])
def test_path_starts_at_the_t0_position_with_the_t0_heading(curve: bool) -> None:
    g = _graph(curve=curve)
    p = np.array([10.0, 1.2]) if not curve else np.array([9.5, 2.5])
    heading = np.radians(-8.0) if not curve else np.radians(20.0)
    path, s0, _ = B.rules_path(g, p, heading, 60.0, speed=8.0)
    assert s0 == 0.0
    assert np.allclose(path[0], p, atol=1e-9)
    assert _heading(path) == pytest.approx(heading, abs=np.radians(0.05))
    # the follower's first hundredths of a second are the heading ray
    v = 8.0 * np.array([np.cos(heading), np.sin(heading)])
    fut = B.rules_one(g, p, v, "go", np.array([0.01, 0.02]))
    assert np.allclose(fut, p + v * np.array([[0.01], [0.02]]), atol=1e-3)


def test_path_reaches_the_centreline_by_the_join_length() -> None:
    g = _graph(stop_x=None)
    p, heading, speed = np.array([10.0, 1.0]), np.radians(5.0), 6.0
    r = B.rules_route(g, p, heading, 80.0, speed=speed)
    assert r is not None and r.offset_m == pytest.approx(1.0)
    L = B.join_length(speed, 1.0, np.tan(heading))
    assert r.join_m == pytest.approx(L)
    beyond = r.path[r.path[:, 0] >= 10.0 + L - 1e-6]
    assert len(beyond) > 0 and np.allclose(beyond[:, 1], 0.0, atol=1e-9)
    inside = r.path[(r.path[:, 0] > 10.0) & (r.path[:, 0] < 10.0 + L - 1.0)]
    assert np.all(np.abs(inside[:, 1]) > 1e-3)  # still joining: not a jump onto the lane
    # arc lengths are measured along the joined path: constant speed covers speed·t of it
    fut = B.rules_one(g, p, speed * np.array([np.cos(heading), np.sin(heading)]), "go", np.array([1.0, 2.0, 5.0]))
    seg = np.diff(r.path, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    assert np.allclose(fut, B.interp_path(r.path, speed * np.array([1.0, 2.0, 5.0])))
    assert cum[-1] > 60.0


def test_join_length_grows_with_speed() -> None:
    ls = [B.join_length(v) for v in (0.0, 2.0, 5.0, 10.0, 15.0)]
    assert ls[0] == pytest.approx(B.JOIN_MIN_M)
    assert np.all(np.diff(ls) > 0)
    assert B.join_length(100.0) == pytest.approx(B.JOIN_MAX_M)
    assert B.join_length(5.0, 2.0) > B.join_length(5.0, 0.2)  # a larger offset returns more slowly
    assert B.join_length(5.0, 0.0, 0.2) > B.join_length(5.0)  # and so does a target moving across its lane
    # on the map: the faster target is still further off the lane after the same 10 m of travel
    g = _graph(stop_x=None)
    offs = []
    for speed in (3.0, 12.0):
        r = B.rules_route(g, np.array([10.0, 1.0]), 0.0, 80.0, speed=speed)
        offs.append(float(np.interp(20.0, r.path[:, 0], r.path[:, 1])))
    assert 0.0 < offs[0] < offs[1] < 1.0


@pytest.mark.parametrize("curve", [False, True])
def test_a_target_on_the_centreline_gets_the_lane_path(curve: bool) -> None:
    g = _graph(stop_x=None, curve=curve)
    lane = g.lines[0]
    seg = np.diff(lane, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    k = 30
    p = lane[k].copy()
    heading = float(np.arctan2(seg[k, 1], seg[k, 0]))
    if curve:  # at a vertex the lane direction is the mean of the two segments'
        heading = float(np.arctan2(*(lane[k + 1] - lane[k - 1])[::-1]))
    path, _, _ = B.rules_path(g, p, heading, 40.0, speed=10.0)
    assert np.allclose(path[0], p)
    s = np.linspace(0.0, 40.0, 41)
    want = B.interp_path(lane, cum[k] + s)
    assert np.allclose(B.interp_path(path, s), want, atol=1e-6)


def _prior(graph: B.LaneGraph, tl: str) -> C.RoutePrior:
    prior = C.RoutePrior(None)
    prior._graphs["m"] = graph
    prior._tl = {"e": tl}
    return prior


def _m(t: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, t[0]], [s, c, t[1]], [0.0, 0.0, 1.0]])


def test_route_prior_starts_at_the_target_and_keeps_its_features() -> None:
    g = _graph(stop_x=40.0)
    p, heading, speed = np.array([10.0, 1.0]), np.radians(-6.0), 8.0
    yaw = 0.3  # the raster frame is turned against the map frame: the prior is in the raster frame
    m = _m(p, yaw)
    u = np.array([np.cos(heading - yaw), np.sin(heading - yaw)])
    xy, feat, halt = _prior(g, "stop")._one("m", "e", m, u, True, speed)
    assert np.allclose(xy[0], 0.0, atol=1e-6)
    assert np.arctan2(*(xy[1] - xy[0])[::-1]) == pytest.approx(heading - yaw, abs=np.radians(1.0))
    assert np.allclose(np.hypot(*np.diff(xy.astype(np.float64), axis=0).T), C.ROUTE_STEP_M, atol=1e-3)
    # far ahead it is the lane (y = 0 in the map frame)
    far = xy.astype(np.float64) @ m[:2, :2].T + p
    assert np.allclose(far[-5:, 1], 0.0, atol=1e-4)
    assert feat[0] == 1.0
    # the stop line is 30 m ahead along the lane: the distance along the joined path is barely longer
    assert 30.0 <= feat[1] * 50.0 < 30.1
    assert feat[2] == 1.0 and feat[3] == 0.0 and feat[4] == 0.0
    assert 30.0 <= halt[0] < 30.1 and np.isinf(halt[1])
    # the heading-change features describe the road: a straight lane, however the target is angled
    assert np.allclose(feat[5:], 0.0, atol=1e-6)
    # on a left curve of radius 50 m they are the lane's turn between the 2 m chords at 0 and 14 m, 0 and 30 m
    # of centreline (whatever the offset and angle of the target)
    gc = _graph(stop_x=None, curve=True)
    a = 12.0 / 50.0
    pc = np.array([50.0 * np.sin(a), 50.0 * (1 - np.cos(a))]) * (1 - 0.8 / 50.0) + np.array([0.0, 0.8])
    _, fc, _ = _prior(gc, "")._one("m", "e", _m(pc, 0.0), np.array([np.cos(a + 0.1), np.sin(a + 0.1)]), True, 6.0)
    assert fc[5] == pytest.approx(np.sin(14.0 / 50.0), abs=2e-3)
    assert fc[6] == pytest.approx(np.sin(30.0 / 50.0), abs=2e-3)
    assert fc[7] == pytest.approx(1 - np.cos(30.0 / 50.0), abs=2e-3)

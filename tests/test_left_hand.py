"""Left-hand traffic: the Rules follower, the route prior and the manoeuvre labels on a mirrored world and on
the Singapore nuScenes scenes (left-hand traffic; README of the shared data, section 5)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from rotr_data.geometry.polyline import tangent
from rotr_data.geometry.se2 import wrap_pi
from rotr_model import baselines as B
from rotr_model import context as C

S = np.diag([-1.0, 1.0])  # the mirror x -> -x


def _mirror_lines(col: pa.ChunkedArray | pa.Array) -> pa.Array:
    rows = col.to_pylist()
    out = [None if r is None else [[-q[0], *q[1:]] for q in r] for r in rows]
    return pa.array(out, col.type)


def _mirror_map(vm: object) -> tuple[pa.Table, pa.Table, pa.Table]:
    """lanes, road_lines, traffic_light_lanes of the mirror image: x -> -x, and left and right swapped (so a
    lane's left boundary stays on its left)."""
    lanes = vm.lanes
    cols = {n: lanes.column(n) for n in lanes.column_names}
    for n in ("centerline", "left_boundary", "right_boundary"):
        cols[n] = _mirror_lines(cols[n])
    for a, b in (("left_boundary", "right_boundary"), ("left_marking", "right_marking"),
                 ("left_marking_source", "right_marking_source"), ("left_neighbors", "right_neighbors")):
        cols[a], cols[b] = cols[b], cols[a]
    turn = {"left": "right", "right": "left"}
    cols["turn_direction"] = pa.array([turn.get(x, x) for x in lanes.column("turn_direction").to_pylist()])
    rl = vm.road_lines
    rl = rl.set_column(rl.column_names.index("polyline"), "polyline", _mirror_lines(rl.column("polyline")))
    return pa.table(cols), rl, vm.traffic_light_lanes


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_shards import tiny_raster

    return tiny_raster(tmp_path_factory)  # the session's tiny dataset, read only here


def _events(d: Path) -> list[tuple[str, str, np.ndarray, np.ndarray, np.ndarray, str]]:
    """(event id, map id, t0 position (2,), t0 velocity (2,), future (F, 2), manoeuvre), map frame."""
    from rotr_model.data import open_dataset
    from rotr_model.evaluate import collect_truth

    src = open_dataset(d)
    out = []
    for split in ("train", "val", "test"):
        if not src.num_events(split):
            continue
        tr = collect_truth(src, split)
        for i, (eid, mid) in enumerate(zip(tr.event_id, tr.map_id)):
            m = tr.map_from_raster[i].astype(np.float64)
            r, t = m[:2, :2], m[:2, 2]
            fut = tr.future_xy[i].astype(np.float64) @ r.T + t
            out.append((eid, mid, t, r @ tr.t0_vel[i].astype(np.float64), fut, tr.maneuver[i]))
    return out


def test_mirrored_world_gives_mirrored_rules_route_prior_and_labels(world: Path) -> None:
    from rotr_data.canonical import read_map
    from rotr_data.mining.config import EventsConfig
    from rotr_data.mining.maneuver import classify_maneuver
    from rotr_model.data import open_dataset, steps_s

    st = steps_s(open_dataset(world).info)
    tl = B.load_tl_states(world)
    graphs: dict[str, tuple[B.LaneGraph, B.LaneGraph]] = {}
    ev = _events(world)
    n_rules = n_prior = 0
    for eid, mid, p, v, _, _ in ev:
        if mid not in graphs:
            vm = read_map(world / "canonical" / "maps" / mid)
            graphs[mid] = (B.lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes),
                           B.lane_graph(*_mirror_map(vm)))
        g, gm = graphs[mid]
        a = B.rules_one(g, p, v, tl.get(eid, "") or "", st)
        b = B.rules_one(gm, S @ p, S @ v, tl.get(eid, "") or "", st)
        assert (a is None) == (b is None), eid
        if a is not None:
            assert np.allclose(b, a @ S, atol=1e-6), eid
            n_rules += 1
        # the route prior, in a raster frame aligned with the map (rotation: identity)
        speed = float(np.hypot(*v))
        if speed < 0.5:
            continue
        u = v / speed
        prior, prior_m = C.RoutePrior(None), C.RoutePrior(None)
        prior._graphs["m"], prior_m._graphs["m"] = g, gm
        prior._tl = prior_m._tl = {eid: tl.get(eid, "") or ""}
        m = np.eye(3)
        m[:2, 2] = p
        mm = np.eye(3)
        mm[:2, 2] = S @ p
        xy, feat, halt = prior._one("m", eid, m, u, True, speed)
        xy_m, feat_m, halt_m = prior_m._one("m", eid, mm, S @ u, True, speed)
        assert np.allclose(xy_m, xy @ S, atol=1e-4), eid
        # stop-line features equal, heading changes mirrored (left turns become right turns)
        assert np.allclose(feat_m[:5], feat[:5], atol=1e-5) and np.allclose(halt_m, halt)
        assert np.allclose(feat_m[5:7], -feat[5:7], atol=1e-5) and np.allclose(feat_m[7], feat[7], atol=1e-5)
        n_prior += int(feat[0] == 1.0)
    assert n_rules > 10 and n_prior > 10
    # the world drives on the right; its mirror on the left
    sides = {mid: (B.driving_side(g), B.driving_side(gm)) for mid, (g, gm) in graphs.items()}
    assert all(s == ("right", "left") for s in sides.values()), sides
    # manoeuvre labels: left and right swap, the others stay
    p0 = np.array([e[2] for e in ev])
    v0 = np.array([e[3] for e in ev])
    fut = np.array([e[4] for e in ev])
    ok = np.isfinite(fut).all((1, 2)) & (np.hypot(v0[:, 0], v0[:, 1]) > 0.5)
    p0, v0, fut = p0[ok], v0[ok], fut[ok]
    cfg = EventsConfig()
    yaw = np.arctan2(v0[:, 1], v0[:, 0])
    lab = classify_maneuver(p0[:, 0], p0[:, 1], yaw, fut[..., 0], fut[..., 1], cfg)
    lab_m = classify_maneuver(-p0[:, 0], p0[:, 1], np.pi - yaw, -fut[..., 0], fut[..., 1], cfg)
    swap = {"left": "right", "right": "left"}
    assert {"left", "right"} <= set(lab)
    assert [swap.get(x, x) for x in lab] == list(lab_m)


# ------------------------------------------------------------------------------ Singapore (nuScenes mini)
@pytest.fixture(scope="module")
def nuscenes(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    src = shared_data / "nuscenes-mini-scenarionet-more"
    if not src.is_dir():
        pytest.skip(f"{src} not found (the nuScenes scenes with Singapore maps)")
    d = tmp_path_factory.mktemp("sg") / "ds"
    subprocess.run([sys.executable, "-m", "rotr_data", "build", str(src), "--out", str(d), "-j", "2", "-q"],
                   check=True, capture_output=True)
    return d


def _city(map_dir: Path) -> str:
    frame = json.loads((map_dir / "map.json").read_text()).get("frame", "")
    return "singapore" if "singapore" in frame else ("boston" if "boston" in frame else "")


def test_singapore_lanes_match_moving_targets(nuscenes: Path) -> None:
    """In left-hand traffic the follower matches the lane the target drives along: most moving targets
    (≥ 2 m/s) get a lane, the matched lane points along the target's motion over the next second (within 20°)
    for ≥ 90 % of them, the follower's 1 s error is within 1.25× constant velocity's on the same targets, and
    the maps are inferred to drive on the left (the Boston scenes of the same folder on the right)."""
    from rotr_data.canonical import read_map

    st = np.array([1.0])
    stats: dict[str, list[int]] = {"singapore": [0, 0, 0], "boston": [0, 0, 0]}  # moving, matched, agreeing
    errs: dict[str, list[tuple[float, float]]] = {"singapore": [], "boston": []}  # (rules, cv)
    graphs: dict[str, B.LaneGraph] = {}
    sides: dict[str, str] = {}
    from rotr_model.data import open_dataset, steps_s

    j = int(np.argmin(np.abs(steps_s(open_dataset(nuscenes).info) - 1.0)))
    for _eid, mid, p, v, fut, _ in _events(nuscenes):
        city = _city(nuscenes / "canonical" / "maps" / mid)
        speed = float(np.hypot(*v))
        if city not in stats or speed < 2.0 or not np.isfinite(fut[j]).all():
            continue
        if mid not in graphs:
            vm = read_map(nuscenes / "canonical" / "maps" / mid)
            graphs[mid] = B.lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
            sides[mid] = B.driving_side(graphs[mid])
        g = graphs[mid]
        stats[city][0] += 1
        hit = B.match_lane(g, p, float(np.arctan2(v[1], v[0])))
        if hit is None:
            continue
        stats[city][1] += 1
        r = B.rules_route(g, p, float(np.arctan2(v[1], v[0])), 20.0, speed=speed)
        t = tangent(r.lane_path, np.array([r.lane_s0]), 0.5)[0]
        motion = fut[j] - p
        if np.hypot(*motion) > 1.0 and abs(wrap_pi(np.arctan2(motion[1], motion[0]) - np.arctan2(t[1], t[0]))) \
                < np.radians(20):
            stats[city][2] += 1
        pred = B.rules_one(g, p, v, "", st)
        errs[city].append((float(np.hypot(*(pred[0] - fut[j]))), float(np.hypot(*(p + v - fut[j])))))
    sg = stats["singapore"]
    assert sg[0] >= 15, stats
    assert sg[1] >= 0.8 * sg[0], stats  # most moving targets have a lane
    assert sg[2] >= 0.9 * sg[1], stats  # and it runs the way they go
    e = np.array(errs["singapore"])
    assert e[:, 0].mean() <= 1.25 * e[:, 1].mean(), e.mean(0)
    assert {s for m, s in sides.items() if _city(nuscenes / "canonical" / "maps" / m) == "singapore"} == {"left"}
    assert {s for m, s in sides.items() if _city(nuscenes / "canonical" / "maps" / m) == "boston"} == {"right"}

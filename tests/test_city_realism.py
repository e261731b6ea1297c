"""The sample city drives like real traffic: parked cars at the kerb, imperfect lane keeping, left-hand
networks, and the per-network randomized fields of the learn recipe."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rotr_data.errors import ConfigError
from rotr_data.sampleworld.demand import DemandConfig, write_demand
from rotr_data.sampleworld.generate import SampleWorldConfig
from rotr_data.sampleworld.net2lanelet import convert_net, is_lefthand, read_net
from rotr_data.sampleworld.networks import NetworkSpec, build_network
from rotr_data.sampleworld.osm import doc_to_osm
from rotr_data.sampleworld.perception import PerceptionParams
from rotr_data.sampleworld.simulate import LateralParams, lateral_offsets, run_simulation


@pytest.fixture(scope="module", params=[False, True], ids=["righthand", "lefthand"])
def net(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = NetworkSpec(name="g", seed=7, iterations=25, max_lanes=2, lefthand=request.param)
    return build_network(spec, tmp_path_factory.mktemp("net"))


class _Recorder:
    """A writer that keeps the object frames (what a log of the ego would hold)."""

    def __init__(self) -> None:
        self.frames: list[Any] = []

    def write_objects(self, frame: Any) -> None:
        self.frames.append(frame)

    def write_signals(self, frame: Any) -> None:
        pass

    def write_odometry(self, frame: Any) -> None:
        pass


def _simulate(net: Path, tmp: Path, *, parking: float, lateral: LateralParams) -> tuple[_Recorder, Any]:
    index = convert_net(net)
    cfg = DemandConfig(vehicles_per_lane_km_h=80.0, pedestrians_per_vehicle=0.0, bicycle_share=0.0,
                       parking_edge_share=parking, parking_occupancy=0.6, parking_turnover=0.05)
    routes = write_demand(net, tmp / "demand", seed=3, lane_km=4.0, duration_s=60.0, config=cfg)
    rec = _Recorder()
    stats = run_simulation(
        net=net, routes=routes, index=index, seed=1, n_egos=1, warmup_s=40.0, record_s=8.0,
        # Noise-free perception over the whole network: the objects are where SUMO (and the offsets) put them.
        start_stamp_ns=0, perception=PerceptionParams(
            sensor_range_m=1000.0, pos_sigma=0.0, pos_sigma_per_m=0.0, vel_sigma=0.0, vel_sigma_per_m=0.0,
            acc_sigma=0.0, acc_sigma_per_m=0.0, yaw_sigma=0.0, yaw_sigma_per_m=0.0, dropout_rate=0.0,
            id_churn_rate=0.0, class_confusion=0.0),
        ego_pos_sigma=0.0, make_writer=lambda k: rec, lateral=lateral)
    return rec, stats


def _signed_lane_offsets(net: Path, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Signed offset (m, + left of the heading) of each point from the nearest car lane's centre line whose
    direction agrees with the heading (within 45 degrees); NaN when there is none within 6 m."""
    n = read_net(net)
    out = np.full(len(xy), np.nan)
    for i, ((x, y), h) in enumerate(zip(xy, yaw)):
        best = np.inf
        for ln, _d in n.getNeighboringLanes(float(x), float(y), 6.0, includeJunctions=True):  # type: ignore[attr-defined]
            if not ln.allows("passenger"):
                continue
            shp = np.asarray(ln.getShape(), dtype=np.float64)[:, :2]
            seg = np.diff(shp, axis=0)
            p = np.array([x, y])
            t = np.clip(((p - shp[:-1]) * seg).sum(1) / np.maximum((seg**2).sum(1), 1e-9), 0, 1)
            foot = shp[:-1] + t[:, None] * seg
            d = np.linalg.norm(p - foot, axis=1)
            j = int(np.argmin(d))
            u = seg[j] / max(float(np.linalg.norm(seg[j])), 1e-9)
            if np.dot(u, [np.cos(h), np.sin(h)]) < np.cos(np.radians(45)) or d[j] >= abs(best):
                continue
            best = float(u[0] * (p - foot[j])[1] - u[1] * (p - foot[j])[0])
        out[i] = best if np.isfinite(best) else np.nan
    return out


def _objects(rec: _Recorder, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f = rec.frames[k]
    xy = np.asarray(f.position, dtype=np.float64)[:, :2]
    q = np.asarray(f.orientation, dtype=np.float64)
    yaw = 2.0 * np.arctan2(q[:, 2], q[:, 3])
    speed = np.linalg.norm(np.asarray(f.twist_linear, dtype=np.float64)[:, :2], axis=1)
    return xy, yaw, speed


def test_parked_cars_stand_at_the_kerb_and_are_perceived(net: Path, tmp_path: Path) -> None:
    rec, stats = _simulate(net, tmp_path, parking=0.6, lateral=LateralParams())
    assert stats.parked_vehicles > 10 and stats.teleports == 0
    xy, yaw, speed = _objects(rec, len(rec.frames) - 1)
    still = speed < 0.2
    # Parked cars are tracked objects standing beside the kerbside lane: about 2.7 m off its centre line
    # (half a lane and half a 2.2 m space), on the kerb's side: right, or left in left-hand traffic.
    kerb = -1.0 if not is_lefthand(net) else 1.0
    off = _signed_lane_offsets(net, xy[still], yaw[still])
    beside = np.isfinite(off) & (np.abs(np.abs(off) - 2.7) < 0.4)
    assert beside.sum() >= 5
    assert np.all(np.sign(off[beside]) == kerb)
    # They are off the lane: the moving traffic passes them on the centre line (no lateral offsets here).
    moving = speed > 2.0
    mv = _signed_lane_offsets(net, xy[moving], yaw[moving])
    assert np.nanmedian(np.abs(mv)) < 0.1


def test_moving_vehicles_keep_their_lane_imperfectly(net: Path, tmp_path: Path) -> None:
    rec, _ = _simulate(net, tmp_path, parking=0.0, lateral=LateralParams(offset_sigma_m=0.35, wander_m=0.1))
    xy, yaw, speed = _objects(rec, len(rec.frames) - 1)
    moving = speed > 2.0
    off = _signed_lane_offsets(net, xy[moving], yaw[moving])
    off = off[np.isfinite(off)]
    assert len(off) >= 5
    # Off the centre line by real drivers' 0.2-0.5 m, never out of the lane.
    assert 0.12 < np.median(np.abs(off)) < 0.6
    assert np.percentile(np.abs(off), 90) < 0.8  # (the nearest lane in a junction can be another one)


def test_lateral_offsets_are_bounded_slow_and_per_vehicle() -> None:
    rng = np.random.default_rng(0)
    lp = LateralParams(offset_sigma_m=0.4, wander_m=0.15)
    lat = np.array([lp.draw(rng, 1.85) for _ in range(200)] + [lp.draw(rng, 2.55) for _ in range(50)])
    t = np.arange(0.0, 60.0, 0.1)
    off = np.stack([lateral_offsets(lat, s) for s in t])  # (T, N)
    assert np.all(np.abs(off[:, :200]) <= 0.575 + 1e-9) and np.all(np.abs(off[:, 200:]) <= 0.225 + 1e-9)
    assert np.median(np.abs(off[0, :200])) > 0.15  # drivers differ
    assert np.abs(np.diff(off, axis=0)).max() < 0.015  # wander, not jitter: < 0.15 m/s sideways
    assert off[:, :200].std(axis=0).mean() > 0.03  # and it moves
    assert not lateral_offsets(np.array([LateralParams().draw(rng, 1.85)]), 3.0).any()


def test_lefthand_network_converts_with_traffic_on_the_left(tmp_path: Path) -> None:
    import lanelet2
    from lanelet2.projection import UtmProjector

    net = build_network(NetworkSpec(name="lh", seed=5, iterations=40, max_lanes=3, lefthand=True), tmp_path)
    assert is_lefthand(net)
    idx = convert_net(net)
    osm = tmp_path / "lh.osm"
    osm.write_bytes(doc_to_osm(idx.doc))
    lmap, errors = lanelet2.io.loadRobust(str(osm), UtmProjector(lanelet2.io.Origin(*idx.doc.origin)))
    assert errors == []
    rules = lanelet2.traffic_rules.create(lanelet2.traffic_rules.Locations.Germany,
                                          lanelet2.traffic_rules.Participants.Vehicle)
    graph = lanelet2.routing.RoutingGraph(lmap, rules)
    roads = [ll for ll in lmap.laneletLayer if ll.attributes["subtype"] == "road"
             and "turn_direction" not in ll.attributes]
    assert sum(len(graph.following(ll)) > 0 for ll in roads) >= 0.9 * len(roads)
    # Every lanelet's bounds are in the driving direction: the left bound is left of the centre line.
    for ll in roads:
        c = np.array([[p.x, p.y] for p in ll.centerline])
        lb = np.array([[p.x, p.y] for p in ll.leftBound])
        d = c[-1] - c[0]
        v = lb[len(lb) // 2] - c[len(c) // 2]
        assert d[0] * v[1] - d[1] * v[0] > 0
    # Traffic keeps left: the kerbside lane (SUMO's first car lane) has the road border as its left bound.
    sn = read_net(net)
    ways = {w.id: w for w in idx.doc.ways}
    lanelets = {ll.id: ll for ll in idx.doc.lanelets}
    n_kerb = 0
    for e in sn.getEdges():  # type: ignore[attr-defined]
        car = [ln for ln in e.getLanes() if ln.allows("passenger")]
        if e.getFunction() or len(car) < 2:
            continue
        kerb = lanelets[idx.lane_lanelet[car[0].getID()]]
        assert ways[kerb.left].tags["type"] == "road_border" and ways[kerb.right].tags["type"] == "line_thin"
        n_kerb += 1
    assert n_kerb > 10
    for e in sn.getEdges():  # type: ignore[attr-defined]
        back = [r for r in e.getToNode().getOutgoing() if r.getToNode() == e.getFromNode()]
        if e.getFunction() or not back:
            continue
        a = np.asarray(e.getLanes()[-1].getShape())[:, :2]
        b = np.asarray(back[0].getLanes()[-1].getShape())[:, :2]
        d, v = a[-1] - a[0], b.mean(0) - a.mean(0)
        assert d[0] * v[1] - d[1] * v[0] < 0  # the opposite traffic passes on the right
    # A turnaround crosses the oncoming traffic: a right turn in left-hand traffic.
    turn = {ll.attributes["turn_direction"] for ll in lmap.laneletLayer if "turn_direction" in ll.attributes}
    assert {"left", "right", "straight"} <= turn


def test_config_validates_the_realism_fields() -> None:
    for bad in ({"parking_edge_share": 1.5}, {"parking_occupancy": -0.1}, {"parking_turnover": "many"},
                {"lane_offset_sigma_m": [0.5, 0.1]}, {"lane_offset_sigma_m": 2.0}, {"lane_wander_m": "x"},
                {"perception_noise_scale": -1.0}, {"perception_noise_scale": [1.0, 2.0, 3.0]},
                {"speed_factor_mean": [0.1, 0.2]}, {"speed_factor_dev": 0.9}, {"lefthand_share": 2.0}):
        with pytest.raises(ConfigError):
            SampleWorldConfig(**bad)  # type: ignore[arg-type]
    cfg = SampleWorldConfig(helsinki=False, generated_networks=8, lefthand_share=0.25, lane_offset_sigma_m=0.2,
                            perception_noise_scale=[0.5, 2.0], speed_factor_mean=[0.9, 1.2])
    assert cfg.lane_offset_sigma_m == (0.2, 0.2)
    assert sum(s.lefthand for s in cfg.networks()) == 2
    draws = [cfg.network_draws(k) for k in range(8)]
    assert all(0.5 <= d["perception_noise_scale"] <= 2.0 and 0.9 <= d["speed_factor_mean"] <= 1.2 for d in draws)
    assert len({d["perception_noise_scale"] for d in draws}) == 8  # drawn per network
    assert draws == [cfg.network_draws(k) for k in range(8)]  # and fixed by seed and network
    assert not any(s.lefthand for s in SampleWorldConfig().networks())

"""Tests of the built-in sample world (map validity, determinism, decodability, traffic rules, perception)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from rotr_data.errors import ConfigError
from rotr_data.sampleworld import SampleWorldConfig, generate_sample_world
from rotr_data.sampleworld.osm import town_to_osm
from rotr_data.sampleworld.perception import Perception, PerceptionParams
from rotr_data.sampleworld.signals import RED, build_signal_plan
from rotr_data.sampleworld.town import KIND_SIGNAL, build_town
from rotr_data.sampleworld.traffic import AgentState, Simulation, build_lane_arrays

TINY = {"duration_s": 16.0, "log_duration_s": 8.0, "warmup_s": 3.0, "n_vehicles": 40, "n_pedestrians": 10,
        "n_cyclists": 2}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("sw")
    return generate_sample_world(out, SampleWorldConfig.from_dict(TINY), workers=1, progress=False)


@pytest.fixture(scope="module")
def ll_map(world):
    lanelet2 = pytest.importorskip("lanelet2")
    from lanelet2 import io, projection

    proj = projection.UtmProjector(io.Origin(*world.origin_latlon))
    m, errors = io.loadRobust(str(world.map_path), proj)
    return lanelet2, m, errors


def test_map_loads_and_routing_graph_strongly_connected(ll_map) -> None:
    _lanelet2, m, errors = ll_map
    from lanelet2 import routing, traffic_rules

    assert errors == []
    rules = traffic_rules.create(traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle)
    graph = routing.RoutingGraph(m, rules)
    assert list(graph.checkValidity()) == []
    roads = [ll for ll in m.laneletLayer if ll.attributes["subtype"] == "road"]
    assert len(roads) > 100
    road_ids = {ll.id for ll in roads}
    for ll in roads:  # reachable set from every road lanelet covers every road lanelet
        reach = {r.id for r in graph.reachableSet(ll, 1e9, 0, True)}
        assert road_ids <= reach, ll.id
    # Local metric tags agree with the projected lat/lon.
    worst = max(abs(p.x - float(p.attributes["local_x"])) + abs(p.y - float(p.attributes["local_y"]))
                for p in m.pointLayer)
    assert worst < 0.01


def test_map_content(ll_map, world) -> None:
    _, m, _ = ll_map
    areas = [ls for ls in m.polygonLayer if ls.attributes["type"] == "intersection_area"]
    assert len(areas) >= 16 and len(areas) == world.n_intersections
    assert all(v > 0 for v in world.intersection_kinds.values())
    area_ids = {a.id for a in areas}
    turns = Counter()
    for ll in m.laneletLayer:
        if "turn_direction" in ll.attributes:
            turns[ll.attributes["turn_direction"]] += 1
            assert int(ll.attributes["intersection_area"]) in area_ids
    assert set(turns) == {"straight", "left", "right"}
    assert sum(ll.attributes["subtype"] == "crosswalk" for ll in m.laneletLayer) >= 3 * len(areas)
    kinds = Counter(r.attributes["subtype"] for r in m.regulatoryElementLayer)
    assert kinds["traffic_light"] > 0 and kinds["all_way_stop"] > 0 and kinds["right_of_way"] > 0
    # Multi-lane approaches exist: dashed lane separators between same-direction lanes.
    assert any(ls.attributes["type"] == "line_thin" and ls.attributes["subtype"] == "dashed"
               and "speed_limit" not in ls.attributes for ls in m.lineStringLayer)
    assert sum(1 for ll in m.laneletLayer if "speed_limit" in ll.attributes and ll.attributes["speed_limit"] == "50")


def test_same_seed_is_byte_identical(world, tmp_path: Path) -> None:
    again = generate_sample_world(tmp_path / "a", SampleWorldConfig.from_dict(TINY), workers=2, progress=False)
    assert again.map_path.read_bytes() == world.map_path.read_bytes()
    assert len(again.log_paths) == len(world.log_paths) == 2
    for a, b in zip(again.log_paths, world.log_paths):
        assert a.read_bytes() == b.read_bytes()
    other = build_town(1)
    assert town_to_osm(other) != world.map_path.read_bytes()


def test_standard_decoder_reads_every_message(world) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    for path in world.log_paths:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            topics = Counter(ch.topic for _, ch, _, _ in reader.iter_decoded_messages())
            f.seek(0)
            names = [a.name for a in make_reader(f).iter_attachments()]
        assert names == ["sample_town.osm"]
        assert len(topics) == 3 and len(set(topics.values())) == 1 and sum(topics.values()) == 3 * 80


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match="bogus"):
        SampleWorldConfig.from_dict({"bogus": 1})
    with pytest.raises(ConfigError, match="log_duration_s"):
        SampleWorldConfig.from_dict({"log_duration_s": -1})
    with pytest.raises(ConfigError, match="n_vehicles"):
        SampleWorldConfig.from_dict({"n_vehicles": 2.5})
    assert SampleWorldConfig.from_dict({"duration_s": 60}).duration_s == 60.0


def test_conflicting_phases_never_green_together() -> None:
    town = build_town(0)
    plan = build_signal_plan(town, 0)
    for t in np.arange(0.0, 400.0, 0.1):
        col, _ = plan.colors(float(t))
        for jn in town.junctions:
            if jn.kind != KIND_SIGNAL:
                continue
            g = plan.group_junction == jn.index
            live0 = (col[g & (plan.group_axis == 0)] != RED).any()
            live1 = (col[g & (plan.group_axis == 1)] != RED).any()
            assert not (live0 and live1), (t, jn.index)


def test_vehicles_never_cross_stop_line_on_red() -> None:
    town = build_town(0)
    plan = build_signal_plan(town, 0)
    la = build_lane_arrays(town, plan)
    sim = Simulation(town, plan, la, seed=0, log_index=0, n_vehicles=150, n_pedestrians=20, n_cyclists=4)
    crossings = 0
    for _ in range(1500):
        lane0, front0 = sim.lane.copy(), sim.s + 0.5 * sim.length
        col, _ = plan.colors(sim.t)
        sim.step()
        front1 = sim.s + 0.5 * sim.length
        stop = la.stop_s[lane0]
        g = la.group[lane0]
        before = np.isfinite(stop) & (front0 <= stop + 1e-6)
        passed = before & ((sim.lane != lane0) | (front1 > stop + 1e-6))
        crossings += int(passed.sum())
        assert not (passed & (g >= 0) & (col[np.maximum(g, 0)] == RED)).any()
    assert crossings > 100  # traffic does flow
    assert sim.red_violations == 0
    assert float(np.mean(sim.v)) > 1.0


def test_perception_noise_grows_with_distance() -> None:
    n = 3
    st = AgentState(
        xy=np.array([[0.0, 0.0], [10.0, 0.0], [80.0, 0.0]]), yaw=np.zeros(n), speed=np.zeros(n), accel=np.zeros(n),
        yaw_rate=np.zeros(n), lat_accel=np.zeros(n), label=np.array([1, 1, 1], dtype=np.uint8),
        dims=np.tile([4.5, 1.8, 1.5], (n, 1)), agent_id=np.arange(n), incarnation=np.zeros(n, dtype=np.int64),
    )
    per = Perception(n, PerceptionParams(dropout_rate=0.0), seed=0, log_index=0)
    err = {10: [], 80: []}
    cov = {10: [], 80: []}
    for k in range(3000):
        f = per.observe(st, 0, k * 0.1, k)
        for i in range(len(f)):
            true_x = 10.0 if f.position[i, 0] < 45 else 80.0
            key = 10 if true_x == 10.0 else 80
            err[key].append(f.position[i, 0] - true_x)
            cov[key].append(f.pose_cov[i, 0, 0])
    for key in err:
        e = np.asarray(err[key])
        assert len(e) == 3000
        assert abs(e.mean()) < 3 * e.std() / np.sqrt(len(e) / 20)  # unbiased (AR(1): ~20 effective steps/sample)
        assert 0.5 < e.std() / np.sqrt(np.mean(cov[key])) < 1.5  # reported covariance matches actual noise
    assert np.std(err[80]) > 2 * np.std(err[10])
    assert np.mean(cov[80]) > np.mean(cov[10])

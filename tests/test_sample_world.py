"""The SUMO sample city: networks, their Lanelet2 maps, signal groups, logs, determinism and bad input."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from rotr_data.errors import ConfigError
from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world
from rotr_data.sampleworld.net2lanelet import SignalGroups, convert_net
from rotr_data.sampleworld.networks import NetworkSpec, build_network
from rotr_data.sampleworld.osm import doc_to_osm
from rotr_data.sampleworld.perception import CAR, AgentState, Perception, PerceptionGroup, PerceptionParams
from rotr_data.sampleworld.sumo import SumoError, run_tool

TINY = dict(seed=0, duration_s=60.0, helsinki=False, generated_networks=1, generated_iterations=(25, 25),
            egos_per_network=2, warmup_s=60.0)


def _lanelet2_load(osm: Path, origin: tuple[float, float]):  # type: ignore[no-untyped-def]
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    lmap, errors = lanelet2.io.loadRobust(str(osm), UtmProjector(Origin(*origin)))
    return lmap, errors


def _route_share(lmap, pairs: int = 60) -> float:  # type: ignore[no-untyped-def]
    import lanelet2

    rules = lanelet2.traffic_rules.create(lanelet2.traffic_rules.Locations.Germany,
                                          lanelet2.traffic_rules.Participants.Vehicle)
    graph = lanelet2.routing.RoutingGraph(lmap, rules)
    assert graph.checkValidity() == []
    roads = sorted((ll for ll in lmap.laneletLayer if ll.attributes["subtype"] == "road"), key=lambda ll: ll.id)
    rng = np.random.default_rng(0)
    ok = 0
    for _ in range(pairs):
        a, b = rng.choice(len(roads), 2, replace=False)
        ok += graph.getRoute(roads[int(a)], roads[int(b)]) is not None
    return ok / pairs


@pytest.fixture(scope="module")
def gen_net(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_network(NetworkSpec(name="g", seed=5, iterations=40, max_lanes=3), tmp_path_factory.mktemp("net"))


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("world")
    res = generate_sample_world(out, SampleWorldConfig(**TINY), workers=1, progress=False)
    return out, res


def test_sumo_found_without_sumo_home(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "SUMO_HOME"}
    code = ("from rotr_data.sampleworld.sumo import sumo_home, binary; import os; "
            "print(binary('netconvert').exists(), os.environ['SUMO_HOME'] == str(sumo_home()))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True"]


def test_generated_network_converts_to_a_valid_routable_lanelet2_map(gen_net: Path, tmp_path: Path) -> None:
    idx = convert_net(gen_net)
    osm = tmp_path / "g.osm"
    osm.write_bytes(doc_to_osm(idx.doc))
    lmap, errors = _lanelet2_load(osm, idx.doc.origin)
    assert errors == []
    assert _route_share(lmap) >= 0.9
    assert len(idx.intersections) >= 10
    assert {"signalized", "priority"} <= set(idx.intersections.values())
    # Junction connections carry their turn direction and their intersection area.
    turns = [ll.attributes["turn_direction"] for ll in lmap.laneletLayer if "turn_direction" in ll.attributes]
    assert {"left", "right", "straight"} <= set(turns)
    areas = [ls for ls in lmap.lineStringLayer if ls.attributes["type"] == "intersection_area"] + \
        [p for p in lmap.polygonLayer if p.attributes["type"] == "intersection_area"]
    assert len(areas) == len(idx.intersections)
    # Every published signal group is a traffic_light regulatory element with one stop line.
    tl = {r.id: r for r in lmap.regulatoryElementLayer if r.attributes["subtype"] == "traffic_light"}
    assert set(idx.signals.group_id.tolist()) == set(tl)
    for r in tl.values():
        assert len(r.parameters["ref_line"]) == 1
    subtypes = {r.attributes["subtype"] for r in lmap.regulatoryElementLayer}
    assert {"traffic_light", "right_of_way"} <= subtypes
    crosswalks = [ll for ll in lmap.laneletLayer if ll.attributes["subtype"] == "crosswalk"]
    assert crosswalks


def test_every_control_kind_and_roundabouts_over_seeds(tmp_path: Path) -> None:
    kinds: set[str] = set()
    ring = 0
    for seed in range(4):
        net = build_network(NetworkSpec(name=f"s{seed}", seed=seed, iterations=45), tmp_path)
        kinds |= set(convert_net(net).intersections.values())
        ring += ET.parse(net).getroot().findall("roundabout").__len__()
    assert kinds >= {"signalized", "priority", "all_way_stop", "uncontrolled"}
    assert ring >= 1


def test_helsinki_network_converts(tmp_path: Path) -> None:
    net = build_network(NetworkSpec(name="helsinki", kind="osm"), tmp_path)
    idx = convert_net(net)
    controls = list(idx.intersections.values())
    assert controls.count("signalized") >= 30
    assert {"priority", "uncontrolled"} <= set(controls)
    osm = tmp_path / "h.osm"
    osm.write_bytes(doc_to_osm(idx.doc))
    lmap, errors = _lanelet2_load(osm, idx.doc.origin)
    assert errors == []
    # Real streets: one-way systems and dead ends leave some pairs without a route, most have one.
    assert _route_share(lmap) >= 0.5
    # The map is geo-referenced: its origin lies in central Helsinki.
    assert 60.1 < idx.doc.origin[0] < 60.2 and 24.9 < idx.doc.origin[1] < 25.0


def test_signal_states_come_from_sumo_state_strings() -> None:
    groups = SignalGroups(np.array([7, 8, 9, 10, 11]), ["a", "a", "b", "b", "c"], np.array([0, 2, 1, 3, 0]))
    color, status = groups.colors({"a": "GrgG", "b": "ryrr", "c": "o"})
    # G/g green (3), r red (1), y amber (2), o flashing amber.
    assert color.tolist() == [3, 3, 2, 1, 2]
    assert status.tolist() == [2, 2, 2, 2, 3]
    color, _ = groups.colors({})
    assert color.tolist() == [0] * 5  # a program not reported: unknown


def test_world_logs_lights_and_maps_agree(world) -> None:  # type: ignore[no-untyped-def]
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out, res = world
    assert len(res.log_paths) == 2 and res.n_teleports == 0
    net = res.networks[0]
    lmap, errors = _lanelet2_load(net.map_path, convert_net(out / "networks" / net.name / f"{net.name}.net.xml")
                                  .doc.origin)
    assert errors == []
    tl_ids = {r.id for r in lmap.regulatoryElementLayer if r.attributes["subtype"] == "traffic_light"}
    seen: set[int] = set()
    colors: set[int] = set()
    with open(res.log_paths[0], "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        topic = "/perception/traffic_light_recognition/traffic_signals"
        for *_, msg in reader.iter_decoded_messages(topics=[topic]):
            for g in msg.traffic_light_groups:
                seen.add(int(g.traffic_light_group_id))
                colors |= {int(e.color) for e in g.elements}
    assert seen == tl_ids
    assert len(colors) >= 2  # lights change within a minute


def test_same_seed_is_byte_identical_for_any_worker_count(world, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    _, res = world
    cfg = SampleWorldConfig(**{**TINY, "generated_networks": 2})
    a = generate_sample_world(tmp_path / "a", cfg, workers=1, progress=False)
    b = generate_sample_world(tmp_path / "b", cfg, workers=2, progress=False)
    for pa_, pb in zip(a.log_paths + a.map_paths, b.log_paths + b.map_paths):
        assert pa_.read_bytes() == pb.read_bytes(), pa_.name
    # The first network of the two-network world is the fixture's world (same seed, same network).
    assert a.map_paths[0].read_bytes() == res.map_paths[0].read_bytes()
    assert (tmp_path / "a" / "world.json").read_bytes() == (tmp_path / "b" / "world.json").read_bytes()


def test_own_network_via_cli(world, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    out, res = world
    net = out / "networks" / res.networks[0].name / f"{res.networks[0].name}.net.xml"
    r = subprocess.run([sys.executable, "-m", "rotr_data", "sample-world", str(tmp_path / "own"), "--net", str(net),
                        "--duration", "30s", "--egos", "1", "-q", "-j", "1"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "own" / "logs").glob("*.mcap"))) == 1


def test_config_rejects_bad_values() -> None:
    for bad in ({"egos_per_network": 0}, {"duration_s": -1.0}, {"helsinki": "no"}, {"max_lanes": 4},
                {"generated_iterations": (50, 10)}, {"dropout_rate": 2.0},
                {"helsinki": False, "generated_networks": 0}):
        with pytest.raises(ConfigError):
            SampleWorldConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown"):
        SampleWorldConfig.from_dict({"n_vehicles": 3})


@pytest.mark.parametrize("content, needle", [
    (b"<net><edge id='x' from='a'", "not a readable SUMO network"),
    (b"", "not a readable SUMO network"),
])
def test_malformed_net_is_a_named_error(tmp_path: Path, content: bytes, needle: str) -> None:
    p = tmp_path / "bad.net.xml"
    p.write_bytes(content)
    with pytest.raises(SumoError, match=needle) as ei:
        convert_net(p)
    assert str(p) in str(ei.value)


def test_malformed_osm_passes_on_sumos_message(tmp_path: Path) -> None:
    p = tmp_path / "bad.osm"
    p.write_text("<osm version='0.6'><node id='1' lat='x'")
    with pytest.raises(SumoError) as ei:
        build_network(NetworkSpec(name="bad", kind="osm", path=str(p)), tmp_path / "o")
    assert str(p) in str(ei.value) and "netconvert failed" in str(ei.value)
    r = subprocess.run([sys.executable, "-m", "rotr_data", "sample-world", str(tmp_path / "w"), "--osm", str(p),
                        "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error:") and str(p) in r.stderr
    assert "Traceback" not in r.stderr


def _plain_net(tmp: Path, nodes: str, edges: str, name: str) -> Path:
    (tmp / f"{name}.nod.xml").write_text(f"<nodes>{nodes}</nodes>")
    (tmp / f"{name}.edg.xml").write_text(f"<edges>{edges}</edges>")
    out = tmp / f"{name}.net.xml"
    run_tool(["netconvert", "--node-files", str(tmp / f"{name}.nod.xml"), "--edge-files",
              str(tmp / f"{name}.edg.xml"), "-o", str(out)], what=name)
    return out


def test_network_without_junctions_is_an_error(tmp_path: Path) -> None:
    net = _plain_net(tmp_path, "<node id='a' x='0' y='0'/><node id='b' x='200' y='0'/>",
                     "<edge id='ab' from='a' to='b' numLanes='1'/><edge id='ba' from='b' to='a' numLanes='1'/>",
                     "line")
    with pytest.raises(SumoError, match="no junctions joining three or more roads"):
        convert_net(net)


def test_signal_group_without_road_lanes_is_a_counted_warning(tmp_path: Path) -> None:
    # A car junction (priority) plus a signalized junction that only bicycles use.
    nodes = ("<node id='c' x='0' y='0' type='priority'/><node id='n' x='0' y='150'/><node id='e' x='150' y='0'/>"
             "<node id='w' x='-150' y='0'/><node id='t' x='600' y='600' type='traffic_light'/>"
             "<node id='t1' x='600' y='750'/><node id='t2' x='750' y='600'/><node id='t3' x='450' y='600'/>")
    edges = "".join(f"<edge id='{a}{b}' from='{a}' to='{b}' numLanes='1'/><edge id='{b}{a}' from='{b}' to='{a}' "
                    "numLanes='1'/>" for a, b in (("c", "n"), ("c", "e"), ("c", "w")))
    edges += "".join(f"<edge id='{a}{b}' from='{a}' to='{b}' numLanes='1' allow='bicycle'/>"
                     f"<edge id='{b}{a}' from='{b}' to='{a}' numLanes='1' allow='bicycle'/>"
                     for a, b in (("t", "t1"), ("t", "t2"), ("t", "t3")))
    net = _plain_net(tmp_path, nodes, edges, "bike")
    idx = convert_net(net)
    assert any("no signal group maps to a road lane" in w for w in idx.warnings)
    assert len(idx.signals.group_id) == 0 and len(idx.intersections) == 1


def _state(xy: np.ndarray, speed: float = 5.0) -> AgentState:
    n = len(xy)
    return AgentState(slot=np.arange(n), xy=xy, yaw=np.zeros(n), speed=np.full(n, speed), accel=np.zeros(n),
                      yaw_rate=np.zeros(n), lat_accel=np.zeros(n), label=np.full(n, CAR, np.uint8),
                      dims=np.tile([4.6, 1.85, 1.5], (n, 1)), agent_id=np.arange(n))


def test_perception_noise_grows_with_distance_and_excludes_the_ego() -> None:
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [80.0, 0.0], [200.0, 0.0]])
    params = PerceptionParams(dropout_rate=0.0, id_churn_rate=0.0, pos_sigma=0.05, pos_sigma_per_m=0.0015,
                              noise_smoothing_s=0.0)
    per = Perception(params, seed=0, log_index=0)
    err = {1: [], 2: []}  # type: dict[int, list[float]]
    for k in range(400):
        f = per.observe(_state(xy), xy[0], 0, k * 0.1, k)
        assert len(f) == 2  # the ego (slot 0) and the agent out of range are not reported
        for j, slot in enumerate((1, 2)):
            err[slot].append(float(np.hypot(*(f.position[j, :2] - xy[slot]))))
            assert f.pose_cov[j, 0, 0] == pytest.approx((0.05 + 0.0015 * xy[slot, 0]) ** 2)
    assert np.mean(err[2]) > 1.5 * np.mean(err[1])


def test_perceived_acceleration_is_smooth_and_zero_at_rest() -> None:
    per = Perception(PerceptionParams(), seed=1, log_index=0)
    xy = np.array([[0.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    st = _state(xy)
    st.speed[2] = 0.0
    acc = []
    for k in range(200):
        f = per.observe(st, xy[0], 0, k * 0.1, k)
        acc.append(f.accel_linear[:, 0].copy())
    a = np.array(acc)
    assert np.median(np.abs(a[:, 0])) < 0.1  # cruising: only the small tracker error
    assert np.all(a[:, 1] == 0.0)  # at rest: none


def test_perception_group_equals_one_perception_per_ego() -> None:
    """Every ego's frames from the batched group equal those of the single-ego reference, bit for bit: agents that
    appear and leave (slots past the initial capacity), every class (boxes, polygons, cylinders), dropouts,
    id churn, and egos that leave and come back (they do not advance meanwhile)."""
    from dataclasses import fields

    from rotr_data.sampleworld.perception import BUS, PEDESTRIAN, TRUCK

    params = PerceptionParams(dropout_rate=0.05, id_churn_rate=0.02, class_confusion=0.3)
    n_egos, seed = 3, 11
    from perception_reference import ReferencePerception

    solo = [ReferencePerception(params, seed=seed, log_index=k, capacity=4) for k in range(n_egos)]
    group = PerceptionGroup(params, seed=seed, log_indices=list(range(n_egos)), capacity=4)
    rng = np.random.default_rng(2)
    labels = np.array([CAR, TRUCK, BUS, PEDESTRIAN], dtype=np.uint8)
    compared = 0
    for step in range(120):
        slots = np.sort(rng.choice(40, size=int(rng.integers(0, 30)), replace=False)).astype(np.int64)
        n = len(slots)
        st = AgentState(slot=slots, xy=rng.uniform(-100, 100, (n, 2)), yaw=rng.uniform(-3, 3, n),
                        speed=np.where(rng.random(n) < 0.2, 0.0, rng.uniform(0, 15, n)), accel=rng.normal(0, 1, n),
                        yaw_rate=rng.normal(0, 0.2, n), lat_accel=rng.normal(0, 1, n),
                        label=labels[slots % 4], dims=np.tile([4.6, 1.85, 1.5], (n, 1)) * (1 + slots[:, None] % 3),
                        agent_id=slots * 7)
        here = [e for e in range(n_egos) if n and (e != 1 or step % 30 < 20)]  # ego 1 leaves for 10 steps
        rows = [int(e % n) if n else 0 for e in here]
        t, stamp = step * 0.1, step * 10**8
        got = group.observe(st, np.array(here, dtype=np.int64), st.xy[rows], slots[rows], t, stamp) if here else []
        for e, row, frame in zip(here, rows, got):
            want = solo[e].observe(st, st.xy[row], int(slots[row]), t, stamp)
            for f in fields(want):
                a, b = getattr(want, f.name), getattr(frame, f.name)
                if isinstance(a, np.ndarray):
                    assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), f.name
                else:
                    assert a == b, f.name
            compared += len(want)
    assert compared > 1000


def test_generation_reports_no_teleports_and_real_time_factor(world) -> None:  # type: ignore[no-untyped-def]
    import json

    out, res = world
    w = json.loads((out / "world.json").read_text())
    assert w["sumo_version"] and w["networks"][0]["teleports"] == 0
    assert res.networks[0].stats["real_time_factor"] > 1.0


class _FakeVehicles:
    """The part of libsumo's vehicle domain that ego choice reads."""

    def __init__(self, res: dict[str, dict[int, object]], types: dict[str, str]) -> None:
        self.res, self.types = res, types

    def getAllSubscriptionResults(self) -> dict[str, dict[int, object]]:  # noqa: N802 (libsumo's name)
        return self.res

    def getTypeID(self, v: str) -> str:  # noqa: N802
        return self.types[v]

    def getIDList(self) -> list[str]:  # noqa: N802
        return list(self.res)


def test_egos_are_moving_cars_spread_apart() -> None:
    from types import SimpleNamespace

    from rotr_data.sampleworld.simulate import _pick_egos

    tc = SimpleNamespace(VAR_SPEED=0, VAR_POSITION=1)
    rng = np.random.default_rng(0)
    # A queue of 20 standing cars, a cluster of 10 moving cars within 30 m, 5 moving cars 500 m apart, and
    # moving trucks (not candidates).
    res: dict[str, dict[int, object]] = {}
    types: dict[str, str] = {}
    for i in range(20):
        res[f"q{i}"], types[f"q{i}"] = {0: 0.0, 1: (7.0 * i, 0.0)}, "car"
    for i in range(10):
        res[f"c{i}"], types[f"c{i}"] = {0: 8.0, 1: (1000.0 + 3.0 * i, 1000.0)}, "car"
    for i in range(5):
        res[f"f{i}"], types[f"f{i}"] = {0: 6.0, 1: (-2000.0 - 500.0 * i, 300.0)}, "car"
    for i in range(5):
        res[f"t{i}"], types[f"t{i}"] = {0: 9.0, 1: (5000.0 + 500.0 * i, 0.0)}, "truck"
    ls = SimpleNamespace(vehicle=_FakeVehicles(res, types))
    chosen = _pick_egos(ls, tc, ["q0", "q1"], 6, rng, 200.0)
    assert len(chosen) == 6 and len(set(chosen)) == 6
    assert not any(v.startswith(("q", "t")) for v in chosen)  # never a standing car or a truck
    # All five far cars and exactly one of the cluster: the spacing holds wherever the network allows it.
    assert sorted(v for v in chosen if v.startswith("f")) == [f"f{i}" for i in range(5)]
    assert sum(v.startswith("c") for v in chosen) == 1
    # More egos than spread-out cars: the spacing is relaxed, still only moving cars.
    more = _pick_egos(ls, tc, ["q0"], 12, np.random.default_rng(0), 200.0)
    assert len(more) == 12 and all(v[0] in "cf" for v in more)
    # Nothing moves: the inserted egos are the fallback.
    still = {k: {0: 0.0, 1: v[1]} for k, v in res.items()}
    assert _pick_egos(SimpleNamespace(vehicle=_FakeVehicles(still, types)), tc, ["q0", "q1"], 6, rng, 200.0) \
        == ["q0", "q1"]


def test_insertion_metering_is_counted_and_never_teleports(tmp_path: Path) -> None:
    import json

    cfg = dict(TINY, meter_halted_share=0.02)
    generate_sample_world(tmp_path / "m", SampleWorldConfig(**cfg), workers=1, progress=False)
    w = json.loads((tmp_path / "m" / "world.json").read_text())["networks"][0]
    assert w["metered_trips"] > 0 and w["teleports"] == 0
    assert 0.0 <= w["halted_share_mean"] <= 1.0
    generate_sample_world(tmp_path / "off", SampleWorldConfig(**dict(TINY, meter_halted_share=1.0)), workers=1,
                          progress=False)
    assert json.loads((tmp_path / "off" / "world.json").read_text())["networks"][0]["metered_trips"] == 0

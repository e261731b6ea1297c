"""Waymo Open Motion adapter: TFRecord framing, the Scenario proto, conversion, bad input, build.

The real sample (ROTR_SHARED_DATA/waymo-motion) is used where present; everything else is generated here
(a synthetic four-way junction scenario written through rotr's own proto module).
"""

from __future__ import annotations

import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import REPO, shared_data_dir

from rotr_data.adapters.waymo_motion import ingest_waymo_motion, read_scenarios
from rotr_data.canonical.store import read_log, read_map, write_log, write_map
from rotr_data.errors import InputError
from rotr_data.formats import tfrecord
from rotr_data.formats.tfrecord import TFRecordError, crc32c, crc32c_reference, iter_records, masked_crc32c
from rotr_data.formats.womd import parse_scenario, scenario_pb2

SAMPLE = shared_data_dir() / "waymo-motion" / "motion_data_one_scenario.tfrecord"
needs_sample = pytest.mark.skipif(not SAMPLE.is_file(), reason=f"WOMD sample not found at {SAMPLE}")


# ------------------------------------------------------------------------------ synthetic scenario
def _line(scn_pts, x0, y0, x1, y1, step=1.0):
    n = round(np.hypot(x1 - x0, y1 - y0) / step) + 1
    for x, y in zip(np.linspace(x0, x1, n), np.linspace(y0, y1, n)):
        p = scn_pts.add()
        p.x, p.y, p.z = float(x), float(y), -5.0


def synthetic_scenario(scenario_id: str = "synth", *, signals: bool = True) -> scenario_pb2.Scenario:
    """A four-way junction: approach 1 -> junction lane 2 (signal, GO) -> exit 3 west to east; approach 5 ->
    junction lane 4 (signal, STOP) -> exit 6 south to north; lanes 2 and 4 cross at the origin. A vehicle drives
    1 -> 2 at 5 m/s with an unwrapped heading of 2 pi and two invalid steps; a pedestrian; a stationary SDC."""
    s = scenario_pb2.Scenario()
    s.scenario_id = scenario_id
    s.timestamps_seconds.extend([round(0.1 * k, 6) for k in range(91)])
    s.current_time_index = 10
    geo = {1: (-60, 0, -10, 0), 2: (-10, 0, 10, 0), 3: (10, 0, 60, 0),
           5: (0, -60, 0, -10), 4: (0, -10, 0, 10), 6: (0, 10, 0, 60)}
    topo = {1: ([], [2]), 2: ([1], [3]), 3: ([2], []), 5: ([], [4]), 4: ([5], [6]), 6: ([4], [])}
    for lid, (x0, y0, x1, y1) in geo.items():
        f = s.map_features.add()
        f.id = lid
        f.lane.type = 2
        f.lane.speed_limit_mph = 25
        _line(f.lane.polyline, x0, y0, x1, y1)
        f.lane.entry_lanes.extend(topo[lid][0])
        f.lane.exit_lanes.extend(topo[lid][1])
    f = s.map_features.add()  # a solid white line 1.9 m left of lane 1
    f.id = 20
    f.road_line.type = 2
    _line(f.road_line.polyline, -60, 1.9, -10, 1.9)
    seg = s.map_features[0].lane.left_boundaries.add()
    seg.lane_start_index, seg.lane_end_index, seg.boundary_feature_id, seg.boundary_type = 0, 50, 20, 2
    f = s.map_features.add()
    f.id = 30
    for x, y in ((-14, -3), (-12, -3), (-12, 3), (-14, 3)):
        p = f.crosswalk.polygon.add()
        p.x, p.y = x, y
    f = s.map_features.add()
    f.id = 31
    for x, y in ((-40, -2), (-39, -2), (-39, 2), (-40, 2)):
        p = f.speed_bump.polygon.add()
        p.x, p.y = x, y
    for _ in range(91 if signals else 0):
        dm = s.dynamic_map_states.add()
        for lane, state in ((2, 6), (4, 4)):
            ls = dm.lane_states.add()
            ls.lane, ls.state = lane, state
            ls.stop_point.x, ls.stop_point.y = geo[lane][0], geo[lane][1]
    veh = s.tracks.add()
    veh.id, veh.object_type = 7, 1
    ped = s.tracks.add()
    ped.id, ped.object_type = 8, 2
    sdc = s.tracks.add()
    sdc.id, sdc.object_type = 99, 1
    for k in range(91):
        t = 0.1 * k
        st = veh.states.add()
        if k not in (50, 51):  # invalid steps: all fields zero
            st.center_x, st.center_y, st.center_z = -40 + 5 * t, 0.0, -4.0
            st.length, st.width, st.height = 4.5, 1.9, 1.6
            st.heading, st.velocity_x, st.velocity_y, st.valid = 2 * np.pi, 5.0, 0.0, True
        st = ped.states.add()
        st.center_x, st.center_y, st.length, st.width, st.height, st.valid = -13, -2 + 0.05 * k, 0.5, 0.5, 1.7, True
        st = sdc.states.add()
        st.center_x, st.center_y, st.length, st.width, st.height = -30, -5, 4.8, 2.0, 1.5
        st.heading, st.valid = np.pi / 2, True
    s.sdc_track_index = 2
    s.tracks_to_predict.add().track_index = 0
    return s


@pytest.fixture()
def synth_file(tmp_path: Path) -> Path:
    p = tmp_path / "synth.tfrecord"
    tfrecord.write_records(p, [synthetic_scenario().SerializeToString()])
    return p


def _varint(v: int) -> bytes:
    out = b""
    while True:
        b, v = v & 0x7F, v >> 7
        if v:
            out += bytes([b | 0x80])
        else:
            return out + bytes([b])


def _key(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


# ------------------------------------------------------------------------------------- TFRecord
def test_crc32c_matches_reference_and_known_vector() -> None:
    assert crc32c(b"123456789") == crc32c_reference(b"123456789") == 0xE3069283  # RFC 3720 check value
    data = np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes()
    assert crc32c(data) == crc32c_reference(data)


@needs_sample
def test_sample_framing_verifies() -> None:
    raw = SAMPLE.read_bytes()
    recs = list(iter_records(SAMPLE))
    assert [(r.index, r.offset, len(r.data)) for r in recs] == [(0, 0, 952947)]
    (length,) = struct.unpack("<Q", raw[:8])
    assert masked_crc32c(raw[:8]) == struct.unpack("<I", raw[8:12])[0]
    assert masked_crc32c(raw[12:12 + length]) == struct.unpack("<I", raw[-4:])[0]
    assert tfrecord.encode_record(recs[0].data) == raw  # our writer reproduces the file byte for byte


def _base_bytes() -> bytes:
    return SAMPLE.read_bytes() if SAMPLE.is_file() else tfrecord.encode_record(synthetic_scenario().SerializeToString())


def test_bad_payload_crc_names_file_record_and_offset(tmp_path: Path) -> None:
    one = _base_bytes()
    bad = bytearray(one + one)  # two records; damage the second one's payload
    bad[len(one) + 12 + 1000] ^= 0x01
    p = tmp_path / "bad.tfrecord"
    p.write_bytes(bytes(bad))
    with pytest.raises(TFRecordError, match=rf"bad.tfrecord: record 1 at byte offset {len(one)}: payload checksum"):
        list(iter_records(p))


def test_bad_length_crc(tmp_path: Path) -> None:
    bad = bytearray(_base_bytes())
    bad[9] ^= 0xFF
    p = tmp_path / "len.tfrecord"
    p.write_bytes(bytes(bad))
    with pytest.raises(TFRecordError, match=r"record 0 at byte offset 0: length checksum mismatch"):
        list(iter_records(p))


@pytest.mark.parametrize("cut", [5, 12 + 100, -2])
def test_cut_record(tmp_path: Path, cut: int) -> None:
    one = _base_bytes()
    p = tmp_path / "cut.tfrecord"
    p.write_bytes(one + one[:cut])
    with pytest.raises(TFRecordError, match=rf"record 1 at byte offset {len(one)}: cut record"):
        list(iter_records(p))
    # The CLI reports it as one error line, exit 2.
    r = subprocess.run([sys.executable, "-m", "rotr_data", "ingest", "waymo-motion", str(p), "--out",
                        str(tmp_path / "o"), "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "cut record" in r.stderr
    assert "Traceback" not in r.stderr


# ------------------------------------------------------------------------------------ proto
def test_committed_pb2_matches_proto(tmp_path: Path) -> None:
    """scenario_pb2.py is generated from scenario.proto (regeneration command in the .proto header)."""
    pytest.importorskip("grpc_tools")
    from google.protobuf import descriptor_pb2

    out = tmp_path / "set.pb"
    r = subprocess.run([sys.executable, "-m", "grpc_tools.protoc", "-I.", f"--descriptor_set_out={out}",
                        "rotr_data/formats/womd/scenario.proto"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    fresh = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]

    def strip_json_names(messages) -> None:  # the Python generator does not embed json_name
        for m in messages:
            for fld in m.field:
                fld.ClearField("json_name")
            strip_json_names(m.nested_type)

    strip_json_names(fresh.message_type)
    committed = descriptor_pb2.FileDescriptorProto.FromString(scenario_pb2.DESCRIPTOR.serialized_pb)
    regen = "python -m grpc_tools.protoc -I. --python_out=. rotr_data/formats/womd/scenario.proto"
    assert committed == fresh, f"scenario_pb2.py is stale; run: {regen}"


def test_field_numbers_match_the_documented_wire_layout() -> None:
    f = {m: {x.name: x.number for x in getattr(scenario_pb2, m).DESCRIPTOR.fields}
         for m in ("Scenario", "Track", "ObjectState", "MapFeature", "LaneCenter", "TrafficSignalLaneState")}
    assert f["Scenario"] == {"scenario_id": 5, "timestamps_seconds": 1, "current_time_index": 10, "tracks": 2,
                             "dynamic_map_states": 7, "map_features": 8, "sdc_track_index": 6,
                             "objects_of_interest": 4, "tracks_to_predict": 11}
    assert f["ObjectState"] == {"center_x": 2, "center_y": 3, "center_z": 4, "length": 5, "width": 6, "height": 7,
                                "heading": 8, "velocity_x": 9, "velocity_y": 10, "valid": 11}
    assert f["MapFeature"] == {"id": 1, "lane": 3, "road_line": 4, "road_edge": 5, "stop_sign": 7, "crosswalk": 8,
                               "speed_bump": 9, "driveway": 10}
    assert f["LaneCenter"]["polyline"] == 8 and f["LaneCenter"]["entry_lanes"] == 9
    assert f["TrafficSignalLaneState"] == {"lane": 1, "state": 2, "stop_point": 3}


def test_unknown_fields_are_skipped_and_counted(tmp_path: Path) -> None:
    payload = synthetic_scenario().SerializeToString()
    state = _key(2, 1) + struct.pack("<d", 1.0) + _key(20, 5) + struct.pack("<f", 1.0) + _key(11, 0) + _varint(1)
    track = _key(1, 0) + _varint(55) + _key(3, 2) + _varint(len(state)) + state
    extra = _key(12, 2) + _varint(3) + b"abc" + _key(99, 0) + _varint(7) + _key(2, 2) + _varint(len(track)) + track
    scn, counts = parse_scenario(payload + extra, where="x")
    assert counts == {"ObjectState.20": 1, "Scenario.12": 1, "Scenario.99": 1}
    assert len(scn.tracks) == 4 and scn.tracks[3].id == 55
    assert parse_scenario(payload, where="x")[1] == {}
    # The counts reach log.json.
    p = tmp_path / "u.tfrecord"
    tfrecord.write_records(p, [payload + extra[: len(extra) - len(track) - 2]])
    log, _ = ingest_waymo_motion(p)[0]
    assert any("Scenario.12 x1" in n and "Scenario.99 x1" in n for n in log.meta.notes)


def test_wrong_wire_type_is_a_named_error(tmp_path: Path) -> None:
    payload = synthetic_scenario().SerializeToString()
    bad_track = _key(1, 5) + struct.pack("<I", 5)  # Track.id as fixed32 instead of varint
    with pytest.raises(InputError, match=r"where: Scenario.tracks\[3\].id \(field 1\) has wire type fixed32, "
                                         r"expected varint"):
        parse_scenario(payload + _key(2, 2) + _varint(len(bad_track)) + bad_track, where="where")
    p = tmp_path / "w.tfrecord"
    tfrecord.write_records(p, [payload + _key(5, 0) + _varint(3)])  # scenario_id (string) as a varint
    with pytest.raises(InputError, match=r"w.tfrecord: record 0 at byte offset 0: Scenario.scenario_id \(field 5\) "
                                         r"has wire type varint, expected length-delimited"):
        ingest_waymo_motion(p)


def test_garbled_payload_is_a_named_error(tmp_path: Path) -> None:
    p = tmp_path / "g.tfrecord"
    tfrecord.write_records(p, [synthetic_scenario().SerializeToString()[:-7]])
    with pytest.raises(InputError, match=r"g.tfrecord: record 0 at byte offset 0: not a decodable Scenario"):
        ingest_waymo_motion(p)


def test_state_count_mismatch_is_refused(tmp_path: Path) -> None:
    s = synthetic_scenario()
    del s.tracks[1].states[-1]
    p = tmp_path / "m.tfrecord"
    tfrecord.write_records(p, [s.SerializeToString()])
    with pytest.raises(InputError, match=r"track 1 \(id 8\) has 90 states but the scenario has 91 timestamps"):
        ingest_waymo_motion(p)


# ---------------------------------------------------------------------------------- conversion
def test_synthetic_conversion(synth_file: Path, tmp_path: Path) -> None:
    [(log, vmap)] = ingest_waymo_motion(synth_file)
    tr = log.tracks
    veh = tr.track_id == "7"
    assert sorted(set(tr.track_id)) == ["7", "8"]  # the SDC (99) is the ego, not a track
    assert veh.sum() == 89  # 91 states, 2 invalid: never rows
    assert not set(tr.timestamp_ns[veh]) & {5_000_000_000, 5_100_000_000}  # the invalid (zero) steps
    np.testing.assert_allclose(tr.yaw_rad[veh], 0.0, atol=1e-6)  # 2 pi unwrapped -> wrapped
    assert np.all((tr.yaw_rad > -np.pi) & (tr.yaw_rad <= np.pi))
    np.testing.assert_allclose(tr.vx_mps[veh], 5.0)
    ax = np.asarray(tr.ax_mps2[veh])
    assert np.isnan(ax[:2]).all()  # the causal fit: no acceleration before a track's third position
    np.testing.assert_allclose(ax[2:], 0.0, atol=1e-3)
    assert set(tr.object_class[veh]) == {"vehicle"} and set(tr.source_label[~veh]) == {"TYPE_PEDESTRIAN"}
    assert len(log.ego) == 91 and np.allclose(log.ego.yaw_rad, np.pi / 2)
    np.testing.assert_allclose(log.ego.qz, np.sin(np.pi / 4))
    # Lights: one signal per lane and step.
    tl = log.traffic_lights
    assert len(tl) == 182 and Counter(zip(tl.signal_id, tl.state)) == {("signal_2", "go"): 91, ("signal_4", "stop"): 91}
    assert set(tl.source_state) == {"LANE_STATE_GO", "LANE_STATE_STOP"}
    # Map.
    inter = vmap.intersections.to_pylist()
    assert len(inter) == 1 and inter[0]["lane_ids"] == ["2", "4"]
    assert inter[0]["control"] == "signalized" and inter[0]["derivation"] == "junction_lanes"
    lanes = {r["lane_id"]: r for r in vmap.lanes.to_pylist()}
    assert lanes["2"]["is_intersection"] and not lanes["1"]["is_intersection"]
    assert lanes["2"]["successors"] == ["3"] and lanes["2"]["predecessors"] == ["1"]
    assert lanes["1"]["left_marking"] == "solid" and lanes["1"]["left_marking_source"] == "TYPE_SOLID_SINGLE_WHITE"
    assert lanes["3"]["left_marking"] == "virtual"
    # The derived left boundary of lane 1 follows the painted line where it is given (1.9 m).
    lb = np.asarray(lanes["1"]["left_boundary"])
    np.testing.assert_allclose(lb[:50, 1], 1.9, atol=1e-6)
    assert lanes["1"]["speed_limit_mps"] == pytest.approx(25 * 0.44704, rel=1e-6)
    assert lanes["2"]["turn_direction"] == "straight"
    kinds = Counter(r["kind"] for r in vmap.road_lines.to_pylist())
    assert kinds == {"stop": 2, "speed_bump": 1}
    bump = next(r for r in vmap.road_lines.to_pylist() if r["kind"] == "speed_bump")
    assert bump["lane_ids"] == ["1"]
    assert vmap.crosswalks.num_rows == 1
    tll = vmap.traffic_light_lanes.to_pylist()
    assert sorted((r["signal_id"], r["lane_id"], r["stop_line_id"]) for r in tll) == [
        ("signal_2", "1", "signal_2"), ("signal_2", "2", "signal_2"),
        ("signal_4", "4", "signal_4"), ("signal_4", "5", "signal_4")]
    # Canonical tables validate and round-trip.
    rl, rm = read_log(write_log(tmp_path, log)), read_map(write_map(tmp_path, vmap))
    assert len(rl.tracks) == len(tr) and rm.intersections.num_rows == 1
    assert "Waymo Open Dataset" in rl.meta.licence and "scenario_id=synth" in rl.meta.provenance


@needs_sample
def test_real_sample_facts(tmp_path: Path) -> None:
    [rec] = list(read_scenarios(SAMPLE))
    scn = rec.scenario
    assert scn.scenario_id == "637f20cafde22ff8" and len(scn.tracks) == 83 and rec.unknown_fields == {}
    [(log, vmap)] = ingest_waymo_motion(SAMPLE)
    tr = log.tracks
    # README: 83 tracks incl. the SDC (id 2406); VEHICLE 70 (incl. SDC), PEDESTRIAN 10, CYCLIST 3.
    by_track = dict(zip(tr.track_id, tr.object_class))
    assert len(by_track) == 82 and "2406" not in by_track
    assert Counter(by_track.values()) == {"vehicle": 69, "pedestrian": 10, "cyclist": 3}
    valid = sum(s.valid for i, t in enumerate(scn.tracks) if i != 82 for s in t.states)
    assert len(tr) == valid and len(log.rejects) == 0
    assert np.all((tr.yaw_rad > -np.pi) & (tr.yaw_rad <= np.pi))
    raw_heading = np.array([s.heading for t in scn.tracks for s in t.states if s.valid])
    assert raw_heading.max() > np.pi  # the file is unwrapped; the table is not
    assert len(log.ego) == 91 and np.ptp(log.ego.x_m) < 0.01  # stationary SDC
    states = Counter(log.traffic_lights.source_state)
    assert states == {"LANE_STATE_UNKNOWN": 540, "LANE_STATE_STOP": 324, "LANE_STATE_ARROW_STOP": 228}
    assert Counter(log.traffic_lights.state) == {"unknown": 540, "stop": 552}
    assert vmap.lanes.num_rows == 199 and vmap.crosswalks.num_rows == 4 and vmap.traffic_light_lanes.num_rows >= 12
    kinds = Counter(vmap.road_lines.column("kind").to_pylist())
    assert kinds["speed_bump"] == 3 and kinds["stop"] >= 12
    inter = vmap.intersections.to_pylist()
    assert inter and {r["derivation"] for r in inter} == {"junction_lanes"}
    signal_lanes = {str(ls.lane) for ls in scn.dynamic_map_states[0].lane_states}
    signalized = [r for r in inter if r["control"] == "signalized"]
    assert len(signalized) == 1 and signal_lanes <= set(signalized[0]["lane_ids"])
    junction = {lid for r in inter for lid in r["lane_ids"]}
    assert 40 <= len(junction) <= 48  # README proxy: 40 lanes (12 signal + crossing); +4 stop-sign lanes here


@needs_sample
def test_build_real_sample_end_to_end(tmp_path: Path) -> None:
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    out = tmp_path / "d"
    res = build(BuildOptions([SAMPLE.parent], out, load_recipe("auto"), workers=1, quiet=True))
    m = res.manifest
    assert [i["source_type"] for i in m["inputs"]] == ["waymo-motion"]
    ev = pq.read_table(out / "events.parquet").to_pylist()
    assert len(ev) > 0  # README: 7 moving vehicles within 20 m of a junction lane
    assert {e["licence"] for e in ev} == {"Waymo Open Dataset License for Non-Commercial Use"}
    shards = sorted((out / "shards").rglob("*.arrow"))
    assert shards
    import pyarrow as pa

    table = pa.ipc.open_file(pa.memory_map(str(shards[0]))).read_all()
    assert set(table.column("licence").to_pylist()) == {"Waymo Open Dataset License for Non-Commercial Use"}


def test_build_multi_record_file_end_to_end(tmp_path: Path) -> None:
    """One TFRecord with two scenarios -> two logs and two maps; events at the derived junction."""
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    p = tmp_path / "raw" / "two.tfrecord-00000-of-00001"
    p.parent.mkdir()
    tfrecord.write_records(p, [synthetic_scenario(i).SerializeToString() for i in ("a", "b")])
    out = tmp_path / "d"
    res = build(BuildOptions([p.parent], out, load_recipe("auto"), workers=1, quiet=True))
    ing = res.manifest["stages"]["ingest"]
    assert [lg["log_id"] for lg in ing["logs"]] == ["womd_a", "womd_b"]
    assert [m["map_id"] for m in ing["maps"]] == ["womd_a", "womd_b"]
    assert all("record 1" in lg["provenance"] for lg in ing["logs"] if lg["log_id"] == "womd_b")
    ev = pq.read_table(out / "events.parquet").to_pylist()
    assert {(e["log_id"], e["track_id"], e["intersection_id"]) for e in ev} == {
        ("womd_a", "7", "womd_a/2"), ("womd_b", "7", "womd_b/2")}
    assert all(e["tl_state"] == "go" for e in ev)  # lane 1 -> junction lane 2 (signal GO)


@pytest.mark.parametrize("which", ["synthetic", "sample"])
def test_columnar_state_decoding_matches_protobuf(which: str) -> None:
    """The numpy fast path of state_columns against plain protobuf accessors (an independent decoder)."""
    from rotr_data.adapters.waymo_motion import state_columns, state_columns_protobuf

    if which == "sample":
        if not SAMPLE.is_file():
            pytest.skip(f"WOMD sample not found at {SAMPLE}")
        scn = next(read_scenarios(SAMPLE)).scenario
    else:
        scn = synthetic_scenario()
        scn.tracks[1].states[3].ClearField("height")  # a valid state of another layout: the protobuf path
    fast, ti, step = state_columns(scn, "x")
    ref = state_columns_protobuf(scn)
    valid = ref["valid"]
    assert np.array_equal(fast["valid"], valid)
    for f, v in ref.items():
        np.testing.assert_array_equal(fast[f][valid], v[valid], err_msg=f)
    assert len(ti) == len(step) == len(valid)


@pytest.mark.parametrize(("stop_lanes", "control"), [((2, 4), "all_way_stop"), ((2,), "priority")])
def test_stop_signs_give_stop_lines_and_control(tmp_path: Path, stop_lanes: tuple[int, ...], control: str) -> None:
    s = synthetic_scenario(signals=False)
    for k, lane in enumerate(stop_lanes):
        f = s.map_features.add()
        f.id = 40 + k
        f.stop_sign.lane.append(lane)
        x0, y0 = (-10.0, -2.0) if lane == 2 else (2.0, -10.0)  # beside the lane's first point
        f.stop_sign.position.x, f.stop_sign.position.y = x0, y0
    f = s.map_features.add()
    f.id = 49
    f.stop_sign.lane.append(12345)  # a lane outside the map: counted
    p = tmp_path / "s.tfrecord"
    tfrecord.write_records(p, [s.SerializeToString()])
    [(log, vmap)] = ingest_waymo_motion(p)
    inter = vmap.intersections.to_pylist()
    assert len(inter) == 1 and inter[0]["control"] == control and inter[0]["lane_ids"] == ["2", "4"]
    stops = {r["line_id"]: r for r in vmap.road_lines.to_pylist() if r["kind"] == "stop"}
    assert set(stops) == {f"stopsign_{40 + k}_{lane}" for k, lane in enumerate(stop_lanes)}
    line = np.asarray(stops["stopsign_40_2"]["polyline"])
    np.testing.assert_allclose(line[:, 0], -10.0, atol=1e-9)  # across lane 2 at its first point
    assert line[:, 1].min() < 0 < line[:, 1].max()
    assert any("stop-sign lane ids point outside the map" in w for w in vmap.meta.warnings)
    assert len(log.traffic_lights) == 0 and vmap.traffic_light_lanes.num_rows == 0


def test_empty_tfrecord_is_a_named_error(tmp_path: Path) -> None:
    p = tmp_path / "empty.tfrecord"
    p.write_bytes(b"")
    r = subprocess.run([sys.executable, "-m", "rotr_data", "ingest", "waymo-motion", str(p), "--out",
                        str(tmp_path / "o"), "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and "empty.tfrecord: TFRecord file holds no records" in r.stderr

"""ScenarioNet adapter: the restricted unpickler, conversion, the dataset folder layout, bad input, build.

Uses the real nuScenes sample (ROTR_SHARED_DATA/nuscenes-mini-scenarionet) where present; everything else
is generated here (a synthetic four-way junction scenario in ScenarioNet's schema).
"""

from __future__ import annotations

import os
import pickle
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import shared_data_dir

from rotr_data.adapters.scenarionet import ingest_scenarionet, scenario_files
from rotr_data.canonical.store import read_log, read_map, write_log, write_map
from rotr_data.errors import InputError
from rotr_data.formats.safe_pickle import UnsafePickleError, load_pickle, loads
from rotr_data.stages.ingest import detect_inputs

SAMPLE = shared_data_dir() / "nuscenes-mini-scenarionet" / "sd_nuscenes_v1.0-mini_scene-0553.pkl"
needs_sample = pytest.mark.skipif(not SAMPLE.is_file(), reason=f"ScenarioNet sample not found at {SAMPLE}")


def _pl(x0: float, y0: float, x1: float, y1: float, step: float = 1.0) -> np.ndarray:
    n = round(np.hypot(x1 - x0, y1 - y0) / step) + 1
    return np.stack([np.linspace(x0, x1, n), np.linspace(y0, y1, n)], axis=1)


def _lane(x0, y0, x1, y1, *, connector: bool, third: str = "heading") -> dict:
    xy = _pl(x0, y0, x1, y1)
    col = np.full(len(xy), np.arctan2(y1 - y0, x1 - x0)) if third == "heading" else np.full(len(xy), 7.5)
    f = {"type": "LANE_SURFACE_STREET", "polyline": [tuple(p) for p in np.column_stack([xy, col])]}
    if connector:
        f["speed_limit_kmh"] = 100
    else:
        d = np.array([x1 - x0, y1 - y0]) / np.hypot(x1 - x0, y1 - y0)
        n = np.array([-d[1], d[0]]) * 1.75
        a, b = np.array([x0, y0]), np.array([x1, y1])
        f["polygon"] = [list(a + n), list(b + n), list(b - n), list(a - n), list(a + n)]
    return f


def synthetic_scenario(dataset: str = "nuscenes", n: int = 91, third: str = "heading") -> dict:
    """Approaches and exits with polygons, two crossing connectors, a road outline, a vehicle driving
    west to east at 5 m/s (heading unwrapped by 2 pi, 2 invalid steps), a bus, a barrier, the ego."""
    ts = np.round(np.arange(n) * 0.1, 6)

    def state(x, y, yaw, vx, valid, size):
        return {"position": np.column_stack([x, y, np.full(n, 0.5)]), "heading": np.asarray(yaw, dtype=np.float64),
                "velocity": np.column_stack([vx, np.zeros(n)]), "valid": np.asarray(valid, dtype=np.float64),
                **{k: np.full((n, 1), v) for k, v in zip(("length", "width", "height"), size)}}

    t = ts
    valid = np.ones(n)
    valid[[50, 51]] = 0
    vx = np.where(valid > 0, -40 + 5 * t, 0.0)
    car = state(vx, np.zeros(n), np.where(valid > 0, 2 * np.pi, 0.0), np.where(valid > 0, 5.0, 0.0), valid,
                (4.5, 1.9, 1.6))
    bus = state(np.full(n, 20.0), np.full(n, -30.0), np.full(n, np.pi / 2), np.zeros(n), np.ones(n), (12, 2.5, 3))
    barrier = state(np.full(n, 15.0), np.full(n, 15.0), np.zeros(n), np.zeros(n), np.ones(n), (0.5, 2, 1))
    ego = state(np.full(n, -30.0), np.full(n, -5.0), np.full(n, np.pi / 2), np.zeros(n), np.ones(n), (1.7, 4.1, 1.6))
    ego["position"][:, 2] = 0.0
    tracks = {
        "car-token": {"type": "VEHICLE", "state": car, "metadata": {"type": "vehicle.car", "original_id": "inst-car"}},
        "bus-token": {"type": "VEHICLE", "state": bus,
                      "metadata": {"type": "vehicle.bus.rigid", "original_id": "inst-bus"}},
        "bar-token": {"type": "TRAFFIC_BARRIER", "state": barrier,
                      "metadata": {"type": "movable_object.barrier", "original_id": "inst-bar"}},
        "ego": {"type": "VEHICLE", "state": ego, "metadata": {"type": "vehicle.car", "original_id": "ego"}},
    }
    mf = {
        "lane-w": _lane(-60, 0, -10, 0, connector=False, third=third),
        "conn-we": _lane(-10, 0, 10, 0, connector=True, third=third),
        "lane-e": _lane(10, 0, 60, 0, connector=False, third=third),
        "lane-s": _lane(0, -60, 0, -10, connector=False, third=third),
        "conn-sn": _lane(0, -10, 0, 10, connector=True, third=third),
        "lane-n": _lane(0, 10, 0, 60, connector=False, third=third),
        "div-1": {"type": "ROAD_LINE_BROKEN_SINGLE_WHITE", "polyline": [(-60.0, 1.75), (-10.0, 1.75)]},
        "boundary_0": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE",
                       "polyline": np.array([[-70, -70], [70, -70], [70, 70], [-70, 70], [-70, -70]], float)},
        "boundary_1": {"type": "ROAD_LINE_SOLID_SINGLE_WHITE",
                       "polyline": np.array([[30, 30], [40, 30], [40, 40], [30, 40], [30, 30]], float)},
        "xing": {"type": "CROSSWALK", "polygon": [[-14, -3], [-12, -3], [-12, 3], [-14, 3]]},
    }
    return {
        "id": "scene-9999", "version": f"{dataset}v1.0-test", "length": n,
        "metadata": {"dataset": dataset, "map": "synth-town", "scenario_token": "tok123", "id": "scene-9999",
                     "scenario_id": "scene-9999", "sample_rate": 0.1, "ts": ts, "sdc_id": "ego",
                     "number_summary": {"num_object_types": {"VEHICLE", "TRAFFIC_BARRIER"}}},
        "tracks": tracks, "dynamic_map_states": {}, "map_features": mf,
    }


def _write(path: Path, obj: object) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


# -------------------------------------------------------------------------------------- unpickler
class _Evil:
    def __init__(self, target: str) -> None:
        self.target = target

    def __reduce__(self):
        return (os.system, (f"touch {self.target}",))


class _Sneaky:
    def __reduce__(self):  # a numpy function that is not array reconstruction
        return (np.load, ("/nonexistent.npy",))


def test_malicious_pickle_is_refused_and_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    p = _write(tmp_path / "sd_evil.pkl", {"tracks": {"x": _Evil(str(marker))}, "metadata": {}})
    with pytest.raises(UnsafePickleError, match=r"sd_evil.pkl: refused to unpickle global (posix|os|nt)\.system"):
        load_pickle(p)
    assert not marker.exists()
    with pytest.raises(UnsafePickleError, match=r"refused to unpickle global numpy.*load"):
        loads(pickle.dumps([_Sneaky()]), source="mem")
    with pytest.raises(UnsafePickleError, match=r"builtins\.eval"):
        loads(b"cbuiltins\neval\n(S'1+1'\ntR.", source="mem")  # protocol 0 GLOBAL opcode
    # Through the adapter and the CLI it is one error line.
    with pytest.raises(UnsafePickleError):
        ingest_scenarionet(p)
    assert not marker.exists()


def test_numpy_arrays_and_containers_load() -> None:
    obj = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "s": {"x", "y"}, "t": (1, 2.5, None, b"b"),
           "scalar": np.float64(3.5), "o": np.array(["u", "v"], dtype=object)}
    back = loads(pickle.dumps(obj, protocol=4), source="mem")
    np.testing.assert_array_equal(back["a"], obj["a"])
    assert back["a"].dtype == np.float32 and back["s"] == {"x", "y"} and back["t"] == obj["t"]
    assert back["scalar"] == 3.5 and list(back["o"]) == ["u", "v"]
    # numpy 1.x pickles name numpy.core.multiarray; the same stream with that module name loads too.
    raw = pickle.dumps(np.arange(3), protocol=3).replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    np.testing.assert_array_equal(loads(raw, source="mem"), np.arange(3))


def test_defaultdict_loads_only_with_a_plain_factory() -> None:
    import collections

    back = loads(pickle.dumps({"c": collections.defaultdict(int, {"a": 2})}), source="mem")
    assert isinstance(back["c"], collections.defaultdict) and back["c"]["a"] == 2 and back["c"]["zz"] == 0
    evil = pickle.dumps(collections.defaultdict(list), protocol=0).replace(b"c__builtin__\nlist", b"cposix\nsystem")
    with pytest.raises(UnsafePickleError, match=r"posix\.system"):
        loads(evil, source="mem")
    # A factory that resolves but is not a plain type (a numpy reconstruction callable) is refused too.
    sneaky = pickle.dumps(collections.defaultdict(list), protocol=0).replace(b"c__builtin__\nlist", b"cnumpy\ndtype")
    with pytest.raises(UnsafePickleError, match="defaultdict factory"):
        loads(sneaky, source="mem")


WAYMO_SD = SAMPLE.parents[1] / "waymo-scenarionet" / "sd_waymo_v1.2_eb4b91b10ca94ff2.pkl"


@pytest.mark.skipif(not WAYMO_SD.is_file(), reason=f"{WAYMO_SD} not found (set ROTR_SHARED_DATA)")
def test_real_waymo_scenarionet_sample_loads() -> None:
    # ScenarioNet's Waymo conversion pickles defaultdict(int) counters.
    log, vmap = ingest_scenarionet(WAYMO_SD)
    assert len(set(log.tracks.track_id)) > 0 and vmap.lanes.num_rows > 0


def test_malformed_pickle_is_a_named_error(tmp_path: Path) -> None:
    p = tmp_path / "sd_cut.pkl"
    p.write_bytes(pickle.dumps(synthetic_scenario(), protocol=4)[:500])
    with pytest.raises(InputError, match=r"sd_cut.pkl: malformed pickle"):
        ingest_scenarionet(p)


# ------------------------------------------------------------------------------------- conversion
def test_synthetic_conversion(tmp_path: Path) -> None:
    p = _write(tmp_path / "sd_synth.pkl", synthetic_scenario())
    log, vmap = ingest_scenarionet(p)
    tr = log.tracks
    assert log.meta.log_id == "nuscenes_scene-9999" and log.meta.frame == "scenarionet/nuscenes/synth-town"
    assert "scenario_token=tok123" in log.meta.provenance and "dataset=nuscenes" in log.meta.provenance
    assert log.meta.licence.startswith("nuScenes Terms of Use")
    cls = dict(zip(tr.track_id, tr.object_class))
    assert cls == {"inst-car": "vehicle", "inst-bus": "bus_truck", "inst-bar": "unknown"}  # ego is not a track
    assert set(tr.source_label[tr.track_id == "inst-bus"]) == {"VEHICLE:vehicle.bus.rigid"}
    car = tr.track_id == "inst-car"
    assert car.sum() == 89 and not set(tr.timestamp_ns[car]) & {5_000_000_000, 5_100_000_000}
    np.testing.assert_allclose(tr.yaw_rad[car], 0.0, atol=1e-9)
    assert np.all(tr.derived_mask[car] & 8) and not np.any(tr.measured_mask[car] & 8)  # nuScenes: v derived
    assert len(log.ego) == 91 and np.isnan(log.ego.z_m).all()  # stored 0: unknown
    lanes = {r["lane_id"]: r for r in vmap.lanes.to_pylist()}
    # Trap 1: the third column is heading, never z.
    assert all(np.isnan(np.asarray(r["centerline"])[:, 2]).all() for r in lanes.values())
    # Trap 2: connectors are the intersection lanes.
    assert {k for k, r in lanes.items() if r["is_intersection"]} == {"conn-we", "conn-sn"}
    inter = vmap.intersections.to_pylist()
    assert [(r["lane_ids"], r["derivation"]) for r in inter] == [(["conn-sn", "conn-we"], "lane_flag")]
    assert np.isnan(lanes["conn-we"]["speed_limit_mps"])  # the 100 km/h placeholder is not a limit
    lb = np.asarray(lanes["lane-w"]["left_boundary"])
    np.testing.assert_allclose(lb[:, 1], 1.75, atol=1e-6)  # half width from the lane polygon
    assert lanes["lane-w"]["left_marking"] == "dashed"
    assert lanes["lane-w"]["left_marking_source"] == "ROAD_LINE_BROKEN_SINGLE_WHITE"
    assert vmap.drivable_areas.num_rows == 1 and any("inside another" in w for w in vmap.meta.warnings)
    assert vmap.crosswalks.num_rows == 1
    rl, rm = read_log(write_log(tmp_path / "c", log)), read_map(write_map(tmp_path / "c", vmap))
    assert len(rl.tracks) == len(tr) and rm.intersections.num_rows == 1


def test_other_dataset_keeps_z_and_measured_velocity(tmp_path: Path) -> None:
    p = _write(tmp_path / "sd_w.pkl", synthetic_scenario(dataset="waymo", third="z"))
    log, vmap = ingest_scenarionet(p)
    cl = np.asarray(vmap.lanes.to_pylist()[0]["centerline"])
    np.testing.assert_allclose(cl[:, 2], 7.5)
    car = log.tracks.track_id == "inst-car"
    assert np.all(log.tracks.measured_mask[car] & 8)
    assert log.meta.licence.startswith("Waymo Open Dataset")


def test_traffic_lights_and_crossing_fallback(tmp_path: Path) -> None:
    scn = synthetic_scenario(dataset="waymo", third="z")
    for k in ("conn-we", "conn-sn"):
        scn["map_features"][k].pop("speed_limit_kmh")  # no connector flag: fall back to crossing centrelines
    seq = ["LANE_STATE_GO"] * 45 + ["LANE_STATE_CAUTION"] * 10 + ["LANE_STATE_STOP"] * 36
    scn["dynamic_map_states"] = {"77": {"type": "TRAFFIC_LIGHT", "lane": "conn-we", "stop_point": [-10.0, 0.0, 0.0],
                                        "state": {"object_state": seq}}}
    log, vmap = ingest_scenarionet(_write(tmp_path / "sd_tl.pkl", scn))
    assert Counter(log.traffic_lights.state) == {"go": 45, "yield": 10, "stop": 36}
    assert set(log.traffic_lights.signal_id) == {"signal_77"}
    inter = vmap.intersections.to_pylist()
    assert len(inter) == 1 and inter[0]["derivation"] == "junction_lanes"
    assert set(inter[0]["lane_ids"]) == {"conn-sn", "conn-we"}
    assert "signal_conn-we" in vmap.road_lines.column("line_id").to_pylist()


@pytest.mark.parametrize("key", ["heading", "valid", "position"])
def test_arrays_that_disagree_in_length_are_refused(tmp_path: Path, key: str) -> None:
    scn = synthetic_scenario()
    scn["tracks"]["bus-token"]["state"][key] = scn["tracks"]["bus-token"]["state"][key][:-3]
    p = _write(tmp_path / "sd_len.pkl", scn)
    with pytest.raises(InputError, match=rf"sd_len.pkl: track bus-token: state\['{key}'\] has length 88 along axis 0, "
                                         r"but the scenario has 91 steps \(arrays disagree in length\)"):
        ingest_scenarionet(p)


def test_ts_length_mismatch_is_refused(tmp_path: Path) -> None:
    scn = synthetic_scenario()
    scn["metadata"]["ts"] = scn["metadata"]["ts"][:-1]
    with pytest.raises(InputError, match=r"metadata\.ts has 90 entries but length is 91"):
        ingest_scenarionet(_write(tmp_path / "sd_ts.pkl", scn))


# ------------------------------------------------------------------------------ dataset folders
def test_dataset_folder_layout(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    names = ["sd_nuscenes_v1.0-test_scene-0001.pkl", "sd_nuscenes_v1.0-test_scene-0002.pkl"]
    for i, name in enumerate(names):
        scn = synthetic_scenario()
        scn["metadata"]["id"] = scn["metadata"]["scenario_id"] = f"scene-000{i + 1}"
        _write(root / f"nuscenes_{i}" / name, scn)
    _write(root / "dataset_summary.pkl", {n: {"id": n} for n in names})
    _write(root / "dataset_mapping.pkl", {n: f"nuscenes_{i}" for i, n in enumerate(names)})
    assert scenario_files(root) == [root / "nuscenes_0" / names[0], root / "nuscenes_1" / names[1]]
    found = detect_inputs([tmp_path])
    assert [(f.path.name, f.source_type) for f in found] == [(n, "scenarionet") for n in names]
    # A listed file that is missing is a named error.
    _write(root / "dataset_summary.pkl", {n: {} for n in [*names, "sd_missing.pkl"]})
    with pytest.raises(InputError, match=r"scenario sd_missing\.pkl listed but"):
        scenario_files(root)
    # The summary goes through the restricted unpickler too.
    _write(root / "dataset_summary.pkl", {"x": _Evil(str(tmp_path / "pwned"))})
    with pytest.raises(UnsafePickleError):
        scenario_files(root)
    assert not (tmp_path / "pwned").exists()


def test_build_dataset_folder_end_to_end(tmp_path: Path) -> None:
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    root = tmp_path / "ds"
    name = "sd_nuscenes_v1.0-test_scene-9999.pkl"
    _write(root / name, synthetic_scenario())
    _write(root / "dataset_summary.pkl", {name: {}})
    _write(root / "dataset_mapping.pkl", {name: ""})
    out = tmp_path / "d"
    build(BuildOptions([root], out, load_recipe("auto"), workers=1, quiet=True))
    ev = pq.read_table(out / "events.parquet").to_pylist()
    assert {(e["track_id"], e["intersection_id"]) for e in ev} == {("inst-car", "nuscenes_scene-9999/conn-sn")}
    assert {e["licence"] for e in ev} == {"nuScenes Terms of Use (CC BY-NC-SA 4.0, non-commercial)"}
    # --licence overrides the per-dataset licence.
    out2 = tmp_path / "d2"
    build(BuildOptions([root], out2, load_recipe("auto"), workers=1, quiet=True, licence="internal only",
                       stages=("ingest",)))
    assert read_log(out2 / "canonical" / "logs" / "nuscenes_scene-9999").meta.licence == "internal only"


# ----------------------------------------------------------------------------------- real sample
@needs_sample
def test_real_sample_facts(tmp_path: Path) -> None:
    log, vmap = ingest_scenarionet(SAMPLE)
    tr = log.tracks
    assert log.meta.log_id == "nuscenes_scene-0553" and log.meta.frame == "scenarionet/nuscenes/boston-seaport"
    assert "scenario_token=6f83169d067343658251f72e1dd17dbc" in log.meta.provenance
    by_track = dict(zip(tr.track_id, tr.source_label))
    # README: VEHICLE 27, TRAFFIC_BARRIER 16, PEDESTRIAN 12, CYCLIST 1 (excl. ego).
    assert len(by_track) == 56 and "ego" not in by_track
    assert Counter(v.split(":")[0] for v in by_track.values()) == {
        "VEHICLE": 27, "TRAFFIC_BARRIER": 16, "PEDESTRIAN": 12, "CYCLIST": 1}
    cls = Counter(dict(zip(tr.track_id, tr.object_class)).values())
    assert cls == {"vehicle": 22, "bus_truck": 5, "unknown": 16, "pedestrian": 12, "cyclist": 1}
    assert len(log.ego) == 201 and len(log.rejects) == 0
    lanes = vmap.lanes.to_pylist()
    assert len(lanes) == 421  # 184 lanes + 237 connectors
    assert sum(r["is_intersection"] for r in lanes) == 237
    assert all(np.isnan(np.asarray(r["centerline"])[:, 2]).all() for r in lanes)
    assert {r["derivation"] for r in vmap.intersections.to_pylist()} == {"lane_flag"}
    assert vmap.drivable_areas.num_rows >= 1
    rl = read_log(write_log(tmp_path, log))
    assert len(rl.tracks) == len(tr)


@needs_sample
def test_build_real_sample_end_to_end(tmp_path: Path) -> None:
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    out = tmp_path / "d"
    res = build(BuildOptions([SAMPLE.parent], out, load_recipe("auto"), workers=1, quiet=True))
    assert [i["source_type"] for i in res.manifest["inputs"]] == ["scenarionet"]
    ev = pq.read_table(out / "events.parquet").to_pylist()
    assert len(ev) > 0  # README: 13 moving vehicles within 20 m of a lane connector
    assert {e["licence"] for e in ev} == {"nuScenes Terms of Use (CC BY-NC-SA 4.0, non-commercial)"}
    assert sorted((out / "shards").rglob("*.arrow"))

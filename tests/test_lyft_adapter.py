"""Lyft Level 5 (l5kit zarr v2) adapter: the real single-scene sample (ROTR_SHARED_DATA) and generated stores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from motionlib import crossing_osm, straight_drive

from rotr_data.adapters.lyft_l5 import LABEL_THRESHOLD, agents_to_tracks, iter_lyft_l5
from rotr_data.build import BuildOptions, build
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.store import read_log
from rotr_data.config import load_recipe
from rotr_data.errors import InputError
from rotr_data.stages.ingest import detect_inputs

LABELS = [f"PERCEPTION_LABEL_{k}" for k in (
    "NOT_SET", "UNKNOWN", "DONTCARE", "CAR", "VAN", "TRAM", "BUS", "TRUCK", "EMERGENCY_VEHICLE", "OTHER_VEHICLE",
    "BICYCLE", "MOTORCYCLE", "CYCLIST", "MOTORCYCLIST", "PEDESTRIAN", "ANIMAL")] + ["AVRESEARCH_LABEL_DONTCARE"]
AGENT_DTYPE = [("centroid", "<f8", (2,)), ("extent", "<f4", (3,)), ("yaw", "<f4"), ("velocity", "<f4", (2,)),
               ("track_id", "<u8"), ("label_probabilities", "<f4", (17,))]
FRAME_DTYPE = [("timestamp", "<i8"), ("agent_index_interval", "<i8", (2,)),
               ("traffic_light_faces_index_interval", "<i8", (2,)), ("ego_translation", "<f8", (3,)),
               ("ego_rotation", "<f8", (3, 3))]
SCENE_DTYPE = [("frame_index_interval", "<i8", (2,)), ("host", "<U16"), ("start_time", "<i8"), ("end_time", "<i8")]
FACE_DTYPE = [("face_id", "<U16"), ("traffic_light_id", "<U16"), ("traffic_light_face_status", "<f4", (3,))]
T0_NS = 1_571_846_881_502_692_276


def test_pip_zarr_reads_v2_stores() -> None:
    # zarr 3.x cannot open l5kit's structured dtypes with sub-array fields; the project pins zarr<3.
    assert int(zarr.__version__.split(".")[0]) == 2


def make_store(root: Path, *, chunk: int = 40, n_frames: int = 100, n_scenes: int = 1) -> Path:
    """A one-scene l5kit store: a confident CAR driving east through (0, 0) and a low-confidence agent."""
    root.mkdir(parents=True, exist_ok=True)
    eye = np.eye(4).tolist()
    (root / "meta.json").write_text(json.dumps({"world_to_ecef": eye, "ecef_to_aerial": eye}))
    g = zarr.open_group(str(root / "gen.zarr"), mode="w")
    g.attrs.update({"format_version": 2, "labels": LABELS})
    t, x, y = straight_drive(n_frames)
    frames = np.zeros(n_frames, FRAME_DTYPE)
    frames["timestamp"] = T0_NS + np.round((t - t[0]) * 1e9).astype(np.int64)
    frames["agent_index_interval"] = np.stack([2 * np.arange(n_frames), 2 * np.arange(n_frames) + 2], 1)
    frames["traffic_light_faces_index_interval"] = np.stack([np.arange(n_frames), np.arange(n_frames) + 1], 1)
    frames["ego_translation"] = np.stack([x - 30, y - 3.5, np.zeros(n_frames)], 1)
    frames["ego_rotation"] = np.eye(3)
    agents = np.zeros(2 * n_frames, AGENT_DTYPE)
    agents["centroid"][0::2] = np.stack([x, y], 1)
    agents["centroid"][1::2] = np.stack([x * 0 + 30, y * 0 + 30], 1)
    agents["extent"] = (4.5, 1.9, 1.6)
    agents["velocity"][0::2] = (8.0, 0.0)
    agents["track_id"][0::2], agents["track_id"][1::2] = 1, 2
    agents["label_probabilities"][0::2, 3] = 0.9
    agents["label_probabilities"][0::2, 1] = 0.1
    agents["label_probabilities"][1::2, 3] = 0.4  # argmax CAR, but below the threshold
    agents["label_probabilities"][1::2, 14] = 0.3
    agents["label_probabilities"][1::2, 1] = 0.3
    faces = np.zeros(n_frames, FACE_DTYPE)
    faces["face_id"], faces["traffic_light_id"] = "f1", "L1"
    faces["traffic_light_face_status"] = (1.0, 0.0, 0.0)
    scenes = np.zeros(n_scenes, SCENE_DTYPE)
    cut = np.linspace(0, n_frames, n_scenes + 1).astype(int)
    for i in range(n_scenes):  # start/end time deliberately wrong, as in the real data
        scenes[i] = ((cut[i], cut[i + 1]), "host-test", 0, 1)
    for name, arr in (("frames", frames), ("agents", agents), ("scenes", scenes), ("traffic_light_faces", faces)):
        g.create_dataset(name, data=arr, chunks=(chunk,))
    return root / "gen.zarr"


@pytest.fixture(scope="module")
def sample(shared_data: Path) -> Path:
    p = shared_data / "lyft-l5" / "single_scene.zarr"
    if not p.is_dir():
        pytest.skip(f"{p} not found")
    return p


def test_real_scene_ingests_on_frame_timestamps(sample: Path) -> None:
    (log,) = list(iter_lyft_l5(sample))
    assert log.meta.log_id == "lyft_single_scene_00000" and log.meta.map_id == ""
    assert log.meta.frame.startswith("lyft_l5/world_")
    assert len(log.tracks) == 20802 and len(log.ego) == 248 and len(log.rejects) == 0
    ts = np.unique(log.tracks.timestamp_ns)
    assert len(ts) == 248 and ts[0] == T0_NS  # frames.timestamp, not scenes.start_time (1571846863319362048)
    assert np.array_equal(ts, log.ego.timestamp_ns)
    assert len(np.unique(log.tracks.track_id)) == 1653
    # The ego yaw follows its direction of motion (README: within 0.25 deg).
    v = np.arctan2(np.diff(log.ego.y_m), np.diff(log.ego.x_m))
    dyaw = np.degrees(np.abs(np.angle(np.exp(1j * (v - log.ego.yaw_rad[:-1])))))
    assert np.median(dyaw) < 1.0
    assert np.all(log.tracks.measured_mask & FieldFlag.EXISTENCE) and not np.isfinite(log.tracks.z_m).any()
    assert any("lat 37.4" in n and "lon -122.1" in n for n in log.meta.notes)  # Palo Alto area
    assert len(log.traffic_lights) > 0 and set(log.traffic_lights.state) == {"unknown"}
    assert any(s.startswith("active:") for s in log.traffic_lights.source_state)


def test_real_scene_without_map_is_counted_as_no_map(sample: Path, tmp_path: Path) -> None:
    assert [d.source_type for d in detect_inputs([sample.parent])] == ["lyft-l5"]
    with pytest.raises(InputError, match=r"no events found .* 1 log\(s\) have no map: pass --map"):
        build(BuildOptions([sample.parent], tmp_path / "ds", load_recipe("auto"), workers=1, quiet=True))
    funnel = json.loads((tmp_path / "ds" / "events" / "funnel.json").read_text())["total"]
    assert funnel["no_map"] > 0 and funnel["accepted"] == 0
    assert funnel["candidates"] == sum(funnel[k] for k in ("not_vehicle", "incomplete_history", "incomplete_future",
                                                          "no_map"))
    log = read_log(tmp_path / "ds" / "canonical" / "logs" / "lyft_single_scene_00000")
    assert len(log.tracks) == 20802  # the tracks are ingested all the same


def test_generated_store_with_map_builds_end_to_end(tmp_path: Path) -> None:
    store = make_store(tmp_path / "raw")
    osm = crossing_osm(tmp_path / "world.osm", local_xy=True)  # a Lanelet2 map in the scene's world frame
    build(BuildOptions([store], tmp_path / "ds", load_recipe("auto"), workers=1, quiet=True, map_override=osm))
    funnel = json.loads((tmp_path / "ds" / "events" / "funnel.json").read_text())["total"]
    assert funnel["accepted"] == 1 and funnel["not_vehicle"] == 1 and "no_map" not in funnel
    assert sorted((tmp_path / "ds" / "shards").rglob("*.arrow"))
    log = read_log(tmp_path / "ds" / "canonical" / "logs" / "lyft_gen_00000")
    assert log.meta.map_id == "world" and log.meta.frame == "lanelet2_local/world"
    low = log.tracks.track_id == "2"
    assert set(log.tracks.object_class[low]) == {"unknown"} and set(log.tracks.source_label[low]) == {LABELS[3]}
    np.testing.assert_allclose(log.tracks.existence_prob[low], 0.4)
    assert len(log.traffic_lights) == 100 and set(log.traffic_lights.source_state) == {"active:f1"}
    assert set(log.traffic_lights.state) == {"unknown"} and set(log.traffic_lights.signal_id) == {"L1"}


def test_label_threshold() -> None:
    a = np.zeros(3, AGENT_DTYPE)
    a["extent"] = 1.0
    a["track_id"] = (1, 2, 3)
    a["label_probabilities"][0, 14] = 1.0
    a["label_probabilities"][1, 7] = LABEL_THRESHOLD
    a["label_probabilities"][2, 7] = LABEL_THRESHOLD - 0.01
    tr, _ = agents_to_tracks(a, np.zeros(3, dtype=np.int64), LABELS, "L", 0)
    assert tr.object_class.tolist() == ["pedestrian", "bus_truck", "unknown"]


def test_missing_chunk_is_a_named_error(tmp_path: Path) -> None:
    store = make_store(tmp_path)
    (store / "agents" / "2").unlink()
    with pytest.raises(InputError, match=r"gen\.zarr/agents: chunk 2 \(rows 80\.\.119\) is missing"):
        list(iter_lyft_l5(store))


def test_corrupt_chunk_is_a_named_error(tmp_path: Path) -> None:
    store = make_store(tmp_path)
    (store / "frames" / "1").write_bytes(b"\x00not blosc at all" * 4)
    with pytest.raises(InputError, match=r"gen\.zarr/frames: chunk 1: corrupt blosc chunk"):
        list(iter_lyft_l5(store))


def test_missing_meta_json_and_field_are_named_errors(tmp_path: Path) -> None:
    store = make_store(tmp_path / "a")
    (store.parent / "meta.json").unlink()
    with pytest.raises(InputError, match=r"no meta\.json found"):
        list(iter_lyft_l5(store))
    store = make_store(tmp_path / "b")
    g = zarr.open_group(str(store), mode="a")
    bad = np.zeros(4, [("centroid", "<f8", (2,))])
    g.create_dataset("agents", data=bad, chunks=(4,), overwrite=True)
    with pytest.raises(InputError, match=r"gen\.zarr/agents: missing field\(s\) \['extent'"):
        list(iter_lyft_l5(store))


def test_multi_scene_store_gives_one_log_per_scene(tmp_path: Path) -> None:
    store = make_store(tmp_path / "raw", n_scenes=2)
    res = build(BuildOptions([store], tmp_path / "ds", load_recipe("lyft_l5"), source_type="lyft-l5", workers=1,
                             quiet=True, stages=("ingest",)))
    logs = res.manifest["stages"]["ingest"]["logs"]
    assert [lg["log_id"] for lg in logs] == ["lyft_gen_00000", "lyft_gen_00001"]
    assert [lg["row_counts"]["tracks"] for lg in logs] == [100, 100]
    second = read_log(tmp_path / "ds" / "canonical" / "logs" / "lyft_gen_00001")
    assert second.tracks.timestamp_ns.min() == T0_NS + 50 * 100_000_000  # its own frames' timestamps


def test_label_list_that_disagrees_with_the_probabilities_is_named(tmp_path: Path) -> None:
    store = make_store(tmp_path)
    g = zarr.open_group(str(store), mode="a")
    g.attrs["labels"] = LABELS[:16]
    with pytest.raises(InputError, match=r"gen\.zarr/agents: label_probabilities has \(17,\) columns but \.zattrs "
                                         r"names 16 labels"):
        list(iter_lyft_l5(store))


def test_light_face_lists_are_sorted_whatever_the_input_order() -> None:
    """``source_state`` lists each status's faces sorted ("go:a,b;stop:c"), however the faces arrive (the
    aggregation that groups them does not keep an order)."""
    import numpy as np

    from rotr_data.adapters.lyft_l5 import _lights

    rng = np.random.default_rng(0)
    n = 4000
    dt = np.dtype([("face_id", "<U16"), ("traffic_light_id", "<U16"), ("traffic_light_face_status", "<f4", (3,))])
    faces = np.zeros(n, dtype=dt)
    faces["face_id"] = [f"f{x:03d}" for x in rng.integers(0, 400, n)]
    faces["traffic_light_id"] = [f"L{x}" for x in rng.integers(0, 5, n)]
    faces["traffic_light_face_status"] = rng.random((n, 3)).astype(np.float32)
    ts = rng.integers(0, 20, n).astype(np.int64) * 100_000_000
    tl = _lights(faces, ts, "log")
    assert len(tl) > 0
    for s in tl.source_state:
        parts = s.split(";")
        assert parts == sorted(parts)
        for p in parts:
            _status, _, listed = p.partition(":")
            names = listed.split(",")
            assert names == sorted(names) and len(set(names)) == len(names), s

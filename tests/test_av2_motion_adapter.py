"""AV2 Motion Forecasting adapter: the real sample scenario (ROTR_SHARED_DATA) and generated bad inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely

from rotr_data.adapters import av2_map, av2_sensor
from rotr_data.adapters.av2_motion import AV2M_EXTENT_M, ingest_av2_motion
from rotr_data.build import BuildOptions, build
from rotr_data.canonical.enums import VEHICLE_CLASSES, FieldFlag
from rotr_data.canonical.store import polylines_to_numpy, read_log, read_map, write_log, write_map
from rotr_data.config import load_recipe
from rotr_data.errors import InputError
from rotr_data.stages.ingest import detect_inputs

SID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


@pytest.fixture(scope="module")
def sample(shared_data: Path) -> Path:
    p = shared_data / "av2-motion" / SID
    if not p.is_dir():
        pytest.skip(f"{p} not found")
    return p


def test_real_scenario_ingests_with_categories_and_city_frame(sample: Path, tmp_path: Path) -> None:
    log, vmap = ingest_av2_motion(sample)
    assert log.meta.frame == vmap.meta.frame == "av2/ATX_city"
    assert log.meta.map_id == vmap.meta.map_id == "av2_ATX_city_74806_0a1e6f0a"
    # 2434 rows, of which 110 are the AV (-> ego table); nothing quarantined.
    assert len(log.tracks) == 2324 and len(log.ego) == 110 and len(log.rejects) == 0
    assert "AV" not in set(log.tracks.track_id)
    steps = np.diff(np.unique(log.tracks.timestamp_ns))
    assert (steps == 100_000_000).all()  # float64 start/end -> exact 100 ms steps
    cats = dict(zip(log.track_categories.column("track_id").to_pylist(),
                    log.track_categories.column("category").to_pylist()))
    assert cats["138951"] == "focal" and list(cats.values()).count("focal") == 1
    assert list(cats.values()).count("scored") == 1 and list(cats.values()).count("fragment") == 51
    assert set(cats) == set(log.tracks.track_id)
    # Measured position/heading/velocity, derived extent and acceleration.
    assert np.all(log.tracks.measured_mask & FieldFlag.VELOCITY)
    assert not np.any(log.tracks.measured_mask & FieldFlag.EXTENT)
    assert np.all(log.tracks.derived_mask & FieldFlag.EXTENT)
    veh = log.tracks.source_label == "vehicle"
    assert np.all(log.tracks.length_m[veh] == np.float32(AV2M_EXTENT_M["vehicle"][0]))
    # Intersections from is_intersection lanes; 83 % of vehicle positions lie in drivable areas (README).
    assert vmap.intersections.num_rows >= 1
    assert set(vmap.intersections.column("derivation").to_pylist()) == {"lane_flag"}
    pts, off = polylines_to_numpy(vmap.drivable_areas.column("polygon"), 2)
    da = shapely.union_all([shapely.Polygon(pts[off[i]:off[i + 1]]) for i in range(len(off) - 1)])
    is_veh = np.isin(log.tracks.object_class.astype(str), list(VEHICLE_CLASSES))
    share = shapely.contains_xy(da, log.tracks.x_m[is_veh], log.tracks.y_m[is_veh]).mean()
    assert 0.75 <= share <= 0.92, share
    # Round trip, including the track_categories table.
    rlog = read_log(write_log(tmp_path, log))
    read_map(write_map(tmp_path, vmap))
    assert rlog.track_categories is not None and rlog.track_categories.num_rows == 57
    assert rlog.meta.row_counts["track_categories"] == 57


def test_map_reading_is_shared_with_av2_sensor() -> None:
    assert av2_sensor.ingest_av2_map is av2_map.ingest_av2_map
    assert av2_map.city_frame("austin") == ("ATX", "av2/ATX_city")
    assert av2_map.city_frame("pittsburgh")[1] == "av2/PIT_city"  # the sensor-log frame name of that city


def test_build_end_to_end_finds_events(sample: Path, tmp_path: Path) -> None:
    assert [d.source_type for d in detect_inputs([sample.parent])] == ["av2-motion"]
    res = build(BuildOptions([sample.parent], tmp_path / "ds", load_recipe("auto"), workers=1, quiet=True))
    funnel = json.loads((tmp_path / "ds" / "events" / "funnel.json").read_text())["total"]
    assert funnel["accepted"] >= 4  # README: 4 moving vehicles within 20 m of an intersection
    shards = sorted((tmp_path / "ds" / "shards").rglob("*.arrow"))
    assert shards and res.manifest["stages"]["rasterize"]
    ev = pq.read_table(tmp_path / "ds" / "events.parquet")
    assert set(ev.column("licence").to_pylist()) == {load_recipe("av2_motion").licence}


# ----------------------------------------------------------------------------- generated bad inputs
def _lane(lid: int, x0: float, y0: float, x1: float, y1: float, *, inter: bool) -> dict:
    d = np.array([x1 - x0, y1 - y0]) / np.hypot(x1 - x0, y1 - y0)
    n = np.array([-d[1], d[0]]) * 1.75
    pt = lambda x, y: {"x": float(x), "y": float(y), "z": 0.0}  # noqa: E731
    return {"id": lid, "is_intersection": inter, "lane_type": "VEHICLE",
            "left_lane_boundary": [pt(x0 + n[0], y0 + n[1]), pt(x1 + n[0], y1 + n[1])],
            "right_lane_boundary": [pt(x0 - n[0], y0 - n[1]), pt(x1 - n[0], y1 - n[1])],
            "centerline": [pt(x0, y0), pt(x1, y1)], "left_lane_mark_type": "NONE", "right_lane_mark_type": "NONE",
            "successors": [], "predecessors": [], "left_neighbor_id": None, "right_neighbor_id": None}


def make_scenario(folder: Path, *, sid: str = "deadbeef-0000", drop: str | None = None,
                  object_type: str = "vehicle", categories: tuple[int, int] = (3, 1)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    lanes = [_lane(1, -60, 0, -5, 0, inter=False), _lane(2, -5, 0, 5, 0, inter=True), _lane(3, 0, -5, 0, 5, inter=True)]
    area = [{"x": -60, "y": -10}, {"x": 60, "y": -10}, {"x": 60, "y": 10}, {"x": -60, "y": 10}]
    (folder / f"log_map_archive_{sid}.json").write_text(json.dumps({
        "lane_segments": {str(la["id"]): la for la in lanes}, "pedestrian_crossings": {},
        "drivable_areas": {"7": {"id": 7, "area_boundary": area}}}))
    n = 110
    step = np.arange(n)
    rows = {
        "observed": np.r_[np.ones(50, bool), np.zeros(60, bool)].tolist() * 2,
        "track_id": ["17"] * n + ["AV"] * n, "object_type": [object_type] * n + ["vehicle"] * n,
        "object_category": [categories[0]] * (n - 1) + [categories[1]] + [1] * n,
        "timestep": np.r_[step, step], "position_x": np.r_[-50 + 0.8 * step, -55 + 0.8 * step],
        "position_y": np.zeros(2 * n), "heading": np.zeros(2 * n), "velocity_x": np.full(2 * n, 8.0),
        "velocity_y": np.zeros(2 * n),
    }
    scen = {"scenario_id": sid, "start_timestamp": 3.15986559459579e17, "end_timestamp": 3.15986559459579e17 + 10.9e9,
            "num_timestamps": n, "focal_track_id": "17", "city": "pittsburgh", "map_id": 5, "slice_id": "s"}
    rows.update({k: [v] * (2 * n) for k, v in scen.items()})
    t = pa.table(rows)
    t = t.set_column(t.schema.get_field_index("map_id"), "map_id", pa.array(rows["map_id"], pa.uint64()))
    if drop:
        t = t.drop_columns([drop])
    pq.write_table(t, folder / f"scenario_{sid}.parquet")
    return folder


def test_generated_scenario_ingests(tmp_path: Path) -> None:
    log, vmap = ingest_av2_motion(make_scenario(tmp_path / "s", categories=(3, 3)))
    assert log.meta.frame == "av2/PIT_city" and len(log.tracks) == 110 and len(log.ego) == 110
    assert log.track_categories.column("category").to_pylist() == ["focal"]
    assert vmap.intersections.num_rows == 1
    ax = np.asarray(log.tracks.ax_mps2)
    # Constant speed: derived acceleration 0, from the third sample of a track on (the causal fit has no
    # acceleration before it has three positions).
    assert np.isnan(ax[:2]).all()
    np.testing.assert_allclose(ax[2:], 0.0, atol=1e-3)


def test_missing_column_is_a_named_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"scenario_deadbeef-0000\.parquet: missing column\(s\) \['heading'\]"):
        ingest_av2_motion(make_scenario(tmp_path / "s", drop="heading"))


def test_changing_category_is_a_named_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="track 17: object_category changes over time"):
        ingest_av2_motion(make_scenario(tmp_path / "s", categories=(3, 2)))


def test_unknown_category_code_and_wrong_focal_are_named_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="track 17: unknown object_category 7"):
        ingest_av2_motion(make_scenario(tmp_path / "a", categories=(7, 7)))
    folder = make_scenario(tmp_path / "b", categories=(3, 3))
    path = next(folder.glob("*.parquet"))
    t = pq.read_table(path)
    t = t.set_column(t.schema.get_field_index("focal_track_id"), "focal_track_id", pa.array(["99"] * t.num_rows))
    pq.write_table(t, path)
    with pytest.raises(InputError, match="track 17 has the focal category but focal_track_id is 99"):
        ingest_av2_motion(folder)


def test_unknown_object_type_is_quarantined_and_counted(tmp_path: Path) -> None:
    log, _ = ingest_av2_motion(make_scenario(tmp_path / "s", object_type="hovercraft", categories=(2, 2)))
    assert len(log.tracks) == 0 and log.rejects.counts() == {"unknown_class_label": 110}
    assert log.rejects.rows["record"][0].startswith("row ")


def test_missing_map_file_is_a_named_error(tmp_path: Path) -> None:
    folder = make_scenario(tmp_path / "s")
    next(folder.glob("log_map_archive_*.json")).unlink()
    with pytest.raises(InputError, match="expected exactly one log_map_archive_"):
        ingest_av2_motion(folder)


def test_moment_fit_matches_the_reference_normal_equations() -> None:
    from motionlib import reference_fit

    from rotr_data.adapters.kinematics import smoothed_derivatives

    rng = np.random.default_rng(1)
    n = 3000
    g = np.sort(rng.integers(0, 400, n))  # many short tracks: 1-, 2- and 3-sample windows occur
    t = np.cumsum(rng.integers(90_000_000, 110_000_000, n)).astype(np.int64)
    xy = np.cumsum(rng.normal(size=(n, 2)), axis=0) + 4000.0  # city-frame magnitudes
    for causal in (True, False):
        a, b = reference_fit(t, xy, g, k=3, causal=causal), smoothed_derivatives(t, xy, g, k=3, causal=causal)
        for key in a:
            assert np.array_equal(np.isfinite(a[key]), np.isfinite(b[key])), (causal, key)
            np.testing.assert_allclose(b[key], a[key], rtol=1e-6, atol=1e-9, err_msg=f"{causal} {key}")

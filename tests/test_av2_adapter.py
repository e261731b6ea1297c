"""Argoverse 2 sensor adapter on the real sample logs (ROTR_SHARED_DATA) plus unit tests of the fit."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import shapely

from rotr_data.adapters.av2_sensor import AV2_CLASS_MAP, ingest_av2_sensor, smoothed_derivatives
from rotr_data.canonical.enums import VEHICLE_CLASSES, FieldFlag
from rotr_data.canonical.store import read_log, read_map, write_log, write_map

SHARED = Path(os.environ.get("ROTR_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
AV2 = SHARED / "av2-sensor"
LOGS = sorted(p.name for p in AV2.iterdir()) if AV2.is_dir() else []


def test_smoothed_derivatives_recovers_quadratic_on_irregular_times() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.09, 0.11, 30))
    t_ns = np.round(t * 1e9).astype(np.int64)
    ts = t_ns * 1e-9
    xy = np.stack([1.0 + 2.0 * ts + 0.5 * 0.8 * ts**2, -3.0 * ts], axis=1)
    for causal in (True, False):
        d = smoothed_derivatives(t_ns, xy, np.zeros(30, dtype=np.int64), k=3, causal=causal)
        np.testing.assert_allclose(d["vx"][2:], 2.0 + 0.8 * ts[2:], atol=1e-6)  # ends included
        np.testing.assert_allclose(d["vy"][1:], -3.0, atol=1e-6)
        np.testing.assert_allclose(d["ax"][2:], 0.8, atol=1e-4)
        np.testing.assert_allclose(d["vel_xx"][3:], 0.0, atol=1e-9)  # exact fit: zero residual variance
    # Causal: the first sample has nothing before it, the second gives a line (no acceleration).
    d_c = smoothed_derivatives(t_ns, xy, np.zeros(30, dtype=np.int64), k=3)
    assert np.isnan(d_c["vx"][0]) and np.isnan(d_c["ax"][1])


def test_smoothed_derivatives_are_causal() -> None:
    """A sample's velocity and acceleration never read a later position: an event's t0 state must not see
    its future. Changing every position after row i leaves rows <= i unchanged; the centred fit does not."""
    rng = np.random.default_rng(3)
    t_ns = np.cumsum(rng.integers(90_000_000, 110_000_000, 60)).astype(np.int64)
    xy = np.cumsum(rng.normal(size=(60, 2)), axis=0)
    g = np.zeros(60, dtype=np.int64)
    bent = xy.copy()
    bent[31:] += rng.normal(size=(29, 2)) * 5.0
    a, b = smoothed_derivatives(t_ns, xy, g), smoothed_derivatives(t_ns, bent, g)
    for key in ("vx", "vy", "ax", "ay", "vel_xx", "acc_yy"):
        np.testing.assert_array_equal(a[key][:31], b[key][:31], err_msg=key)
    c, d = smoothed_derivatives(t_ns, xy, g, causal=False), smoothed_derivatives(t_ns, bent, g, causal=False)
    assert not np.array_equal(c["vx"][:31], d["vx"][:31])


def test_smoothed_derivatives_short_tracks() -> None:
    t_ns = np.array([0, 100_000_000, 0, 0, 100_000_000, 200_000_000], dtype=np.int64)
    xy = np.array([[0, 0], [1, 0], [5, 5], [0, 0], [1, 1], [2, 2]], dtype=np.float64)
    g = np.array([0, 0, 1, 2, 2, 2])
    d = smoothed_derivatives(t_ns, xy, g, k=3, causal=False)
    np.testing.assert_allclose(d["vx"][:2], 10.0)  # two samples: a line
    assert np.isnan(d["ax"][:2]).all() and np.isnan(d["vel_xx"][:2]).all()
    assert np.isnan(d["vx"][2])  # one sample: nothing
    np.testing.assert_allclose(d["vy"][3:], 10.0)  # three samples: exact quadratic, no residual dof
    assert np.isnan(d["vel_xx"][3:]).all()


@pytest.fixture(scope="module", params=LOGS or ["<missing>"])
def ingested(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    if not LOGS:
        pytest.skip(f"AV2 sample logs not found under {AV2} (set ROTR_SHARED_DATA)")
    log, vmap = ingest_av2_sensor(AV2 / request.param)
    out = tmp_path_factory.mktemp("av2")
    read_back_log = read_log(write_log(out, log))
    read_back_map = read_map(write_map(out, vmap))
    return request.param, log, vmap, read_back_log, read_back_map


def test_tables_validate_and_round_trip(ingested) -> None:
    name, log, vmap, rlog, rmap = ingested
    assert rlog.meta.log_id == name and rlog.meta.map_id == vmap.meta.map_id
    assert rlog.meta.frame == rmap.meta.frame
    assert rlog.meta.frame.startswith("av2/") and rlog.meta.frame.endswith("_city")
    assert rmap.meta.map_id.startswith("av2_") and "_city_" in rmap.meta.map_id
    assert len(rlog.tracks) == len(log.tracks) > 10000 and len(rlog.ego) > 2600
    assert all(len(s.sha256) == 64 for s in rlog.meta.sources) and len(rlog.meta.sources) == 3
    assert rlog.meta.t_start_ns < rlog.meta.t_end_ns
    assert "EGO_VEHICLE" not in set(rlog.tracks.source_label)
    assert set(rlog.tracks.source_label) <= AV2_CLASS_MAP.keys()
    assert rmap.lanes.num_rows > 100 and rmap.crosswalks.num_rows > 0 and rmap.drivable_areas.num_rows > 0
    assert any("outside the cropped map" in w for w in rmap.meta.warnings)
    m = rlog.tracks.measured_mask
    assert np.all(m & FieldFlag.POSITION) and np.all(m & FieldFlag.YAW) and np.all(m & FieldFlag.EXTENT)
    assert not np.any(rlog.tracks.derived_mask & FieldFlag.POSITION)
    assert np.all(np.isnan(rlog.tracks.pos_cov_xx))
    assert np.all(np.abs(rlog.tracks.yaw_rad) <= np.pi)


def test_vehicle_centres_in_drivable_area(ingested) -> None:
    name, log, vmap, _, _ = ingested
    areas = shapely.unary_union([shapely.Polygon(p) for p in vmap.drivable_areas.column("polygon").to_pylist()])
    veh = np.isin(log.tracks.object_class.astype(str), sorted(VEHICLE_CLASSES))
    pts = shapely.points(log.tracks.x_m[veh], log.tracks.y_m[veh])
    share = float(np.mean(shapely.contains(areas, pts)))
    print(f"{name}: {share:.1%} of {veh.sum()} vehicle centres inside drivable areas")
    assert share >= 0.75


def test_ego_moves_along_its_x_axis(ingested) -> None:
    _, log, _, _, _ = ingested
    e = log.ego
    step = 50
    d = np.stack([e.x_m[step:] - e.x_m[:-step], e.y_m[step:] - e.y_m[:-step]], axis=1)
    yaw = e.yaw_rad[:-step]
    fwd = d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)
    lat = -d[:, 0] * np.sin(yaw) + d[:, 1] * np.cos(yaw)
    moving = np.hypot(*d.T) > 0.5
    assert moving.sum() > 100
    assert np.all(fwd[moving] > 0) and np.median(np.abs(lat[moving]) / np.hypot(*d[moving].T)) < 0.1
    speed = np.hypot(e.vx_mps, e.vy_mps)
    assert np.nanmax(speed) < 30


def test_derived_speeds_plausible(ingested) -> None:
    _, log, _, _, _ = ingested
    t = log.tracks
    veh = np.isin(t.object_class.astype(str), sorted(VEHICLE_CLASSES))
    speed = np.hypot(t.vx_mps, t.vy_mps)
    # The causal fit knows no velocity at a track's first sample (nothing before it), and knows it at every
    # later one.
    tid = t.track_id.astype(str)
    order = np.lexsort((t.timestamp_ns, tid))
    first = np.zeros(len(tid), bool)
    first[order] = np.r_[True, tid[order][1:] != tid[order][:-1]]
    assert np.isnan(speed[first]).all() and np.isfinite(speed[veh & ~first]).all()
    assert np.nanmax(speed[veh]) < 40.0
    assert np.all(t.derived_mask[np.isfinite(speed)] & FieldFlag.VELOCITY)
    ped = t.object_class == "pedestrian"
    if ped.any():
        assert np.nanpercentile(speed[ped], 95) < 4.0


def test_intersections_from_lane_flags(ingested) -> None:
    _, _, vmap, _, _ = ingested
    inter = vmap.intersections.to_pylist()
    assert inter and all(r["derivation"] == "lane_flag" for r in inter)
    lanes = {r["lane_id"]: r for r in vmap.lanes.to_pylist()}
    flagged = {lid for lid, r in lanes.items() if r["is_intersection"]}
    members = [lid for r in inter for lid in r["lane_ids"]]
    assert len(members) == len(set(members)) and set(members) == flagged
    for r in inter:
        assert r["intersection_id"] == min(r["lane_ids"], key=int)
        poly = shapely.Polygon(r["polygon"])
        assert poly.is_valid and poly.area > 20.0
        assert all(lanes[lid]["intersection_id"] == r["intersection_id"] for lid in r["lane_ids"])
        # every member lane lies (almost entirely) in its polygon
        for lid in r["lane_ids"]:
            cl = shapely.LineString(np.asarray(lanes[lid]["centerline"])[:, :2])
            assert cl.intersection(poly.buffer(0.5)).length >= 0.95 * cl.length

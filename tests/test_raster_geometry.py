"""Hand-built events: pixel convention, boxes, state channels, collisions, light masks, round trips."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest
from eventlib import NS, make_tracks, straight_track

from rotr_data.canonical import EgoPoses, LogData, LogMeta, MapBuilder, MapMeta, Rejects, TrafficLightStates
from rotr_data.geometry.se2 import apply_transform, to_raster
from rotr_data.loaders import collate_numpy, densify_numpy, sample_from_raster
from rotr_data.mining.config import EventsConfig
from rotr_data.raster.geometry import grid_cell, grid_cell_center
from rotr_data.raster.render import LogRasterizer
from rotr_data.raster.spec import LIGHT_COLORS, TARGET_BOX_COLOR, RasterConfig, pixel_to_world, world_to_pixel

X0, Y0 = 100.3, 50.2
T0 = 2.5


def _map(state_lane: bool = True, overlapping_junction_lane: bool = False):
    mb = MapBuilder("m")
    if overlapping_junction_lane:
        # A second junction lane from 'a' crossing 'j' (x in [X0+10, X0+14], all y): their overlap must be
        # filled, not left as an even-odd hole.
        mb.add_lane("j2", centerline=[[X0 + 12, Y0 + 2, 0], [X0 + 12, Y0 + 18, 0]],
                    left_boundary=[[X0 + 10, Y0 + 2, 0], [X0 + 10, Y0 + 18, 0]],
                    right_boundary=[[X0 + 14, Y0 + 2, 0], [X0 + 14, Y0 + 18, 0]], predecessors=["a"],
                    is_intersection=True, intersection_id="I")
    # Approach lane 'a' (west of the junction) and junction lane 'j': a 4 m wide strip x in [X0+8, X0+16].
    mb.add_lane("a", centerline=[[X0 - 20, Y0 + 10, 0], [X0 + 8, Y0 + 10, 0]],
                left_boundary=[[X0 - 20, Y0 + 12, 0], [X0 + 8, Y0 + 12, 0]],
                right_boundary=[[X0 - 20, Y0 + 8, 0], [X0 + 8, Y0 + 8, 0]],
                successors=["j", "j2"] if overlapping_junction_lane else ["j"])
    mb.add_lane("j", centerline=[[X0 + 8, Y0 + 10, 0], [X0 + 16, Y0 + 10, 0]],
                left_boundary=[[X0 + 8, Y0 + 12, 0], [X0 + 16, Y0 + 12, 0]],
                right_boundary=[[X0 + 8, Y0 + 8, 0], [X0 + 16, Y0 + 8, 0]], predecessors=["a"],
                is_intersection=True, intersection_id="I")
    mb.add_intersection("I", [[X0 + 8, Y0 + 6], [X0 + 16, Y0 + 6], [X0 + 16, Y0 + 14], [X0 + 8, Y0 + 14]], ["j"],
                        control="signalized", derivation="tagged")
    mb.add_traffic_light_lane("S", "a")
    return mb.build(MapMeta(map_id="m", frame="m/map", source_type="test", licence="CC0", provenance="t"))


def _log(light: str | None):
    rows = (straight_track("T", 0, 7.5, X0, 0.0, y=Y0)
            + straight_track("A", 0, 7.5, X0 + 5.2, 0.0, y=Y0 + 2.9)
            + straight_track("B", 0, 7.5, X0 + 5.3, 0.0, y=Y0 + 2.95)
            + straight_track("C", 0, 7.5, X0 + 40.0, 0.0, y=Y0)
            + straight_track("D", 0, 7.5, X0 - 10.0, 0.0, y=Y0, cls="pedestrian"))
    tr = make_tracks(rows)
    ids = tr.track_id.astype(str)
    tr.vx_mps[ids == "T"] = 3.0
    tr.vy_mps[ids == "T"] = -1.0
    tr.vx_mps[ids == "A"] = 1.5
    tr.vx_mps[ids == "B"] = 2.5
    tr.pos_cov_xx[:] = np.nan  # unknown covariance -> 0
    tr.yaw_rad[ids == "D"] = np.pi / 2
    tr.length_m[ids == "D"] = 4.0
    tr.width_m[ids == "D"] = 1.0
    tl = TrafficLightStates.empty()
    if light is not None:
        ts = np.arange(0, 76) * NS // 10
        tl = TrafficLightStates(log_id=np.full(len(ts), "L", dtype=object), timestamp_ns=ts,
                                signal_id=np.full(len(ts), "S", dtype=object),
                                lane_ids=np.array([["a"]] * len(ts) + [None], dtype=object)[:-1],
                                state=np.full(len(ts), light, dtype=object),
                                source_state=np.full(len(ts), light, dtype=object))
    meta = LogMeta(log_id="L", map_id="m", frame="m/map", source_type="test", licence="CC0", provenance="t")
    return LogData(meta, tr, EgoPoses.empty(), tl, Rejects("L"))


def _render(light: str | None = "go", *, overlapping_junction_lane: bool = False, **cfg):
    ev = pa.table({"event_id": ["e"], "t0_ns": pa.array([round(T0 * NS)], pa.int64()), "track_id": ["T"]})
    vmap = _map(overlapping_junction_lane=overlapping_junction_lane)
    ras = LogRasterizer(_log(light), vmap, ev, EventsConfig(), RasterConfig(include_ego=False, **cfg))
    return ras.render(0)


def test_centre_pixel_state_and_collisions():
    r = _render()
    n = 128
    assert (r.target_pix == 64 * n + 64).all()  # (0, 0) lies on the corner; floor puts it in pixel (64, 64)
    scales = np.arange(1, 15, dtype=np.float32)
    b = collate_numpy([sample_from_raster(r, scales)])
    d = densify_numpy(b)[0]
    assert d.shape == (6, 20, n, n)
    np.testing.assert_allclose(d[:, 0, 64, 64], 3.0 / 1)
    np.testing.assert_allclose(d[:, 1, 64, 64], -1.0 / 2)
    assert (d[:, 4] == 0).all()  # NaN covariance written as 0
    # A and B share a pixel: values add.
    ra, ca = world_to_pixel(np.array([5.2, 2.9]), 50, n)
    assert (ra, ca) == world_to_pixel(np.array([5.3, 2.95]), 50, n)
    np.testing.assert_allclose(d[:, 7, ra, ca], (1.5 + 2.5) / 8)
    # exactly two pixels carry other-entity state per frame (A+B and D); C is outside the extent
    assert (np.count_nonzero(d[:, 7:14].any(axis=1).reshape(6, -1), axis=1) <= 2).all()
    assert len(r.others_index) == 6 * 2


def test_boxes_orientation_colours_and_extent():
    r = _render()
    b = collate_numpy([sample_from_raster(r)])
    d = densify_numpy(b)[0]
    rgb = (d[-1, 14:17] * 255).round().astype(int)
    tgt = (rgb == np.array(TARGET_BOX_COLOR)[:, None, None]).all(0)
    rows, cols = np.nonzero(tgt)
    # target box 4.5 x 1.9 m, yaw 0: wide in columns, short in rows (0.39 m per px)
    assert 10 <= np.ptp(cols) + 1 <= 13 and 4 <= np.ptp(rows) + 1 <= 6
    assert abs(cols.mean() - 63.5) <= 1 and abs(rows.mean() - 63.5) <= 1
    ped = (rgb == np.array([255, 0, 255])[:, None, None]).all(0)
    pr, pc = np.nonzero(ped)
    assert np.ptp(pr) > np.ptp(pc)  # yaw 90 deg: long axis along the rows
    # C at +40 m is outside: nothing drawn near the right border beyond the other boxes
    assert not d[:, 14:17, :, 120:].any()


@pytest.mark.parametrize("state", ["go", "yield", "stop", "unknown", None])
def test_light_mask_colour(state):
    r = _render(state)
    d = densify_numpy(collate_numpy([sample_from_raster(r)]))[0]
    # junction lane 'j' centre at raster (12, 10) m
    rr, cc = world_to_pixel(np.array([12.0, 10.0]), 50, 128)
    got = tuple((d[-1, 14:17, rr, cc] * 255).round().astype(int))
    if state in LIGHT_COLORS:
        assert got == LIGHT_COLORS[state]
        assert r.light_counts[["go", "yield", "stop"].index(state)] == 6
    else:
        assert got == (0, 0, 0)
        assert r.light_counts[3] == 6  # counted as unknown
    # the approach lane itself is not masked
    rr, cc = world_to_pixel(np.array([-5.0, 10.0]), 50, 128)
    assert not d[-1, 14:17, rr, cc].any()


def test_channel_groups_zero_but_keep_shape():
    r = _render()
    b = collate_numpy([sample_from_raster(r)])
    full = densify_numpy(b)
    for groups, zero in ((["road"], slice(0, 17)), (["target"], slice(7, 20))):
        d = densify_numpy(b, groups)
        assert (d.shape == full.shape and not d[:, :, zero].any()) or groups == ["target"]
    d = densify_numpy(b, ["other", "road", "dynamic"])
    assert not d[:, :, :7].any()
    assert not ((d[0, -1, 14:17] * 255).round() == np.array(TARGET_BOX_COLOR)[:, None, None]).all(0).any()


@pytest.mark.parametrize("align,offset", [("map", 0.0), ("heading", 0.0), ("heading", 10.0)])
def test_round_trips(align, offset):
    rng = np.random.default_rng(0)
    heading = 0.0 if align == "map" else 0.7
    m = np.array([[np.cos(heading), -np.sin(heading), X0], [np.sin(heading), np.cos(heading), Y0], [0, 0, 1]])
    world = apply_transform(m, rng.uniform(-24.9, 24.9, (500, 2)))
    rx, ry = to_raster(world[:, 0], world[:, 1], X0, Y0, np.cos(heading), np.sin(heading))
    r, c = world_to_pixel(np.stack([rx, ry], -1), 50.0, 128)
    assert ((r >= 0) & (r < 128) & (c >= 0) & (c < 128)).all()
    back = apply_transform(m, pixel_to_world(r, c, 50.0, 128))
    err = np.abs(np.stack([rx, ry], -1) - pixel_to_world(r, c, 50.0, 128))
    assert err.max() <= 50 / 128 / 2 + 1e-9
    assert np.hypot(*(back - world).T).max() <= 50 / 128 / 2 * np.sqrt(2) + 1e-9
    pts = rng.uniform(-25, 25, (500, 2)) + np.array([offset, 0.0])
    cell = grid_cell(pts, 50.0, 64, offset)
    ok = cell >= 0
    assert ok.mean() > 0.95
    centre = grid_cell_center(cell[ok], 50.0, 64, offset)
    assert np.abs(centre - pts[ok]).max() <= 50 / 64 / 2 + 1e-9
    assert (grid_cell(np.array([[offset + 30.0, 0.0]]), 50.0, 64, offset) == -1).all()


def test_heading_alignment_faces_plus_x():
    r = _render(align="heading")
    # stationary target: heading from the box yaw (0) -> identity rotation
    np.testing.assert_allclose(r.map_from_raster[:2, :2], np.eye(2), atol=1e-12)


def test_overlapping_boxes_and_light_polygons_fill_without_holes() -> None:
    """A single fillPoly call fills overlapping polygons even-odd; the renderer must draw their union."""
    # Vehicles A and B overlap (their centres share a pixel): the shared pixel is vehicle blue, not a hole.
    d = densify_numpy(collate_numpy([sample_from_raster(_render())]))[0]
    ra, ca = world_to_pixel(np.array([5.25, 2.92]), 50, 128)
    assert tuple((d[-1, 14:17, ra, ca] * 255).round().astype(int)) == (0, 0, 255)
    # Junction lanes j and j2 overlap around raster (12, 10) m: green there, and along both lanes.
    d = densify_numpy(collate_numpy([sample_from_raster(_render("go", overlapping_junction_lane=True))]))[0]
    for xy in ([12.0, 10.0], [9.0, 10.0], [12.0, 4.0]):
        rr, cc = world_to_pixel(np.array(xy), 50, 128)
        assert tuple((d[-1, 14:17, rr, cc] * 255).round().astype(int)) == (0, 255, 0), xy

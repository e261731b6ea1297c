"""What the shards mean, checked against the canonical tables (not against a recorded hash).

On the tiny sample world (map-aligned rasters, physical values): the target's box sits on its history
positions with its canonical size; its state pixel holds its canonical velocity; other entities' boxes
cover their canonical positions in their class colour; the road layer lies under the lanes; and a light
that governs the target's lane paints its state's colour on some junction lane connection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from test_shards import tiny_raster

from rotr_data.canonical.store import polylines_to_numpy, read_log, read_map
from rotr_data.loaders import ShardSet, collate_numpy, densify_numpy
from rotr_data.raster.spec import (
    CLASS_COLORS,
    LIGHT_COLORS,
    ROAD_COLORS,
    TARGET_BOX_COLOR,
    world_to_pixel,
)
from rotr_data.shards import read_dataset_info

N_EVENTS = 24


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_raster(tmp_path_factory)


@pytest.fixture(scope="module")
def samples(tiny: Path) -> list[dict]:
    ss = ShardSet(tiny, "train", normalize=False)
    return [ss.sample(i) for i in range(min(N_EVENTS, len(ss)))]


@pytest.fixture(scope="module")
def logs(tiny: Path, samples: list[dict]) -> dict:
    return {lg: read_log(tiny / "canonical" / "logs" / lg) for lg in {s["log_id"] for s in samples}}


def _rgb(dense_frame: np.ndarray, first: int) -> np.ndarray:
    """(C, H, W) float -> (H, W, 3) uint8 of channels first..first+2."""
    return np.round(np.moveaxis(dense_frame[first:first + 3], 0, -1) * 255).astype(np.uint8)


def _raster_xy(s: dict, xy_map: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(s["map_from_raster"])
    return xy_map @ inv[:2, :2].T + inv[:2, 2]


def _rows_at(log, t_ns: int, tol_ns: int = 50_000_000) -> np.ndarray:
    tr = log.tracks
    return np.flatnonzero(np.abs(tr.timestamp_ns - t_ns) <= tol_ns)


def test_target_box_and_state(tiny: Path, samples: list[dict], logs: dict) -> None:
    info = read_dataset_info(tiny)
    res = info.extent_m / info.size_px
    assert info.align == "map"
    for s in samples:
        dense = densify_numpy(collate_numpy([s]))[0]
        t_frames = dense.shape[0]
        log = logs[s["log_id"]]
        tr = log.tracks
        rows = _rows_at(log, int(s["t0_ns"]))
        row = rows[tr.track_id[rows] == s["track_id"]]
        assert len(row) == 1
        row = int(row[0])
        # The state pixel of the target at t0 is the corner pixel (64, 64) and holds its velocity (map axes).
        assert s["target_pix"][-1] == 64 * info.size_px + 64
        np.testing.assert_allclose(dense[-1, 0:2, 64, 64], [tr.vx_mps[row], tr.vy_mps[row]], atol=1e-3)
        for ch in (0, 1):
            assert np.count_nonzero(dense[-1, ch]) <= 1  # only the target's own pixel
        # The target's box: red in D, around its history positions, with its canonical footprint.
        expected_px = tr.length_m[row] * tr.width_m[row] / res**2
        for t in range(t_frames):
            if not s["history_valid"][t] or (np.abs(s["history_xy"][t]) > info.extent_m / 2 - 3.0).any():
                continue  # a fast target's early history can lie outside the raster
            box = (s["layers"][1 + t] >> 5) & 1
            rr, cc = np.nonzero(box)
            assert len(rr), f"{s['event_id']}: no target box in frame {t}"
            r0, c0 = world_to_pixel(s["history_xy"][t].astype(np.float64), info.extent_m, info.size_px)
            assert abs(rr.mean() + 0.5 - r0) <= 1.5 and abs(cc.mean() + 0.5 - c0) <= 1.5
            assert 0.6 * expected_px <= len(rr) <= 1.5 * expected_px + 8
        d = _rgb(dense[-1], 14)
        assert (d[63:65, 63:65] == TARGET_BOX_COLOR).all()


def test_other_entities_boxes_and_palette(tiny: Path, samples: list[dict], logs: dict) -> None:
    info = read_dataset_info(tiny)
    half = info.extent_m / 2 - 2.0  # keep away from the border, where a box is cut
    allowed_d = {tuple(c) for c in (*CLASS_COLORS.values(), *LIGHT_COLORS.values(), TARGET_BOX_COLOR, (0, 0, 0))}
    checked = covered = 0
    for s in samples:
        dense = densify_numpy(collate_numpy([s]))[0]
        d = _rgb(dense[-1], 14)
        assert {tuple(x) for x in d.reshape(-1, 3)} <= allowed_d
        log = logs[s["log_id"]]
        tr = log.tracks
        rows = _rows_at(log, int(s["t0_ns"]))
        rows = rows[tr.track_id[rows] != s["track_id"]]
        xy = _raster_xy(s, np.stack([tr.x_m[rows], tr.y_m[rows]], 1))
        inside = (np.abs(xy) < half).all(1)
        r, c = world_to_pixel(xy[inside], info.extent_m, info.size_px)
        for rr, cc, cls in zip(r, c, tr.object_class[rows][inside]):
            checked += 1
            got = tuple(d[rr, cc])
            covered += got in (tuple(CLASS_COLORS[str(cls)]), TARGET_BOX_COLOR)
    assert checked >= 20
    assert covered >= 0.9 * checked, (covered, checked)


def test_road_layer_lies_under_the_lanes(tiny: Path, samples: list[dict]) -> None:
    info = read_dataset_info(tiny)
    palette = {tuple(c) for c in ROAD_COLORS.values()} | {(0, 0, 0)}
    on_lane = {tuple(ROAD_COLORS[k]) for k in ("lane_surface", "intersection", "crosswalk", "stop_line",
                                               "yield_line", "boundary_solid", "boundary_dashed")}
    maps: dict[str, object] = {}
    hits = total = on_lane_targets = 0
    for s in samples:
        vm = maps.get(s["map_id"]) or read_map(tiny / "canonical" / "maps" / s["map_id"])
        maps[s["map_id"]] = vm
        dense = densify_numpy(collate_numpy([s]))[0]
        road = _rgb(dense[-1], 17)
        assert {tuple(x) for x in road.reshape(-1, 3)} <= palette
        # A vehicle near a junction is on a lane, unless it is a car parked at the kerb: standing (final
        # displacement < 2 m) on the drivable area beside the lane.
        parked = float(np.hypot(*np.asarray(s["future_xy"])[-1])) < 2.0
        centre = tuple(road[64, 64])
        assert centre in on_lane or (parked and centre == tuple(ROAD_COLORS["drivable_area"])), (centre, parked)
        on_lane_targets += centre in on_lane
        pts, off = polylines_to_numpy(vm.lanes.column("centerline"), 3)  # type: ignore[attr-defined]
        all_xy = _raster_xy(s, np.asarray(pts)[:, :2].astype(np.float64))
        xy = all_xy[(np.abs(all_xy) < info.extent_m / 2 - 1).all(1)]
        r, c = world_to_pixel(xy, info.extent_m, info.size_px)
        hits += sum(tuple(road[a, b]) in on_lane for a, b in zip(r, c))
        total += len(r)
        # Farther than 6 m from every centreline (lanes are ~3.5 m wide) there is no lane surface.
        lines = shapely.multilinestrings([shapely.linestrings(all_xy[off[k]:off[k + 1]])
                                          for k in range(len(off) - 1) if off[k + 1] - off[k] >= 2])
        rr, cc = np.mgrid[0:info.size_px:4, 0:info.size_px:4]
        centres = np.stack([-info.extent_m / 2 + (cc.ravel() + 0.5) * info.extent_m / info.size_px,
                            info.extent_m / 2 - (rr.ravel() + 0.5) * info.extent_m / info.size_px], 1)
        far = shapely.distance(shapely.points(centres), lines) > 6.0
        assert far.any()
        assert all(tuple(road[a, b]) != tuple(ROAD_COLORS["lane_surface"])
                   for a, b in zip(rr.ravel()[far], cc.ravel()[far]))
    assert total > 100 and hits >= 0.95 * total, (hits, total)
    assert on_lane_targets >= 0.5 * len(samples), (on_lane_targets, len(samples))


def test_light_masks_carry_the_governing_state(tiny: Path) -> None:
    """Only this: a governed junction lane connection carries its light's state colour somewhere."""
    import pyarrow.parquet as pq

    ev = pq.read_table(tiny / "events.parquet").to_pydict()
    control = {}
    for mid in set(ev["map_id"]):
        it = read_map(tiny / "canonical" / "maps" / mid).intersections.to_pydict()
        control.update({f"{mid}/{i}": c for i, c in zip(it["intersection_id"], it["control"])})
    # At a signalized junction the governing light's junction lanes are inside the extent. (Elsewhere a
    # lane's light may be the one at its far end, 100 m away, outside the raster.)
    want = {e: st for e, st, i in zip(ev["event_id"], ev["tl_state"], ev["intersection_id"])
            if st in LIGHT_COLORS and control[i] == "signalized"}
    seen = 0
    for split in ("train", "test"):
        ss = ShardSet(tiny, split, normalize=False, channels=("dynamic",))
        for i in range(len(ss)):
            s = ss.sample(i)
            if s["event_id"] not in want or seen >= 12:
                continue
            d = _rgb(densify_numpy(collate_numpy([s]), channels=("dynamic",))[0][-1], 14)
            colour = LIGHT_COLORS[want[s["event_id"]]]
            assert (d == colour).all(-1).any(), (s["event_id"], want[s["event_id"]])
            seen += 1
    assert seen >= 3


def test_logs_of_one_map_share_its_tiles_and_signal_lanes(tiny: Path) -> None:
    """Road tiles and signal lanes are derived once per map object and reused by its logs; rasters drawn
    with the shared ones equal those drawn with a fresh map per log."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from rotr_data.canonical.io import read_json
    from rotr_data.mining.config import EventsConfig
    from rotr_data.raster.render import LogRasterizer
    from rotr_data.raster.spec import RasterConfig

    ecfg = EventsConfig.from_dict(read_json(tiny / "manifest.json")["stages"]["events"]["config"])
    ev = pq.read_table(tiny / "events.parquet")
    ids = sorted(set(ev.column("log_id").to_pylist()))
    lgs = [read_log(tiny / "canonical" / "logs" / i) for i in ids]
    by_map: dict[str, list] = {}
    for i, lg in zip(ids, lgs):
        by_map.setdefault(lg.meta.map_id, []).append((i, lg))
    map_id, members = max(by_map.items(), key=lambda kv: len(kv[1]))
    assert len(members) > 1
    shared = read_map(tiny / "canonical" / "maps" / map_id)
    cfg = RasterConfig()
    rs = [LogRasterizer(lg, shared, ev.filter(pc.equal(ev.column("log_id"), i)), ecfg, cfg) for i, lg in members]
    assert all(r.tiles is rs[0].tiles and r.signals is rs[0].signals for r in rs)
    for (i, lg), r in zip(members, rs):
        fresh = LogRasterizer(lg, read_map(tiny / "canonical" / "maps" / map_id),
                              ev.filter(pc.equal(ev.column("log_id"), i)), ecfg, cfg)
        assert fresh.tiles is not r.tiles
        for k in range(len(r)):
            a, b = r.render(k), fresh.render(k)
            for name, v in vars(a).items():
                np.testing.assert_array_equal(v, getattr(b, name), err_msg=name)

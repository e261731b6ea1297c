"""Behaviour figures (rotr_data.reporting.behaviour) on hand-made events with known answers."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rotr_data.mining.schema import EVENTS
from rotr_data.reporting.behaviour import TARGETS, behaviour_figures, check_targets


def _events(rows: list[tuple[str, str, float, float, str]]) -> pa.Table:
    """(intersection, maneuver, speed m/s, |accel| m/s², tl_state) per event."""
    out = []
    for k, (inter, man, speed, acc, tl) in enumerate(rows):
        out.append({"event_id": f"{k:016x}", "log_id": "L", "map_id": "m", "intersection_id": f"m/{inter}",
                    "split": "", "t0_ns": k * 10**10, "track_id": f"t{k}", "object_class": "vehicle",
                    "distance_m": 1.0, "speed_mps": speed, "accel_mps2": acc, "accel_lon_mps2": 0.0,
                    "maneuver": man, "n_agents": 1, "tl_state": tl, "licence": "CC0"})
    return EVENTS.conform(pa.Table.from_pylist(out), source="test")


def test_figures_on_known_events(tmp_path: Path) -> None:
    rows = [
        ("1", "stationary", 0.0, 0.0, "stop"),   # stopped, stays
        ("1", "stationary", 0.2, 0.0, "stop"),   # stopped, stays
        ("1", "straight", 0.3, 0.4, "go"),       # stopped at t0, moves off
        ("2", "left", 6.0, 0.8, ""),
        ("2", "right", 5.0, 0.2, ""),
        ("3", "straight", 9.0, 0.1, ""),
        ("3", "lane_change", 4.0, 0.3, ""),
        ("4", "straight", 7.0, 0.6, ""),
    ]
    (tmp_path / "events").mkdir()
    pq.write_table(_events(rows), tmp_path / "events" / "L.parquet")
    fig = behaviour_figures(tmp_path, js={"tl_state": 0.01, "maneuver": 0.2})
    assert fig["events_before_cap"] == 8
    assert fig["stationary_share"] == pytest.approx(2 / 8)
    assert fig["moving_t0_speed_p50_mps"] == pytest.approx(5.5)  # median of 0.3, 6, 5, 9, 4, 7
    assert fig["stopped_move_off_share"] == pytest.approx(1 / 3)
    assert fig["busiest_intersection_share"] == pytest.approx(3 / 8)
    assert fig["intersections_with_events"] == 4
    assert fig["turn_share"] == pytest.approx(2 / 8)
    assert fig["accel_abs_p50_mps2"] == pytest.approx(0.25)  # median of 0, 0, .4, .8, .2, .1, .3, .6
    assert fig["js_maneuver"] == 0.2
    checks = {name: ok for name, _v, _t, ok in check_targets(fig)}
    assert checks["stationary_share"] and checks["stopped_move_off_share"] and checks["turn_share"]
    assert not checks["busiest_intersection_share"] and not checks["js_maneuver"]
    assert not checks["signal_approach_light_share"]  # undefined without canonical maps: never "met"
    assert set(checks) == set(TARGETS)


def test_a_map_without_intersections_does_not_break_the_figures(tmp_path: Path) -> None:
    # One source of a multi-source build (INTERACTION's toy map) has an empty intersections table.
    from rotr_data.reporting.behaviour import _intersections

    for mid, rows in (("empty", []), ("m", [{"intersection_id": "1", "control": "signalized",
                                             "centroid_x_m": 1.0, "centroid_y_m": 2.0}])):
        d = tmp_path / "canonical" / "maps" / mid
        d.mkdir(parents=True)
        schema = pa.schema([("intersection_id", pa.string()), ("control", pa.string()),
                            ("centroid_x_m", pa.float64()), ("centroid_y_m", pa.float64())])
        pq.write_table(pa.Table.from_pylist(rows, schema=schema), d / "intersections.parquet")
    it = _intersections(tmp_path)
    assert it.column("intersection_id").to_pylist() == ["m/1"]


def _lane_world(tmp_path: Path, targets: list[tuple[float, float, float]]) -> None:
    """One straight vehicle lane along +x (y = 0) in map ``m`` and each event's t0 box (x, y, yaw) in log L
    (event k: track ``t{k}`` at ``k * 10 s``; a row 30 ms off t0 too, as a resampled source has)."""
    d = tmp_path / "canonical" / "maps" / "m"
    d.mkdir(parents=True)
    cl = [[float(x), 0.0, 0.0] for x in range(0, 101, 10)]
    pq.write_table(pa.table({"lane_type": ["vehicle"], "centerline": [cl]}), d / "lanes.parquet")
    ld = tmp_path / "canonical" / "logs" / "L"
    ld.mkdir(parents=True)
    rows = [{"timestamp_ns": k * 10**10 + 30_000_000, "track_id": f"t{k}", "x_m": x, "y_m": y, "yaw_rad": yaw}
            for k, (x, y, yaw) in enumerate(targets)]
    pq.write_table(pa.Table.from_pylist(rows), ld / "tracks.parquet")


def test_parked_cars_are_reported_apart_from_queued_ones(tmp_path: Path) -> None:
    rows = [
        ("1", "stationary", 0.0, 0.0, "stop"),   # queued at a light, on its lane
        ("1", "stationary", 0.0, 0.0, "stop"),   # queued, facing the lane's other way (a box's yaw flips)
        ("1", "stationary", 0.0, 0.0, ""),       # parked at the kerb, 3.5 m off the centreline
        ("1", "stationary", 0.0, 0.0, ""),       # parked across the lane's direction (a lot)
        ("2", "straight", 6.0, 0.8, ""),
        ("2", "lane_change", 8.0, 0.2, ""),
        ("3", "straight", 0.3, 0.1, ""),          # slow at t0: not a mover for the moving medians
        ("3", "left", 4.0, 0.6, ""),
    ]
    targets = [(10.0, 0.3, 0.02), (20.0, -0.4, 3.1), (30.0, 3.5, 0.0), (40.0, 0.5, 1.57),
               (50.0, 0.0, 0.0), (60.0, 1.0, 0.1), (70.0, 0.0, 0.0), (80.0, 0.0, 0.0)]
    (tmp_path / "events").mkdir()
    pq.write_table(_events(rows), tmp_path / "events" / "L.parquet")
    _lane_world(tmp_path, targets)
    fig = behaviour_figures(tmp_path, js={})
    assert fig["parked_share"] == pytest.approx(2 / 8)
    assert fig["parked_unknown_events"] == 0
    assert fig["stationary_share_all"] == pytest.approx(4 / 8)
    assert fig["stationary_share"] == pytest.approx(2 / 6)  # queued ones count, parked ones do not
    assert fig["lane_change_share"] == pytest.approx(1 / 4)  # of the 4 events that move
    assert fig["lane_change_share_all"] == pytest.approx(1 / 8)
    assert fig["turn_share"] == pytest.approx(1 / 6) and fig["turn_share_all"] == pytest.approx(1 / 8)
    # Stopped at t0: the two queued, the two parked and the slow "straight" one (which moves off); the parked
    # ones are not waiting to go.
    assert fig["stopped_move_off_share"] == pytest.approx(1 / 3)
    assert fig["stopped_move_off_share_all"] == pytest.approx(1 / 5)
    assert fig["speed_moving_p50_mps"] == pytest.approx(6.0)  # median of 6, 8, 4
    assert fig["accel_abs_moving_p50_mps2"] == pytest.approx(0.6)
    # The same events restricted to a log subset: the figures of that subset.
    assert behaviour_figures(tmp_path, js={}, log_ids={"other"})["events_before_cap"] == 0


def test_without_lanes_nothing_is_parked(tmp_path: Path) -> None:
    rows = [("1", "stationary", 0.0, 0.0, ""), ("2", "straight", 5.0, 0.1, "")]
    (tmp_path / "events").mkdir()
    pq.write_table(_events(rows), tmp_path / "events" / "L.parquet")
    fig = behaviour_figures(tmp_path, js={})
    assert fig["parked_share"] == 0.0 and fig["parked_unknown_events"] == 2
    assert fig["stationary_share"] == fig["stationary_share_all"] == pytest.approx(0.5)

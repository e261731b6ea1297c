"""Event mining on hand-made logs whose correct events are known."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from eventlib import NS, make_log, make_tracks, square_map, straight_track

from rotr_data.canonical import Rejects, quarantine_tracks, write_log, write_map
from rotr_data.errors import ConfigError
from rotr_data.mining.config import EventsConfig
from rotr_data.mining.mine import mine_events
from rotr_data.stages.events import EventsTask, run_events_task


def mine(rows, cfg: EventsConfig | None = None, vmap=None):  # type: ignore[no-untyped-def]
    return mine_events(make_log(make_tracks(rows)), vmap or square_map(), cfg or EventsConfig())


def test_golden_log() -> None:
    # 30 s log. 'a' drives along x at 10 m/s through the intersection at x=150; 'b' waits at it;
    # 'p' is a pedestrian beside it. Windows: [0, 7.5), [7.5, 15), [15, 22.5) with t0 = 2.5, 10, 17.5 s.
    rows = (straight_track("a", 0, 29.9, 0, 10) + straight_track("b", 0, 29.9, 150, 0)
            + straight_track("p", 0, 29.9, 140, 0, cls="pedestrian"))
    res = mine(rows)
    got = sorted(zip(res.table.column("t0_ns").to_pylist(), res.table.column("track_id").to_pylist()))
    assert got == [(2_500_000_000, "b"), (10_000_000_000, "b"), (17_500_000_000, "a"), (17_500_000_000, "b")]
    assert res.funnel == {"candidates": 9, "accepted": 4, "not_vehicle": 3, "incomplete_history": 0,
                          "incomplete_future": 0, "far_from_intersection": 2, "capped": 0}
    t = res.table.to_pylist()
    a = next(e for e in t if e["track_id"] == "a")
    assert a["distance_m"] == pytest.approx(15.0) and a["speed_mps"] == 0.0  # vx column is 0 in this log
    assert a["maneuver"] == "straight"
    assert a["intersection_id"] == "m/I0"
    assert {e["maneuver"] for e in t if e["track_id"] == "b"} == {"stationary"}
    assert next(e for e in t if e["t0_ns"] == 2_500_000_000)["n_agents"] == 1  # only the pedestrian is in range


def test_event_ids_are_stable_hashes() -> None:
    rows = straight_track("b", 0, 29.9, 150, 0)
    a = mine(rows).table.column("event_id").to_pylist()
    b = mine(list(reversed(rows))).table.column("event_id").to_pylist()
    assert a == b and len(set(a)) == len(a) and all(len(x) == 16 for x in a)


def test_windows_never_overlap() -> None:
    rows = []
    for k in range(6):
        rows += straight_track(f"v{k}", 0, 120, 140 + k, 0.01 * k)
    res = mine(rows)
    t0 = np.asarray(res.table.column("t0_ns"))
    for tid in set(res.table.column("track_id").to_pylist()):
        m = np.asarray(res.table.column("track_id").to_pylist()) == tid
        assert (np.diff(np.sort(t0[m])) >= 7.5 * NS).all()
    assert len(np.unique(t0)) == 16  # floor((120 - 7.5) / 7.5) + 1


def test_gap_in_history_and_future() -> None:
    # A 1.2 s gap at 5.0-6.2 s breaks the future of window 0 (t0 = 2.5: needs 3.5 ... 7.5).
    # A gap at 9.0-9.7 s breaks the history of window 1 (t0 = 10: needs 7.5, 8, ..., 10).
    rows = [r for r in straight_track("g", 0, 29.9, 150, 0) if not (5.0 < r[1] < 6.2 or 8.95 < r[1] < 9.7)]
    res = mine(rows)
    assert res.funnel["incomplete_future"] == 1 and res.funnel["incomplete_history"] == 1
    assert res.table.column("t0_ns").to_pylist() == [17_500_000_000]


def test_jitter_within_tolerance_is_accepted() -> None:
    ok = mine(straight_track("j", 0, 29.9, 150, 0, jitter_s=0.02))
    assert ok.funnel["accepted"] == 3
    # 2 Hz sampling of a 1 Hz log: every other sample time is 0.5 s from a row, so nothing qualifies.
    sparse = mine(straight_track("s", 0, 29.9, 150, 0, hz=1.0))
    assert sparse.funnel["accepted"] == 0 and sparse.funnel["incomplete_history"] == 4


def test_interpolation_bridges_small_gaps() -> None:
    rows = straight_track("i", 0, 29.9, 150, 0, hz=4.0)  # rows every 0.25 s: 2 Hz samples land on rows
    rows = [r for r in rows if abs(r[1] - 1.5) > 1e-6]  # drop t0-1.0 of window 0
    assert mine(rows).funnel["accepted"] == 3  # 30 s of rows: t0 = 10, 17.5, 25 complete; window 0 not
    assert mine(rows, EventsConfig(interpolate=True, max_gap_s=0.6)).funnel["accepted"] == 4


def test_track_restarting_under_same_id() -> None:
    # Seen 0-5 s, lost 5-12 s, back 12-30 s under the same id: window 0 lacks its future, window 1 its
    # history; window 2 (t0 = 17.5) is complete again.
    rows = [r for r in straight_track("r", 0, 29.9, 150, 0) if not (5.0 < r[1] < 12.0)]
    res = mine(rows)
    assert res.table.column("t0_ns").to_pylist() == [17_500_000_000]


def test_duplicates_are_quarantined_before_mining() -> None:
    rows = straight_track("d", 0, 29.9, 150, 0)
    rows = rows + rows[10:20]  # duplicated (timestamp, track) rows
    tr = make_tracks(rows)
    rej = Rejects("L")
    clean = quarantine_tracks(tr, rej, source="test")
    assert rej.counts() == {"duplicate_timestamp_track": 10}
    res = mine_events(make_log(clean), square_map(), EventsConfig())
    assert res.funnel["accepted"] == 3


def test_one_target_per_window_is_deterministic() -> None:
    rows = straight_track("near", 0, 29.9, 150, 0) + straight_track("far", 0, 29.9, 165, 0)
    res = mine(rows, EventsConfig(targets_per_window="one"))
    assert res.table.column("track_id").to_pylist() == ["near"] * 3
    assert res.funnel["not_selected_one_per_window"] == 3


def test_maneuvers() -> None:
    t = np.arange(0, 7.6, 0.1)

    def path(tid: str, xy):  # type: ignore[no-untyped-def]
        return [(tid, float(ti), float(x), float(y), "vehicle") for ti, (x, y) in zip(t, xy)]

    v = 8.0
    straight = [(140 + v * ti, 0.0) for ti in t]
    left = [(140 + v * ti, 0.0) if ti <= 2.5 else (140 + v * 2.5, v * (ti - 2.5)) for ti in t]
    right = [(140 + v * ti, 0.0) if ti <= 2.5 else (140 + v * 2.5, -v * (ti - 2.5)) for ti in t]
    lane = [(140 + v * ti, 0.0 if ti <= 2.5 else min(3.5, 1.0 * (ti - 2.5))) for ti in t]
    rows = path("s", straight) + path("l", left) + path("r", right) + path("c", lane)
    res = mine(rows, vmap=square_map(half=40))
    got = dict(zip(res.table.column("track_id").to_pylist(), res.table.column("maneuver").to_pylist()))
    assert got == {"s": "straight", "l": "left", "r": "right", "c": "lane_change"}


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"history_s": 5.0}, "window_s"), ({"radius_m": -1}, "radius_m"), ({"targets_per_window": "two"},
     "targets_per_window"), ({"history_hz": 0}, "history_hz")],
)
def test_impossible_configs_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        EventsConfig(**kwargs)
    with pytest.raises(ConfigError, match="unknown field"):
        EventsConfig.from_dict({"histroy_s": 1})


def test_default_history_is_six_frames() -> None:
    cfg = EventsConfig()
    assert cfg.history_offsets_ns.tolist() == [-2_500_000_000, -2_000_000_000, -1_500_000_000, -1_000_000_000,
                                               -500_000_000, 0]
    assert cfg.future_offsets_ns.tolist() == [k * NS for k in range(1, 6)]


def test_map_without_intersections_is_a_clear_error_for_that_map(tmp_path: Path) -> None:
    from rotr_data.canonical import MapBuilder, MapMeta

    empty = MapBuilder("bare").build(MapMeta(map_id="bare", frame="bare/map", source_type="t", licence="x",
                                              provenance=""))
    write_map(tmp_path / "canonical", empty)
    write_map(tmp_path / "canonical", square_map("m"))
    write_log(tmp_path / "canonical", make_log(make_tracks(straight_track("b", 0, 29.9, 150, 0)), log_id="A",
                                              map_id="bare"))
    write_log(tmp_path / "canonical", make_log(make_tracks(straight_track("b", 0, 29.9, 150, 0)), log_id="B"))
    bad = run_events_task(EventsTask(str(tmp_path), "A", EventsConfig()))
    good = run_events_task(EventsTask(str(tmp_path), "B", EventsConfig()))
    assert "map bare: has no intersections" in bad["error"]
    assert good["error"] is None and good["rows"] == 3


def test_light_state_is_not_inherited_past_the_junction() -> None:
    """A lane leaving a signalized junction toward an unsignalized one carries no light state."""
    from rotr_data.canonical import MapBuilder, MapMeta, TrafficLightStates
    from rotr_data.mining.lights import traffic_light_states as _tl_states

    def line(x0: float, x1: float) -> list[list[float]]:
        return [[x0, 0.0, 0.0], [x1, 0.0, 0.0]]

    mb = MapBuilder("m")
    mb.add_lane("A", centerline=line(0, 40), left_boundary=line(0, 40), right_boundary=line(0, 40), successors=["J"])
    mb.add_lane("J", centerline=line(40, 60), left_boundary=line(40, 60), right_boundary=line(40, 60),
                predecessors=["A"], successors=["E"], is_intersection=True)
    mb.add_lane("E", centerline=line(60, 200), left_boundary=line(60, 200), right_boundary=line(60, 200),
                predecessors=["J"])
    mb.add_traffic_light_lane("S1", "A")
    vm = mb.build(MapMeta(map_id="m", frame="m/map", source_type="t", licence="x", provenance=""))
    log = make_log(make_tracks(straight_track("v", 0, 10, 0, 0)))
    log.traffic_lights = TrafficLightStates(
        log_id=np.array(["L"], dtype=object), timestamp_ns=np.array([5 * NS]), signal_id=np.array(["S1"], dtype=object),
        lane_ids=np.array([["A"], None], dtype=object)[:1], state=np.array(["go"], dtype=object),
        source_state=np.array(["green"], dtype=object))
    xs = np.array([20.0, 50.0, 150.0])
    got = _tl_states(log, vm, xs, np.zeros(3), np.zeros(3), np.full(3, 5 * NS), EventsConfig())
    assert list(got) == ["go", "go", ""]

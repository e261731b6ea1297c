"""Caps, intersection-disjoint splits and the leakage check (property-based where it matters)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rotr_data.errors import ConfigError
from rotr_data.mining.schema import EVENTS
from rotr_data.splitting.assign import assign_splits, cap_events
from rotr_data.splitting.config import SplitConfig
from rotr_data.splitting.leakage import check_events
from rotr_data.splitting.subset import best_subset

NS = 1_000_000_000


def synth_events(sizes: list[int], *, logs_per_inter: int = 1, seed: int = 0) -> pa.Table:
    """Events: intersection k gets sizes[k] events spread over `logs_per_inter` logs, 10 s apart."""
    rows = []
    for k, n in enumerate(sizes):
        for j in range(n):
            log = f"log{(k * logs_per_inter + j % logs_per_inter)}"
            rows.append({
                "event_id": f"{seed:02d}{k:05d}{j:09d}", "log_id": log, "map_id": "m", "intersection_id": f"m/I{k}",
                "split": "", "t0_ns": (j * 10 + 3600 * (j % 24)) * NS, "track_id": f"t{j}", "object_class": "vehicle",
                "distance_m": 1.0, "speed_mps": 5.0, "accel_mps2": 0.0, "accel_lon_mps2": 0.0, "maneuver": "straight",
                "n_agents": 3,
                "tl_state": "", "licence": "CC0",
            })
    if not rows:
        return EVENTS.schema.empty_table()
    return EVENTS.conform(pa.Table.from_pylist(rows), source="test")


def by_inter(t: pa.Table) -> dict[str, str]:
    out: dict[str, str] = {}
    for i, s in zip(t.column("intersection_id").to_pylist(), t.column("split").to_pylist()):
        out.setdefault(i, s)
    return out


sizes_st = st.lists(st.integers(min_value=1, max_value=40), min_size=2, max_size=9)


@settings(max_examples=60, deadline=None)
@given(sizes=sizes_st, frac=st.floats(min_value=0.05, max_value=0.6), seed=st.integers(0, 5))
def test_split_invariants(sizes: list[int], frac: float, seed: int) -> None:
    ev = synth_events(sizes)
    cfg = SplitConfig(seed=seed, test_fraction=frac, tolerance=0.99)
    res = assign_splits(ev, cfg)
    # Disjoint: every intersection has exactly one split.
    pairs = set(zip(res.events.column("intersection_id").to_pylist(), res.events.column("split").to_pylist()))
    assert len(pairs) == len(sizes)
    # Best achievable with whole intersections.
    n_test = res.report["events"]["test"]
    target = round(frac * sum(sizes))
    # Best over proper subsets (a fresh split keeps both a test and a train set).
    best = min(abs(sum(c) - target) for r in range(1, len(sizes)) for c in itertools.combinations(sizes, r))
    assert abs(n_test - target) == best
    # Same seed, same split.
    again = assign_splits(ev, cfg)
    assert by_inter(again.events) == by_inter(res.events)


@settings(max_examples=40, deadline=None)
@given(sizes=st.lists(st.integers(min_value=1, max_value=60), min_size=1, max_size=6), cap=st.integers(1, 30))
def test_cap_holds_and_is_deterministic(sizes: list[int], cap: int) -> None:
    ev = synth_events(sizes, logs_per_inter=3)
    kept, n_capped = cap_events(ev, SplitConfig(cap=cap))
    counts: dict[str, int] = {}
    for i in kept.column("intersection_id").to_pylist():
        counts[i] = counts.get(i, 0) + 1
    assert all(c <= cap for c in counts.values())
    assert all(counts[f"m/I{k}"] == min(n, cap) for k, n in enumerate(sizes))
    assert n_capped == sum(max(0, n - cap) for n in sizes)
    again, _ = cap_events(ev, SplitConfig(cap=cap))
    assert again.column("event_id").to_pylist() == kept.column("event_id").to_pylist()


def test_cap_is_stratified_over_logs() -> None:
    ev = synth_events([300], logs_per_inter=3)
    same_hour = pa.array([j * 10 * NS for j in range(300)], pa.int64())
    ev = ev.set_column(ev.schema.get_field_index("t0_ns"), "t0_ns", same_hour)
    kept, _ = cap_events(ev, SplitConfig(cap=30))
    logs = kept.column("log_id").to_pylist()
    assert sorted({lg: logs.count(lg) for lg in set(logs)}.values()) == [10, 10, 10]


@settings(max_examples=30, deadline=None)
@given(sizes=sizes_st, extra=st.lists(st.integers(1, 40), min_size=1, max_size=3), seed=st.integers(0, 3))
def test_registry_keeps_assignments_when_data_is_added(sizes: list[int], extra: list[int], seed: int) -> None:
    cfg = SplitConfig(seed=seed, tolerance=0.99)
    first = assign_splits(synth_events(sizes), cfg)
    grown = synth_events(sizes + extra)
    second = assign_splits(grown, cfg, registry=first.registry)
    old = by_inter(first.events)
    new = by_inter(second.events)
    assert all(new[i] == s for i, s in old.items())
    assert set(new) == {f"m/I{k}" for k in range(len(sizes) + len(extra))}


def test_registry_balances_only_the_gap() -> None:
    cfg = SplitConfig(test_fraction=0.5, tolerance=0.99)
    first = assign_splits(synth_events([10, 10]), cfg)
    # Adding two intersections of 10: the gap is 20 * 0.5 - 10 = 10 more test events -> exactly one of them.
    second = assign_splits(synth_events([10, 10, 10, 10]), cfg, registry=first.registry)
    assert second.report["events"]["test"] == 20


def test_pinned_and_val_and_group_by_log() -> None:
    ev = synth_events([10, 20, 30, 40, 50, 60])
    res = assign_splits(ev, SplitConfig(test_intersections=("m/I5",), test_fraction=0.3, val_fraction=0.2,
                                        tolerance=0.99))
    s = by_inter(res.events)
    assert s["m/I5"] == "test"
    # Test target 63: the pinned 60 plus nothing (the next unit, 10, would overshoot more). Val target 42 -> 40.
    assert res.report["events"]["test"] == 60 and res.report["events"]["val"] == 40
    with pytest.raises(ConfigError, match="unknown intersection"):
        assign_splits(ev, SplitConfig(test_intersections=("m/nope",)))
    # Two intersections share log0 when grouping by log: they must land together.
    shared = synth_events([10, 10, 10, 10, 10], logs_per_inter=1)
    ids = shared.column("log_id").to_pylist()
    ids = ["log0" if lg == "log1" else lg for lg in ids]
    shared = shared.set_column(shared.schema.get_field_index("log_id"), "log_id", pa.array(ids))
    grouped = assign_splits(shared, SplitConfig(group_by="log", test_fraction=0.4, tolerance=0.99))
    g = by_inter(grouped.events)
    assert g["m/I0"] == g["m/I1"]
    assert check_events(grouped.events, window_ns=round(7.5 * NS)).counts["train_heldout_overlapping_pairs"] == 0


def test_warns_when_far_from_target() -> None:
    with pytest.warns(UserWarning, match="test fraction 0.500"):  # an empty test set is never chosen
        assign_splits(synth_events([50, 50]), SplitConfig(test_fraction=0.2, tolerance=0.05))


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"test_fraction": 1.2}, "test_fraction"), ({"test_fraction": 0}, "test_fraction"), ({"cap": 0}, "cap"),
     ({"group_by": "city"}, "group_by"), ({"val_fraction": 0.9}, "val_fraction")],
)
def test_bad_split_config_names_field(kw: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        SplitConfig(**kw)


def test_best_subset_large_falls_back_but_stays_close() -> None:
    sizes = np.full(2000, 5000)
    chosen = best_subset(sizes, 1_260_000)
    assert abs(int(sizes[chosen].sum()) - 1_260_000) <= 5000


def test_leakage_check_catches_each_case() -> None:
    ev = assign_splits(synth_events([5, 5, 5, 5]), SplitConfig(test_fraction=0.25, tolerance=0.99)).events
    assert check_events(ev, window_ns=round(7.5 * NS)).ok
    # An intersection in two splits.
    split = ev.column("split").to_pylist()
    k = split.index("test")
    bad = ev.set_column(ev.schema.get_field_index("split"), "split", pa.array(
        [("train" if i == k else s) for i, s in enumerate(split)]))
    rep = check_events(bad, window_ns=round(7.5 * NS))
    assert not rep.ok and "appears in splits" in rep.errors[0]
    # A repeated event id.
    dup = pa.concat_tables([ev, ev.slice(0, 1)])
    assert "repeat" in " ".join(check_events(dup, window_ns=round(7.5 * NS)).errors)
    # Shared log with overlapping windows: a warning, an error when strict.
    logs = ["log0"] * ev.num_rows
    t0 = [i * 5 * NS for i in range(ev.num_rows)]
    same = ev.set_column(ev.schema.get_field_index("log_id"), "log_id", pa.array(logs))
    same = same.set_column(same.schema.get_field_index("t0_ns"), "t0_ns", pa.array(t0, pa.int64()))
    rep = check_events(same, window_ns=round(7.5 * NS))
    assert rep.ok and rep.warnings and rep.counts["train_heldout_overlapping_pairs"] > 0
    assert not check_events(same, window_ns=round(7.5 * NS), strict_logs=True).ok


def test_check_cli_on_built_dataset(tmp_path: Path) -> None:
    from rotr_data.canonical.io import write_table
    from rotr_data.splitting.leakage import check_dataset

    ev = assign_splits(synth_events([5, 5, 5, 5]), SplitConfig(test_fraction=0.25, tolerance=0.99)).events
    write_table(EVENTS, ev, tmp_path / "events.parquet")
    assert check_dataset(tmp_path).ok


def test_same_place_in_two_maps_is_one_unit(tmp_path: Path) -> None:
    """Per-log cropped maps (AV2) repeat a physical intersection under several map ids: keep them together."""
    from eventlib import square_map

    from rotr_data.canonical import write_map
    from rotr_data.splitting.places import same_place_groups

    # Maps a and b share frame "city/map"; a/I0 and b/I0 overlap; c is another frame at the same coordinates.
    for mid, centres in (("a", ((0.0, 0.0), (500.0, 0.0))), ("b", ((3.0, 0.0),)), ("c", ((0.0, 0.0),))):
        vm = square_map(mid, centres)
        vm.meta.frame = "city/map" if mid != "c" else "other/map"
        write_map(tmp_path / "canonical", vm)
    groups = same_place_groups(str(tmp_path), ["a", "b", "c"])
    assert groups == [["a/I0", "b/I0"]]
    rows = []
    for k, (iid, n) in enumerate((("a/I0", 10), ("b/I0", 10), ("a/I1", 10), ("c/I0", 10))):
        rows += [{**synth_events([1]).to_pylist()[0], "event_id": f"{k}-{j}", "intersection_id": iid,
                  "map_id": iid.split("/")[0]} for j in range(n)]
    ev = EVENTS.conform(pa.Table.from_pylist(rows), source="test")
    for seed in range(6):
        res = assign_splits(ev, SplitConfig(seed=seed, test_fraction=0.25, tolerance=0.99), same_place=groups)
        s = by_inter(res.events)
        assert s["a/I0"] == s["b/I0"]
        assert check_events(res.events, window_ns=round(7.5 * NS), same_place=groups).counts[
            "same_place_groups_in_several_splits"] == 0
    split = ["test" if i == "a/I0" else "train" for i in ev.column("intersection_id").to_pylist()]
    bad = ev.set_column(ev.schema.get_field_index("split"), "split", pa.array(split))
    rep = check_events(bad, window_ns=round(7.5 * NS), same_place=groups)
    assert not rep.ok and "one place" in rep.errors[0]


def test_stratified_split_puts_every_control_type_in_train_val_and_test() -> None:
    rng = np.random.default_rng(3)
    sizes = rng.integers(5, 60, size=80).tolist()
    ev = synth_events(sizes)
    inters = sorted(set(ev.column("intersection_id").to_pylist()))
    size_of = {f"m/I{k}": n for k, n in enumerate(sizes)}
    kinds = ["signalized", "priority", "all_way_stop", "uncontrolled"]
    # Skewed on purpose: without strata, a split by event counts can miss a rare kind entirely.
    stratum = {i: kinds[0] if k % 10 < 6 else kinds[1 + k % 3] for k, i in enumerate(inters)}
    cfg = SplitConfig(test_fraction=0.15, val_fraction=0.1, stratify_by=("control",))
    res = assign_splits(ev, cfg, stratum_of=stratum)
    split_of = by_inter(res.events)
    n = ev.num_rows
    for kind in kinds:
        members = [i for i in inters if stratum[i] == kind]
        got = {split_of[i] for i in members}
        assert got == {"train", "val", "test"}, (kind, got)
        member_sizes = np.array([size_of[i] for i in members])
        test_kind = sum(size_of[i] for i in members if split_of[i] == "test")
        # Each stratum gets the closest achievable share of its own events (the best non-trivial subset).
        best = member_sizes[best_subset(member_sizes, round(0.15 * member_sizes.sum()), proper=True)].sum()
        assert test_kind == best, kind
    assert set(res.report["strata"]) == set(kinds)
    assert abs(res.report["events"]["test"] / n - 0.15) < 0.03
    # The same call without strata is the plain subset-sum split (behaviour unchanged).
    plain = assign_splits(ev, SplitConfig(test_fraction=0.15, val_fraction=0.1))
    assert plain.report["strata"] == {}


def test_stratify_by_rejects_unknown_keys() -> None:
    with pytest.raises(ConfigError, match="stratify_by"):
        SplitConfig(stratify_by=("weather",))
    with pytest.raises(ConfigError, match="stratify_by"):
        SplitConfig.from_dict({"stratify_by": "control"})

# ------------------------------------------------------------------ subset-sum at scale (best_subset methods)
def _brute_best(sizes: list[int], target: int, proper: bool) -> tuple[int, int]:
    """(smallest error, smallest sum with that error) over every subset (proper: neither empty nor all)."""
    k = len(sizes)
    best: tuple[int, int] | None = None
    for r in range(k + 1):
        if proper and k >= 2 and r in (0, k):
            continue
        for c in itertools.combinations(sizes, r):
            cand = (abs(sum(c) - target), sum(c))
            best = cand if best is None or cand < best else best
    assert best is not None
    return best


@settings(max_examples=150, deadline=None)
@given(sizes=st.lists(st.integers(min_value=1, max_value=80), min_size=1, max_size=11),
       target=st.integers(min_value=-10, max_value=500), proper=st.booleans(), seed=st.integers(0, 10**6))
def test_best_subset_is_the_exact_optimum_on_small_cases(sizes: list[int], target: int, proper: bool,
                                                         seed: int) -> None:
    order = np.random.default_rng(seed).permutation(len(sizes))
    info: dict = {}
    chosen = best_subset(np.array(sizes), target, order=order, proper=proper, info=info)
    got = int(np.array(sizes)[chosen].sum()) if len(chosen) else 0
    assert len(set(chosen.tolist())) == len(chosen)
    if target <= 0 and not (proper and len(sizes) >= 2):
        assert len(chosen) == 0
        return
    err, smallest = _brute_best(sizes, target, proper)
    assert (abs(got - target), got) == (err, smallest)  # exact, ties to the smaller sum
    if proper and len(sizes) >= 2:
        assert 0 < len(chosen) < len(sizes)
    assert info["method"] == "exact_dp" and info["sum"] == got and info["gap"] == err


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(min_value=1, max_value=80), min_size=2, max_size=10),
       frac=st.floats(min_value=0.0, max_value=1.2), proper=st.booleans())
def test_fallback_records_its_name_gap_and_a_valid_lower_bound(sizes: list[int], frac: float, proper: bool) -> None:
    import rotr_data.splitting.subset as split_mod

    target = max(1, round(frac * sum(sizes)))
    old = split_mod.DP_MAX_WORK
    split_mod.DP_MAX_WORK = 0  # every DP gives up after its first step
    try:
        info: dict = {}
        chosen = best_subset(np.array(sizes), target, proper=proper, info=info)
    finally:
        split_mod.DP_MAX_WORK = old
    got = int(np.array(sizes)[chosen].sum()) if len(chosen) else 0
    assert info["method"] == "greedy_neighbourhood_dp"
    assert info["sum"] == got and info["gap"] == abs(got - target) <= info["greedy_gap"]
    err, _ = _brute_best(sizes, target, proper)
    assert info["gap_lower_bound"] <= err <= info["gap"]  # the bound is a proven one
    assert info["proven_optimal"] == (info["gap"] <= info["gap_lower_bound"])
    if proper:
        assert 0 < len(chosen) < len(sizes)


def _skewed(units: int, events: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = rng.lognormal(0.0, 1.5, units)
    sizes = np.minimum(np.maximum(1, np.floor(w / w.sum() * events)), 5000).astype(np.int64)
    return sizes


def test_best_subset_is_exact_at_ten_thousand_intersections_and_a_million_events() -> None:
    sizes = _skewed(10_000, 1_000_000, 0)
    assert len(sizes) == 10_000 and 0.95e6 < sizes.sum() <= 1e6
    target = round(0.126 * int(sizes.sum()))
    info: dict = {}
    chosen = best_subset(sizes, target, order=np.random.default_rng(1).permutation(len(sizes)), proper=True,
                         info=info)
    assert info["method"] == "exact_dp" and info["gap"] == 0 and int(sizes[chosen].sum()) == target


def test_fallback_past_the_dp_budget_refines_the_greedy_subset() -> None:
    # 20,000 units of 3000-5000 events: 80 M events, over the DP's memory budget. Greedy alone misses.
    sizes = np.random.default_rng(0).integers(3000, 5001, 20_000)
    target = round(0.126 * int(sizes.sum()))
    info: dict = {}
    chosen = best_subset(sizes, target, proper=True, info=info)
    assert info["method"] == "greedy_neighbourhood_dp"
    assert info["gap"] == abs(int(sizes[chosen].sum()) - target) <= info["greedy_gap"]
    assert info["gap"] <= 10 and len(set(chosen.tolist())) == len(chosen)


def test_split_report_records_the_subset_sum_method() -> None:
    res = assign_splits(synth_events([5, 8, 13, 21, 34, 3]), SplitConfig(test_fraction=0.2, val_fraction=0.1,
                                                                         tolerance=0.99))
    ss = res.report["subset_sum"]
    assert ss["method"] == "exact_dp"
    assert [r["split"] for r in ss["runs"]] == ["test", "val"]
    assert ss["runs"][0]["sum"] == res.report["events"]["test"] and ss["runs"][0]["units"] == 6
    assert ss["runs"][1]["sum"] == res.report["events"]["val"]

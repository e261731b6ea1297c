"""Columnar cap and leakage checks: equal to the former per-group loops (kept here as the references) on
random tables, and they never build Python lists of the dataset's columns."""

from __future__ import annotations

import re

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rotr_data.mining.config import NS
from rotr_data.mining.schema import EVENTS
from rotr_data.splitting.assign import _hash_uniform, cap_events
from rotr_data.splitting.config import SplitConfig
from rotr_data.splitting.leakage import CheckReport, check_events

# ------------------------------------------------------------------------------- references (former code)

def _cap_reference(events: pa.Table, cfg: SplitConfig) -> tuple[pa.Table, int]:
    """Keep at most ``cfg.cap`` events per intersection; returns (kept events, number capped)."""
    n = events.num_rows
    if n == 0:
        return events, 0
    inter = np.asarray(events.column("intersection_id").to_pylist(), dtype=object)
    log = np.asarray(events.column("log_id").to_pylist(), dtype=object)
    hour = (events.column("t0_ns").to_numpy() // (3600 * 10**9)) % 24
    eids = events.column("event_id").to_pylist()
    h = _hash_uniform(cfg.seed, eids)
    keep = np.zeros(n, dtype=bool)
    uniq, inv = np.unique(inter.astype(str), return_inverse=True)
    for gi in range(len(uniq)):
        rows = np.flatnonzero(inv == gi)
        if len(rows) <= cfg.cap:
            keep[rows] = True
            continue
        strata = np.char.add(np.char.add(log[rows].astype(str), "|"), hour[rows].astype(str))
        su, sinv = np.unique(strata, return_inverse=True)
        sizes = np.bincount(sinv, minlength=len(su))
        quota = sizes * cfg.cap / len(rows)
        alloc = np.floor(quota).astype(np.int64)
        rest = cfg.cap - int(alloc.sum())
        # Largest remainder, ties by stratum name (sorted by np.unique), so allocation is deterministic.
        frac_order = np.lexsort((np.arange(len(su)), -(quota - alloc)))
        alloc[frac_order[:rest]] += 1
        for si in range(len(su)):
            srows = rows[sinv == si]
            pick = srows[np.argsort(h[srows], kind="stable")[: alloc[si]]]
            keep[pick] = True
    return events.filter(pa.array(keep)), int(n - keep.sum())



def _check_reference(
    events: pa.Table, *, window_ns: int, strict_logs: bool = False, same_place: list[list[str]] | None = None
) -> CheckReport:
    """Run every leakage check on a split events table. ``window_ns`` is history + future; ``same_place``
    lists groups of intersection ids (of different maps) that are one physical place."""
    rep = CheckReport()
    inter = np.asarray(events.column("intersection_id").to_pylist(), dtype=object).astype(str)
    split = np.asarray(events.column("split").to_pylist(), dtype=object).astype(str)
    eid = np.asarray(events.column("event_id").to_pylist(), dtype=object).astype(str)
    log = np.asarray(events.column("log_id").to_pylist(), dtype=object).astype(str)
    t0 = events.column("t0_ns").to_numpy()
    rep.counts["events"] = len(eid)
    unassigned = int((split == "").sum())
    if unassigned:
        rep.errors.append(f"{unassigned} events have no split (run the split stage)")
    per_inter: dict[str, set[str]] = {}
    for i, s in set(zip(inter.tolist(), split.tolist())):
        per_inter.setdefault(i, set()).add(s)
    multi = {i: s for i, s in per_inter.items() if len(s) > 1}
    rep.counts["intersections_in_several_splits"] = len(multi)
    for i, s in sorted(multi.items())[:10]:
        rep.errors.append(f"intersection {i} appears in splits {sorted(s)}")
    split_of = {i: next(iter(ss)) for i, ss in per_inter.items() if len(ss) == 1}
    crossing = [g for g in (same_place or []) if len({split_of.get(i) for i in g if i in split_of}) > 1]
    rep.counts["same_place_groups_in_several_splits"] = len(crossing)
    for g in crossing[:10]:
        rep.errors.append(f"intersections {sorted(g)} are one place (their polygons overlap in a common frame) but "
                          "are in different splits")
    u, c = np.unique(eid, return_counts=True)
    dups = u[c > 1]
    rep.counts["repeated_event_ids"] = len(dups)
    if len(dups):
        rep.errors.append(f"{len(dups)} event_id(s) repeat, e.g. {list(dups[:5])}")
    overlaps = 0
    logs_affected = 0
    for lg in np.unique(log):
        m = log == lg
        tr = np.sort(t0[m & (split == "train")])
        held = t0[m & (split != "train") & (split != "")]
        if len(tr) == 0 or len(held) == 0:
            continue
        # Inclusive: windows [t0 - history, t0 + future] whose t0 differ by exactly the window length share
        # their end sample (adjacent windows of one log), which is an overlap too.
        lo = np.searchsorted(tr, held - window_ns, side="left")
        hi = np.searchsorted(tr, held + window_ns, side="right")
        k = int((hi - lo).sum())
        if k:
            overlaps += k
            logs_affected += 1
    rep.add_window_overlaps(overlaps, logs_affected, strict_logs=strict_logs)
    return rep




# ------------------------------------------------------------------------------- random tables


def _events(rng: np.random.Generator, n: int, n_inter: int, n_logs: int, *, dup: int = 0) -> pa.Table:
    inter = rng.integers(0, n_inter, n)
    # A few heavy intersections, so that the cap binds on some and not on others.
    inter[: n // 3] = rng.integers(0, max(1, n_inter // 4), n // 3)
    log = rng.integers(0, n_logs, n)
    t0 = (rng.integers(0, 36 * 3600, n) * NS + rng.integers(0, 10, n) * 750_000_000).astype(np.int64)
    eids = [f"e{k:07d}" for k in range(n)]
    for k in range(min(dup, n - 1)):
        eids[n - 1 - k] = eids[k]
    splits = np.array(["train", "val", "test", ""])[rng.choice(4, n_inter, p=[0.7, 0.1, 0.15, 0.05])][inter]
    flip = rng.random(n) < 0.01  # some intersections end up in two splits
    splits = np.where(flip, "test", splits)
    cols = {
        "event_id": eids, "log_id": [f"log{x}" for x in log], "map_id": ["m"] * n,
        "intersection_id": [f"m/I{x:03d}" for x in inter], "split": splits.tolist(), "t0_ns": t0,
        "track_id": ["t"] * n, "object_class": ["vehicle"] * n, "distance_m": np.ones(n), "speed_mps": np.ones(n),
        "accel_mps2": np.zeros(n), "accel_lon_mps2": np.zeros(n), "maneuver": ["straight"] * n,
        "n_agents": np.ones(n, np.int64), "tl_state": [""] * n, "licence": ["CC0"] * n,
    }
    return EVENTS.conform(pa.table(cols), source="test")


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 3000), n_inter=st.integers(1, 60), n_logs=st.integers(1, 30),
       cap=st.integers(1, 200), split_seed=st.integers(0, 5))
def test_cap_equals_the_former_loop(seed: int, n: int, n_inter: int, n_logs: int, cap: int, split_seed: int) -> None:
    ev = _events(np.random.default_rng(seed), n, n_inter, n_logs)
    cfg = SplitConfig(cap=cap, seed=split_seed)
    got, n_got = cap_events(ev, cfg)
    ref, n_ref = _cap_reference(ev, cfg)
    assert n_got == n_ref
    assert got.column("event_id").to_pylist() == ref.column("event_id").to_pylist()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(0, 3000), n_inter=st.integers(1, 60), n_logs=st.integers(1, 30),
       dup=st.integers(0, 3), strict=st.booleans())
def test_check_equals_the_former_loop(seed: int, n: int, n_inter: int, n_logs: int, dup: int, strict: bool) -> None:
    rng = np.random.default_rng(seed)
    ev = _events(rng, n, n_inter, n_logs, dup=dup)
    ids = sorted(set(ev.column("intersection_id").to_pylist()))
    groups = [[str(x) for x in rng.choice(ids, 2, replace=False)] for _ in range(3)] if len(ids) >= 2 else []
    groups.append(["m/I999", ids[0]] if ids else ["m/I999"])  # an id that has no events
    for window_ns in (round(7.5 * NS), 3600 * NS):
        got = check_events(ev, window_ns=window_ns, strict_logs=strict, same_place=groups)
        ref = _check_reference(ev, window_ns=window_ns, strict_logs=strict, same_place=groups)
        # The former message printed numpy scalars (np.str_('e1')); the columnar one prints plain strings.
        ref_errors = [re.sub(r"np\.str_\(('[^']*')\)", r"\1", e) for e in ref.errors]
        assert (got.counts, got.errors, got.warnings) == (ref.counts, ref_errors, ref.warnings)


def test_adjacent_windows_of_one_log_overlap() -> None:
    """Inclusive bounds: held-out t0 exactly one window after a train t0 of the same log is an overlap; the
    same times in another log are not."""
    rng = np.random.default_rng(0)
    ev = _events(rng, 2, 2, 1)
    w = round(7.5 * NS)
    ev = ev.set_column(ev.schema.get_field_index("t0_ns"), "t0_ns", pa.array([0, w], pa.int64()))
    ev = ev.set_column(ev.schema.get_field_index("split"), "split", pa.array(["train", "test"]))
    ev = ev.set_column(ev.schema.get_field_index("intersection_id"), "intersection_id", pa.array(["m/A", "m/B"]))
    assert check_events(ev, window_ns=w).counts["train_heldout_overlapping_pairs"] == 1
    other = ev.set_column(ev.schema.get_field_index("log_id"), "log_id", pa.array(["log0", "log1"]))
    assert check_events(other, window_ns=w).counts["train_heldout_overlapping_pairs"] == 0
    assert check_events(ev, window_ns=w - 1).counts["train_heldout_overlapping_pairs"] == 0


def test_only_capped_intersections_are_hashed(monkeypatch: pytest.MonkeyPatch) -> None:
    """The per-event hash (the one Python-level step of the cap) runs on the events of capped intersections
    only, and not at all when nothing is capped."""
    import rotr_data.splitting.assign as S

    ev = _events(np.random.default_rng(1), 2000, 40, 10)
    calls: list[int] = []

    def spy(seed: int, keys: list[str]) -> np.ndarray:
        calls.append(len(keys))
        return _hash_uniform(seed, keys)

    monkeypatch.setattr(S, "_hash_uniform", spy)
    cap_events(ev, SplitConfig(cap=100_000))
    assert calls == []
    counts = np.unique(ev.column("intersection_id").to_numpy(zero_copy_only=False), return_counts=True)[1]
    kept, n_capped = cap_events(ev, SplitConfig(cap=40))
    assert n_capped == int(np.maximum(counts - 40, 0).sum())
    assert calls == [int(counts[counts > 40].sum())]
    assert isinstance(check_events(kept, window_ns=1), CheckReport)

"""Leakage checks of a split dataset (``rotr-data check DIR``; the split stage runs them too).

Errors:

* an intersection appears in two splits;
* one place (intersections of different maps whose polygons overlap in a common CRS or declared frame,
  e.g. one junction in two versions of a map) is in two splits;
* an event_id repeats.

Warning (error with ``strict_logs``):

* a train event and a test (or val) event come from the same log and their windows
  [t0 - history, t0 + future] overlap in time, bounds included (adjacent windows share their end
  sample): the scene was seen in training. ``group_by: log``
  in the split config avoids it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from rotr_data.canonical.io import read_table
from rotr_data.columnar import sorted_codes
from rotr_data.errors import InputError
from rotr_data.manifest import has_manifest, read_manifest
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.schema import EVENTS
from rotr_data.splitting.places import same_place_groups


@dataclass
class CheckReport:
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.errors

    def add_window_overlaps(self, overlaps: int, logs_affected: int, *, strict_logs: bool) -> None:
        """Record the (train, held-out) pairs of one log whose windows overlap: counts, and a warning (an error
        with ``strict_logs``) when there are any."""
        self.counts["train_heldout_overlapping_pairs"] = overlaps
        self.counts["logs_with_overlap"] = logs_affected
        if overlaps:
            msg = (f"{overlaps} (train, held-out) event pairs in {logs_affected} log(s) share a log and overlapping "
                   "time windows; use split group_by: log to avoid it")
            (self.errors if strict_logs else self.warnings).append(msg)


def check_events(
    events: pa.Table, *, window_ns: int, strict_logs: bool = False, same_place: list[list[str]] | None = None
) -> CheckReport:
    """Run every leakage check on a split events table. ``window_ns`` is history + future; ``same_place``
    lists groups of intersection ids (of different maps) that are one physical place."""
    rep = CheckReport()
    # Columnar throughout: every string column becomes sorted dictionary codes; nothing is a Python list of
    # the dataset.
    inter, inter_names = sorted_codes(events.column("intersection_id"))
    split, split_names = sorted_codes(events.column("split"))
    log, _ = sorted_codes(events.column("log_id"))
    eid, eid_names = sorted_codes(events.column("event_id"))
    t0 = events.column("t0_ns").to_numpy()
    n = len(t0)
    rep.counts["events"] = n
    names = split_names.to_pylist()
    code_of = {s: k for k, s in enumerate(names)}
    empty = code_of.get("", -1)
    train = code_of.get("train", -1)
    unassigned = int((split == empty).sum())
    if unassigned:
        rep.errors.append(f"{unassigned} events have no split (run the split stage)")
    pairs = np.unique(inter * len(names) + split) if n else np.zeros(0, dtype=np.int64)
    p_inter, p_split = pairs // max(len(names), 1), pairs % max(len(names), 1)
    n_splits = np.bincount(p_inter, minlength=len(inter_names))
    multi = np.flatnonzero(n_splits > 1)
    rep.counts["intersections_in_several_splits"] = len(multi)
    for i in multi[:10]:
        rep.errors.append(f"intersection {inter_names[int(i)].as_py()} appears in splits "
                          f"{sorted(names[int(k)] for k in p_split[p_inter == i])}")
    crossing = []
    if same_place:
        one = n_splits == 1
        only = np.full(len(inter_names), -1, dtype=np.int64)
        only[p_inter[one[p_inter]]] = p_split[one[p_inter]]
        idx = {v: k for k, v in enumerate(inter_names.to_pylist())}
        for grp in same_place:
            got = {int(only[idx[i]]) for i in grp if i in idx and only[idx[i]] >= 0}
            if len(got) > 1:
                crossing.append(grp)
    rep.counts["same_place_groups_in_several_splits"] = len(crossing)
    for grp in crossing[:10]:
        rep.errors.append(f"intersections {sorted(grp)} are one place (their polygons overlap in a common frame) "
                          "but are in different splits")
    dup_codes = np.flatnonzero(np.bincount(eid, minlength=len(eid_names)) > 1)
    rep.counts["repeated_event_ids"] = len(dup_codes)
    if len(dup_codes):
        rep.errors.append(f"{len(dup_codes)} event_id(s) repeat, e.g. "
                          f"{eid_names.take(pa.array(dup_codes[:5])).to_pylist()}")
    # Train windows near each held-out window of the same log. Times are replaced by their dense rank among
    # every bound, so (log, time) packs into one sortable int64 key.
    is_train = split == train
    is_held = (split != train) & (split != empty)
    overlaps = logs_affected = 0
    if is_train.any() and is_held.any():
        tr_t, tr_log = t0[is_train], log[is_train]
        h_t, h_log = t0[is_held], log[is_held]
        allv = np.unique(np.concatenate([tr_t, h_t - window_ns, h_t + window_ns]))
        width = len(allv) + 1
        tr_key = np.sort(tr_log * width + np.searchsorted(allv, tr_t))
        # Inclusive: windows [t0 - history, t0 + future] whose t0 differ by exactly the window length share
        # their end sample (adjacent windows of one log), which is an overlap too.
        lo = np.searchsorted(tr_key, h_log * width + np.searchsorted(allv, h_t - window_ns), side="left")
        hi = np.searchsorted(tr_key, h_log * width + np.searchsorted(allv, h_t + window_ns), side="right")
        k = hi - lo
        overlaps = int(k.sum())
        logs_affected = len(np.unique(h_log[k > 0]))
    rep.add_window_overlaps(overlaps, logs_affected, strict_logs=strict_logs)
    return rep


def check_dataset(dataset_dir: Path, *, strict_logs: bool = False, window_s: float | None = None) -> CheckReport:
    """Check ``DIR/events.parquet``. ``window_s`` (history + future) defaults to the dataset's own events
    config from ``manifest.json`` (7.5 s, the paper's, when there is none)."""
    p = Path(dataset_dir) / "events.parquet"
    if not p.exists():
        raise InputError(f"{dataset_dir}: no events.parquet (run `rotr-data build` or `rotr-data split` first)")
    if window_s is None:

        ev_entry = read_manifest(dataset_dir).stages.events if has_manifest(dataset_dir) else None
        ecfg = (ev_entry.config if ev_entry else None) or EventsConfig()
        window_s = ecfg.history_s + ecfg.future_s
    events = read_table(EVENTS, p)
    same = same_place_groups(str(dataset_dir), events.column("map_id").to_pylist())
    return check_events(events, window_ns=round(window_s * NS), strict_logs=strict_logs, same_place=same)

"""Leakage checks of a split dataset (``rotr-data check DIR``).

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
from rotr_data.stages.events import EVENTS, NS


@dataclass
class CheckReport:
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.errors


def check_events(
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
    rep.counts["train_heldout_overlapping_pairs"] = overlaps
    rep.counts["logs_with_overlap"] = logs_affected
    if overlaps:
        msg = (f"{overlaps} (train, held-out) event pairs in {logs_affected} log(s) share a log and overlapping "
               "time windows; use split group_by: log to avoid it")
        (rep.errors if strict_logs else rep.warnings).append(msg)
    return rep


def check_dataset(dataset_dir: Path, *, strict_logs: bool = False, window_s: float | None = None) -> CheckReport:
    """Check ``DIR/events.parquet``. ``window_s`` (history + future) defaults to the dataset's own events
    config from ``manifest.json`` (7.5 s, the paper's, when there is none)."""
    from rotr_data.errors import InputError

    p = Path(dataset_dir) / "events.parquet"
    if not p.exists():
        raise InputError(f"{dataset_dir}: no events.parquet (run `rotr-data build` or `rotr-data split` first)")
    if window_s is None:
        from rotr_data.canonical.io import read_json
        from rotr_data.stages.events import EventsConfig

        m = Path(dataset_dir) / "manifest.json"
        cfg = (read_json(m).get("stages", {}).get("events") or {}).get("config") if m.exists() else None
        ecfg = EventsConfig.from_dict(cfg, where=str(m)) if cfg else EventsConfig()
        window_s = ecfg.history_s + ecfg.future_s
    from rotr_data.stages.split import same_place_groups

    events = read_table(EVENTS, p)
    same = same_place_groups(str(dataset_dir), events.column("map_id").to_pylist())
    return check_events(events, window_ns=round(window_s * NS), strict_logs=strict_logs, same_place=same)

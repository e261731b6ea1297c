"""Row-level quarantine shared by every adapter.

Adapters build a :class:`Tracks` in input order, with ``object_class == ""`` for labels they do not
recognise, then call :func:`quarantine_tracks`. Each bad row is moved to the ``rejects`` table with its
reason; the first matching reason wins, in this order: unknown class, non-finite, zero-size box,
duplicate (timestamp, track), out-of-order timestamp.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.containers import Tracks, full_object
from rotr_data.canonical.enums import RejectReason
from rotr_data.canonical.tables import REJECTS

_FINITE_COLUMNS = ("x_m", "y_m", "yaw_rad", "length_m", "width_m")
_FINITE_OR_NAN_COLUMNS = ("vx_mps", "vy_mps", "ax_mps2", "ay_mps2", "z_m", "height_m")
"""NaN means unknown in these columns; only +-inf is an error."""


@dataclass
class Rejects:
    """Accumulates quarantined rows (struct-of-lists) for the ``rejects`` table."""

    log_id: str
    rows: dict[str, list] = field(
        default_factory=lambda: {f.name: [] for f in REJECTS.fields}
    )

    def add(
        self,
        *,
        table: str,
        reason: RejectReason,
        detail: str,
        source: str,
        record: str,
        timestamp_ns: int | None = None,
        track_id: str | None = None,
    ) -> None:
        r = self.rows
        r["log_id"].append(self.log_id)
        r["table"].append(table)
        r["reason"].append(reason.value)
        r["detail"].append(detail)
        r["source"].append(source)
        r["record"].append(record)
        r["timestamp_ns"].append(timestamp_ns)
        r["track_id"].append(track_id)

    def extend_columns(self, cols: dict[str, list]) -> None:
        for k, v in cols.items():
            self.rows[k].extend(v)

    def __len__(self) -> int:
        return len(self.rows["log_id"])

    def counts(self) -> dict[str, int]:
        return dict(sorted(Counter(self.rows["reason"]).items()))

    def to_arrow(self) -> pa.Table:
        return pa.Table.from_pydict(self.rows, schema=REJECTS.schema)


def _dense_rank(values: np.ndarray) -> np.ndarray:
    """Integer code per distinct value; equal values share a code. Ids (object arrays of str) are
    dictionary-encoded by pyarrow, which is much faster than sorting them as numpy strings. Integers (times)
    get their rank in sorted order, hashed by pyarrow with only the distinct values sorted: much faster than
    sorting every row (np.unique)."""
    if values.dtype == object:
        try:
            return pa.array(values, pa.string()).dictionary_encode().indices.to_numpy().astype(np.int64)
        except (pa.ArrowInvalid, pa.ArrowTypeError):  # not all str: fall back to numpy's string sort
            values = values.astype(str)
    if values.dtype.kind in "iu" and len(values):
        enc = pc.dictionary_encode(pa.array(values))
        rank = np.empty(len(enc.dictionary), dtype=np.int64)
        rank[np.argsort(enc.dictionary.to_numpy(), kind="stable")] = np.arange(len(rank))
        return rank[enc.indices.to_numpy()]
    _, inv = np.unique(values, return_inverse=True)
    return inv.astype(np.int64)


def _stable_argsort(codes: np.ndarray) -> np.ndarray:
    """Stable argsort of integer codes: radix sort (linear) when they fit 16 unsigned bits."""
    if len(codes) and int(codes.min()) >= 0 and int(codes.max()) < 1 << 16:
        return np.argsort(codes.astype(np.uint16), kind="stable")
    return np.argsort(codes, kind="stable")


def _mark_repeats(tid_all: np.ndarray, trank_all: np.ndarray, reason: np.ndarray,
                  surviving: Callable[[], np.ndarray], mark: Callable[[np.ndarray, RejectReason, str], None]) -> None:
    """Mark duplicate and out-of-order rows among those ``reason`` leaves unmarked. ``tid_all`` / ``trank_all``:
    track codes and time ranks of all rows; on a subset they still compare (and equate) like the subset's.
    ``surviving()``: the unmarked rows, in input order."""
    n = len(reason)
    # Duplicates: a (track, timestamp) pair already seen earlier in input order, whatever came between.
    alive = surviving()
    if len(alive) == 0:
        return
    tid, trank = tid_all[alive], trank_all[alive]
    pair = tid * (int(trank.max()) + 1) + trank
    _, first = np.unique(pair, return_index=True)
    dup = np.ones(len(alive), dtype=bool)
    dup[first] = False
    m = np.zeros(n, dtype=bool)
    m[alive[dup]] = True
    mark(m, RejectReason.DUPLICATE, "repeats an earlier (timestamp_ns, track_id) row")
    # Out of order: earlier than a previous surviving row of the same track, in input order.
    alive = surviving()
    if len(alive) == 0:
        return
    tid, trank = tid_all[alive], trank_all[alive]
    order = _stable_argsort(tid)  # by track, input order within a track
    g = tid[order]
    width = int(trank.max()) + 2
    key = g * width + trank[order] + 1
    # Running max of the earlier rows within the same track; the per-track offset keeps groups apart.
    start = np.r_[True, g[1:] != g[:-1]]
    prev = np.r_[0, key[:-1]]
    prev[start] = g[start] * width
    running = np.maximum.accumulate(prev)
    m = np.zeros(n, dtype=bool)
    m[alive[order[key < running]]] = True
    mark(m, RejectReason.OUT_OF_ORDER, "timestamp earlier than a previous row of the same track")


def _append_rejects(
    rejects: Rejects, tracks: Tracks, bad: np.ndarray, reasons: list[str], detail: np.ndarray, *, source: str,
    record: np.ndarray | None, input_order: np.ndarray | None,
) -> None:
    """Append the rows ``bad`` of ``tracks`` (in input order) to ``rejects`` with their reasons and details."""
    row = bad if input_order is None else np.asarray(input_order)[bad]
    rec = record[bad] if record is not None else np.char.add("row ", row.astype(str))
    rejects.extend_columns(
        {
            "log_id": [rejects.log_id] * len(bad),
            "table": ["tracks"] * len(bad),
            "reason": reasons,
            "detail": list(detail[bad]),
            "source": [source] * len(bad),
            "record": [str(r) for r in rec],
            "timestamp_ns": [int(t) for t in tracks.timestamp_ns[bad]],
            "track_id": [str(t) for t in tracks.track_id[bad]],
        }
    )


def quarantine_tracks(
    tracks: Tracks, rejects: Rejects, *, source: str, record: np.ndarray | None = None,
    track_codes: np.ndarray | None = None, input_order: np.ndarray | None = None,
) -> Tracks:
    """Return the valid rows of ``tracks`` and append the bad ones to ``rejects``.

    ``record`` optionally gives, per row, a locator string into the input (e.g. ``"msg 12 obj 3"``);
    the default is the input row index. ``track_codes`` optionally gives, per row, a non-negative integer
    equal between two rows exactly when their ``track_id`` is (adapters hold such codes already; otherwise
    the id strings are encoded here).

    ``input_order`` optionally gives, per row, its position in the input (a permutation of ``0..N-1``) when
    the rows come in another order, e.g. already in the canonical order the writer wants: the rules that say
    "earlier", the order rejects are appended in and the default locators then follow the input order, so
    the result is that of passing the rows in input order, with the valid rows kept in the given order.
    """
    n = len(tracks)
    if n == 0:
        return tracks
    reason = np.full(n, -1, dtype=np.int8)
    detail = full_object(n, "")
    codes = list(RejectReason)

    def mark(mask: np.ndarray, r: RejectReason, text: np.ndarray | str) -> None:
        sel = mask & (reason < 0)
        reason[sel] = codes.index(r)
        detail[sel] = text if isinstance(text, str) else text[sel]

    unknown = tracks.object_class == ""
    label_text = full_object(n, "")
    label_text[unknown] = np.char.add("label ", tracks.source_label[unknown].astype(str)).astype(object)
    mark(unknown, RejectReason.UNKNOWN_CLASS, label_text)
    for col in _FINITE_COLUMNS:
        v = getattr(tracks, col)
        mark(~np.isfinite(v), RejectReason.NON_FINITE, f"{col} is not finite")
    for col in _FINITE_OR_NAN_COLUMNS:
        v = getattr(tracks, col)
        mark(np.isinf(v), RejectReason.NON_FINITE, f"{col} is infinite")
    zero = ~(tracks.length_m > 0) | ~(tracks.width_m > 0)
    mark(zero & np.isfinite(tracks.length_m) & np.isfinite(tracks.width_m), RejectReason.ZERO_SIZE,
         "length_m or width_m <= 0")

    # Duplicates and out-of-order rows need the surviving rows of each track in input order: a stable sort by
    # track code. Track and time ranks are computed once for all rows; a subset of them still compares (and
    # equates) like ranks of the subset would.
    if input_order is None:
        def in_input_order(rows: np.ndarray) -> np.ndarray:
            return np.flatnonzero(rows)
    else:
        by_input = np.empty(n, dtype=np.int64)  # by_input[j]: the row that was input row j
        by_input[np.asarray(input_order)] = np.arange(n)

        def in_input_order(rows: np.ndarray) -> np.ndarray:
            return by_input[rows[by_input]]

    tid_all = _dense_rank(tracks.track_id) if track_codes is None else np.asarray(track_codes, dtype=np.int64)
    ts_all = tracks.timestamp_ns
    alive = in_input_order(reason < 0)
    if len(alive):
        tid = tid_all[alive]
        by_track = _stable_argsort(tid)
        g, t = tid[by_track], ts_all[alive][by_track]
        # Times strictly increasing within every track (the normal case): no (timestamp, track) pair repeats
        # and no row is earlier than a previous one of its track, so neither rule below can mark a row.
        if np.any((g[1:] == g[:-1]) & (t[1:] <= t[:-1])):
            _mark_repeats(tid_all, _dense_rank(ts_all), reason, lambda: in_input_order(reason < 0), mark)
    bad = in_input_order(reason >= 0)
    if len(bad):
        _append_rejects(rejects, tracks, bad, [codes[i].value for i in reason[bad]], detail, source=source,
                        record=record, input_order=input_order)
    return tracks.take(np.flatnonzero(reason < 0)) if len(bad) else tracks

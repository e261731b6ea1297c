"""Read the Autoware topics of an MCAP file into SoA batches with the embedded schemas.

Damaged files: every message that can be recovered is (complete chunks with a matching CRC, plus the
decodable prefix of a truncated zstd or lz4 chunk). The ``partial`` info dict says where reading failed
and how many messages were lost: exact where the summary's Statistics record or the file's own message
indexes say so, otherwise an estimate from each topic's message rate over the lost time span of the
truncated chunk (``lost_is_estimate: True``). Messages recorded after the point where a file is cut are
unknowable: the count is then a lower bound (``lost_is_lower_bound: True``, ``lost_after_cut:
"unknown"``) and the message says "at least". See :func:`_partial_info`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data.errors import InputError, PartialInputError
from rotr_data.ros2 import autoware as aw
from rotr_data.ros2.cdr import decode_batch
from rotr_data.ros2.mcapio import Scan, scan_mcap, stream_scan
from rotr_data.ros2.writer import AutowareTopics

KINDS = ("objects", "signals", "odometry")


@dataclass
class Undecodable:
    """A message whose bytes do not fit its schema."""

    topic: str
    index: int
    """Index of the message within its topic, in file order."""
    log_time_ns: int


@dataclass
class AutowareLog:
    """What :func:`read_autoware_mcap` returns.

    ``objects_index`` (N,) int64 gives, per decoded objects message, its index within the topic in file
    order (it skips undecodable messages); likewise ``signals_index``, ``odometry_index``.
    ``raw_labels`` (M,) uint8 are the classification values as stored (before name mapping).
    """

    path: Path
    layout: str
    """``"current"`` or ``"legacy"`` (from the objects schema package)."""
    objects: aw.ObjectsBatch
    objects_index: np.ndarray
    raw_labels: np.ndarray
    objects_codec: aw.ObjectsCodec
    signals: aw.SignalsBatch | None
    signals_index: np.ndarray
    odometry: aw.OdometryBatch | None
    odometry_index: np.ndarray
    attachments: list[tuple[str, int, str, bytes]]
    metadata: dict[str, dict[str, str]]
    undecodable: list[Undecodable] = field(default_factory=list)
    partial: dict[str, Any] | None = None
    topic_names: dict[str, str] = field(default_factory=dict)
    """``{"objects" | "signals" | "odometry": topic}`` as looked up."""


def _topic_list(scan: Scan) -> str:
    items = []
    for ch in sorted(scan.channels.values(), key=lambda c: c.topic):
        sch = scan.schemas.get(ch.schema_id)
        items.append(f"{ch.topic} [{sch.name if sch else '?'}]")
    return ", ".join(items) or "(none)"


def _decode_topic(kind: str, path: Path, scan: Scan, cid: int, batch_size: int) -> tuple[Any, np.ndarray, list]:
    ch = scan.channels[cid]
    sch = scan.schemas.get(ch.schema_id)
    if sch is None:
        raise InputError(f"{path}: channel {ch.topic!r} refers to schema id {ch.schema_id} which is not in the file")
    if sch.encoding != "ros2msg":
        raise InputError(
            f"{path}: topic {ch.topic!r} schema {sch.name!r} has encoding {sch.encoding!r}; only 'ros2msg' is "
            "supported (re-record with rosbag2 storage preset that embeds .msg definitions)"
        )
    if ch.message_encoding != "cdr":
        raise InputError(f"{path}: topic {ch.topic!r} message encoding {ch.message_encoding!r}, expected 'cdr'")
    try:
        text = sch.data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: topic {ch.topic!r}: schema {sch.name!r} is not UTF-8 text ({exc})") from None
    codec = aw.make_codec(kind, sch.name, text, source=f"{path}: topic {ch.topic!r}")
    msgs = [(t, d) for c, t, d in scan.messages if c == cid]
    parts, labels, index, bad = [], [], [], []
    for s in range(0, len(msgs), batch_size):
        chunk = msgs[s : s + batch_size]
        lvl, good = decode_batch(codec.plan, [d for _, d in chunk])
        out = codec.to_batch(lvl)
        if kind == "objects":
            out, raw = out
            labels.append(raw)
        parts.append(out)
        index.append(s + np.flatnonzero(good))
        bad.extend(Undecodable(ch.topic, s + int(i), chunk[int(i)][0]) for i in np.flatnonzero(~good))
    if not parts:
        lvl, _ = decode_batch(codec.plan, [])
        out = codec.to_batch(lvl)
        if kind == "objects":
            out, raw = out
            labels.append(raw)
        parts.append(out)
    batch_cls = {"objects": aw.ObjectsBatch, "signals": aw.SignalsBatch, "odometry": aw.OdometryBatch}[kind]
    batch = batch_cls.concat(parts)
    idx = np.concatenate(index) if index else np.zeros(0, dtype=np.int64)
    extra = (codec, np.concatenate(labels)) if kind == "objects" else None
    return (batch, extra), idx.astype(np.int64), bad


def _damaged_at(offset: int | None) -> str:
    """``damaged at byte offset N``, or only ``damaged`` where the offset is not known."""
    return "damaged" if offset is None else f"damaged at byte offset {offset}"


def _partial_info(scan: Scan, cids: dict[str, int]) -> dict[str, Any]:
    """Summarize a damaged scan: byte offset, recovered and lost counts, and how well the loss is known.

    * The summary's Statistics record (when it could be read) gives the exact per-channel counts.
    * Otherwise the message indexes after each damaged chunk give its exact loss.
    * A chunk that the end of the file cuts off has no index after it: its loss is estimated from each
      topic's message rate over the chunk's unrecovered time span. What was recorded *after* the cut is
      unknowable from the file: then ``messages_lost`` is only a lower bound (``lost_is_lower_bound``) and
      ``lost_after_cut`` says ``"unknown"``.
    """
    by_topic: dict[str, dict[str, Any]] = {}
    stats = scan.statistics_counts
    cut = scan.truncated_at is not None and not scan.data_complete
    exact = True
    lost_total = 0
    for cid in cids.values():
        times = np.array([t for c, t, _ in scan.messages if c == cid], dtype=np.int64)
        lost = 0
        if stats is not None and cid in stats:
            lost = max(int(stats[cid]) - len(times), 0)
        else:
            for loss in scan.losses:
                if loss.exact_lost is not None:
                    continue
                exact = False
                # Per-topic rate over what was recovered, applied to the chunk's unrecovered time span.
                if len(times) >= 2 and times[-1] > times[0]:
                    rate = (len(times) - 1) / (times[-1] - times[0])
                    last = max(int(times[-1]), loss.start_time)
                    lost += max(round(rate * (loss.end_time - last)), 0)
        by_topic[scan.channels[cid].topic] = {"recovered": len(times), "lost": lost}
        lost_total += lost
    if stats is None or not cids:
        lost_total += sum(loss.exact_lost or 0 for loss in scan.losses)
    lower_bound = cut and stats is None
    if stats is not None:
        method = "the summary's Statistics record (exact)"
    elif exact and not lower_bound:
        method = "message indexes of the damaged chunks (exact)"
    elif exact and not scan.losses:
        method = "no chunk before the cut was damaged; messages recorded after the cut are unknown"
    elif exact:
        method = "message indexes of the damaged chunks; messages recorded after the cut are unknown"
    else:
        method = ("per-topic message rate x unrecovered time span of the cut chunk; messages recorded after "
                  "the cut are unknown")
    offset = scan.truncated_at if scan.truncated_at is not None else (scan.losses[0].offset if scan.losses else None)
    first_bad = scan.bad_attachments[0] if scan.bad_attachments else None
    if offset is None and first_bad is not None:
        offset = scan.bad_attachment_offsets.get(first_bad)
    reason = (scan.error or "; ".join(loss.reason for loss in scan.losses)
              or (f"corrupt attachment {first_bad!r}" if first_bad is not None else "damaged"))
    count = f"at least {lost_total:,}" if lower_bound else (f"~{lost_total:,}" if not exact else f"{lost_total:,}")
    summary = (f"{_damaged_at(offset)} ({reason}); {len(scan.messages):,} messages recovered, {count} "
               f"lost ({method})")
    if scan.cut_attachment is not None:
        summary += (f"; the attached map {scan.cut_attachment!r} was cut off and could not be ingested from "
                    "this file (give the map with --map)")
    if scan.bad_attachments:
        summary += f"; attachment(s) {scan.bad_attachments} are corrupt (CRC mismatch) and were dropped"
    return {
        "byte_offset": offset,
        "reason": reason,
        "messages_recovered": len(scan.messages),
        "messages_lost": lost_total,
        "lost_is_estimate": not exact,
        "lost_is_lower_bound": lower_bound,
        "lost_after_cut": "unknown" if lower_bound else 0,
        "lost_method": method,
        "per_topic": by_topic,
        "cut_attachment": scan.cut_attachment,
        "summary": summary,
    }


def read_autoware_mcap(
    path: str | Path,
    *,
    topics: AutowareTopics | None = None,
    allow_partial: bool = False,
    require: tuple[str, ...] = KINDS,
    batch_size: int = 512,
) -> AutowareLog:
    """Read and decode the Autoware topics of ``path``.

    ``require`` names the topic kinds that must be present (``objects``, ``signals``, ``odometry``); a
    missing one raises :class:`InputError` listing the topics and schemas the file has. A damaged file
    raises :class:`PartialInputError` (``.recovered`` holds the :class:`AutowareLog`) unless
    ``allow_partial``, in which case the log is returned with ``partial`` set.
    """
    path = Path(path)
    topics = topics or AutowareTopics()
    # Streaming first (the mcap library, the wanted topics only); the whole-file scanner only for files
    # without a usable summary or with damage, where it recovers what can be recovered and counts the rest.
    scan = stream_scan(path, [getattr(topics, k) for k in KINDS])
    if scan is None:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise InputError(f"{path}: cannot read: {exc}") from None
        scan = scan_mcap(data)
        del data
    if scan.truncated_at == 0:
        raise InputError(f"{path}: {scan.error}")
    by_topic = {ch.topic: ch.id for ch in scan.channels.values()}
    cids: dict[str, int] = {}
    for kind in KINDS:
        name = getattr(topics, kind)
        if name in by_topic:
            cids[kind] = by_topic[name]
        elif kind in require:
            if (not scan.data_complete and scan.error) or scan.losses:
                info = _partial_info(scan, {})
                raise PartialInputError(
                    f"{path}: {_damaged_at(info['byte_offset'])} ({info['reason']}); topic {name!r} "
                    f"({kind}) was not found outside the damage, so all of its messages are lost; recovered "
                    f"{info['messages_recovered']} messages of other topics"
                )
            raise InputError(f"{path}: topic {name!r} ({kind}) not found; the file has: {_topic_list(scan)}")
    res: dict[str, Any] = {}
    bad: list[Undecodable] = []
    for kind, cid in cids.items():
        res[kind] = _decode_topic(kind, path, scan, cid, batch_size)
        bad.extend(res[kind][2])
    if "objects" in res:
        (objects, (codec, raw)), oidx, _ = res["objects"]
    else:
        empty_codec = aw.make_codec("objects", *aw.layout_schemas(False)["objects"])
        lvl, _ = decode_batch(empty_codec.plan, [])
        objects, raw = empty_codec.to_batch(lvl)
        codec, oidx = empty_codec, np.zeros(0, dtype=np.int64)
    layout = "legacy" if codec.plan.main.startswith("autoware_auto_") else "current"

    def get(kind: str) -> tuple[Any, np.ndarray]:
        if kind not in res:
            return None, np.zeros(0, dtype=np.int64)
        return res[kind][0][0], res[kind][1]

    signals, sidx = get("signals")
    odom, didx = get("odometry")
    log = AutowareLog(
        path=path, layout=layout, objects=objects, objects_index=oidx, raw_labels=raw, objects_codec=codec,
        signals=signals, signals_index=sidx, odometry=odom, odometry_index=didx,
        attachments=scan.attachments, metadata=scan.metadata, undecodable=bad,
        topic_names={k: getattr(topics, k) for k in KINDS},
    )
    damaged = scan.truncated_at is not None or bool(scan.losses)
    # A cut inside the summary section (after DataEnd) loses no message; a corrupt attachment loses a map.
    if (damaged and not (scan.data_complete and not scan.losses)) or scan.bad_attachments:
        log.partial = _partial_info(scan, cids)
        if not allow_partial:
            raise PartialInputError(f"{path}: damaged MCAP: {log.partial['summary']}", recovered=log)
    return log

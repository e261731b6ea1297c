"""Writer -> reader -> adapter, both layouts: determinism, topics, truncation, rejects, conversion rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rotr_data.adapters.autoware_mcap import element_votes, ingest_autoware_mcap
from rotr_data.canonical.enums import FieldFlag, RejectReason
from rotr_data.errors import InputError, PartialInputError
from rotr_data.ros2.frames import TL_COLORS, TL_SHAPES, TL_STATUSES, ObjectsFrame, TrafficSignalsFrame
from rotr_data.ros2.reader import read_autoware_mcap
from rotr_data.ros2.synthetic import random_objects_frame, random_odometry_frame, random_signals_frame
from rotr_data.ros2.writer import AutowareMcapWriter, AutowareTopics

META = {"log_id": "log-7", "map_id": "town", "licence": "CC-BY-4.0", "provenance": "sim"}


def _frames(seed: int = 0, n: int = 40, k: int = 6) -> tuple[list, list, list]:
    """Stable tracks (fixed UUIDs per slot) over ``n`` messages at 10 Hz."""
    rng = np.random.default_rng(seed)
    uuids = rng.integers(0, 256, size=(k, 16), dtype=np.uint8)
    objs, sigs, odo = [], [], []
    for i in range(n):
        t = 1_000_000_000 + i * 100_000_000
        objs.append(random_objects_frame(rng, t, k, uuids=uuids.copy()))
        sigs.append(random_signals_frame(rng, t, 2))
        odo.append(random_odometry_frame(rng, t))
    return objs, sigs, odo


def _write(path: Path, objs: list, sigs: list, odo: list, *, legacy: bool = False, meta: dict | None = META,
           topics: AutowareTopics | None = None) -> Path:
    with AutowareMcapWriter(path, legacy=legacy, metadata=meta, topics=topics, chunk_size=64 << 10) as w:
        w.attach_map("town.osm", b"<osm version='0.6'/>", 0)
        for a, b, c in zip(objs, sigs, odo):
            w.write_objects(a)
            w.write_signals(b)
            w.write_odometry(c)
    return path


def test_writer_is_byte_identical(tmp_path: Path) -> None:
    f = _frames()
    a = _write(tmp_path / "a.mcap", *f).read_bytes()
    b = _write(tmp_path / "b.mcap", *f).read_bytes()
    assert a == b
    assert b"rotr-autoware-mcap-writer/1" in a[:200]


def test_ingest_basic(tmp_path: Path) -> None:
    objs, sigs, odo = _frames()
    r = ingest_autoware_mcap(_write(tmp_path / "x.mcap", objs, sigs, odo))
    log = r.log
    assert log.meta.log_id == "log-7" and log.meta.map_id == "town" and log.meta.frame == "town/map"
    assert log.meta.licence == "CC-BY-4.0" and len(log.meta.sources[0].sha256) == 64
    assert r.map_name == "town.osm" and r.map_bytes == b"<osm version='0.6'/>"
    assert len(log.tracks) == 40 * 6 and len(log.ego) == 40 and len(log.traffic_lights) == 80
    assert len(log.rejects) == 0
    assert all(len(t) == 32 for t in log.tracks.track_id)
    assert log.tracks.track_id[0] == objs[0].uuid[0].tobytes().hex()
    # Velocity rotated into the map frame: |v| preserved in the plane for yaw-only rotations.
    f0 = objs[0]
    v = np.hypot(log.tracks.vx_mps[:6], log.tracks.vy_mps[:6])
    np.testing.assert_allclose(v, np.hypot(f0.twist_linear[:, 0], f0.twist_linear[:, 1]), rtol=1e-5)
    assert (log.tracks.measured_mask & FieldFlag.POSITION).all()


def test_legacy_equals_current(tmp_path: Path) -> None:
    f = _frames(seed=5)
    cur = ingest_autoware_mcap(_write(tmp_path / "c.mcap", *f), log_id="L").log
    old = ingest_autoware_mcap(_write(tmp_path / "o.mcap", *f, legacy=True), log_id="L").log
    assert cur.tracks.to_arrow().equals(old.tracks.to_arrow())
    assert cur.ego.to_arrow().equals(old.ego.to_arrow())
    assert cur.traffic_lights.to_arrow().equals(old.traffic_lights.to_arrow())
    assert old.meta.notes == ["layout legacy"]


def test_missing_topic_lists_topics(tmp_path: Path) -> None:
    p = _write(tmp_path / "x.mcap", *_frames(n=3), topics=AutowareTopics(objects="/other/objects"))
    with pytest.raises(InputError, match=r"x\.mcap.*tracking/objects.*not found.*/other/objects \[autoware_perception"):
        ingest_autoware_mcap(p)
    assert len(ingest_autoware_mcap(p, topics=AutowareTopics(objects="/other/objects")).log.tracks) == 18


def test_truncated_mid_chunk(tmp_path: Path) -> None:
    p = _write(tmp_path / "x.mcap", *_frames(n=200))
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.55)])
    with pytest.raises(PartialInputError, match=r"damaged at byte offset \d+.*at least \d+ lost.*after the cut are "
                                                 r"unknown") as ei:
        ingest_autoware_mcap(cut)
    rec = ei.value.recovered
    assert 0 < len(rec.log.tracks) < 200 * 6
    r = ingest_autoware_mcap(cut, allow_partial=True)
    part = r.log.meta.partial
    assert part is not None and part["byte_offset"] < len(data) * 0.55
    assert part["messages_lost"] > 0 and part["lost_is_estimate"] is True and part["lost_is_lower_bound"] is True
    assert part["lost_after_cut"] == "unknown"
    full = ingest_autoware_mcap(p).log
    # Everything recovered is a prefix of the full log (same rows, same values).
    n = len(r.log.tracks)
    assert r.log.tracks.to_arrow().equals(full.tracks.to_arrow().slice(0, n))


def test_cut_in_summary_loses_nothing(tmp_path: Path) -> None:
    p = _write(tmp_path / "x.mcap", *_frames(n=20))
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-40])  # inside the footer / summary offsets
    r = ingest_autoware_mcap(cut)
    assert len(r.log.tracks) == 120 and r.log.meta.partial is None


def _bad_objects() -> list[ObjectsFrame]:
    objs, _, _ = _frames(seed=2, n=6, k=4)
    objs[1].position[0, 0] = np.nan  # msg 1 obj 0: non-finite
    objs[2].class_label[objs[2].class_offsets[1] : objs[2].class_offsets[2]] = 0
    objs[2].dimensions[1, 0] = 0.0  # msg 2 obj 1: zero size (box shape forced below)
    objs[2].shape_type[1] = 0
    objs[3].uuid[1] = objs[3].uuid[0]  # msg 3 obj 1 duplicates obj 0's (t, track)
    objs[5].stamp_ns = objs[3].stamp_ns - 1  # msg 5: every track goes back in time
    return objs


def test_bad_rows_are_rejected_with_reasons(tmp_path: Path) -> None:
    objs = _bad_objects()
    _, sigs, odo = _frames(seed=2, n=6, k=4)
    p = _write(tmp_path / "x.mcap", objs, sigs, odo)
    # An unknown label value: patch the raw bytes via a custom schema-level write is complex, so
    # check the sentinel path through the reader by editing the decoded raw values instead.
    log = ingest_autoware_mcap(p).log
    rj = log.rejects.rows
    by_rec = dict(zip(rj["record"], rj["reason"]))
    assert by_rec["msg 1 obj 0"] == RejectReason.NON_FINITE.value
    assert by_rec["msg 2 obj 1"] == RejectReason.ZERO_SIZE.value
    assert by_rec["msg 3 obj 1"] == RejectReason.DUPLICATE.value
    assert all(by_rec[f"msg 5 obj {k}"] == RejectReason.OUT_OF_ORDER.value for k in range(4))
    assert len(log.tracks) + len(log.rejects) == 6 * 4


def test_unknown_label_value_rejected(tmp_path: Path) -> None:
    from rotr_data.ros2 import autoware as aw
    from rotr_data.ros2.cdr import encode_batch

    objs, sigs, odo = _frames(seed=4, n=3, k=3)
    p = _write(tmp_path / "x.mcap", objs, sigs, odo)
    # Re-encode message 1 with a label value 99 that has no constant name, and splice it in.
    codec = aw.make_codec("objects", *aw.layout_schemas(False)["objects"])
    lvl = codec.to_level(aw.ObjectsBatch.from_frames([objs[1]]))
    lvl.seqs["objects"][1].seqs["classification"][1].cols["label"][:] = 99
    bad = encode_batch(codec.plan, lvl)[0]
    good = encode_batch(codec.plan, codec.to_level(aw.ObjectsBatch.from_frames([objs[1]])))[0]
    data = p.read_bytes()
    # Chunks are zstd-compressed: rewrite the file uncompressed-equivalently by writing a new one.
    from mcap.writer import CompressionType, Writer

    from rotr_data.ros2.mcapio import scan_mcap

    scan = scan_mcap(data)
    p2 = tmp_path / "y.mcap"
    with open(p2, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start("ros2", "t")
        ids = {}
        for s in scan.schemas.values():
            ids[s.id] = w.register_schema(s.name, s.encoding, s.data)
        cids = {c.id: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id]) for c in scan.channels.values()}
        for c, t, d in scan.messages:
            w.add_message(cids[c], t, bad if d == good else d, t)
        w.finish()
    log = ingest_autoware_mcap(p2, log_id="y").log
    rj = log.rejects.rows
    unk = [r for r, why in zip(rj["record"], rj["reason"]) if why == RejectReason.UNKNOWN_CLASS.value]
    assert unk == ["msg 1 obj 0", "msg 1 obj 1", "msg 1 obj 2"]
    assert "value 99" in rj["detail"][0]


def test_undecodable_message_rejected(tmp_path: Path) -> None:
    from mcap.writer import CompressionType, Writer

    from rotr_data.ros2.mcapio import scan_mcap

    p = _write(tmp_path / "x.mcap", *_frames(n=4, k=2))
    scan = scan_mcap(p.read_bytes())
    p2 = tmp_path / "y.mcap"
    with open(p2, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        w.start("ros2", "t")
        ids = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in scan.schemas.values()}
        cids = {c.id: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id]) for c in scan.channels.values()}
        seen = 0
        for c, t, d in scan.messages:
            if "objects" in scan.channels[c].topic:
                seen += 1
                if seen == 3:
                    d = d[:30]
            w.add_message(cids[c], t, d, t)
        w.finish()
    log = ingest_autoware_mcap(p2, log_id="y").log
    rj = log.rejects.rows
    assert rj["reason"] == [RejectReason.UNDECODABLE.value]
    assert rj["record"] == ["/perception/object_recognition/tracking/objects msg 2"]
    assert len(log.tracks) == 3 * 2


def test_traffic_light_rule(tmp_path: Path) -> None:
    C, S, T = TL_COLORS.index, TL_SHAPES.index, TL_STATUSES.index
    votes = element_votes(
        np.array([C("RED"), C("GREEN"), C("AMBER"), C("GREEN"), C("RED"), C("GREEN")], dtype=np.uint8),
        np.array([S("CIRCLE"), S("CIRCLE"), S("CIRCLE"), S("LEFT_ARROW"), S("CIRCLE"), S("CIRCLE")], dtype=np.uint8),
        np.array([T("SOLID_ON"), T("SOLID_ON"), T("SOLID_ON"), T("SOLID_ON"), T("FLASHING"), T("SOLID_OFF")],
                 dtype=np.uint8),
    )
    assert votes.tolist() == [1, 3, 2, 3, 2, -1]
    sig = TrafficSignalsFrame(
        stamp_ns=1, group_id=np.array([10, 11, 12, 13], dtype=np.int64),
        element_offsets=np.array([0, 2, 3, 3, 4]),
        color=np.array([C("RED"), C("GREEN"), C("RED"), C("GREEN")], dtype=np.uint8),
        shape=np.array([S("CIRCLE"), S("LEFT_ARROW"), S("CIRCLE"), S("CIRCLE")], dtype=np.uint8),
        status=np.array([T("SOLID_ON"), T("SOLID_ON"), T("SOLID_ON"), T("SOLID_OFF")], dtype=np.uint8),
        confidence=np.ones(4, dtype=np.float32),
    )
    objs, _, odo = _frames(n=1, k=1)
    for legacy in (False, True):
        p = _write(tmp_path / f"x{legacy}.mcap", objs, [sig], odo, legacy=legacy)
        tl = ingest_autoware_mcap(p, signal_lanes={"10": ["l1", "l2"]}).log.traffic_lights
        assert tl.state.tolist() == ["go", "stop", "unknown", "unknown"]
        assert tl.source_state.tolist()[:2] == ["red/circle/solid_on+green/left_arrow/solid_on", "red/circle/solid_on"]
        assert list(tl.lane_ids[0]) == ["l1", "l2"] and list(tl.lane_ids[1]) == []


def test_log_id_defaults_to_stem(tmp_path: Path) -> None:
    p = _write(tmp_path / "drive_01.mcap", *_frames(n=2), meta=None)
    log = ingest_autoware_mcap(p).log
    assert log.meta.log_id == "drive_01" and log.meta.map_id == "town"


def test_reader_requires_topics(tmp_path: Path) -> None:
    p = _write(tmp_path / "x.mcap", *_frames(n=2))
    log = read_autoware_mcap(p)
    assert log.layout == "current" and len(log.objects) == 2


def test_traffic_light_strings_match_group_by_group() -> None:
    """The columnar naming of signal elements and groups equals the group-by-group join it replaced: empty
    groups, groups of one to four elements, repeated ids, and lanes shared by the rows of one signal."""
    from types import SimpleNamespace

    from rotr_data.adapters.autoware_mcap import _joined_states, _traffic_lights
    from rotr_data.ros2.autoware import SignalsBatch

    rng = np.random.default_rng(5)
    frames = []
    for k in range(40):
        g = int(rng.integers(0, 6))
        counts = rng.integers(0, 5, g)
        e = int(counts.sum())
        frames.append(TrafficSignalsFrame(
            stamp_ns=1000 * k, group_id=rng.integers(100, 104, g), element_offsets=np.r_[0, np.cumsum(counts)],
            color=rng.integers(0, len(TL_COLORS), e).astype(np.uint8),
            shape=rng.integers(0, len(TL_SHAPES), e).astype(np.uint8),
            status=rng.integers(0, len(TL_STATUSES), e).astype(np.uint8), confidence=np.ones(e, np.float32)))
    s = SignalsBatch.from_frames(frames)
    lanes = {"100": ["1", "2"], "102": ["7"]}
    tl = _traffic_lights(SimpleNamespace(signals=s), "log", lanes)  # type: ignore[arg-type]
    eo = s.element_offsets.tolist()
    elem = [f"{TL_COLORS[c].lower()}/{TL_SHAPES[h].lower()}/{TL_STATUSES[u].lower()}"
            for c, h, u in zip(s.color, s.shape, s.status)]
    want = ["+".join(elem[eo[i]:eo[i + 1]]) for i in range(len(s.group_id))]
    assert list(tl.source_state) == want and any("+" in w for w in want) and "" in want
    assert list(tl.signal_id) == [str(x) for x in s.group_id]
    assert [list(x) for x in tl.lane_ids] == [lanes.get(str(x), []) for x in s.group_id]
    assert list(_joined_states(np.zeros(0, dtype=object), np.zeros(3, dtype=np.int64))) == ["", ""]

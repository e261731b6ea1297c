"""Streaming MCAP reading (the mcap library's seeking reader): equal to the recovery scanner on intact files,
only the wanted topics' chunks read, and every kind of damage sent to the recovery path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rotr_data.errors import PartialInputError
from rotr_data.ros2 import mcapio, reader
from rotr_data.ros2.synthetic import write_log_with_blob_topic
from rotr_data.ros2.writer import AutowareTopics

TOPICS = AutowareTopics()
WANTED = [TOPICS.objects, TOPICS.signals, TOPICS.odometry]


@pytest.fixture(scope="module")
def blob_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("stream") / "log.mcap"
    # 64 KB "point clouds" at 10 Hz in 64 KB chunks, written after the Autoware topics: chunks of lidar only.
    write_log_with_blob_topic(str(p), seconds=6.0, blob_bytes=64 * 1024, chunk_size=64 * 1024, interleave=False)
    return p


def _log_arrays(log: reader.AutowareLog) -> dict[str, np.ndarray]:
    out = {}
    for kind in ("objects", "signals", "odometry"):
        batch = getattr(log, kind)
        for name, val in vars(batch).items():
            if isinstance(val, np.ndarray):
                out[f"{kind}.{name}"] = val
        out[f"{kind}.index"] = getattr(log, f"{kind}_index")
    out["raw_labels"] = log.raw_labels
    return out


def test_stream_equals_the_recovery_scanner(blob_log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    s = mcapio.stream_scan(blob_log, WANTED)
    full = mcapio.scan_mcap(blob_log.read_bytes())
    assert s is not None and s.data_complete and s.truncated_at is None and not s.losses
    wanted_ids = {c.id for c in full.channels.values() if c.topic in WANTED}
    assert s.messages == [m for m in full.messages if m[0] in wanted_ids]  # same bytes, same (file) order
    assert len(full.messages) > len(s.messages)  # the lidar topic was not read
    assert (s.schemas, s.channels, s.metadata, s.attachments, s.library) == \
        (full.schemas, full.channels, full.metadata, full.attachments, full.library)
    streamed = _log_arrays(reader.read_autoware_mcap(blob_log))
    monkeypatch.setattr(reader, "stream_scan", lambda *a, **k: None)
    scanned = _log_arrays(reader.read_autoware_mcap(blob_log))
    assert streamed.keys() == scanned.keys()
    for k in streamed:
        np.testing.assert_array_equal(streamed[k], scanned[k], err_msg=k)


def test_only_chunks_with_wanted_topics_are_decompressed(blob_log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mcap.reader as mr

    seen: list[int] = []
    orig = mr.breakup_chunk

    def spy(chunk, validate_crc=False):  # type: ignore[no-untyped-def]
        seen.append(chunk.uncompressed_size)
        return orig(chunk, validate_crc=validate_crc)

    monkeypatch.setattr(mr, "breakup_chunk", spy)
    assert mcapio.stream_scan(blob_log, WANTED) is not None
    with open(blob_log, "rb") as fh:
        summary = mr.SeekingReader(fh).get_summary()
    assert summary is not None
    blob_only = [ci for ci in summary.chunk_indexes
                 if {summary.channels[c].topic for c in ci.message_index_offsets} == {"/sensing/lidar"}]
    assert blob_only, "the fixture should have chunks holding only lidar"
    assert len(seen) == len(summary.chunk_indexes) - len(blob_only)


def _flip_in_chunk(src: Path, dst: Path, topic: str) -> None:
    import mcap.reader as mr

    data = bytearray(src.read_bytes())
    with open(src, "rb") as fh:
        summary = mr.SeekingReader(fh).get_summary()
    assert summary is not None
    ci = next(ci for ci in summary.chunk_indexes
              if topic in {summary.channels[c].topic for c in ci.message_index_offsets})
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid] ^= 0xFF
    dst.write_bytes(bytes(data))


def test_damaged_wanted_chunk_goes_to_the_recovery_path(blob_log: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    _flip_in_chunk(blob_log, bad, TOPICS.objects)
    assert mcapio.stream_scan(bad, WANTED) is None
    with pytest.raises(PartialInputError, match="damaged"):
        reader.read_autoware_mcap(bad)
    log = reader.read_autoware_mcap(bad, allow_partial=True)
    assert log.partial is not None and log.partial["messages_lost"] > 0


def test_damage_confined_to_an_unread_topic_loses_nothing(blob_log: Path, tmp_path: Path) -> None:
    import mcap.reader as mr

    data = bytearray(blob_log.read_bytes())
    with open(blob_log, "rb") as fh:
        summary = mr.SeekingReader(fh).get_summary()
    assert summary is not None
    ci = next(ci for ci in summary.chunk_indexes
              if {summary.channels[c].topic for c in ci.message_index_offsets} == {"/sensing/lidar"})
    data[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0xFF
    bad = tmp_path / "lidar_bad.mcap"
    bad.write_bytes(bytes(data))
    log = reader.read_autoware_mcap(bad)  # no PartialInputError: no Autoware message is lost
    ref = reader.read_autoware_mcap(blob_log)
    for k, v in _log_arrays(ref).items():
        np.testing.assert_array_equal(_log_arrays(log)[k], v, err_msg=k)


@pytest.mark.parametrize("cut", [0.5, 0.99])
def test_files_without_a_usable_summary_use_the_recovery_path(blob_log: Path, tmp_path: Path, cut: float) -> None:
    data = blob_log.read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: int(len(data) * cut)])
    assert mcapio.stream_scan(p, WANTED) is None
    log = reader.read_autoware_mcap(p, allow_partial=True)
    assert log.partial is not None and len(log.objects_index) > 0

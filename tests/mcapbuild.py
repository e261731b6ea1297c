"""Hand-built MCAP records for tests and fuzzers (the byte layout of the MCAP spec, no library); a walk over a
file's top-level records, to find the one to damage; and a scanned file written anew by the mcap package."""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import zstandard
from mcap.writer import Writer

MAGIC = b"\x89MCAP0\r\n"


def s(text: str | bytes) -> bytes:
    b = text.encode() if isinstance(text, str) else text
    return struct.pack("<I", len(b)) + b


def smap(d: dict[str, str]) -> bytes:
    body = b"".join(s(k) + s(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def rec(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def header(profile: str = "ros2", library: str = "test") -> bytes:
    return rec(0x01, s(profile) + s(library))


def schema(sid: int, name: str, encoding: str, data: bytes) -> bytes:
    return rec(0x03, struct.pack("<H", sid) + s(name) + s(encoding) + struct.pack("<I", len(data)) + data)


def channel(cid: int, sid: int, topic: str, encoding: str = "cdr") -> bytes:
    return rec(0x04, struct.pack("<HH", cid, sid) + s(topic) + s(encoding) + smap({}))


def message(cid: int, log_time: int, data: bytes, seq: int = 0) -> bytes:
    return rec(0x05, struct.pack("<HIQQ", cid, seq, log_time, log_time) + data)


def chunk(records: bytes, *, compression: str = "zstd", start: int = 0, end: int = 0, crc: int | None = None) -> bytes:
    if compression == "zstd":
        payload = zstandard.ZstdCompressor().compress(records)
    elif compression == "lz4":
        import lz4.frame

        payload = lz4.frame.compress(records)
    else:
        payload = records
    c = zlib.crc32(records) if crc is None else crc
    return rec(0x06, struct.pack("<QQQI", start, end, len(records), c) + s(compression)
               + struct.pack("<Q", len(payload)) + payload)


def message_index(cid: int, entries: list[tuple[int, int]]) -> bytes:
    body = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
    return rec(0x07, struct.pack("<HI", cid, len(body)) + body)


def attachment(name: str, data: bytes, *, log_time: int = 0, media: str = "application/xml",
               crc: int | None = None) -> bytes:
    body = struct.pack("<QQ", log_time, log_time) + s(name) + s(media) + struct.pack("<Q", len(data)) + data
    return rec(0x09, body + struct.pack("<I", zlib.crc32(body) if crc is None else crc))


def metadata(name: str, d: dict[str, str]) -> bytes:
    return rec(0x0C, s(name) + smap(d))


def statistics(counts: dict[int, int], start: int = 0, end: int = 0) -> bytes:
    cm = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(counts.items()))
    body = struct.pack("<QHIIIIQQ", sum(counts.values()), 1, len(counts), 0, 0, 1, start, end)
    return rec(0x0B, body + struct.pack("<I", len(cm)) + cm)


def data_end() -> bytes:
    return rec(0x0F, struct.pack("<I", 0))


def footer() -> bytes:
    return rec(0x02, struct.pack("<QQI", 0, 0, 0))


def records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """(byte offset, opcode, body length) of each top-level record of an MCAP file, up to its footer."""
    o = len(MAGIC)
    while o + 9 <= len(data):
        op, ln = struct.unpack_from("<BQ", data, o)
        yield o, op, ln
        if op == 0x02:
            return
        o += 9 + ln


def rewrite(path: Path, scan: Any, *, compression: Any, chunk_size: int, library: str) -> None:
    """Write the schemas, channels and messages of ``scan`` (a :func:`rotr_data.ros2.mcapio.scan_mcap` result) to
    ``path`` with the mcap package's writer: ``compression`` (an mcap ``CompressionType``) chunks of
    ``chunk_size`` bytes, CRCs and a summary."""
    with open(path, "wb") as fh:
        wr = Writer(fh, chunk_size=chunk_size, compression=compression)
        wr.start("ros2", library)
        ids = {x.id: wr.register_schema(x.name, x.encoding, x.data) for x in scan.schemas.values()}
        cids = {c.id: wr.register_channel(c.topic, c.message_encoding, ids[c.schema_id])
                for c in scan.channels.values()}
        for c, t, d in scan.messages:
            wr.add_message(cids[c], t, d, t)
        wr.finish()

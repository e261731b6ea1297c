"""MCAP reading: the streaming path (:func:`stream_scan`, the ``mcap`` library's seeking reader) and a
tolerant, linear record scanner (:func:`scan_mcap`), the recovery path for files without a usable summary.

The scanner:

Unlike the ``mcap`` package's readers, it never needs the summary section and it keeps going up to the
exact byte where a file stops making sense: complete chunks are read in full, and the decodable prefix
of a truncated zstd or lz4 chunk is recovered by streaming decompression. It reports where it stopped.
Only the records rotr needs are interpreted (schema, channel, message, chunk, message index,
attachment, metadata, statistics); the others are skipped by length.

Integrity: a complete chunk whose ``uncompressed_crc`` (CRC-32 of the decompressed records, 0 = not
written) does not match is *not* parsed (a flipped bit would otherwise change a value silently); it is a
:class:`ChunkLoss` like a chunk that does not decompress, with the exact number of messages lost from the
message indexes that follow it. An attachment with a wrong CRC is dropped and named in
``Scan.bad_attachments``; one that the end of the file cuts off is named in ``Scan.cut_attachment``.
``scan_mcap`` never raises on file content.
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import lz4.frame
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_STATISTICS, OP_METADATA, OP_DATA_END = 0x07, 0x09, 0x0B, 0x0C, 0x0F


@dataclass
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass
class ChunkLoss:
    """A chunk (or its tail) that could not be read."""

    offset: int
    """File byte offset of the chunk record."""
    start_time: int
    end_time: int
    exact_lost: int | None
    """Messages lost in it if known exactly (from the message indexes after it), else None."""
    recovered: int
    reason: str


@dataclass
class Scan:
    """Everything :func:`scan_mcap` found. ``messages`` is ``[(channel_id, log_time_ns, data)]`` in file order."""

    schemas: dict[int, SchemaRec] = field(default_factory=dict)
    channels: dict[int, ChannelRec] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    attachments: list[tuple[str, int, str, bytes]] = field(default_factory=list)
    """``(name, log_time_ns, media_type, data)``."""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics_counts: dict[int, int] | None = None
    """Per-channel message counts from the summary's Statistics record, if it was read."""
    library: str = ""
    truncated_at: int | None = None
    """Byte offset where reading stopped early (None: the file ended cleanly with its footer)."""
    error: str = ""
    losses: list[ChunkLoss] = field(default_factory=list)
    data_complete: bool = False
    """True once the DataEnd record was reached (no message can be missing after it)."""
    bad_attachments: list[str] = field(default_factory=list)
    """Names of attachments dropped because their CRC did not match (or their lengths were inconsistent)."""
    bad_attachment_offsets: dict[str, int] = field(default_factory=dict)
    """File byte offset of each bad attachment's record, where known (an attachment record is never in a chunk)."""
    cut_attachment: str | None = None
    """Name of the attachment the end of the file cut off (``"?"`` when even its name is cut), if any."""


def _str(b: bytes | memoryview, o: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, o)
    o += 4
    if o + n > len(b):
        raise ValueError("string past end of record")
    return bytes(b[o : o + n]).decode("utf-8"), o + n


def _map(b: bytes | memoryview, o: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", b, o)
    o += 4
    end = o + n
    out: dict[str, str] = {}
    while o < end:
        k, o = _str(b, o)
        v, o = _str(b, o)
        out[k] = v
    return out, end


class _Parser:
    def __init__(self, scan: Scan) -> None:
        self.s = scan

    def record(self, op: int, body: bytes | memoryview, at: int | None = None) -> None:
        """Interpret one record; ``at``: its byte offset in the file (None inside a chunk), kept for a bad
        attachment."""
        s = self.s
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, o = _str(body, 2)
            enc, o = _str(body, o)
            (n,) = struct.unpack_from("<I", body, o)
            s.schemas.setdefault(sid, SchemaRec(sid, name, enc, bytes(body[o + 4 : o + 4 + n])))
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, o = _str(body, 4)
            enc, o = _str(body, o)
            s.channels.setdefault(cid, ChannelRec(cid, sid, topic, enc))
        elif op == OP_MESSAGE:
            cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
            s.messages.append((cid, log_time, bytes(body[22:])))
        elif op == OP_ATTACHMENT:
            log_time, _create = struct.unpack_from("<QQ", body, 0)
            name, o = _str(body, 16)
            media, o = _str(body, o)
            (n,) = struct.unpack_from("<Q", body, o)
            end = o + 8 + n
            if end + 4 != len(body) or ((crc := struct.unpack_from("<I", body, end)[0])
                                        and zlib.crc32(body[:end]) != crc):
                s.bad_attachments.append(name)
                if at is not None:
                    s.bad_attachment_offsets.setdefault(name, at)
                return
            s.attachments.append((name, log_time, media, bytes(body[o + 8 : end])))
        elif op == OP_METADATA:
            name, o = _str(body, 0)
            s.metadata[name], _ = _map(body, o)
        elif op == OP_STATISTICS:
            # message_count u64, schema u16, channel u32, attachment u32, metadata u32, chunk u32,
            # start u64, end u64, then map<u16, u64> channel_message_counts.
            (n,) = struct.unpack_from("<I", body, 42)
            o, end = 46, 46 + n
            if end > len(body):
                raise ValueError("channel message counts past end of record")
            counts: dict[int, int] = {}
            while o + 10 <= end:
                cid, c = struct.unpack_from("<HQ", body, o)
                counts[cid] = c
                o += 10
            s.statistics_counts = counts
        elif op == OP_HEADER:
            _, o = _str(body, 0)
            s.library, _ = _str(body, o)

    def inner(self, data: bytes | memoryview, *, complete: bool = True) -> tuple[int, str]:
        """Parse the records of a (possibly partial) decompressed chunk.

        Returns (messages parsed, error); the error is empty unless a record is corrupt, or (for a
        ``complete`` chunk) the records do not fill the chunk exactly. Parsing stops at the first bad record.
        """
        o, n, count = 0, len(data), 0
        while o + 9 <= n:
            op, ln = struct.unpack_from("<BQ", data, o)
            if o + 9 + ln > n:
                break
            try:
                self.record(op, memoryview(data)[o + 9 : o + 9 + ln])
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                return count, f"corrupt record (opcode 0x{op:02x}) at offset {o} of the decompressed chunk: {exc}"
            count += op == OP_MESSAGE
            o += 9 + ln
        if complete and o != n:
            return count, f"chunk records end {n - o} bytes before the chunk's end"
        return count, ""


def _decompress(compression: str, payload: bytes | memoryview, size: int) -> tuple[bytes, bool]:
    """Returns (decompressed bytes, complete). A truncated zstd or lz4 stream yields its decodable prefix;
    a corrupt one yields what decoded before the damage. Raises ``ValueError`` for an unknown compression."""
    if compression == "":
        return bytes(payload), len(payload) == size
    if compression == "zstd":
        dobj = zstandard.ZstdDecompressor().decompressobj()
        try:
            out = dobj.decompress(bytes(payload))
        except zstandard.ZstdError:
            return b"", False
        return out, len(out) == size
    if compression == "lz4":
        dec = lz4.frame.LZ4FrameDecompressor()
        try:
            out = dec.decompress(bytes(payload))
        except RuntimeError:
            return b"", False
        return out, len(out) == size and dec.eof
    raise ValueError(f"unsupported chunk compression {compression!r}")


def scan_mcap(data: bytes, *, decode_chunks: bool = True) -> Scan:
    """Scan the bytes of an MCAP file. Never raises on damaged content: see ``truncated_at``/``losses``.

    ``decode_chunks=False`` skips chunks by length (fast: for the attachments and metadata, which MCAP
    keeps outside chunks); ``messages`` then stays empty."""
    scan = Scan()
    p = _Parser(scan)
    if len(data) < len(MAGIC):
        scan.truncated_at = 0
        scan.error = f"not an MCAP file ({len(data)} bytes; even the 8-byte magic is incomplete)"
        return scan
    if data[:8] != MAGIC:
        scan.truncated_at, scan.error = 0, "not an MCAP file (bad magic)"
        return scan
    o, n = 8, len(data)
    pending_loss: ChunkLoss | None = None
    mv = memoryview(data)
    while True:
        if o + 9 > n:
            scan.truncated_at, scan.error = o, "file ends inside a record header"
            break
        op, ln = struct.unpack_from("<BQ", data, o)
        body_end = o + 9 + ln
        if op == OP_FOOTER:
            break
        if op == OP_CHUNK and not decode_chunks and body_end <= n:
            o = body_end
            continue
        if op == OP_CHUNK:
            stop, pending_loss = _scan_chunk(scan, p, data, mv, o, body_end)
            if stop:
                break
            o = body_end
            continue
        if body_end > n:
            _record_cut(scan, mv, o, op)
            break
        if op == OP_MESSAGE_INDEX and pending_loss is not None:
            _count_lost(pending_loss, data, o, ln)
        else:
            if op == OP_DATA_END:
                scan.data_complete = True
            try:
                p.record(op, mv[o + 9 : body_end], at=o)
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                scan.truncated_at, scan.error = o, f"corrupt record (opcode 0x{op:02x}) at byte {o}: {exc}"
                break
        o = body_end
    # A damaged chunk's own message indexes also count the messages we did recover from it.
    for loss in scan.losses:
        if loss.exact_lost is not None:
            loss.exact_lost = max(loss.exact_lost - loss.recovered, 0)
    return scan


def _scan_chunk(scan: Scan, p: _Parser, data: bytes, mv: memoryview, o: int,
                body_end: int) -> tuple[bool, ChunkLoss | None]:
    """The chunk record at byte ``o``: what decodes of its records goes into ``scan``. Returns (whether the
    scan stops here, the chunk's loss when it is damaged and the file goes on: the message indexes that
    follow it count its lost messages)."""
    n = len(data)
    try:
        start, end, usize, crc = struct.unpack_from("<QQQI", data, o + 9)
        comp, q = _str(mv, o + 9 + 28)
        (clen,) = struct.unpack_from("<Q", data, q)
        q += 8
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        if body_end > n:
            scan.truncated_at, scan.error = o, "file ends inside a chunk header"
        else:
            scan.truncated_at, scan.error = o, f"corrupt chunk header at byte {o}: {exc}"
        return True, None
    if body_end <= n and q + clen != body_end:
        scan.truncated_at = o
        scan.error = f"corrupt chunk header at byte {o}: records length {clen} does not fit the chunk"
        return True, None
    cut = body_end > n
    payload = mv[q : min(q + clen, n)]
    reason = ""
    try:
        raw, complete = _decompress(comp, payload, usize)
    except ValueError as exc:
        raw, complete, reason = b"", False, str(exc)
    if complete and crc and zlib.crc32(raw) != crc:
        raw, complete, reason = b"", False, f"chunk CRC mismatch (stored {crc:08x}, computed " \
                                              f"{zlib.crc32(raw):08x})"
    got, bad = p.inner(raw, complete=complete)
    if bad:
        complete, reason = False, bad
    if not cut and complete:
        return False, None
    if not reason:
        reason = "file ends inside this chunk" if cut else "chunk does not decompress"
    loss = ChunkLoss(o, start, end, None, got, reason)
    scan.losses.append(loss)
    if cut:
        scan.truncated_at = o
        scan.error = f"file ends inside the chunk at byte {o} (chunk needs {body_end - n} more bytes)"
        return True, None
    loss.exact_lost = 0
    return False, loss


def _record_cut(scan: Scan, mv: memoryview, o: int, op: int) -> None:
    """The file ends inside the (non-chunk) record at byte ``o``; a cut attachment is named."""
    scan.truncated_at, scan.error = o, f"file ends inside a record (opcode 0x{op:02x}) at byte {o}"
    if op == OP_ATTACHMENT:
        try:
            scan.cut_attachment, _ = _str(mv, o + 9 + 16)
        except (struct.error, ValueError, UnicodeDecodeError):
            scan.cut_attachment = "?"


def _count_lost(loss: ChunkLoss, data: bytes, o: int, ln: int) -> None:
    """Add the messages that the message index record at byte ``o`` (length ``ln``) lists to a damaged chunk's
    ``exact_lost``."""
    try:
        (rl,) = struct.unpack_from("<I", data, o + 9 + 2)
    except struct.error:
        rl = 0
    assert loss.exact_lost is not None
    # records: (log_time u64, offset u64) per message of this channel in the chunk.
    loss.exact_lost += min(rl, max(ln - 6, 0)) // 16


def stream_scan(path: str | Path, topics: Iterable[str]) -> Scan | None:
    """The messages of ``topics`` (file order), every schema and channel, the attachments (their CRCs checked)
    and the metadata of a complete, indexed MCAP, read with the ``mcap`` library's seeking reader: chunk by
    chunk, chunk CRCs validated, zstd and lz4, and only the chunks that hold a wanted topic are read at all.
    Memory is the wanted messages plus one chunk, whatever else the file holds (a lidar topic).

    Returns None when the file has no usable summary (no footer, no Statistics record) or when anything in it
    disagrees (a CRC, a message count against the Statistics record, a record that is not what its index
    says): the caller then reads the file with :func:`scan_mcap`, the recovery path, which accounts for every
    lost message.
    """
    wanted = set(topics)
    scan = Scan()
    try:
        with open(path, "rb") as fh:
            if fh.read(len(MAGIC)) != MAGIC:
                return None
            head = fh.read(9)
            if len(head) == 9 and head[0] == OP_HEADER:
                _Parser(scan).record(OP_HEADER, memoryview(fh.read(struct.unpack_from("<Q", head, 1)[0])))
            fh.seek(0)
            reader = SeekingReader(fh, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                return None
            for sid, sch in summary.schemas.items():
                scan.schemas[sid] = SchemaRec(sid, sch.name, sch.encoding, bytes(sch.data))
            for cid, ch in summary.channels.items():
                scan.channels[cid] = ChannelRec(cid, ch.schema_id, ch.topic, ch.message_encoding)
            present = sorted(wanted & {ch.topic for ch in summary.channels.values()})
            if present:
                for _sch, _ch, msg in reader.iter_messages(topics=present, log_time_order=False):
                    scan.messages.append((msg.channel_id, msg.log_time, bytes(msg.data)))
            counts = {int(k): int(v) for k, v in summary.statistics.channel_message_counts.items()}
            got = Counter(cid for cid, _t, _d in scan.messages)
            for cid, ch in scan.channels.items():
                if ch.topic in wanted and got.get(cid, 0) != counts.get(cid, 0):
                    return None
            parser = _Parser(scan)
            for op, indexes in ((OP_ATTACHMENT, summary.attachment_indexes), (OP_METADATA, summary.metadata_indexes)):
                for idx in indexes:
                    fh.seek(idx.offset)
                    rec = fh.read(idx.length)
                    if len(rec) != idx.length or len(rec) < 9 or rec[0] != op:
                        return None
                    parser.record(op, memoryview(rec)[9:], at=idx.offset)
    except (McapError, OSError, ValueError, EOFError, KeyError, IndexError, struct.error, UnicodeDecodeError):
        return None
    scan.statistics_counts = counts
    scan.data_complete = True
    return scan

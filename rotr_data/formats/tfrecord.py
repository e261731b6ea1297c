"""TFRecord container files, read and written without TensorFlow.

A TFRecord file is a sequence of records, each framed as (all integers little-endian)::

    uint64 length
    uint32 masked_crc32c(length bytes)
    byte   data[length]
    uint32 masked_crc32c(data)

``masked_crc32c(b) = ((c >> 15) | (c << 17)) + 0xA282EAD8 (mod 2**32)`` with ``c`` the CRC-32C
(Castagnoli) of ``b``. Both checksums are verified; a mismatch, a cut header or a cut payload raises
:class:`TFRecordError`, whose message names the file, the record index and the byte offset of that
record's header. CRC-32C comes from ``google-crc32c`` (hardware-accelerated C); :func:`crc32c_reference`
is an independent table-driven implementation used by the tests as a cross-check.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import google_crc32c

from rotr_data.canonical.io import atomic_write_bytes
from rotr_data.errors import InputError

_MASK_DELTA = 0xA282EAD8
_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")


class TFRecordError(InputError):
    """A TFRecord file is damaged. The message names the file, the record index and the byte offset."""

    def __init__(self, path: Path | str, index: int, offset: int, reason: str) -> None:
        super().__init__(f"{path}: record {index} at byte offset {offset}: {reason}")
        self.path, self.index, self.offset, self.reason = str(path), index, offset, reason


def crc32c(data: bytes | memoryview) -> int:
    """CRC-32C (Castagnoli) of ``data`` as an unsigned 32-bit int."""
    return google_crc32c.value(bytes(data) if isinstance(data, memoryview) else data)


def masked_crc32c(data: bytes | memoryview) -> int:
    """The masked CRC-32C TFRecord stores (see the module docstring)."""
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def crc32c_reference(data: bytes) -> int:
    """Independent, slow (pure Python, table-driven) CRC-32C, for cross-checking :func:`crc32c`."""
    table = _REF_TABLE or _ref_table()
    c = 0xFFFFFFFF
    for b in data:
        c = table[(c ^ b) & 0xFF] ^ (c >> 8)
    return c ^ 0xFFFFFFFF


_REF_TABLE: list[int] = []


def _ref_table() -> list[int]:
    for n in range(256):
        c = n
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1  # reflected Castagnoli polynomial
        _REF_TABLE.append(c)
    return _REF_TABLE


@dataclass(frozen=True)
class Record:
    """One record: its 0-based index, the byte offset of its header, and its payload."""

    index: int
    offset: int
    data: bytes


def iter_records(path: Path | str, *, verify: bool = True) -> Iterator[Record]:
    """Yield the records of a TFRecord file in order.

    Args:
        path: the file.
        verify: check both masked CRC-32C values of every record (the default; turn off only for speed
            on files already verified).

    Raises:
        TFRecordError: a cut header or payload, or a checksum mismatch (file, record index, byte offset).
        InputError: the file cannot be opened.
    """
    path = Path(path)
    try:
        fh = open(path, "rb")  # noqa: SIM115 - closed in the finally below (generator)
    except OSError as exc:
        raise InputError(f"{path}: cannot open TFRecord file: {exc}") from None
    try:
        index, offset = 0, 0
        while True:
            head = fh.read(_HEADER.size)
            if not head:
                return
            if len(head) < _HEADER.size:
                raise TFRecordError(path, index, offset, f"cut record header ({len(head)} of {_HEADER.size} bytes)")
            length, len_crc = _HEADER.unpack(head)
            if verify and masked_crc32c(head[:8]) != len_crc:
                raise TFRecordError(path, index, offset, f"length checksum mismatch (stored 0x{len_crc:08x}, "
                                    f"computed 0x{masked_crc32c(head[:8]):08x}; length field {length})")
            data = fh.read(length)
            if len(data) < length:
                raise TFRecordError(path, index, offset, f"cut record: payload has {len(data)} of {length} bytes")
            foot = fh.read(_FOOTER.size)
            if len(foot) < _FOOTER.size:
                raise TFRecordError(path, index, offset, "cut record: payload checksum missing")
            (data_crc,) = _FOOTER.unpack(foot)
            if verify:
                got = masked_crc32c(data)
                if got != data_crc:
                    raise TFRecordError(path, index, offset, f"payload checksum mismatch (stored 0x{data_crc:08x}, "
                                        f"computed 0x{got:08x}; {length} bytes)")
            yield Record(index, offset, data)
            index += 1
            offset += _HEADER.size + length + _FOOTER.size
    finally:
        fh.close()


def encode_record(data: bytes) -> bytes:
    """One framed record (header, payload, footer)."""
    head = struct.pack("<Q", len(data))
    return head + struct.pack("<I", masked_crc32c(head)) + data + struct.pack("<I", masked_crc32c(data))


def write_records(path: Path | str, payloads: Iterable[bytes]) -> None:
    """Write ``payloads`` as a TFRecord file (atomically: temporary file, then rename)."""

    atomic_write_bytes(Path(path), b"".join(encode_record(p) for p in payloads))


__all__ = ["Record", "TFRecordError", "crc32c", "crc32c_reference", "encode_record", "iter_records",
           "masked_crc32c", "write_records"]

"""Schema-driven, vectorized CDR (XCDR1, little endian) codec for ROS 2 messages.

Pipeline:

1. :func:`rotr_data.ros2.cdr_plan.parse_ros2msg` parses the ``ros2msg`` text embedded in an MCAP schema (main
   type plus the ``MSG: pkg/Name`` dependencies, constants included) into ``MsgType`` s.
2. :func:`rotr_data.ros2.cdr_plan.compile_plan` flattens the type tree into a list of *ops*: ``_Fixed`` blocks
   (runs of primitive fields whose byte offsets relative to the block start are static), dynamic ``_Align``
   steps, ``_Str`` and ``_Seq``. Nested structs have no framing in XCDR1, so they are inlined.
3. :func:`decode_batch` concatenates all payloads of a batch into one ``uint8`` buffer, placing every
   message so that the byte after its 4-byte encapsulation header is 8-aligned (CDR aligns relative to
   that byte, so buffer alignment equals CDR alignment). It then runs the ops with one int64 *cursor per
   instance*, vectorized across all instances: a ``_Fixed`` block is one row gather from a sliding-window
   view plus a structured-dtype view; a sequence of fixed-stride elements is expanded with
   ``np.repeat``; a sequence of variable-size elements (e.g. ``TrackedObject``) is walked once with a
   loop over the *element index* ``j`` (all instances with more than ``j`` elements at once) to find the
   element starts, then decoded in one vectorized pass over all elements.
4. :func:`encode_batch` runs the same ops the other way to serialize a column tree.

The result of a decode is a :class:`Level` tree: per struct level, numpy columns keyed by dotted field
path, Python ``str`` lists for strings and, per sequence field, ``(offsets, child Level)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rotr_data.ros2.cdr_plan import Plan, _Align, _Fixed, _Seq, _Str, compile_plan

CDR_LE = b"\x00\x01"
"""Encapsulation kind of plain CDR, little endian (the only one ROS 2 writes by default)."""


# ------------------------------------------------------------------------------------- decoding
@dataclass
class Level:
    """Decoded (or to-be-encoded) instances of one struct level, ``n`` of them.

    * ``cols``: dotted path -> array of shape ``(n, ...)`` (fixed arrays add trailing dims).
    * ``strs``: dotted path -> list of ``n`` str.
    * ``seqs``: dotted path -> ``(offsets (n + 1,) int64, child Level)``; instance ``i`` owns child
      instances ``offsets[i]:offsets[i + 1]``. Primitive sequences have a child column ``""``.
    """

    n: int
    cols: dict[str, np.ndarray] = field(default_factory=dict)
    strs: dict[str, list[str]] = field(default_factory=dict)
    seqs: dict[str, tuple[np.ndarray, Level]] = field(default_factory=dict)


class CorruptDataError(Exception):
    """Raised inside the batch decoder when some message's bytes do not fit its layout."""


def _align(pos: np.ndarray, a: int) -> np.ndarray:
    return (pos + (a - 1)) & ~np.int64(a - 1)


class _Reader:
    def __init__(self, buf: np.ndarray) -> None:
        self.buf = buf
        self.n = len(buf)
        self._u32 = buf[: self.n // 4 * 4].view("<u4")

    def window(self, size: int) -> np.ndarray:
        return np.lib.stride_tricks.as_strided(self.buf, (self.n - size + 1, size), (1, 1), writeable=False)

    def u32(self, pos: np.ndarray) -> np.ndarray:
        # pos is 4-aligned in the buffer (CDR alignment == buffer alignment by construction).
        if len(pos) and int(pos.max()) + 4 > self.n:
            raise CorruptDataError("read past the end of the batch")
        return self._u32[pos >> 2].astype(np.int64)

    def check(self, pos: np.ndarray, lim: np.ndarray) -> None:
        if len(pos) and bool(np.any(pos > lim)):
            raise CorruptDataError("read past the end of a message")

    def skip(self, ops: list, pos: np.ndarray, lim: np.ndarray) -> np.ndarray:
        """Advance cursors over one instance of ``ops`` without decoding values."""
        for op in ops:
            if isinstance(op, _Align):
                pos = _align(pos, op.align)
            elif isinstance(op, _Fixed):
                pos = pos + op.size
            elif isinstance(op, _Str):
                if op.align4:
                    pos = _align(pos, 4)
                self.check(pos + 4, lim)
                pos = pos + 4 + self.u32(pos)
            else:
                pos = self._seq_walk(op, pos, lim)[2]
            self.check(pos, lim)
        return pos

    def _seq_walk(self, op: _Seq, pos: np.ndarray, lim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns (counts, element start cursors in instance-major order, end cursors)."""
        if op.align4:
            pos = _align(pos, 4)
        self.check(pos + 4, lim)
        cnt = self.u32(pos)
        pos = pos + 4
        if bool(np.any(cnt * op.min_size > lim - pos)):
            raise CorruptDataError(f"sequence {op.path!r} count larger than the message")
        total = int(cnt.sum())
        off = np.zeros(len(cnt) + 1, dtype=np.int64)
        np.cumsum(cnt, out=off[1:])
        if op.stride:
            first = _align(pos, op.first_align)
            rank = np.arange(total, dtype=np.int64) - np.repeat(off[:-1], cnt)
            starts = np.repeat(first, cnt) + rank * op.stride
            end = np.where(cnt > 0, first + cnt * op.stride, pos)
            if op.first_align > 1:
                # No trailing padding after the last element: subtract the stride's rounding.
                size = op.elem[-1].size
                end = np.where(cnt > 0, end - (op.stride - size), pos)
            return cnt, starts, end
        starts = np.empty(total, dtype=np.int64)
        end = pos.copy()
        act = np.flatnonzero(cnt > 0)
        cur = pos[act]
        j = 0
        while len(act):
            starts[off[act] + j] = cur
            cur = self.skip(op.elem, cur, lim[act])
            j += 1
            keep = cnt[act] > j
            end[act[~keep]] = cur[~keep]
            act, cur = act[keep], cur[keep]
        return cnt, starts, end

    def decode(self, ops: list, pos: np.ndarray, lim: np.ndarray) -> tuple[Level, np.ndarray]:
        """Decode all instances at cursors ``pos``; returns the Level and the end cursors."""
        lvl = Level(len(pos))
        for op in ops:
            if isinstance(op, _Align):
                pos = _align(pos, op.align)
            elif isinstance(op, _Fixed):
                self.check(pos + op.size, lim)
                if len(pos):
                    blk = self.window(op.size)[pos]
                else:
                    blk = np.zeros((0, op.size), dtype=np.uint8)
                rec = blk.view(op.dtype).reshape(len(pos))
                for name in op.names:
                    lvl.cols[name] = np.ascontiguousarray(rec[name])
                pos = pos + op.size
            elif isinstance(op, _Str):
                if op.align4:
                    pos = _align(pos, 4)
                self.check(pos + 4, lim)
                ln = self.u32(pos)
                pos = pos + 4
                self.check(pos + ln, lim)
                raw = self.buf
                out = []
                for p, n in zip(pos.tolist(), ln.tolist()):
                    # Length counts the terminating NUL; tolerate a missing one.
                    s = raw[p : p + n].tobytes()
                    s = s[:-1] if s.endswith(b"\x00") else s
                    out.append(s.decode("utf-8", "replace"))
                lvl.strs[op.path] = out
                pos = pos + ln
            else:
                cnt, starts, end = self._seq_walk(op, pos, lim)
                elim = np.repeat(lim, cnt)
                child, _ = self.decode(op.elem, starts, elim)
                off = np.zeros(len(cnt) + 1, dtype=np.int64)
                np.cumsum(cnt, out=off[1:])
                lvl.seqs[op.path] = (off, child)
                pos = end
            self.check(pos, lim)
        return lvl, pos


def pack_payloads(payloads: list[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate payloads so each message's CDR origin (byte 4) is 8-aligned in the buffer.

    Returns ``(buf uint8, start (N,) int64 cursor of the byte after each header, end (N,) int64,
    ok (N,) bool: header is plain CDR little endian)``.
    """
    n = len(payloads)
    lens = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n)
    # Slot i starts at a multiple of 8 plus 4, so slot + 4 is 8-aligned.
    sizes = -(-(lens + 4) // 8) * 8
    slot = np.zeros(n, dtype=np.int64)
    if n:
        slot[1:] = np.cumsum(sizes)[:-1]
    slot += 4
    pads = (sizes - lens).tolist()
    zeros = bytes(16)
    pieces: list[bytes] = [zeros[:4]]
    for p, pad in zip(payloads, pads):
        pieces.append(p)
        pieces.append(zeros[:pad])
    pieces.append(zeros[:8])
    # One join (a single memcpy per payload) instead of per-message numpy slice assignments.
    buf = np.frombuffer(b"".join(pieces), dtype=np.uint8)
    ok = np.fromiter((p[:2] == CDR_LE and len(p) >= 4 for p in payloads), dtype=bool, count=n)
    return buf, slot + 4, slot + lens, ok


def decode_batch(plan: Plan, payloads: list[bytes]) -> tuple[Level, np.ndarray]:
    """Decode ``payloads`` (each a full CDR message incl. the 4-byte header) with ``plan``.

    Returns ``(Level over the good messages, good (N,) bool)``. Messages that are not little-endian
    plain CDR, or whose bytes do not fit the layout, are ``False`` in ``good`` and left out; the batch is
    bisected to isolate them, so one bad message costs O(log N) extra batch decodes.
    """
    good = np.zeros(len(payloads), dtype=bool)
    parts: list[tuple[np.ndarray, Level]] = []

    def run(idx: np.ndarray) -> None:
        if not len(idx):
            return
        buf, start, end, ok = pack_payloads([payloads[i] for i in idx])
        if not ok.all():
            run(idx[ok])
            return
        try:
            lvl, _ = _Reader(buf).decode(plan.ops, start, end)
        except (CorruptDataError, IndexError, ValueError):
            if len(idx) == 1:
                return
            half = len(idx) // 2
            run(idx[:half])
            run(idx[half:])
            return
        good[idx] = True
        parts.append((idx, lvl))

    run(np.arange(len(payloads)))
    parts.sort(key=lambda p: int(p[0][0]))
    if not parts:
        # Still return the full (empty) column structure.
        empty = np.zeros(0, dtype=np.int64)
        lvl, _ = _Reader(np.zeros(8, dtype=np.uint8)).decode(plan.ops, empty, empty)
        return lvl, good
    return concat_levels([p[1] for p in parts]), good


def concat_levels(levels: list[Level]) -> Level:
    """Concatenate Levels of the same plan (instance order kept)."""
    if len(levels) == 1:
        return levels[0]
    if not levels:
        return Level(0)
    out = Level(sum(lv.n for lv in levels))
    first = levels[0]
    for k in first.cols:
        out.cols[k] = np.concatenate([lv.cols[k] for lv in levels])
    for k in first.strs:
        out.strs[k] = [s for lv in levels for s in lv.strs[k]]
    for k in first.seqs:
        offs = []
        base = 0
        for lv in levels:
            o = lv.seqs[k][0]
            offs.append(o[:-1] + base)
            base += int(o[-1])
        offs.append(np.array([base], dtype=np.int64))
        out.seqs[k] = (np.concatenate(offs), concat_levels([lv.seqs[k][1] for lv in levels]))
    return out


# ------------------------------------------------------------------------------------- encoding
class _Writer:
    def __init__(self, buf: np.ndarray | None) -> None:
        self.buf = buf

    def _window(self, size: int) -> np.ndarray:
        assert self.buf is not None
        return np.lib.stride_tricks.as_strided(self.buf, (len(self.buf) - size + 1, size), (1, 1))

    def _put_u32(self, pos: np.ndarray, val: np.ndarray) -> None:
        assert self.buf is not None
        self.buf.view("<u4")[pos >> 2] = val

    def walk(self, ops: list, pos: np.ndarray, lvl: Level, ids: np.ndarray | None) -> np.ndarray:
        """Measure (``buf is None``) or write instances ``ids`` (None = all) of ``lvl`` at ``pos``."""
        write = self.buf is not None
        for op in ops:
            if isinstance(op, _Align):
                pos = _align(pos, op.align)
            elif isinstance(op, _Fixed):
                if write and len(pos):
                    rec = np.zeros(len(pos), dtype=op.dtype)
                    for name in op.names:
                        col = lvl.cols[name]
                        rec[name] = col if ids is None else col[ids]
                    self._window(op.size)[pos] = rec.view(np.uint8).reshape(len(pos), op.size)
                pos = pos + op.size
            elif isinstance(op, _Str):
                if op.align4:
                    pos = _align(pos, 4)
                strs = lvl.strs[op.path]
                sel = strs if ids is None else [strs[i] for i in ids.tolist()]
                enc = [s.encode("utf-8") + b"\x00" for s in sel]
                ln = np.fromiter((len(e) for e in enc), dtype=np.int64, count=len(enc))
                if write:
                    assert self.buf is not None
                    self._put_u32(pos, ln)
                    for p, e in zip((pos + 4).tolist(), enc):
                        self.buf[p : p + len(e)] = np.frombuffer(e, dtype=np.uint8)
                pos = pos + 4 + ln
            else:
                pos = self._seq(op, pos, lvl, ids)
        return pos

    def _seq(self, op: _Seq, pos: np.ndarray, lvl: Level, ids: np.ndarray | None) -> np.ndarray:
        off, child = lvl.seqs[op.path]
        if op.align4:
            pos = _align(pos, 4)
        lo = off[:-1] if ids is None else off[:-1][ids]
        cnt = (off[1:] - off[:-1]) if ids is None else (off[1:] - off[:-1])[ids]
        if self.buf is not None:
            self._put_u32(pos, cnt)
        pos = pos + 4
        total = int(cnt.sum())
        rank = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        elem_ids = np.repeat(lo, cnt) + rank
        if op.stride:
            first = _align(pos, op.first_align)
            starts = np.repeat(first, cnt) + rank * op.stride
            end = np.where(cnt > 0, first + cnt * op.stride, pos)
            if op.first_align > 1:
                end = np.where(cnt > 0, end - (op.stride - op.elem[-1].size), pos)
        else:
            measure = _Writer(None)
            starts = np.empty(total, dtype=np.int64)
            end = pos.copy()
            base = np.cumsum(cnt) - cnt
            act = np.flatnonzero(cnt > 0)
            cur = pos[act]
            j = 0
            while len(act):
                starts[base[act] + j] = cur
                cur = measure.walk(op.elem, cur, child, lo[act] + j)
                j += 1
                keep = cnt[act] > j
                end[act[~keep]] = cur[~keep]
                act, cur = act[keep], cur[keep]
        if self.buf is not None and total:
            self.walk(op.elem, starts, child, elem_ids)
        return end


def encode_batch(plan: Plan, lvl: Level) -> list[bytes]:
    """Serialize the ``lvl.n`` message instances of ``lvl`` to CDR payloads (header ``00 01 00 00``)."""
    n = lvl.n
    zero = np.zeros(n, dtype=np.int64)
    sizes = _Writer(None).walk(plan.ops, zero.copy(), lvl, None)
    # Same packing as the decoder: CDR origin of each message 8-aligned in one buffer.
    slot = np.zeros(n, dtype=np.int64)
    if n:
        padded = -(-(sizes + 4) // 8) * 8
        slot[1:] = np.cumsum(padded)[:-1]
    slot += 4
    total = int(slot[-1] + sizes[-1] + 8) if n else 8
    buf = np.zeros(-(-total // 8) * 8, dtype=np.uint8)
    _Writer(buf).walk(plan.ops, slot + 4, lvl, None)
    buf[(slot[:, None] + np.arange(2)).ravel()] = np.tile(np.frombuffer(CDR_LE, dtype=np.uint8), n)
    mv = memoryview(buf)
    return [bytes(mv[s : s + 4 + z]) for s, z in zip(slot.tolist(), sizes.tolist())]


__all__ = ["CDR_LE", "CorruptDataError", "Level", "Plan", "compile_plan", "concat_levels", "decode_batch",
           "encode_batch", "pack_payloads"]

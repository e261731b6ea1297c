"""Deterministic MCAP writer for the three Autoware topics (either message layout).

Frames are buffered and encoded in batches with the vectorized CDR encoder, then written in the
order of the ``write_*`` calls (a log with out-of-order stamps is reproduced as given). Identical
inputs give byte-identical files: no wall-clock time is written anywhere (attachment ``create_time``
= its ``log_time``), the header ``library`` string is fixed, and zstd output is a pure function of
its input.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from mcap.writer import CompressionType, IndexType, Writer

from rotr_data.errors import with_filename
from rotr_data.ros2 import autoware as aw
from rotr_data.ros2.cdr import encode_batch
from rotr_data.ros2.frames import ObjectsFrame, OdometryFrame, TrafficSignalsFrame

LIBRARY = "rotr-autoware-mcap-writer/1"
"""Constant MCAP header ``library`` (the mcap package default embeds its version, which would make the
bytes depend on the installed mcap)."""
METADATA_NAME = "rotr.log"


class _NamedStream:
    """A binary file whose write errors (a full disk) name the log being written, not the temporary file and not
    nothing: the mcap writer's ``stream.write`` raises a bare ``OSError(ENOSPC)``."""

    def __init__(self, fh: BinaryIO, path: Path) -> None:
        self._fh = fh
        self._path = path

    def _call(self, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except OSError as exc:
            named = with_filename(exc, self._path)
            if named is exc:
                raise
            raise named from exc

    def write(self, data: bytes) -> int:
        return self._call(self._fh.write, data)

    def flush(self) -> None:
        self._call(self._fh.flush)

    def close(self) -> None:
        self._call(self._fh.close)

    def __getattr__(self, name: str) -> Any:  # tell(), fileno(), …
        return getattr(self._fh, name)


@dataclass
class AutowareTopics:
    """Topic names of the three Autoware streams."""

    objects: str = "/perception/object_recognition/tracking/objects"
    signals: str = "/perception/traffic_light_recognition/traffic_signals"
    odometry: str = "/localization/kinematic_state"


class AutowareMcapWriter:
    """Write ``TrackedObjects``, traffic-signal and ``Odometry`` messages to an MCAP file.

    ``legacy=True`` writes ``autoware_auto_perception_msgs`` (``TrackedObjects``, ``TrafficSignalArray``);
    otherwise ``autoware_perception_msgs`` (``TrackedObjects``, ``TrafficLightGroupArray``). The log time
    of every message is its ``stamp_ns``. ``metadata`` is written as the MCAP Metadata record
    ``rotr.log``. Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        legacy: bool = False,
        topics: AutowareTopics | None = None,
        metadata: dict[str, str] | None = None,
        batch_size: int = 512,
        chunk_size: int = 1 << 20,
    ) -> None:
        self.path = Path(path)
        self.topics = topics or AutowareTopics()
        self.legacy = legacy
        self.batch_size = batch_size
        # Written to a temporary file and renamed on close(), so a crash never leaves a half-written log
        # under the final name.
        self._tmp = self.path.with_name(f".{self.path.name}.tmp")
        self._fh = _NamedStream(open(self._tmp, "wb"), self.path)  # noqa: SIM115 - closed in close()/abort()
        self._w = Writer(self._fh, chunk_size=chunk_size, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
        self._w.start(profile="ros2", library=LIBRARY)
        self._codecs = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        for kind, (name, text) in aw.layout_schemas(legacy).items():
            sid = self._w.register_schema(name=name, encoding="ros2msg", data=text.encode("utf-8"))
            topic = getattr(self.topics, kind)
            self._channels[kind] = self._w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            self._codecs[kind] = aw.make_codec(kind, name, text, source=str(self.path))
            self._seq[kind] = 0
        self._pending: dict[str, list] = {k: [] for k in self._codecs}
        if metadata:
            self._w.add_metadata(METADATA_NAME, {str(k): str(v) for k, v in sorted(metadata.items())})
        self._closed = False
        self._calls = 0

    # ----------------------------------------------------------------------------------- inputs
    def attach_map(self, name: str, data: bytes, log_time_ns: int) -> None:
        """Attach a map file (e.g. ``"town.osm"``); media type ``application/xml`` for ``.osm``."""
        media = "application/xml" if name.endswith(".osm") else "application/octet-stream"
        # Close the open chunk first so the attachment lands *after* the messages written so far; otherwise
        # the mcap writer emits it before the still-buffered chunk, and a file cut inside a large map
        # attachment loses every message.
        self.flush()
        finalize = getattr(self._w, "_Writer__finalize_chunk", None)
        if finalize is not None:
            finalize()
        self._w.add_attachment(create_time=log_time_ns, log_time=log_time_ns, name=name, media_type=media, data=data)

    def write_objects(self, frame: ObjectsFrame) -> None:
        self._push("objects", frame)

    def write_signals(self, frame: TrafficSignalsFrame) -> None:
        self._push("signals", frame)

    def write_odometry(self, frame: OdometryFrame) -> None:
        self._push("odometry", frame)

    def write_objects_batch(self, frames: list[ObjectsFrame]) -> None:
        for f in frames:
            self._push("objects", f, flush=False)
        self._maybe_flush()

    def write_signals_batch(self, frames: list[TrafficSignalsFrame]) -> None:
        for f in frames:
            self._push("signals", f, flush=False)
        self._maybe_flush()

    def write_odometry_batch(self, frames: list[OdometryFrame]) -> None:
        for f in frames:
            self._push("odometry", f, flush=False)
        self._maybe_flush()

    def add_topic(self, topic: str, *, schema_name: str, schema_text: str, message_encoding: str = "cdr") -> int:
        """Register another topic (e.g. a point cloud beside the Autoware topics); returns its channel id for
        :meth:`write_raw`. Its messages are written as given, never decoded by rotr."""
        sid = self._w.register_schema(name=schema_name, encoding="ros2msg", data=schema_text.encode("utf-8"))
        return self._w.register_channel(topic=topic, message_encoding=message_encoding, schema_id=sid)

    def write_raw(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Write one already-encoded message on a channel of :meth:`add_topic` (after what is buffered)."""
        self.flush()
        self._w.add_message(channel_id=channel_id, log_time=log_time_ns, data=data, publish_time=log_time_ns)

    # --------------------------------------------------------------------------------- internals
    def _push(self, kind: str, frame: object, *, flush: bool = True) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: writer is closed")
        self._pending[kind].append((self._calls, frame))
        self._calls += 1
        if flush:
            self._maybe_flush()

    def _maybe_flush(self) -> None:
        if sum(len(v) for v in self._pending.values()) >= self.batch_size:
            self.flush()

    def flush(self) -> None:
        """Encode and write everything buffered."""
        batch_types = {"objects": aw.ObjectsBatch, "signals": aw.SignalsBatch, "odometry": aw.OdometryBatch}
        out: list[tuple[int, int, int, bytes, str]] = []
        for kind, pending in self._pending.items():
            if not pending:
                continue
            codec = self._codecs[kind]
            batch = batch_types[kind].from_frames([f for _, f in pending])
            payloads = encode_batch(codec.plan, codec.to_level(batch))
            for (call, f), pl in zip(pending, payloads):
                out.append((call, int(f.stamp_ns), self._seq[kind], pl, kind))
                self._seq[kind] += 1
            self._pending[kind] = []
        out.sort(key=lambda r: r[0])
        for _, t, seq, pl, kind in out:
            self._w.add_message(channel_id=self._channels[kind], log_time=t, data=pl, publish_time=t, sequence=seq)

    def close(self) -> None:
        if self._closed:
            return
        self.flush()
        self._w.finish()
        self._fh.close()
        os.replace(self._tmp, self.path)
        self._closed = True

    def abort(self) -> None:
        """Discard the file being written (after an error)."""
        if self._closed:
            return
        self._fh.close()
        self._tmp.unlink(missing_ok=True)
        self._closed = True

    def __enter__(self) -> AutowareMcapWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

"""Writing shards: :class:`ShardWriter` and the row encoders (``rotr_data.shards``)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import zstandard

from rotr_data import safepath
from rotr_data.canonical.io import publish_file, with_filename
from rotr_data.shardio.format import META_KEY, route_columns, sha256_path, shard_schema


class ShardWriter:
    """Writes rows of one split into shards of about ``target_bytes``, each atomically (temp + rename).

    Deterministic: shard boundaries depend only on the row sizes, never on timing or worker count.
    """

    def __init__(self, out_dir: Path, split: str, meta: dict[str, Any], target_bytes: int, *,
                 batch_rows: int = 256, rel_prefix: str = "") -> None:
        self.out_dir, self.split = Path(out_dir), split
        self.meta = meta
        self.schema = shard_schema(meta["columns"]).with_metadata(
            {META_KEY: json.dumps(meta, sort_keys=True).encode()})
        self.target, self.batch_rows = target_bytes, batch_rows
        self.rel_prefix = rel_prefix
        self.shards: list[dict[str, Any]] = []
        self._pending: list[pa.RecordBatch] = []
        """Arrow pieces of the record batch being filled (from :meth:`add_batch`, and :meth:`add`'s rows)."""
        self._sliced = False
        """Whether a piece is a slice of a caller's batch (whose buffers must be compacted before writing)."""
        self._rows: dict[str, list[Any]] = {f.name: [] for f in self.schema}
        self._n_pending = 0
        self._bytes = 0
        self._writer: pa.ipc.RecordBatchFileWriter | None = None
        self._tmp: str | None = None
        self._first = self._last = ""
        self._count = 0

    def _open(self) -> None:
        safepath.ensure_dir(self.out_dir)  # never into a linked folder of the output folder
        fd, self._tmp = tempfile.mkstemp(dir=self.out_dir, prefix=".shard.", suffix=".tmp")
        os.close(fd)
        self._sink = pa.OSFile(self._tmp, "wb")
        self._writer = pa.ipc.new_file(self._sink, self.schema)

    def _rows_to_piece(self) -> None:
        """Row values added with :meth:`add` -> one Arrow piece, after the pieces added before them."""
        if self._rows["event_id"]:
            arrays = [pa.array(self._rows[f.name], type=f.type) for f in self.schema]
            self._pending.append(pa.RecordBatch.from_arrays(arrays, schema=self.schema))
            self._rows = {f.name: [] for f in self.schema}

    def _writing(self) -> Path:
        """The shard being written (named by an operating-system error while writing it, e.g. a full disk)."""
        return self.out_dir / f"{self.split}-{len(self.shards):05d}.arrow"

    def _flush_batch(self) -> None:
        try:
            self._write_pending()
        except OSError as exc:
            named = with_filename(exc, self._writing())
            if named is exc:
                raise
            raise named from exc

    def _write_pending(self) -> None:
        if not self._n_pending:
            return
        if self._writer is None:
            self._open()
        self._rows_to_piece()
        # One record batch with buffers of exactly its rows, whatever pieces it was added in: a slice keeps its
        # parent's whole value buffers, which the IPC writer would copy out in full. ``take`` compacts them.
        if len(self._pending) == 1 and not self._sliced:  # built from add()'s rows: already exactly sized
            self._writer.write_batch(self._pending[0])  # type: ignore[union-attr]
        else:
            table = pa.Table.from_batches(self._pending, schema=self.schema)
            table = table.take(pa.array(np.arange(table.num_rows))).combine_chunks()
            for batch in table.to_batches():
                self._writer.write_batch(batch)  # type: ignore[union-attr]
        self._pending = []
        self._sliced = False
        self._n_pending = 0

    def row_bytes(self, batch: pa.RecordBatch) -> np.ndarray:
        """int64 (rows,): the tensor bytes of each row, as :meth:`add` counts them."""
        total = np.zeros(batch.num_rows, dtype=np.int64)
        for name in self.meta["columns"]:
            col = batch.column(name)
            if pa.types.is_fixed_size_binary(col.type):
                total += col.type.byte_width
            else:
                total += pc.binary_length(col).to_numpy(zero_copy_only=False).astype(np.int64)
        return total

    def add_batch(self, batch: pa.RecordBatch) -> None:
        """Add the rows of ``batch`` (shard schema) in order, columnar: the same shards, record batches and bytes
        as :meth:`add` row by row, without turning any column into Python objects."""
        n = batch.num_rows
        if n == 0:
            return
        batch = pa.RecordBatch.from_arrays(batch.columns, schema=self.schema)  # the writer's metadata
        self._rows_to_piece()
        sizes = self.row_bytes(batch)
        ids = batch.column("event_id")
        i = 0
        while i < n:
            if self._writer is None and not self._n_pending:
                self._first = ids[i].as_py()
            room = min(self.batch_rows - self._n_pending, n - i)
            cum = self._bytes + np.cumsum(sizes[i:i + room])
            hit = np.flatnonzero(cum >= self.target)
            take = int(hit[0]) + 1 if len(hit) else room
            self._pending.append(batch.slice(i, take))
            self._sliced = True
            self._n_pending += take
            self._count += take
            self._bytes = int(cum[take - 1])
            self._last = ids[i + take - 1].as_py()
            i += take
            if self._n_pending >= self.batch_rows:
                self._flush_batch()
            if self._bytes >= self.target:
                self._close_shard()

    def add(self, row: dict[str, Any]) -> None:
        """Add one row: strings, ``t0_ns`` int, and bytes per tensor column (see :func:`encode_event`)."""
        if self._writer is None and not self._n_pending:
            self._first = row["event_id"]
        for k, v in row.items():
            self._rows[k].append(v)
        self._n_pending += 1
        self._count += 1
        self._last = row["event_id"]
        self._bytes += sum(len(row[k]) for k in self.meta["columns"])
        if self._n_pending >= self.batch_rows:
            self._flush_batch()
        if self._bytes >= self.target:
            self._close_shard()

    def _close_shard(self) -> None:
        self._flush_batch()
        if self._writer is None:
            return
        final = self._writing()
        name = final.name
        try:
            self._writer.close()
            self._sink.close()
            publish_file(self._tmp, final)  # type: ignore[arg-type]
        except OSError as exc:
            named = with_filename(exc, final)
            if named is exc:
                raise
            raise named from exc
        self.shards.append({
            "path": self.rel_prefix + name, "sha256": sha256_path(final), "rows": self._count,
            "bytes": final.stat().st_size, "first_event_id": self._first, "last_event_id": self._last,
        })
        self._writer = None
        # Each shard counts its own rows and bytes: the next one starts empty.
        self._count = 0
        self._bytes = 0

    def close(self) -> list[dict[str, Any]]:
        self._close_shard()
        return self.shards

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._sink.close()
            Path(self._tmp).unlink(missing_ok=True)  # type: ignore[arg-type]
            self._writer = None
        self._count = 0
        self._bytes = 0


def encode_route(route: dict[str, np.ndarray]) -> dict[str, bytes]:
    """The route prior columns (:func:`route_columns`) of one event -> their shard row bytes."""
    return {name: np.ascontiguousarray(route[name], dtype=col["dtype"]).tobytes()
            for name, col in route_columns().items()}


def encode_event(r: Any, meta_row: dict[str, Any], cctx: zstandard.ZstdCompressor,
                 route: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """One :class:`~rotr_data.raster.render.EventRaster` + its metadata strings (+ its route prior columns,
    :func:`route_columns`, which a v2 shard needs: :func:`encode_route`) -> a shard row."""
    row = dict(meta_row)
    if route is not None:
        row.update(encode_route(route))
    row["layers"] = cctx.compress(np.ascontiguousarray(r.layers).tobytes())
    for name, dt in (("target_state", "<f4"), ("target_pix", "<i4"), ("others_index", "<i4"),
                     ("others_state", "<f4"), ("future_xy", "<f4"), ("future_valid", "|b1"), ("future_cell", "<i4"),
                     ("history_xy", "<f4"), ("history_valid", "|b1"), ("t0_vel", "<f4"), ("t0_acc", "<f4"),
                     ("map_from_raster", "<f8")):
        row[name] = np.ascontiguousarray(getattr(r, name), dtype=dt).tobytes()
    return row

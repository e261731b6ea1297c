"""Compressed, self-describing event shards (``DIR/shards/<split>/<split>-NNNNN.arrow``).

Format (schema ``rotr.shard`` version 2, :data:`SHARD_SPEC`): an **Arrow IPC file** (Feather v2) without
IPC-level compression, one row per event, so a memory map gives zero-copy random access by row and the
file can be streamed batch by batch. Numeric tensors are stored as raw little-endian bytes in
``fixed_size_binary`` columns (fixed shapes) or ``binary`` columns (sparse, variable length); the bulky
uint8 layers are one **zstd frame per row** (``layers`` column), so any row decodes on its own and shards can
be re-cut by copying bytes. The schema metadata key ``rotr.shard`` holds a JSON document with, per column,
``dtype``, ``shape`` (-1: variable) and ``encoding`` (``raw`` / ``zstd``), plus the palettes, the bit layout
of the dynamic layer, the channel table and the raster config. Values are physical (unscaled); the
normalization scales live in ``manifest.json`` (``stages.normalize``) and are applied by the loaders.
Version 2 added the route prior columns (:func:`route_columns`); version 1 shards are still read.

Load one event with pyarrow and numpy only (:data:`README_SNIPPET`, executed by ``tests/test_shards.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import zstandard

from rotr_data import safepath
from rotr_data.canonical.io import publish_file, schema_difference, with_filename
from rotr_data.canonical.spec import FieldSpec, TableSpec
from rotr_data.errors import InputError, SchemaError
from rotr_data.manifest import MANIFEST_FILE, manifest_path, read_manifest

SHARD_VERSION = 2
READ_VERSIONS = (1, 2)
"""Shard schema versions this rotr reads. v2 added the route prior columns (:func:`route_columns`); a v1 shard
(without them) is read as it is, and ``rotr_model`` computes the route prior from the canonical maps for it."""
META_KEY = b"rotr.shard"

ROUTE_POINTS = 41
"""Points of the stored route prior (``route_xy``), every ``ROUTE_STEP_M`` of arc length from the target."""
ROUTE_STEP_M = 2.0
ROUTE_FEATURES = 8
"""Route features per event (``route_feat``; their meaning: ``rotr_model.context``)."""

README_SNIPPET = '''\
import json, numpy as np, pyarrow as pa
table = pa.ipc.open_file(pa.memory_map(SHARD_PATH)).read_all()
meta = json.loads(table.schema.metadata[b"rotr.shard"])
def get(name, row):
    col, raw = meta["columns"][name], table[name][row].as_py()
    if col["encoding"] == "zstd":
        raw = pa.decompress(raw, int(np.prod(col["shape"])), codec="zstd", asbytes=True)
    return np.frombuffer(raw, col["dtype"]).reshape(col["shape"])
layers, future_xy = get("layers", 0), get("future_xy", 0)  # (1+T, H, W) uint8, (F, 2) float32 m
'''
"""Load row 0 of a shard with pyarrow + numpy only (``SHARD_PATH`` is the shard's path)."""

STRING_COLUMNS = ("event_id", "split", "intersection_id", "map_id", "log_id", "track_id", "object_class",
                  "maneuver", "licence")


def tensor_columns(t: int, f: int, h: int, w: int) -> dict[str, dict[str, Any]]:
    """dtype / shape / encoding of every tensor column for T history frames, F future steps, H x W pixels."""
    return {
        "layers": {"dtype": "uint8", "shape": [1 + t, h, w], "encoding": "zstd",
                   "doc": "layer 0: road palette index; 1..T: dynamic bit fields (light | other << 2 | target << 5)"},
        "target_state": {"dtype": "<f4", "shape": [t, 7], "encoding": "raw", "doc": "target state E_i per frame"},
        "target_pix": {"dtype": "<i4", "shape": [t], "encoding": "raw", "doc": "flat r*W+c of the target, -1 none"},
        "others_index": {"dtype": "<i4", "shape": [-1], "encoding": "raw", "doc": "flat t*H*W+r*W+c, sorted"},
        "others_state": {"dtype": "<f4", "shape": [-1, 7], "encoding": "raw", "doc": "summed E_-i per pixel"},
        "future_xy": {"dtype": "<f4", "shape": [f, 2], "encoding": "raw", "doc": "m, raster frame"},
        "future_valid": {"dtype": "|b1", "shape": [f], "encoding": "raw", "doc": "future step known"},
        "future_cell": {"dtype": "<i4", "shape": [f], "encoding": "raw", "doc": "flat grid cell, -1 outside"},
        "history_xy": {"dtype": "<f4", "shape": [t, 2], "encoding": "raw", "doc": "m, raster frame"},
        "history_valid": {"dtype": "|b1", "shape": [t], "encoding": "raw", "doc": "history frame known"},
        "t0_vel": {"dtype": "<f4", "shape": [2], "encoding": "raw", "doc": "m/s, raster frame"},
        "t0_acc": {"dtype": "<f4", "shape": [2], "encoding": "raw", "doc": "m/s^2, raster frame"},
        "map_from_raster": {"dtype": "<f8", "shape": [3, 3], "encoding": "raw", "doc": "homogeneous, m"},
        **route_columns(),
    }


def route_columns() -> dict[str, dict[str, Any]]:
    """The route prior columns (schema v2; ``rotr_data.raster.route``): the Rules baseline's lane path of the
    target as a model given the road sees it, computed at rasterize time from the canonical map and the event's
    ``tl_state``. A model without the road uses the ray along the heading instead (built from the kinematics at
    load time), and one without the dynamic group drops the light terms (``rotr_model.context``)."""
    return {
        "route_xy": {"dtype": "<f4", "shape": [ROUTE_POINTS, 2], "encoding": "raw",
                     "doc": f"m, raster frame: the Rules lane path every {ROUTE_STEP_M:g} m of arc length from the "
                            "target (row 0: the origin); the ray along the heading where no lane matches"},
        "route_feat": {"dtype": "<f4", "shape": [ROUTE_FEATURES], "encoding": "raw",
                       "doc": "matched, stop-line distance / 50 m (1: none), red light, stop sign, green/yellow "
                              "light, sin of the lane's heading change at 15 m and 30 m, 1 - cos at 30 m"},
        "route_halt_m": {"dtype": "<f8", "shape": [2], "encoding": "raw",
                         "doc": "m along route_xy to the stop line where the Rules follower halts: a red light, "
                                "a stop sign (inf: none)"},
    }


ROUTE_KEYS = tuple(route_columns())
"""Names of the route prior columns (present in v2 shards only)."""


def _nbytes(col: dict[str, Any]) -> int:
    return int(np.prod(col["shape"])) * np.dtype(col["dtype"]).itemsize


def shard_schema(columns: dict[str, dict[str, Any]]) -> pa.Schema:
    fields = [pa.field(n, pa.string(), nullable=False) for n in STRING_COLUMNS]
    fields.append(pa.field("t0_ns", pa.int64(), nullable=False))
    for name in sorted(columns):  # sorted: the JSON metadata is written with sorted keys
        col = columns[name]
        var = -1 in col["shape"] or col["encoding"] != "raw"
        fields.append(pa.field(name, pa.binary() if var else pa.binary(_nbytes(col)), nullable=False))
    return pa.schema(fields)


_DOCS = {
    "event_id": "Event id (events.parquet)", "split": "train, val or test", "intersection_id": "map_id/id",
    "map_id": "Map id", "log_id": "Log id", "track_id": "Target track id", "object_class": "Target class at t0",
    "maneuver": "Maneuver label", "licence": "Licence tag of the source log",
}
SHARD_SPEC = TableSpec(
    name="shard",
    version=SHARD_VERSION,
    description=("Rasterized events: Arrow IPC file, one row per event; tensor columns are raw little-endian "
                 "bytes (layers: one zstd frame per row); dtype/shape/encoding per column in metadata rotr.shard. "
                 "v2 added the route prior columns route_xy, route_feat and route_halt_m (v1 shards are still read: "
                 "rotr-model then computes the route prior from the canonical maps; re-run `rotr-data rasterize` "
                 "to add them)"),
    sort_by=("log_id", "t0_ns", "track_id"),
    fields=tuple(
        [FieldSpec(n, pa.string(), "", _DOCS[n]) for n in STRING_COLUMNS]
        + [FieldSpec("t0_ns", pa.int64(), "ns", "Prediction time")]
        + [FieldSpec(f.name, f.type, "", _c[f.name]["doc"] + f" ({_c[f.name]['dtype']} {_c[f.name]['shape']}, "
                     f"{_c[f.name]['encoding']})")
           for _c in [tensor_columns(6, 5, 128, 128)] for f in list(shard_schema(_c))[len(STRING_COLUMNS) + 1:]]
    ),
)
"""Versioned doc of the shard table (default geometry: T=6, F=5, 128 px); exported to ``schemas/``."""


# ----------------------------------------------------------------------------------------------- writing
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


def _sha256_remote(uri: str) -> str:
    from rotr_data.storage import COPY_BLOCK, open_fs

    fs, path = open_fs(uri)
    h = hashlib.sha256()
    try:
        with fs.open_input_stream(path) as fh:
            while block := fh.read(COPY_BLOCK):
                h.update(block)
    except FileNotFoundError:
        raise InputError(f"shard {uri}: missing (listed in manifest.json)") from None
    return h.hexdigest()


def sha256_path(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 22):
            h.update(block)
    return h.hexdigest()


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


# ----------------------------------------------------------------------------------------------- reading
@dataclass
class ShardRef:
    """One shard as listed in the manifest: a local path, or a URI string for a dataset in an object store."""

    path: Path | str
    sha256: str
    rows: int
    first_event_id: str = ""
    last_event_id: str = ""


class Shard:
    """A verified shard with zero-copy numpy views of its columns, per record batch.

    A local shard is memory-mapped and all its batches are validated on open. A shard at an object-store URI
    (``s3://``, ``gs://``) is opened as a random-access file: the footer and the first batch are read on open,
    every other batch when a row of it is first asked for (one range read each), and each is validated when
    read. ``verify`` on a URI streams the whole object once to check its sha256; off, only the structure and
    the row counts are checked. The writer's rule that every batch but the last holds ``batch_rows`` rows
    (:class:`ShardWriter`) gives the batch of a row without reading the others.
    """

    def __init__(self, ref: ShardRef, columns: dict[str, dict[str, Any]] | None = None, *, verify: bool = True
                 ) -> None:
        from rotr_data.storage import CountingFile, is_remote

        self.ref = ref
        p = ref.path
        self.remote = is_remote(str(p))
        self.file: CountingFile | None = None
        if not self.remote and not Path(p).exists():
            raise InputError(f"shard {p}: missing (listed in manifest.json with {ref.rows} rows)")
        if verify:
            got = _sha256_remote(str(p)) if self.remote else sha256_path(Path(p))
            if got != ref.sha256:
                raise InputError(f"shard {p}: checksum mismatch (sha256 {got}, manifest {ref.sha256}): "
                                 "the file is corrupt or was modified; rebuild with `rotr-data rasterize`")
        try:
            if self.remote:
                self.file = CountingFile(str(p))
                self._reader = pa.ipc.open_file(self.file)
            else:
                self._mm = pa.memory_map(str(p))
                self._reader = pa.ipc.open_file(self._mm)
            schema = self._reader.schema
            n_batches = self._reader.num_record_batches
            batches: list[pa.RecordBatch | None] = [None] * n_batches
            # Offsets and UTF-8 are checked when a batch is read, so a damaged file (unverified, or damaged after
            # the checksum) is an error naming the shard, never an out-of-bounds read later.
            for i in range(n_batches if not self.remote else min(1, n_batches)):
                batches[i] = self._reader.get_batch(i)
                batches[i].validate(full=True)  # type: ignore[union-attr]
        except (pa.ArrowException, OSError) as exc:  # any Arrow error: a flipped byte can land anywhere
            raise InputError(f"shard {p}: truncated or not an Arrow IPC shard: {exc}") from None
        self._check_meta(schema, columns)
        self.batches = batches
        if self.remote:
            rows = [0] * n_batches
            if n_batches:
                width = batches[0].num_rows  # type: ignore[union-attr]
                rows = [width] * (n_batches - 1) + [ref.rows - width * (n_batches - 1)]
                if not 0 < rows[-1] <= max(width, 1):
                    raise InputError(f"shard {p}: {n_batches} record batches of {width} rows cannot hold the "
                                     f"{ref.rows} rows manifest.json lists")
            self._expected_rows = rows
        else:
            self._expected_rows = [b.num_rows for b in batches]  # type: ignore[union-attr]
        self.num_rows = sum(self._expected_rows)
        if self.num_rows != ref.rows:
            raise InputError(f"shard {p}: {self.num_rows} rows, manifest.json lists {ref.rows}")
        self.starts = np.cumsum([0, *self._expected_rows])
        self._views: list[dict[str, Any] | None] = [None] * n_batches

    def _check_meta(self, schema: pa.Schema, columns: dict[str, dict[str, Any]] | None) -> None:
        p = self.ref.path
        raw = (schema.metadata or {}).get(META_KEY)
        if raw is None:
            raise SchemaError(f"shard {p}: no {META_KEY.decode()} metadata; not a rotr shard")
        try:
            self.meta = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SchemaError(f"shard {p}: unreadable {META_KEY.decode()} metadata: {exc}") from None
        if not isinstance(self.meta, dict) or not isinstance(self.meta.get("columns"), dict):
            raise SchemaError(f"shard {p}: {META_KEY.decode()} metadata is not a shard description")
        version = self.meta.get("version")
        if version not in READ_VERSIONS:
            raise SchemaError(f"shard {p}: shard schema version {version!r}, this rotr reads versions "
                              f"{', '.join(map(str, READ_VERSIONS))}")
        route = {k: self.meta["columns"].get(k) for k in ROUTE_KEYS}
        if version >= 2 and route != route_columns():
            raise SchemaError(f"shard {p}: a v{version} shard needs the route prior columns {route_columns()}, "
                              f"got {route}; re-run `rotr-data rasterize`")
        if version < 2 and any(v is not None for v in route.values()):
            raise SchemaError(f"shard {p}: a v{version} shard has no route prior columns, got {route}")
        self.version = int(version)
        if columns is not None and self.meta["columns"] != columns:
            raise SchemaError(f"shard {p}: tensor shapes/dtypes {self.meta['columns']} differ from the manifest's")
        try:
            expected = shard_schema(self.meta["columns"])
        except (KeyError, TypeError, ValueError) as exc:
            raise SchemaError(f"shard {p}: malformed column description in {META_KEY.decode()}: {exc!r}") from None
        if not schema.remove_metadata().equals(expected):
            raise SchemaError(f"shard {p}: Arrow schema does not match shard schema v{version}: "
                              f"{schema_difference(expected, schema.remove_metadata())}")
        self.columns = self.meta["columns"]

    def batch(self, b: int) -> pa.RecordBatch:
        """Record batch ``b`` (read and validated on first use for a shard at a URI)."""
        bt = self.batches[b]
        if bt is None:
            try:
                bt = self._reader.get_batch(b)
                bt.validate(full=True)
            except (pa.ArrowException, OSError) as exc:
                raise InputError(f"shard {self.ref.path}: record batch {b} is damaged: {exc}") from None
            if bt.num_rows != self._expected_rows[b]:
                raise InputError(f"shard {self.ref.path}: record batch {b} holds {bt.num_rows} rows, expected "
                                 f"{self._expected_rows[b]}")
            self.batches[b] = bt
        return bt

    def views(self, b: int) -> dict[str, Any]:
        """Column views of record batch ``b``: fixed -> ndarray (n, *shape); binary -> (offsets, data)."""
        v = self._views[b]
        if v is None:
            try:
                v = self._make_views(b)
            except (ValueError, TypeError, KeyError) as exc:
                raise SchemaError(f"shard {self.ref.path}: record batch {b} does not fit its column description: "
                                  f"{exc}") from None
            self._views[b] = v
        return v

    def _make_views(self, b: int) -> dict[str, Any]:
        batch = self.batch(b)
        v = {}
        n = batch.num_rows
        for name in STRING_COLUMNS:
            v[name] = np.asarray(batch.column(name).to_pylist(), dtype=object)
        v["t0_ns"] = batch.column("t0_ns").to_numpy()
        for name, col in self.columns.items():
            arr = batch.column(name)
            bufs = arr.buffers()
            if pa.types.is_fixed_size_binary(arr.type):
                width = arr.type.byte_width
                data = np.frombuffer(bufs[1], dtype=np.uint8)[arr.offset * width:(arr.offset + n) * width]
                v[name] = data.view(np.dtype(col["dtype"])).reshape(n, *col["shape"])
            else:
                off = np.frombuffer(bufs[1], dtype=np.int32)[arr.offset:arr.offset + n + 1]
                v[name] = (off, np.frombuffer(bufs[2], dtype=np.uint8) if bufs[2] is not None else
                           np.zeros(0, np.uint8))
        return v

    def locate(self, row: int) -> tuple[int, int]:
        b = int(np.searchsorted(self.starts, row, side="right") - 1)
        return b, row - int(self.starts[b])


def iter_rows(shard: Shard) -> Iterator[tuple[int, int]]:
    for b in range(len(shard.batches)):
        for i in range(int(shard.starts[b + 1] - shard.starts[b])):
            yield b, i


# ------------------------------------------------------------------------------------------ dataset info
@dataclass
class DatasetInfo:
    """What a trainer needs to know about a rasterized dataset (from ``manifest.json``)."""

    dataset_dir: Path | str
    """The dataset folder, or its URI (a string) for a dataset published to an object store."""
    history_frames: int
    channels: int
    size_px: int
    extent_m: float
    future_steps: int
    future_dt_s: float
    grid_cells: int
    grid_forward_offset_m: float
    align: str
    scales: np.ndarray
    """float32 (14,): divisors of state channels 0-13 (99th-percentile magnitudes on train)."""
    split_sizes: dict[str, int]
    channel_table: list[dict[str, Any]]
    columns: dict[str, dict[str, Any]] = field(default_factory=dict)
    shards: dict[str, list[ShardRef]] = field(default_factory=dict)
    history_offsets_s: list[float] = field(default_factory=list)
    future_offsets_s: list[float] = field(default_factory=list)


def read_dataset_info(dataset_dir: Path | str) -> DatasetInfo:
    """Read the rasterize and normalize entries of ``DIR/manifest.json`` (a malformed entry is an
    :class:`InputError` naming the manifest)."""
    from rotr_data.storage import is_remote, join

    where = join(str(dataset_dir), MANIFEST_FILE) if is_remote(dataset_dir) else manifest_path(dataset_dir)
    try:
        info = _read_dataset_info(dataset_dir)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"{where}: malformed rasterize/normalize entry ({type(exc).__name__}: {exc})") from None
    if info.scales.shape != (14,) or not (np.isfinite(info.scales).all() and (info.scales > 0).all()):
        raise InputError(f"{where}: normalize scales must be 14 positive numbers")
    cols = info.columns
    if not (isinstance(cols, dict) and "layers" in cols and all(
            isinstance(c, dict) and isinstance(c.get("shape"), list) and c["shape"]
            and all(isinstance(x, int) and not isinstance(x, bool) and (x > 0 or x == -1) for x in c["shape"])
            and isinstance(c.get("dtype"), str) for c in cols.values())):
        raise InputError(f"{where}: rasterize.columns must describe every tensor column (shape, dtype)")
    for name in ("history_frames", "channels", "size_px", "future_steps", "grid_cells"):
        v = getattr(info, name)
        if not (isinstance(v, int) and not isinstance(v, bool) and v > 0):
            raise InputError(f"{where}: rasterize {name} must be a positive integer, got {v!r}")
    return info


def _read_dataset_info(dataset_dir: Path | str) -> DatasetInfo:
    from rotr_data.storage import is_remote, join, local_path

    remote = is_remote(dataset_dir)
    if remote:
        uri = str(dataset_dir)
        m = read_manifest(uri)
        d: Any = uri

        def at(rel: str) -> Any:
            return join(uri, rel)
    else:
        d = local_path(dataset_dir)
        m = read_manifest(d)

        def at(rel: str) -> Any:
            return d / rel
    ras = m.stages.entry_json("rasterize")
    if not ras:
        raise InputError(f"{d}: manifest.json has no rasterize stage; run `rotr-data rasterize {shlex.quote(str(d))}`")
    norm = m.stages.entry_json("normalize")
    if not norm:
        raise InputError(f"{d}: manifest.json has no normalize stage; run `rotr-data normalize {shlex.quote(str(d))}`")
    t = ras["tensor"]
    cfg = ras["config"]
    from rotr_data.stages.normalize import frame_mismatch

    diff = frame_mismatch(norm.get("config", {}), cfg)
    if diff:
        raise InputError(f"{d}: the normalize scales were computed in another raster frame than the shards "
                         f"({'; '.join(diff)}); run `rotr-data normalize {shlex.quote(str(d))}` with the shards' "
                         "settings")
    shards = {s: [ShardRef(at(x["path"]), x["sha256"], int(x["rows"]), x["first_event_id"], x["last_event_id"])
                  for x in lst] for s, lst in ras["shards"].items()}
    return DatasetInfo(
        dataset_dir=d, history_frames=t["history_frames"], channels=t["channels"], size_px=cfg["size_px"],
        extent_m=cfg["extent_m"], future_steps=t["future_steps"], future_dt_s=t["future_dt_s"],
        grid_cells=cfg["grid_cells"], grid_forward_offset_m=cfg["grid_forward_offset_m"], align=cfg["align"],
        scales=np.asarray(norm["scales"], dtype=np.float32),
        split_sizes={s: sum(r.rows for r in lst) for s, lst in shards.items()},
        channel_table=ras["channel_table"], columns=ras["columns"], shards=shards,
        history_offsets_s=t["history_offsets_s"], future_offsets_s=t["future_offsets_s"],
    )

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
import shlex
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rotr_data.canonical.io import schema_difference
from rotr_data.errors import InputError, SchemaError
from rotr_data.manifest import MANIFEST_FILE, manifest_path, read_manifest
from rotr_data.raster.contract import RasterContract
from rotr_data.raster.spec import frame_mismatch
from rotr_data.shardio.format import (  # noqa: F401  (the format's public names are this module's)
    META_KEY,
    READ_VERSIONS,
    README_SNIPPET,
    ROUTE_FEATURES,
    ROUTE_KEYS,
    ROUTE_POINTS,
    ROUTE_STEP_M,
    SHARD_SPEC,
    SHARD_VERSION,
    STRING_COLUMNS,
    route_columns,
    sha256_path,
    shard_schema,
    tensor_columns,
)
from rotr_data.shardio.writer import ShardWriter, encode_event, encode_route  # noqa: F401  (public names)
from rotr_data.storage import COPY_BLOCK, CountingFile, is_remote, join, local_path, open_fs


def _sha256_remote(uri: str) -> str:

    fs, path = open_fs(uri)
    h = hashlib.sha256()
    try:
        with fs.open_input_stream(path) as fh:
            while block := fh.read(COPY_BLOCK):
                h.update(block)
    except FileNotFoundError:
        raise InputError(f"shard {uri}: missing (listed in manifest.json)") from None
    return h.hexdigest()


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
@dataclass(init=False)
class DatasetInfo:
    """What a trainer needs to know about a rasterized dataset (from ``manifest.json``).

    The raster settings are its :class:`~rotr_data.raster.contract.RasterContract` (``raster``), also readable
    as attributes of their own names (``info.size_px``). It is built from a ``raster`` or from those settings as
    keywords (``DatasetInfo(dir, history_frames=6, ...)``, as before the contract existed)."""

    dataset_dir: Path | str
    """The dataset folder, or its URI (a string) for a dataset published to an object store."""
    raster: RasterContract
    scales: np.ndarray
    """float32 (14,): divisors of state channels 0-13 (99th-percentile magnitudes on train)."""
    split_sizes: dict[str, int]
    channel_table: list[dict[str, Any]]
    columns: dict[str, dict[str, Any]] = field(default_factory=dict)
    shards: dict[str, list[ShardRef]] = field(default_factory=dict)
    history_offsets_s: list[float] = field(default_factory=list)
    future_offsets_s: list[float] = field(default_factory=list)

    def __init__(self, dataset_dir: Path | str, raster: RasterContract | None = None, scales: Any = None,
                 split_sizes: dict[str, int] | None = None, channel_table: list[dict[str, Any]] | None = None,
                 columns: dict[str, dict[str, Any]] | None = None, shards: dict[str, list[ShardRef]] | None = None,
                 history_offsets_s: list[float] | None = None, future_offsets_s: list[float] | None = None,
                 **raster_settings: Any) -> None:
        unknown = sorted(set(raster_settings) - set(RasterContract.field_names()))
        if unknown:
            raise TypeError(f"DatasetInfo: unexpected keyword argument(s) {unknown}")
        if raster is not None and raster_settings:
            raise TypeError("DatasetInfo: give raster or its settings as keywords, not both")
        self.dataset_dir = dataset_dir
        self.raster = raster if raster is not None else RasterContract(**raster_settings)
        self.scales = scales
        self.split_sizes = {} if split_sizes is None else split_sizes
        self.channel_table = [] if channel_table is None else channel_table
        self.columns = {} if columns is None else columns
        self.shards = {} if shards is None else shards
        self.history_offsets_s = [] if history_offsets_s is None else history_offsets_s
        self.future_offsets_s = [] if future_offsets_s is None else future_offsets_s

    history_frames = property(lambda self: self.raster.history_frames)
    channels = property(lambda self: self.raster.channels)
    size_px = property(lambda self: self.raster.size_px)
    extent_m = property(lambda self: self.raster.extent_m)
    future_steps = property(lambda self: self.raster.future_steps)
    future_dt_s = property(lambda self: self.raster.future_dt_s)
    grid_cells = property(lambda self: self.raster.grid_cells)
    grid_forward_offset_m = property(lambda self: self.raster.grid_forward_offset_m)
    align = property(lambda self: self.raster.align)


def read_dataset_info(dataset_dir: Path | str) -> DatasetInfo:
    """Read the rasterize and normalize entries of ``DIR/manifest.json`` (a malformed entry is an
    :class:`InputError` naming the manifest)."""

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

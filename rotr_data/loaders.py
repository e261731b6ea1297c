"""Framework-free loading of rasterized shards: samples, batches and the dense tensor, in numpy.

A *sample* (:meth:`ShardSet.sample`) is the compact form of one event; a *batch* (:func:`collate_numpy`)
stacks samples. Keys (shapes for one sample; a batch adds a leading B, except the sparse ``others_*``):

* ``event_id``, ``split``, ``intersection_id``, ``map_id``, ``log_id``, ``track_id``, ``maneuver``,
  ``object_class``, ``licence``: str; ``t0_ns``: int64.
* ``future_xy`` (F, 2) float32 m, raster frame; ``future_valid`` (F,) bool; ``future_cell`` (F,) int64
  (-1 outside the grid: losses should mask those steps and metrics count them as misses of the grid).
* ``history_xy`` (T, 2) float32; ``history_valid`` (T,) bool; ``t0_vel``, ``t0_acc`` (2,) float32;
  ``map_from_raster`` (3, 3) float64.
* compact layers: ``layers`` (1 + T, H, W) uint8 (0: road palette index, 1..T: dynamic bit fields, see
  :mod:`rotr_data.raster.spec`); ``target_state`` (T, 7) float32 and ``target_pix`` (T,) int64 (-1: none);
  ``others_index`` (N,) int64 flat ``t*H*W + r*W + c``, ``others_state`` (N, 7) float32; in a batch also
  ``others_batch`` (N,) int64, the sample of each entry. State values are divided by the manifest's scales
  when ``normalize`` (default).
* route prior (v2 shards only; :func:`rotr_data.shards.route_columns`): ``route_xy`` (41, 2) float32 m, raster
  frame; ``route_feat`` (8,) float32; ``route_halt_m`` (2,) float64 m. Absent from samples of v1 shards.

Disabled channel groups (``channels``) are zeroed in the compact form already, so the dense shape never
changes. :func:`densify_numpy` builds the dense float32 (B, T, 20, H, W).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import zstandard

from rotr_data.errors import InputError
from rotr_data.raster.spec import (
    DYN_LIGHT_MASK,
    DYN_LIGHT_SHIFT,
    DYN_OTHER_MASK,
    DYN_OTHER_SHIFT,
    DYN_TARGET_SHIFT,
    ROAD_PALETTE,
    check_groups,
    dynamic_lut,
    road_lut,
)
from rotr_data.shards import ROUTE_KEYS, STRING_COLUMNS, DatasetInfo, Shard, ShardRef, read_dataset_info, shard_schema

FIXED_KEYS = ("future_xy", "future_valid", "future_cell", "history_xy", "history_valid", "t0_vel", "t0_acc",
              "map_from_raster", "layers", "target_state", "target_pix")


def _group_mask(groups: tuple[str, ...]) -> int:
    keep = 0xFF
    if "dynamic" not in groups:
        keep &= ~(DYN_LIGHT_MASK << DYN_LIGHT_SHIFT)
    if "other" not in groups:
        keep &= ~(DYN_OTHER_MASK << DYN_OTHER_SHIFT)
    if "target" not in groups:
        keep &= ~(1 << DYN_TARGET_SHIFT)
    return keep


class ShardSet:
    """All shards of one split, as one row-indexed sequence (shards opened and verified lazily).

    ``verify``: check each shard's sha256, row count and shapes against the manifest on first use.
    """

    def __init__(self, dataset_dir: Path | str, split: str = "train", *, normalize: bool = True,
                 channels: Sequence[str] | None = None, verify: bool = True, info: DatasetInfo | None = None) -> None:
        self.info = info or read_dataset_info(dataset_dir)
        if split not in self.info.shards:
            raise InputError(f"{dataset_dir}: split {split!r} has no shards; splits: {sorted(self.info.shards)}")
        self.split = split
        self.refs = self.info.shards[split]
        self.starts = np.cumsum([0] + [r.rows for r in self.refs])
        self.normalize = normalize
        self.groups = check_groups(channels)
        self.verify = verify
        self._shards: dict[int, Shard] = {}
        self._dctx: zstandard.ZstdDecompressor | None = None
        s = self.info.scales if normalize else np.ones(14, np.float32)
        self._inv_t = (1.0 / s[:7]).astype(np.float32)
        self._inv_o = (1.0 / s[7:14]).astype(np.float32)
        self._dyn_keep = np.uint8(_group_mask(self.groups))
        lay = self.info.columns["layers"]
        self._layers_shape = tuple(int(x) for x in lay["shape"])
        self._layers_bytes = int(np.prod(self._layers_shape))
        self.route_keys = tuple(k for k in ROUTE_KEYS if k in self.info.columns)
        """The route prior columns of the split's shards (all of them in v2 shards, none in v1)."""

    def __len__(self) -> int:
        return int(self.starts[-1])

    def __getstate__(self) -> dict[str, Any]:  # picklable for DataLoader workers: reopen shards there
        d = dict(self.__dict__)
        d["_shards"] = {}
        d["_dctx"] = None
        return d

    def shard(self, k: int) -> Shard:
        sh = self._shards.get(k)
        if sh is None:
            sh = Shard(self.refs[k], self.info.columns, verify=self.verify)
            self._shards[k] = sh
        return sh

    def over_table(self, table: pa.Table | pa.RecordBatch, where: str = "<in-memory rows>") -> ShardSet:
        """This split's decoding (scales, channel groups) over the raw shard rows ``table`` (rows of shard
        record batches, as a Ray Data block holds them) instead of its shards: ``.batch(range(len(table)))``
        is the compact batch of those rows, decoded exactly as from the shards."""
        other = copy.copy(self)
        sh = TableShard(table, self.info.columns, where)
        other.refs = [sh.ref]
        other.starts = np.array([0, sh.num_rows], dtype=np.int64)
        other._shards = {0: sh}
        return other

    def locate(self, index: int) -> tuple[int, int]:
        if not 0 <= index < len(self):
            raise IndexError(f"row {index} outside split {self.split!r} of {len(self)} rows")
        k = int(np.searchsorted(self.starts, index, side="right") - 1)
        return k, index - int(self.starts[k])

    def sample(self, index: int) -> dict[str, Any]:
        """The compact sample of global row ``index`` of the split (numpy arrays)."""
        k, local = self.locate(index)
        sh = self.shard(k)
        b, i = sh.locate(local)
        v = sh.views(b)
        if self._dctx is None:
            self._dctx = zstandard.ZstdDecompressor()
        out: dict[str, Any] = {n: v[n][i] for n in STRING_COLUMNS}
        out["t0_ns"] = np.int64(v["t0_ns"][i])
        off, data = v["layers"]
        where = f"shard {sh.ref.path} row {local}"
        try:
            raw = self._dctx.decompress(data[off[i]:off[i + 1]], max_output_size=self._layers_bytes)
        except zstandard.ZstdError as exc:
            raise InputError(f"{where}: corrupt layers payload: {exc}") from None
        if len(raw) != self._layers_bytes:
            raise InputError(f"{where}: layers payload decodes to {len(raw)} bytes, expected {self._layers_bytes}")
        layers = np.frombuffer(raw, np.uint8).reshape(self._layers_shape)
        # Codes beyond the palettes would index past the colour tables at densify time.
        if len(layers) and (int(layers[0].max()) >= len(ROAD_PALETTE) or
                            (len(layers) > 1 and int(layers[1:].max()) >= 64)):
            raise InputError(f"{where}: layer codes outside the road palette / dynamic bit fields")
        if len(self.groups) < 4:
            layers = layers.copy()
            layers[1:] &= self._dyn_keep
            if "road" not in self.groups:
                layers[0] = 0
        out["layers"] = layers
        out["target_state"] = v["target_state"][i] * (self._inv_t if "target" in self.groups else 0)
        out["target_pix"] = v["target_pix"][i].astype(np.int64)
        oi, od = v["others_index"]
        so, sd = v["others_state"]
        if "other" in self.groups:
            out["others_index"] = od[oi[i]:oi[i + 1]].view("<i4").astype(np.int64)
            out["others_state"] = sd[so[i]:so[i + 1]].view("<f4").reshape(-1, 7) * self._inv_o
        else:
            out["others_index"] = np.zeros(0, np.int64)
            out["others_state"] = np.zeros((0, 7), np.float32)
        for name in ("future_xy", "future_valid", "history_xy", "history_valid", "t0_vel", "t0_acc",
                     "map_from_raster"):
            out[name] = v[name][i].copy()
        out["future_cell"] = v["future_cell"][i].astype(np.int64)
        for name in self.route_keys:
            out[name] = v[name][i].copy()
        # Indices that would scatter outside the tensor mean a damaged row (only reachable unverified).
        n_pix = int(np.prod(self._layers_shape))
        if (len(out["others_index"]) and (out["others_index"].min() < 0 or out["others_index"].max() >= n_pix)) or \
                (out["target_pix"] >= n_pix // self._layers_shape[0]).any() or (out["target_pix"] < -1).any() or \
                len(out["others_index"]) != len(out["others_state"]):
            raise InputError(f"{where}: state indices outside the {self._layers_shape} tensor")
        return out


    def batch(self, indices: Sequence[int] | np.ndarray) -> dict[str, Any]:
        """The batch of global rows ``indices``: equal to ``collate_numpy([self.sample(i) for i in indices])``,
        column by column instead of row by row (one fancy index per column and record batch; each layers frame
        is decompressed straight into the batch array). Any row the fast path cannot take as it is (a damaged
        payload, an index out of range) sends the whole batch through :meth:`sample`, which names the row."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if len(idx) and int(idx.min()) >= 0 and int(idx.max()) < len(self):
            try:
                out = self._batch(idx)
            except Exception:  # the row-wise path below raises the error that names the row
                out = None
            if out is not None:
                return out
        return collate_numpy([self.sample(int(i)) for i in idx])

    def _batch_groups(self, idx: np.ndarray) -> list[tuple[dict[str, Any], np.ndarray, np.ndarray]]:
        """(record batch views, batch positions, rows) of every requested row, grouped by record batch in order
        of first use."""
        k_of = np.searchsorted(self.starts, idx, side="right") - 1
        local = idx - self.starts[k_of]
        groups: list[tuple[dict[str, Any], np.ndarray, np.ndarray]] = []
        for k in np.unique(k_of).tolist():
            pos_k = np.flatnonzero(k_of == k)
            sh = self.shard(k)
            b_of = np.searchsorted(sh.starts, local[pos_k], side="right") - 1
            for b in np.unique(b_of).tolist():
                pos = pos_k[b_of == b]
                groups.append((sh.views(b), pos, local[pos] - int(sh.starts[b])))
        return groups

    def _batch_others(
        self, o_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], n_b: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per sample the number of other agents, and their packed indices and states in sample order."""
        counts = np.zeros(n_b, dtype=np.int64)
        if not o_parts:
            return counts, np.zeros(0, np.int64), np.zeros((0, 7), np.float32)
        for pos, _, _, cnt in o_parts:
            counts[pos] = cnt
        o_index = np.concatenate([q[1] for q in o_parts]).view("<i4").astype(np.int64)
        o_state = np.concatenate([q[2] for q in o_parts]).view("<f4").reshape(-1, 7) * self._inv_o
        if len(o_parts) > 1 or (np.diff(o_parts[0][0]) < 0).any():  # rows out of order: sort by sample
            owner = np.concatenate([np.repeat(q[0], q[3]) for q in o_parts])
            order = np.argsort(owner, kind="stable")
            o_index, o_state = o_index[order], o_state[order]
        return counts, o_index, o_state

    def _batch(self, idx: np.ndarray) -> dict[str, Any] | None:
        """Columnar :meth:`batch`; None where a row needs the row-wise path."""
        n_b = len(idx)
        groups = self._batch_groups(idx)
        if self._dctx is None:
            self._dctx = zstandard.ZstdDecompressor()
        shape, nbytes = self._layers_shape, self._layers_bytes
        out: dict[str, Any] = {n: [None] * n_b for n in STRING_COLUMNS}
        t0 = np.empty(n_b, dtype=np.int64)
        layers = np.empty((n_b, *shape), dtype=np.uint8)
        if not layers.size:
            return None
        flat = memoryview(layers.reshape(-1)).cast("B")
        fixed: dict[str, np.ndarray] = {}
        o_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        for v, pos, rows in groups:
            for name in STRING_COLUMNS:
                col = out[name]
                for p, x in zip(pos.tolist(), v[name][rows].tolist()):
                    col[p] = x
            t0[pos] = v["t0_ns"][rows]
            for name in ("future_xy", "future_valid", "future_cell", "history_xy", "history_valid", "t0_vel",
                         "t0_acc", "map_from_raster", "target_state", "target_pix", *self.route_keys):
                src = v[name]
                dst = fixed.get(name)
                if dst is None:
                    dst = fixed[name] = np.empty((n_b, *src.shape[1:]), dtype=src.dtype)
                dst[pos] = src[rows]
            off, data = v["layers"]
            for p, r in zip(pos.tolist(), rows.tolist()):
                frame = data[off[r]:off[r + 1]]
                reader = self._dctx.stream_reader(frame)
                got = reader.readinto(flat[p * nbytes:(p + 1) * nbytes])
                extra = reader.read(1)
                reader.close()
                if got != nbytes or extra:
                    return None
            if "other" in self.groups:
                oi, od = v["others_index"]
                so, sd = v["others_state"]
                o_parts.append((pos, _ragged_bytes(oi, od, rows, 4), _ragged_bytes(so, sd, rows, 28),
                                (oi[rows + 1] - oi[rows]) // 4))
        if len(shape) and n_b and (int(layers[:, 0].max()) >= len(ROAD_PALETTE) or
                                   (shape[0] > 1 and int(layers[:, 1:].max()) >= 64)):
            return None  # codes beyond the palettes: the row-wise path names the row
        if len(self.groups) < 4:
            layers[:, 1:] &= self._dyn_keep
            if "road" not in self.groups:
                layers[:, 0] = 0
        fixed["target_state"] = fixed["target_state"] * (self._inv_t if "target" in self.groups else 0)
        fixed["target_pix"] = fixed["target_pix"].astype(np.int64)
        fixed["future_cell"] = fixed["future_cell"].astype(np.int64)
        fixed["layers"] = layers
        counts, o_index, o_state = self._batch_others(o_parts, n_b)
        n_pix = int(np.prod(shape))
        if (len(o_index) and (o_index.min() < 0 or o_index.max() >= n_pix)) or len(o_index) != len(o_state) or \
                (fixed["target_pix"] >= n_pix // shape[0]).any() or (fixed["target_pix"] < -1).any():
            return None
        out["t0_ns"] = t0
        for k in (*FIXED_KEYS, *self.route_keys):
            out[k] = fixed[k]
        out["others_batch"] = np.repeat(np.arange(n_b, dtype=np.int64), counts)
        out["others_index"] = o_index
        out["others_state"] = o_state.astype(np.float32, copy=False)
        return out


class TableShard(Shard):
    """Raw shard rows held in memory (a table with the shard columns, e.g. a Ray Data block), read as a shard
    of one record batch: the views and the decoding are :class:`~rotr_data.shards.Shard`'s and
    :class:`ShardSet`'s. The columns are cast to the shard schema of ``columns`` (the manifest's), which also
    takes the large-binary / chunked forms a dataframe library may hand back."""

    def __init__(self, table: pa.Table | pa.RecordBatch, columns: dict[str, dict[str, Any]], where: str) -> None:
        schema = shard_schema(columns)
        try:
            if isinstance(table, pa.RecordBatch):
                table = pa.Table.from_batches([table])
            table = table.select(schema.names).cast(schema).combine_chunks()
            batches = table.to_batches()
            batch = batches[0] if batches else pa.RecordBatch.from_pylist([], schema=schema)
            batch.validate(full=True)
        except (KeyError, ValueError, TypeError, pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            raise InputError(f"{where}: not rows of a rotr shard with the manifest's columns: {exc}") from None
        n = batch.num_rows
        self.ref = ShardRef(where, "", n)
        self.remote, self.file = False, None
        self.meta, self.columns = {"columns": columns}, columns
        self.batches = [batch]
        self._expected_rows = [n]
        self.num_rows = n
        self.starts = np.array([0, n], dtype=np.int64)
        self._views = [None]


def _ragged_bytes(off: np.ndarray, data: np.ndarray, rows: np.ndarray, item: int) -> np.ndarray:
    """The bytes of binary rows ``rows`` (Arrow offsets ``off`` into ``data``) concatenated, as uint8; raises
    ValueError when a row is not a whole number of ``item``-byte values."""
    a, b = off[rows].astype(np.int64), off[rows + 1].astype(np.int64)
    lens = b - a
    if (lens % item).any() or (lens < 0).any():
        raise ValueError("row length is not a whole number of values")
    if len(rows) and (np.diff(rows) == 1).all():  # consecutive rows: one slice
        return data[int(a[0]):int(b[-1])]
    starts = np.repeat(a - np.r_[0, np.cumsum(lens)[:-1]], lens)
    return data[np.arange(int(lens.sum()), dtype=np.int64) + starts]


def route_keys(samples: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    """The route prior keys every sample has (none when one comes from a v1 shard)."""
    return tuple(k for k in ROUTE_KEYS if samples and all(k in s for s in samples))


def collate_numpy(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Stack compact samples into a batch (strings as lists, sparse others concatenated)."""
    out: dict[str, Any] = {n: [s[n] for s in samples] for n in STRING_COLUMNS}
    out["t0_ns"] = np.array([s["t0_ns"] for s in samples], dtype=np.int64)
    for k in (*FIXED_KEYS, *route_keys(samples)):
        out[k] = np.stack([s[k] for s in samples])
    n = [len(s["others_index"]) for s in samples]
    out["others_batch"] = np.repeat(np.arange(len(samples), dtype=np.int64), n)
    out["others_index"] = np.concatenate([s["others_index"] for s in samples])
    out["others_state"] = np.concatenate([s["others_state"] for s in samples]).astype(np.float32, copy=False)
    return out


def densify_numpy(batch: dict[str, Any], channels: Sequence[str] | None = None) -> np.ndarray:
    """Dense float32 (B, T, 20, H, W) from a compact batch; disabled groups are zeros."""
    groups = check_groups(channels)
    layers = batch["layers"]
    b, t1, h, w = layers.shape
    t = t1 - 1
    hw = h * w
    out = np.zeros((b, t, 20, h, w), dtype=np.float32)
    st = out[:, :, :14].reshape(b, t, 14, hw)
    if "target" in groups:
        bb, tt = np.nonzero(batch["target_pix"] >= 0)
        st[bb, tt, :7, batch["target_pix"][bb, tt]] = batch["target_state"][bb, tt]
    if "other" in groups and len(batch["others_index"]):
        ob = batch["others_batch"]
        ot, op = np.divmod(batch["others_index"], hw)
        for c in range(7):  # indices are unique per sample, so plain assignment is exact
            st[ob, ot, 7 + c, op] = batch["others_state"][:, c]
    dl = dynamic_lut(groups).astype(np.float32) / 255.0
    rl = road_lut(groups).astype(np.float32) / 255.0
    out[:, :, 14:17] = np.moveaxis(dl[layers[:, 1:]], -1, 2)
    out[:, :, 17:20] = np.moveaxis(rl[layers[:, 0]], -1, 1)[:, None]
    return out


def epoch_order(n: int, *, shuffle: bool, seed: int, epoch: int, block_rows: int = 64) -> np.ndarray:
    """Row order of one epoch: contiguous blocks of rows, blocks permuted with (seed, epoch) when shuffling."""
    order = np.arange(n, dtype=np.int64)
    if not shuffle or n == 0:
        return order
    nb = (n + block_rows - 1) // block_rows
    perm = np.random.default_rng([seed, epoch]).permutation(nb)
    return np.concatenate([order[p * block_rows:(p + 1) * block_rows] for p in perm])


def partition(order: np.ndarray, part: int, parts: int, *, drop_last: bool = False, pad: bool = False
              ) -> np.ndarray:
    """Contiguous share ``part`` of ``parts`` of ``order``.

    Exact by default: every row once, shares differ by at most one row. ``drop_last``: every share has
    ``len // parts`` rows (the remainder is dropped). ``pad``: every share has ``ceil(len / parts)`` rows,
    the missing ones repeated from the start of ``order``.
    """
    n = len(order)
    if drop_last:
        base = n // parts
        return order[part * base:(part + 1) * base]
    if pad and n % parts:
        size = -(-n // parts)
        order = np.concatenate([order, order[: size * parts - n]])
        return order[part * size:(part + 1) * size]
    base, extra = divmod(n, parts)
    start = part * base + min(part, extra)
    return order[start:start + base + (part < extra)]


def shuffle_buffer(it: Iterator[Any], size: int, rng: np.random.Generator) -> Iterator[Any]:
    """Classic reservoir shuffle buffer: exact (every item once), deterministic for a given rng."""
    buf: list[Any] = []
    for x in it:
        if len(buf) < size:
            buf.append(x)
            continue
        j = int(rng.integers(size))
        buf[j], x = x, buf[j]
        yield x
    rng.shuffle(buf)  # type: ignore[arg-type]
    yield from buf


def iter_batches(dataset_dir: Path | str, split: str, batch_size: int, *, shuffle: bool = False, seed: int = 0,
                 normalize: bool = True, channels: Sequence[str] | None = None, epoch: int = 0,
                 dense: bool = True, drop_last: bool = False) -> Iterator[dict[str, Any]]:
    """Numpy batches for non-torch trainers: the compact keys plus ``dense`` (B, T, 20, H, W) float32."""
    ss = ShardSet(dataset_dir, split, normalize=normalize, channels=channels)
    order = epoch_order(len(ss), shuffle=shuffle, seed=seed, epoch=epoch)
    if shuffle:
        rng = np.random.default_rng([seed, epoch, 1])
        order = order[rng.permutation(len(order))]
    for s in range(0, len(order), batch_size):
        idx = order[s:s + batch_size]
        if drop_last and len(idx) < batch_size:
            break
        batch = ss.batch(idx)
        if dense:
            batch["dense"] = densify_numpy(batch, channels)
        yield batch


def sample_from_raster(r: Any, scales: np.ndarray | None = None, **meta: Any) -> dict[str, Any]:
    """A compact sample straight from an in-memory :class:`~rotr_data.raster.render.EventRaster` (no shard);
    ``scales`` (14,) divide the state values as the loaders do. Used by tests and benches."""
    s = np.ones(14, np.float32) if scales is None else np.asarray(scales, np.float32)
    out: dict[str, Any] = {n: meta.get(n, "") for n in STRING_COLUMNS}
    out["t0_ns"] = np.int64(meta.get("t0_ns", 0))
    out.update(layers=r.layers, target_state=r.target_state / s[:7], target_pix=r.target_pix.astype(np.int64),
               others_index=r.others_index.astype(np.int64), others_state=r.others_state / s[7:14],
               future_xy=r.future_xy, future_valid=r.future_valid, future_cell=r.future_cell.astype(np.int64),
               history_xy=r.history_xy, history_valid=r.history_valid, t0_vel=r.t0_vel, t0_acc=r.t0_acc,
               map_from_raster=r.map_from_raster)
    return out

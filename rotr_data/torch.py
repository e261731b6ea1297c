"""Optional PyTorch datasets over the shards (``pip install 'rotr[torch]'``); keys: :mod:`rotr_data.loaders`.

* :class:`ShardDataset`: map-style, random access by row (shards memory-mapped, each row its own zstd frame).
* :class:`IterableShardDataset`: streaming. Each epoch's row order is a permutation of 64-row blocks
  seeded by ``(seed, epoch)`` (call :meth:`~IterableShardDataset.set_epoch`); the order is cut into
  contiguous row ranges per distributed rank, then per DataLoader worker, and each worker shuffles its range
  through a buffer of ``buffer_size`` samples. Exact by default: over all ranks and workers every row
  appears exactly once (ranks may differ by one sample); ``drop_last=True`` gives every rank
  ``len // world_size`` rows, ``pad=True`` gives every rank ``ceil(len / world_size)`` rows by repeating
  rows from the start of the order, so all ranks run the same number of steps.

Batches (:func:`collate_compact`) are compact; :func:`densify` builds the dense (B, T, 20, H, W) float
tensor on a device. Pass ``dense=True`` to a dataset for per-sample dense float32 tensors instead.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

from rotr_data.loaders import (
    FIXED_KEYS,
    ShardSet,
    collate_numpy,
    densify_numpy,
    epoch_order,
    partition,
    route_keys,
    shuffle_buffer,
)
from rotr_data.raster.spec import check_groups, dynamic_lut, road_lut
from rotr_data.shards import ROUTE_KEYS, STRING_COLUMNS

__all__ = ["CompactSamples", "IterableShardDataset", "ShardDataset", "collate_compact", "densify"]


def _to_torch(sample: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in sample.items():
        if isinstance(v, np.ndarray):
            out[k] = torch.from_numpy(v if v.flags.writeable else v.copy())
        else:
            out[k] = v
    return out


class ShardDataset(Dataset):
    """Map-style dataset over one split; ``ds[i]`` is the compact sample of row ``i`` (torch tensors)."""

    def __init__(self, dataset_dir: Path | str, split: str = "train", *, normalize: bool = True,
                 channels: Sequence[str] | None = None, dense: bool = False, verify: bool = True,
                 info: Any = None) -> None:
        # ``info``: a DatasetInfo to use instead of the manifest's (e.g. with another dataset's scales)
        self.rows = ShardSet(dataset_dir, split, normalize=normalize, channels=channels, verify=verify, info=info)
        self.info = self.rows.info
        self.dense = dense
        self.channels = channels

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> dict[str, Any]:
        s = self.rows.sample(int(index))
        if self.dense:
            s["dense"] = densify_numpy(collate_numpy([s]), self.channels)[0]
        return _to_torch(s)

    def __getitems__(self, indices: Sequence[int]) -> Sequence[dict[str, Any]]:
        """The DataLoader's batched fetch: the samples of ``indices``, read column by column
        (:meth:`~rotr_data.loaders.ShardSet.batch`); :func:`collate_compact` takes the batch as read."""
        if self.dense:
            return [self[i] for i in indices]
        return CompactSamples(self, indices)


class CompactSamples(Sequence[dict[str, Any]]):
    """The samples of one DataLoader batch, held as their collated batch (read column by column).

    :func:`collate_compact` returns that batch; any other collate function sees a sequence of samples equal to
    ``ds[i]`` (each read again on access).
    """

    def __init__(self, ds: ShardDataset, indices: Sequence[int]) -> None:
        self.ds, self.indices = ds, list(indices)
        self.batch = _batch_to_torch(ds.rows.batch(self.indices))

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, j: int) -> dict[str, Any]:  # type: ignore[override]
        return self.ds[self.indices[j]]


def _batch_to_torch(batch: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {n: batch[n] for n in STRING_COLUMNS}
    for k in ("t0_ns", *FIXED_KEYS, *(k for k in ROUTE_KEYS if k in batch), "others_batch", "others_index",
              "others_state"):
        v = batch[k]
        out[k] = torch.from_numpy(v if v.flags.writeable else v.copy())
    return out


class IterableShardDataset(IterableDataset):
    """Streaming dataset over one split, sharded by row ranges over ranks and DataLoader workers."""

    def __init__(self, dataset_dir: Path | str, split: str, *, shuffle: bool = True, seed: int = 0,
                 buffer_size: int = 256, drop_last: bool = False, pad: bool = False, rank: int | None = None,
                 world_size: int | None = None, normalize: bool = True, channels: Sequence[str] | None = None,
                 dense: bool = False, verify: bool = True) -> None:
        self.rows = ShardSet(dataset_dir, split, normalize=normalize, channels=channels, verify=verify)
        self.info = self.rows.info
        self.shuffle, self.seed, self.buffer_size = shuffle, seed, buffer_size
        self.drop_last, self.pad = drop_last, pad
        if rank is None or world_size is None:
            if torch.distributed.is_available() and torch.distributed.is_initialized():
                rank, world_size = torch.distributed.get_rank(), torch.distributed.get_world_size()
            else:
                rank, world_size = 0, 1
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} outside world_size {world_size}")
        self.rank, self.world_size = rank, world_size
        self.dense, self.channels = dense, channels
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch's shuffle (call before iterating, in every rank, as with DistributedSampler)."""
        self.epoch = int(epoch)

    def rank_rows(self) -> np.ndarray:
        """Global row indices of this rank for the current epoch, in stream order before the buffer."""
        order = epoch_order(len(self.rows), shuffle=self.shuffle, seed=self.seed, epoch=self.epoch)
        return partition(order, self.rank, self.world_size, drop_last=self.drop_last, pad=self.pad)

    def __len__(self) -> int:
        return len(self.rank_rows())

    def worker_rows(self, worker: int, workers: int) -> np.ndarray:
        return partition(self.rank_rows(), worker, workers)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        wi = get_worker_info()
        worker, workers = (wi.id, wi.num_workers) if wi is not None else (0, 1)
        rows = self.worker_rows(worker, workers)
        it: Iterator[int] = iter(rows.tolist())
        if self.shuffle and self.buffer_size > 1:
            rng = np.random.default_rng([self.seed, self.epoch, self.rank, worker])
            it = shuffle_buffer(it, self.buffer_size, rng)
        for i in it:
            s = self.rows.sample(i)
            if self.dense:
                s["dense"] = densify_numpy(collate_numpy([s]), self.channels)[0]
            yield _to_torch(s)


def collate_compact(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch compact samples: tensors stacked, strings as lists, ``others_*`` concatenated + ``others_batch``."""
    if isinstance(samples, CompactSamples):
        return dict(samples.batch)
    out: dict[str, Any] = {n: [s[n] for s in samples] for n in STRING_COLUMNS}
    out["t0_ns"] = torch.tensor([int(s["t0_ns"]) for s in samples], dtype=torch.int64)
    for k in (*FIXED_KEYS, *route_keys(samples)):
        out[k] = torch.stack([s[k] for s in samples])
    n = torch.tensor([len(s["others_index"]) for s in samples], dtype=torch.int64)
    out["others_batch"] = torch.repeat_interleave(torch.arange(len(samples)), n)
    out["others_index"] = torch.cat([s["others_index"] for s in samples])
    out["others_state"] = torch.cat([s["others_state"] for s in samples])
    if "dense" in samples[0]:
        out["dense"] = torch.stack([s["dense"] for s in samples])
    return out


_LUTS: dict[tuple[tuple[str, ...], str], tuple[torch.Tensor, torch.Tensor]] = {}
_ROWS: dict[tuple[tuple[str, ...], str, torch.dtype], torch.Tensor] = {}


def densify(batch: dict[str, Any], channels: Sequence[str] | None = None, device: Any = None,
            dtype: torch.dtype = torch.float32, channels_last: bool = False) -> torch.Tensor:
    """Dense (B, T, 20, H, W) tensor on ``device`` from a compact batch; disabled groups are zeros.

    The compact tensors are moved first (uint8 layers are 4x smaller than floats), then expanded there.
    ``channels_last``: the tensor's memory is laid out (B, T, H, W, 20) (same values and shape), so that its
    (B·T, 20, H, W) frames are ``torch.channels_last``, the layout in which CPU convolutions run several times
    faster (``rotr_model``'s encoder); the default gives a contiguous tensor.
    """
    groups = check_groups(channels)
    dev = torch.device(device) if device is not None else batch["layers"].device
    layers = batch["layers"].to(dev, non_blocking=True)
    b, t1, h, w = layers.shape
    t, hw = t1 - 1, h * w
    key = (groups, str(dev))
    if key not in _LUTS:
        _LUTS[key] = (torch.from_numpy(dynamic_lut(groups).astype(np.float32) / 255.0).to(dev),
                      torch.from_numpy(road_lut(groups).astype(np.float32) / 255.0).to(dev))
    dl, rl = _LUTS[key]
    nr = rl.shape[0]
    tkey = (groups, str(dev), dtype)
    if tkey not in _ROWS:  # every (dynamic, road) code pair -> its whole 20-channel row, the states zero
        rows = torch.zeros((dl.shape[0], nr, 20), dtype=dtype, device=dev)
        rows[:, :, 14:17] = dl.to(dtype)[:, None]
        rows[:, :, 17:20] = rl.to(dtype)[None, :]
        _ROWS[tkey] = rows.view(-1, 20)
    # Built pixel-major, (B, T, H·W, 20), in one pass: each pixel's row is gathered from the table of code
    # pairs (so nothing is zeroed first and the uint8 codes are read once), then the state values are written
    # into their rows.
    codes = layers.reshape(b, t1, hw).int()
    pair = codes[:, 1:] * nr + codes[:, :1]  # (B, T, H·W): dynamic code · |road| + road code
    st = torch.empty((b, t, hw, 20), dtype=dtype, device=dev)
    torch.index_select(_ROWS[tkey], 0, pair.view(-1), out=st.view(-1, 20))
    if "target" in groups:
        pix = batch["target_pix"].to(dev)
        bb, tt = torch.nonzero(pix >= 0, as_tuple=True)
        vals = batch["target_state"].to(dev, dtype)[bb, tt]  # (M, 7)
        st[bb[:, None], tt[:, None], pix[bb, tt][:, None], torch.arange(7, device=dev)[None, :]] = vals
    if "other" in groups and batch["others_index"].numel():
        ob = batch["others_batch"].to(dev)
        oi = batch["others_index"].to(dev)
        ot, op = oi // hw, oi % hw
        vals = batch["others_state"].to(dev, dtype)
        st[ob[:, None], ot[:, None], op[:, None], torch.arange(7, 14, device=dev)[None, :]] = vals
    out = st.view(b, t, h, w, 20).permute(0, 1, 4, 2, 3)
    return out if channels_last else out.contiguous()

"""Optional Ray Data reader of the shards (``pip install 'rotr[ray]'``).

* :func:`read_shards` gives a ``ray.data.Dataset`` of one split's raw shard rows: one read task per shard, one
  block per record batch of it (the batch as stored: the shard's columns, the layers still zstd frames), so a
  block moves through the object store at its compressed size. A dataset at an object-store URI (``s3://``,
  ``gs://``) is read in place, each task range-reading its shard (:class:`rotr_data.shards.Shard`).
* :func:`iter_torch_batches` (and :class:`CompactCollateFn`, its ``collate_fn``) decodes those rows into the
  compact batches of the torch loader (:func:`rotr_data.torch.collate_compact`): the same keys, values and
  dtypes for the same rows, decoded by the same code (:meth:`rotr_data.loaders.ShardSet.batch`).

The module is ``rotr_data.ray``; with absolute imports (the only kind rotr uses) ``import ray`` here and
anywhere in ``rotr_data`` is the Ray package.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import ray
from ray.data.block import BlockMetadata
from ray.data.collate_fn import ArrowBatchCollateFn
from ray.data.datasource import Datasource, ReadTask

from rotr_data.errors import InputError
from rotr_data.loaders import ShardSet
from rotr_data.shards import DatasetInfo, Shard, ShardRef, read_dataset_info, shard_schema

__all__ = ["CompactCollateFn", "ShardDatasource", "iter_torch_batches", "read_shards"]


def _info(dataset: Path | str | DatasetInfo) -> DatasetInfo:
    return dataset if isinstance(dataset, DatasetInfo) else read_dataset_info(dataset)


def _read_shard(ref: ShardRef, columns: dict[str, dict[str, Any]], verify: bool) -> Iterator[Any]:

    sh = Shard(ref, columns, verify=verify)
    for b in range(len(sh.batches)):
        yield pa.Table.from_batches([sh.batch(b)]).replace_schema_metadata(None)


class ShardDatasource(Datasource):
    """The shards of one split as a Ray Data source (:func:`read_shards`)."""

    def __init__(self, dataset: Path | str | DatasetInfo, split: str, *, verify: bool = True) -> None:
        self.info = _info(dataset)
        if split not in self.info.shards:
            raise InputError(f"{self.info.dataset_dir}: split {split!r} has no shards; splits: "
                             f"{sorted(self.info.shards)}")
        self.split, self.verify = split, verify
        self.refs = list(self.info.shards[split])
        self.schema = shard_schema(self.info.columns)

    def get_name(self) -> str:
        return f"RotrShards[{self.split}]"

    def estimate_inmemory_data_size(self) -> int | None:
        return None

    def get_read_tasks(self, parallelism: int, per_task_row_limit: int | None = None,
                       data_context: Any = None) -> list[ReadTask]:
        # One task per shard whatever ``parallelism`` asks: a shard is the unit a task can verify and read on
        # its own, and its record batches are the blocks.
        tasks = []
        columns, verify = self.info.columns, self.verify
        for ref in self.refs:
            meta = BlockMetadata(num_rows=ref.rows, size_bytes=None, input_files=[str(ref.path)], exec_stats=None)

            def read(ref: ShardRef = ref) -> Iterable[Any]:
                return _read_shard(ref, columns, verify)

            tasks.append(ReadTask(read, meta, schema=self.schema, per_task_row_limit=per_task_row_limit))
        return tasks


def read_shards(dataset: Path | str | DatasetInfo, split: str = "train", *, verify: bool = True,
                **read_args: Any) -> ray.data.Dataset:
    """The raw rows of ``split`` of the dataset at ``dataset`` (a folder or an object-store URI) as a
    ``ray.data.Dataset``: one block per shard record batch, the columns of the shard schema (decode them with
    :func:`iter_torch_batches` or :class:`CompactCollateFn`). ``verify``: each task checks its shard's sha256
    against the manifest before reading (for a URI that streams the object once). ``read_args`` go to
    ``ray.data.read_datasource`` (``ray_remote_args``, ``concurrency``)."""
    source = ShardDatasource(dataset, split, verify=verify)
    # As many output blocks as read tasks, so that Ray does not split a record batch to reach its default
    # parallelism (a block per row on a small split).
    read_args.setdefault("override_num_blocks", max(1, len(source.refs)))
    return ray.data.read_datasource(source, **read_args)


class CompactCollateFn(ArrowBatchCollateFn):
    """``collate_fn`` for ``iter_torch_batches`` over :func:`read_shards` rows: the Arrow batch -> the compact
    torch batch of :func:`rotr_data.torch.collate_compact` (``normalize`` and ``channels`` as for
    :class:`rotr_data.torch.ShardDataset`)."""

    def __init__(self, dataset: Path | str | DatasetInfo, split: str = "train", *, normalize: bool = True,
                 channels: Sequence[str] | None = None) -> None:
        super().__init__()
        info = _info(dataset)
        if split not in info.shards:  # ShardSet needs a split only for its name; any listed one decodes alike
            split = next(iter(info.shards))
        self.rows = ShardSet(info.dataset_dir, split, normalize=normalize, channels=channels, verify=False,
                             info=info)

    def __call__(self, batch: Any) -> dict[str, Any]:
        from rotr_data.torch import _batch_to_torch  # local: it imports torch, optional here

        rows = self.rows.over_table(batch, where=f"Ray Data batch of {self.rows.info.dataset_dir}")
        return _batch_to_torch(rows.batch(np.arange(len(rows))))


def iter_torch_batches(data: Any, dataset: Path | str | DatasetInfo, *, batch_size: int = 16,
                       normalize: bool = True, channels: Sequence[str] | None = None, **kw: Any
                       ) -> Iterable[dict[str, Any]]:
    """Compact torch batches (:func:`rotr_data.torch.collate_compact`'s keys) of ``data``, a
    :func:`read_shards` dataset or its ``DataIterator`` (``ray.train.get_dataset_shard``); ``dataset`` (its
    folder, URI or ``DatasetInfo``) gives the normalization scales. ``kw`` go to Ray's ``iter_torch_batches``
    (``drop_last``, ``local_shuffle_buffer_size``, ``prefetch_batches``)."""
    collate = CompactCollateFn(dataset, normalize=normalize, channels=channels)
    return data.iter_torch_batches(batch_size=batch_size, collate_fn=collate, **kw)

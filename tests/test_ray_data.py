"""rotr_data.ray on a real local Ray instance (one per module, 2 CPUs): blocks are shard record batches, and
iter_torch_batches gives the torch loader's compact batches for the same rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray", reason="ray[data] (a test dependency) is not installed")
pytest.importorskip("ray.data")

from rotr_data import ray as rray  # noqa: E402
from rotr_data.errors import InputError  # noqa: E402
from rotr_data.torch import ShardDataset, collate_compact  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():  # type: ignore[no-untyped-def]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        ray.shutdown()


def _equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys(), a.keys() ^ b.keys()
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape and torch.equal(a[k], b[k]), k
        else:
            assert a[k] == b[k], k


def test_batches_equal_torch_loader(tiny_world: Path, local_ray) -> None:  # type: ignore[no-untyped-def]
    ds = rray.read_shards(tiny_world, "train")
    info = rray.read_dataset_info(tiny_world)
    batches_in_shards = sum(rray.Shard(r, info.columns).starts.size - 1 for r in info.shards["train"])
    assert ds.materialize().num_blocks() == batches_in_shards  # one block per shard record batch
    tds = ShardDataset(tiny_world, "train")
    row_of = {tds.rows.sample(i)["event_id"]: i for i in range(len(tds))}
    seen: list[int] = []
    for batch in rray.iter_torch_batches(ds, tiny_world, batch_size=16):
        rows = [row_of[e] for e in batch["event_id"]]
        _equal(batch, collate_compact(tds.__getitems__(rows)))
        seen += rows
    assert sorted(seen) == list(range(len(tds)))
    # channel groups and raw (unnormalized) values decode as the torch dataset's
    sub = ShardDataset(tiny_world, "train", normalize=False, channels=["target", "road"])
    got = next(iter(rray.iter_torch_batches(ds, tiny_world, batch_size=8, normalize=False,
                                            channels=["target", "road"])))
    _equal(got, collate_compact(sub.__getitems__([row_of[e] for e in got["event_id"]])))
    assert not got["others_index"].numel() and got["target_state"].abs().sum() > 0


def test_unknown_split_and_foreign_rows(tiny_world: Path, local_ray) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(InputError, match="split 'nope' has no shards"):
        rray.read_shards(tiny_world, "nope")
    collate = rray.CompactCollateFn(tiny_world)
    import pyarrow as pa

    with pytest.raises(InputError, match="not rows of a rotr shard"):
        collate(pa.table({"event_id": ["x"], "layers": [b"\x00"]}))
    assert np.asarray(collate.rows.info.scales).shape == (14,)

"""Loaders: numpy iterator, torch map-style and iterable datasets (workers x ranks), densify, groups."""

from __future__ import annotations

import numpy as np
import pytest
from test_shards import tiny_raster

from rotr_data.loaders import ShardSet, collate_numpy, densify_numpy, iter_batches


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    return tiny_raster(tmp_path_factory)


def test_iter_batches_numpy(tiny):
    seen = []
    for b in iter_batches(tiny, "train", 16, shuffle=True, seed=3):
        assert b["dense"].shape[1:] == (6, 20, 128, 128) and b["dense"].dtype == np.float32
        assert b["future_cell"].dtype == np.int64 and b["map_from_raster"].shape[1:] == (3, 3)
        seen += b["event_id"]
    assert len(seen) == len(set(seen)) == len(ShardSet(tiny, "train"))


def test_normalization_applied(tiny):
    raw, scaled = ShardSet(tiny, "train", normalize=False), ShardSet(tiny, "train")
    s = scaled.info.scales
    np.testing.assert_allclose(scaled.sample(0)["target_state"], raw.sample(0)["target_state"] / s[:7], rtol=1e-6)


def test_torch_map_style_and_densify(tiny):
    torch = pytest.importorskip("torch")
    from rotr_data.torch import ShardDataset, collate_compact, densify

    ds = ShardDataset(tiny, "train")
    batch = collate_compact([ds[i] for i in (3, 0, 5)])
    assert batch["layers"].dtype == torch.uint8 and batch["t0_ns"].dtype == torch.int64
    assert batch["future_xy"].shape == (3, 5, 2) and batch["history_valid"].dtype == torch.bool
    dense = densify(batch)
    ref = densify_numpy(collate_numpy([ds.rows.sample(i) for i in (3, 0, 5)]))
    np.testing.assert_array_equal(dense.numpy(), ref)
    for groups in (["road", "dynamic"], ["target"], ["other"]):
        d = densify(batch, groups)
        assert d.shape == dense.shape
        ds_g = ShardDataset(tiny, "train", channels=groups)
        np.testing.assert_array_equal(densify(collate_compact([ds_g[i] for i in (3, 0, 5)])).numpy(), d.numpy())
    assert not densify(batch, ["road", "dynamic"])[:, :, :14].any()
    dd = ShardDataset(tiny, "train", dense=True)[0]["dense"]
    np.testing.assert_array_equal(dd.numpy(), dense[1].numpy())


@pytest.mark.parametrize("world_size", [1, 2, 3])
@pytest.mark.parametrize("workers", [0, 2])
def test_iterable_exact_over_ranks_and_workers(tiny, world_size, workers):
    pytest.importorskip("torch")
    from torch.utils.data import DataLoader

    from rotr_data.torch import IterableShardDataset, collate_compact

    n = len(ShardSet(tiny, "train"))
    ids, per_rank = [], []
    for rank in range(world_size):
        ds = IterableShardDataset(tiny, "train", shuffle=True, seed=1, buffer_size=8, rank=rank,
                                  world_size=world_size)
        ds.set_epoch(2)
        got = [e for b in DataLoader(ds, batch_size=4, num_workers=workers, collate_fn=collate_compact)
               for e in b["event_id"]]
        per_rank.append(len(got))
        ids += got
    assert len(ids) == n and len(set(ids)) == n
    assert max(per_rank) - min(per_rank) <= 1


def test_iterable_epochs_and_equal_steps(tiny):
    pytest.importorskip("torch")
    from rotr_data.torch import IterableShardDataset

    n = len(ShardSet(tiny, "train"))
    ds = IterableShardDataset(tiny, "train", seed=0, buffer_size=16, rank=0, world_size=1)
    ds.set_epoch(0)
    a = [s["event_id"] for s in ds]
    assert a == [s["event_id"] for s in ds]  # same epoch, same order
    ds.set_epoch(1)
    assert a != [s["event_id"] for s in ds] and sorted(a) == sorted(s["event_id"] for s in ds)
    for kw, size in (({"drop_last": True}, n // 4), ({"pad": True}, -(-n // 4))):
        lens = [len(IterableShardDataset(tiny, "train", rank=r, world_size=4, **kw)) for r in range(4)]
        assert lens == [size] * 4

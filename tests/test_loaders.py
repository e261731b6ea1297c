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


def _assert_batches_equal(got: dict, ref: dict) -> None:
    assert sorted(got) == sorted(ref)
    for k, v in ref.items():
        g = got[k]
        if isinstance(v, (list, str)):
            assert g == v, k
        else:
            g = g.numpy() if hasattr(g, "numpy") else g
            v = v.numpy() if hasattr(v, "numpy") else v
            assert g.dtype == v.dtype and g.shape == v.shape, k
            np.testing.assert_array_equal(g, v, err_msg=k)


@pytest.fixture(scope="module")
def small_shards(tiny, tmp_path_factory):
    """The tiny dataset rasterized into shards of about four rows (rows of one batch span several shards)."""
    import shutil

    from rotr_data.executor import LocalProcessExecutor
    from rotr_data.raster.spec import RasterConfig
    from rotr_data.shards import read_dataset_info
    from rotr_data.stages.rasterize import run_rasterize

    d = tmp_path_factory.mktemp("small_shards")
    for name in ("manifest.json", "events.parquet"):
        shutil.copy(tiny / name, d / name)
    shutil.copytree(tiny / "canonical", d / "canonical")
    refs = read_dataset_info(tiny).shards["train"]
    per_row = sum((tiny / r.path).stat().st_size for r in refs) / sum(r.rows for r in refs)
    run_rasterize(d, RasterConfig(shard_target_mb=4 * per_row / 1e6), LocalProcessExecutor(1, quiet=True),
                  quiet=True)
    assert len(read_dataset_info(d).shards["train"]) > 2
    return d


@pytest.mark.parametrize("channels", [None, ["road", "dynamic"], ["target"], ["other", "road"]])
@pytest.mark.parametrize("normalize", [True, False])
def test_columnar_batch_equals_row_wise_collate(small_shards, channels, normalize):
    ss = ShardSet(small_shards, "train", normalize=normalize, channels=channels)
    n = len(ss)
    rng = np.random.default_rng(0)
    for idx in (np.arange(n), rng.permutation(n), np.array([n - 1, 0, n - 1, 3]), np.array([2])):
        ref = collate_numpy([ss.sample(int(i)) for i in idx])
        _assert_batches_equal(ss.batch(idx), ref)
    with pytest.raises(IndexError):
        ss.batch([0, n])


def test_columnar_batch_names_a_damaged_row(small_shards, tmp_path):
    """A row whose layers payload does not decode takes the row-wise path, whose error names the row."""
    import shutil

    from rotr_data.errors import InputError

    d = tmp_path / "damaged"
    shutil.copytree(small_shards / "shards", d / "shards")
    shutil.copy(small_shards / "manifest.json", d / "manifest.json")
    ss = ShardSet(d, "train", verify=False)
    sh = ss.shard(0)
    off, data = sh.views(0)["layers"]
    path = sh.ref.path
    del ss, sh, off, data
    with open(path, "rb") as f:
        raw = bytearray(f.read())
    ref = ShardSet(small_shards, "train", verify=False)
    off, data = ref.shard(0).views(0)["layers"]
    frame = bytes(data[off[1]:off[2]])
    at = raw.find(frame)
    assert at > 0
    raw[at + 4:at + len(frame)] = bytes(len(frame) - 4)  # keep the magic number, zero the rest
    with open(path, "wb") as f:
        f.write(bytes(raw))
    ss = ShardSet(d, "train", verify=False)
    with pytest.raises(InputError) as row_wise:
        ss.sample(1)
    with pytest.raises(InputError) as batched:
        ShardSet(d, "train", verify=False).batch([0, 1, 2])
    assert str(batched.value) == str(row_wise.value) and "row 1" in str(batched.value)


def test_dataloader_batches_equal_per_sample_collate(small_shards):
    torch = pytest.importorskip("torch")
    from torch.utils.data import DataLoader

    from rotr_data.torch import CompactSamples, ShardDataset, collate_compact

    ds = ShardDataset(small_shards, "train")
    dl = DataLoader(ds, batch_size=5, collate_fn=collate_compact, num_workers=0, shuffle=True,
                    generator=torch.Generator().manual_seed(1))
    row_of = {ds[i]["event_id"]: i for i in range(len(ds))}
    seen = []
    for b in dl:
        rows = [row_of[e] for e in b["event_id"]]
        _assert_batches_equal(b, collate_compact([ds[i] for i in rows]))
        seen += rows
    assert sorted(seen) == list(range(len(ds)))
    got = ds.__getitems__([4, 1])
    assert isinstance(got, CompactSamples) and len(got) == 2
    for s_got, s_ref in zip(got, [ds[4], ds[1]]):  # what any other collate function sees: the samples
        _assert_batches_equal({k: v for k, v in s_got.items() if k != "t0_ns"},
                              {k: v for k, v in s_ref.items() if k != "t0_ns"})
        assert s_got["t0_ns"] == s_ref["t0_ns"]

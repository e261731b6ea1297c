"""Shards: README snippet, determinism, a change-detector hash, corruption errors naming the shard."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rotr_data.errors import InputError
from rotr_data.executor import LocalProcessExecutor
from rotr_data.loaders import ShardSet, collate_numpy, densify_numpy
from rotr_data.raster.spec import RasterConfig
from rotr_data.shards import META_KEY, README_SNIPPET, read_dataset_info

_CACHE: dict[str, Path] = {}
GOLDEN_SHA256 = "d09778a353d3827591d6c62625e9efb1a568b9812dd73bce16406f620fc7ec7d"
"""sha256 of the dense float32 (6, 20, 128, 128) physical tensor of train row 0 of the tiny recipe (seed 0)."""


def tiny_raster(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny recipe built, normalized and rasterized once per session (shared with test_loaders)."""
    if "dir" not in _CACHE:
        from rotr_data.build import BuildOptions, build
        from rotr_data.config import load_recipe
        from rotr_data.stages.normalize import run_normalize
        from rotr_data.stages.rasterize import run_rasterize

        out = tmp_path_factory.mktemp("tiny_raster")
        build(BuildOptions(inputs=[], out_dir=out, recipe=load_recipe("sample_world_tiny"), workers=2, quiet=True))
        ex = LocalProcessExecutor(1, quiet=True)
        run_normalize(out, RasterConfig(), ex)
        run_rasterize(out, RasterConfig(), ex, quiet=True)
        _CACHE["dir"] = out
    return _CACHE["dir"]


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    return tiny_raster(tmp_path_factory)


def _copy_shards(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "manifest.json", dst / "manifest.json")
    shutil.copytree(src / "shards", dst / "shards")
    return dst


def test_readme_snippet_pyarrow_numpy_only(tiny):
    shard = tiny / read_dataset_info(tiny).shards["train"][0].path
    ns = {"SHARD_PATH": str(shard)}
    exec(compile(README_SNIPPET, "README_SNIPPET", "exec"), ns)
    assert len(README_SNIPPET.strip().splitlines()) <= 10
    info = read_dataset_info(tiny)
    assert ns["layers"].shape == (1 + info.history_frames, 128, 128) and ns["layers"].dtype == np.uint8
    ss = ShardSet(tiny, "train", normalize=False)
    np.testing.assert_array_equal(ns["layers"], ss.sample(0)["layers"])
    np.testing.assert_array_equal(ns["future_xy"], ss.sample(0)["future_xy"])


def test_manifest_entry_and_size(tiny):
    info = read_dataset_info(tiny)
    assert (info.history_frames, info.channels, info.size_px, info.future_steps) == (6, 20, 128, 128 // 128 * 5)
    assert info.scales.shape == (14,) and (info.scales > 0).all()
    assert len(info.channel_table) == 20 and all("unit" in c for c in info.channel_table)
    from rotr_data.canonical.io import read_json

    ras = read_json(tiny / "manifest.json")["stages"]["rasterize"]
    for s in ras["splits"].values():
        assert s["disk_bytes_per_event"] <= 64 * 1024
    for lst in ras["shards"].values():
        for sh in lst:
            assert {"path", "sha256", "rows", "first_event_id", "last_event_id"} <= set(sh)


def test_change_detector_hash(tiny):
    """A change detector only: it fails on *any* change of the rendered tensor. Whether the tensor is right is
    decided by tests/test_shard_semantics.py (boxes, states, road pixels, light colours against the
    canonical tables); when those pass after an intended rendering change, re-record GOLDEN_SHA256."""
    ss = ShardSet(tiny, "train", normalize=False)
    dense = densify_numpy(collate_numpy([ss.sample(0)]))[0]
    assert dense.shape == (6, 20, 128, 128) and dense.dtype == np.float32
    digest = hashlib.sha256(dense.tobytes()).hexdigest()
    assert digest == GOLDEN_SHA256, digest


def test_deterministic_for_any_worker_count(tiny, tmp_path):
    from rotr_data.stages.rasterize import run_rasterize

    d = tmp_path / "copy"
    d.mkdir()
    for name in ("manifest.json", "events.parquet"):
        shutil.copy(tiny / name, d / name)
    shutil.copytree(tiny / "canonical", d / "canonical")
    entry = run_rasterize(d, RasterConfig(), LocalProcessExecutor(2, quiet=True), quiet=True)
    ref = read_dataset_info(tiny).shards
    assert {s: [x["sha256"] for x in v] for s, v in entry["shards"].items()} == \
        {s: [r.sha256 for r in v] for s, v in ref.items()}


def test_small_shard_target_splits_evenly_and_counts_each_shard(tiny, tmp_path):
    """Shards of about the target size, each with its own row count (not a running total), and every row
    readable once, in order."""
    import pyarrow as pa

    from rotr_data.stages.rasterize import run_rasterize

    d = tmp_path / "small"
    d.mkdir()
    for name in ("manifest.json", "events.parquet"):
        shutil.copy(tiny / name, d / name)
    shutil.copytree(tiny / "canonical", d / "canonical")
    ref = ShardSet(tiny, "train", normalize=False)
    n_train = len(ref)
    per_row = sum((tiny / r.path).stat().st_size for r in read_dataset_info(tiny).shards["train"]) / n_train
    target_mb = 4 * per_row / 1e6  # about four rows per shard
    entry = run_rasterize(d, RasterConfig(shard_target_mb=target_mb), LocalProcessExecutor(1, quiet=True),
                          quiet=True)
    shards = entry["shards"]["train"]
    rows = [pa.ipc.open_file(d / sh["path"]).read_all().num_rows for sh in shards]
    assert [sh["rows"] for sh in shards] == rows and sum(rows) == n_train
    assert len(shards) <= n_train / 2  # not one shard per row after the first
    assert max(rows[:-1]) <= 2 * min(rows[:-1]) + 1  # even split (the last shard takes the rest)
    small = ShardSet(d, "train", normalize=False)
    assert len(small) == n_train
    assert [small.sample(i)["event_id"] for i in range(n_train)] == [ref.sample(i)["event_id"] for i in range(n_train)]


@pytest.mark.parametrize("damage", ["flip", "truncate", "missing"])
def test_corruption_names_the_shard(tiny, tmp_path, damage):
    d = _copy_shards(tiny, tmp_path / damage)
    shard = d / read_dataset_info(d).shards["train"][0].path
    if damage == "flip":
        data = bytearray(shard.read_bytes())
        data[len(data) // 2] ^= 0xFF
        shard.write_bytes(bytes(data))
    elif damage == "truncate":
        shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    else:
        shard.unlink()
    ss = ShardSet(d, "train")
    with pytest.raises(InputError, match=str(shard.name)) as exc:
        ss.sample(0)
    assert {"flip": "checksum", "truncate": "checksum", "missing": "missing"}[damage] in str(exc.value)
    if damage == "truncate":  # without checksum verification the container check still catches it
        with pytest.raises(InputError, match="truncated"):
            ShardSet(d, "train", verify=False).sample(0)


@pytest.mark.parametrize("batch_rows, target_kb, piece", [(3, 40, 5), (256, 15, 1), (4, 10_000, 7), (2, 1, 3)])
def test_columnar_shard_merge_writes_the_row_wise_bytes(tiny, tmp_path: Path, batch_rows: int, target_kb: int,
                                                        piece: int) -> None:
    """``ShardWriter.add_batch`` (what the rasterize merge uses) gives the same shards, byte for byte, as
    adding the same rows one by one, for any slicing of the input into batches."""
    import pyarrow as pa

    from rotr_data.shards import ShardWriter

    info = read_dataset_info(tiny)
    tables = [pa.ipc.open_file(pa.memory_map(str(r.path))).read_all() for s in ("train", "val", "test")
              for r in info.shards.get(s, [])]
    table = pa.concat_tables(tables).combine_chunks()
    meta = json.loads(table.schema.metadata[META_KEY])
    outs = {}
    for mode in ("rows", "batches"):
        w = ShardWriter(tmp_path / mode, "train", meta, target_kb * 1000, batch_rows=batch_rows,
                        rel_prefix="shards/train/")
        if mode == "rows":
            for row in table.to_pylist():
                w.add(row)
        else:
            for start in range(0, table.num_rows, piece):
                for bt in table.slice(start, piece).to_batches():
                    w.add_batch(bt)
        outs[mode] = w.close()
    assert len(outs["rows"]) >= 1
    assert [(x["rows"], x["sha256"], x["first_event_id"], x["last_event_id"]) for x in outs["rows"]] == \
        [(x["rows"], x["sha256"], x["first_event_id"], x["last_event_id"]) for x in outs["batches"]]


def _drop_route_columns(ds: Path, version: int) -> None:
    """Rewrite every shard of ``ds`` (a copy) without the route prior columns, as schema ``version``, and its
    manifest's column list to match (what a v1 build wrote, for version 1)."""
    import pyarrow as pa

    from rotr_data.canonical.io import read_json, write_json
    from rotr_data.shards import ROUTE_KEYS, sha256_path

    m = read_json(ds / "manifest.json")
    ras = m["stages"]["rasterize"]
    for lst in ras["shards"].values():
        for x in lst:
            p = ds / x["path"]
            table = pa.ipc.open_file(pa.BufferReader(p.read_bytes())).read_all()  # not mapped: rewritten below
            meta = json.loads(table.schema.metadata[META_KEY])
            meta["version"] = version
            meta["columns"] = {k: v for k, v in meta["columns"].items() if k not in ROUTE_KEYS}
            table = table.drop_columns(list(ROUTE_KEYS)).replace_schema_metadata(
                {META_KEY: json.dumps(meta, sort_keys=True).encode()})
            with pa.OSFile(str(p), "wb") as sink, pa.ipc.new_file(sink, table.schema) as w:
                for b in table.to_batches(max_chunksize=256):
                    w.write_batch(b)
            x["sha256"] = sha256_path(p)
    ras["columns"] = {k: v for k, v in ras["columns"].items() if k not in ROUTE_KEYS}
    write_json(ds / "manifest.json", m)


def test_route_prior_columns_read_with_pyarrow_numpy_and_v1_shards_still_read(tiny, tmp_path):
    """v2 shards hold the route prior columns (readable with the README's pyarrow + numpy snippet, the values the
    loaders give); a v1 shard (no route columns) is still read, its samples without them; a v2 shard that lacks
    them is refused naming the shard."""
    from rotr_data.errors import SchemaError
    from rotr_data.shards import ROUTE_KEYS, SHARD_VERSION, route_columns

    assert SHARD_VERSION == 2
    info = read_dataset_info(tiny)
    assert {k: info.columns[k] for k in ROUTE_KEYS} == route_columns()
    ns = {"SHARD_PATH": str(tiny / info.shards["train"][0].path)}
    exec(compile(README_SNIPPET, "README_SNIPPET", "exec"), ns)
    ss = ShardSet(tiny, "train", normalize=False)
    s0 = ss.sample(0)
    for k in ROUTE_KEYS:
        got = ns["get"](k, 0)
        assert got.shape == tuple(route_columns()[k]["shape"])
        np.testing.assert_array_equal(got, s0[k])
        np.testing.assert_array_equal(ss.batch([0, 1])[k][0], s0[k])
    assert np.isfinite(s0["route_xy"]).all() and (s0["route_xy"][0] == 0).all()

    v1 = _copy_shards(tiny, tmp_path / "v1")
    _drop_route_columns(v1, 1)
    old = ShardSet(v1, "train", normalize=False)
    o0 = old.sample(0)
    assert not set(ROUTE_KEYS) & set(o0) and not set(ROUTE_KEYS) & set(old.batch([0, 1]))
    np.testing.assert_array_equal(o0["layers"], s0["layers"])
    np.testing.assert_array_equal(o0["future_xy"], s0["future_xy"])

    bad = _copy_shards(tiny, tmp_path / "bad")
    _drop_route_columns(bad, 2)
    with pytest.raises(SchemaError, match=r"shard .*train-00000\.arrow: a v2 shard needs the route prior columns"):
        ShardSet(bad, "train").sample(0)

"""Hugging Face datasets: to_hf over the shards, the Hub export read back with load_dataset, the card's header."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import yaml
from click.testing import CliRunner
from test_shards import tiny_raster

from rotr_data.cli import cli
from rotr_data.errors import InputError
from rotr_data.loaders import ShardSet

datasets = pytest.importorskip("datasets")
import rotr_data.hf as rhf  # noqa: E402


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_raster(tmp_path_factory)


@pytest.fixture(scope="module")
def exported(tiny: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hf") / "out"
    r = CliRunner().invoke(cli, ["export-hf", str(tiny), str(out)])
    assert r.exit_code == 0, r.output
    assert "load: ds = load_dataset(" in r.output
    return out


def _assert_same_row(got: dict[str, Any], want: dict[str, Any]) -> None:
    assert sorted(got) == sorted(want)
    for k, v in want.items():
        if isinstance(v, np.ndarray):
            assert isinstance(got[k], np.ndarray), k
            assert got[k].dtype == v.dtype and got[k].shape == v.shape, (k, got[k].dtype, got[k].shape)
            np.testing.assert_array_equal(got[k], v, err_msg=k)
        else:
            assert got[k] == v and type(got[k]) is type(v), (k, got[k], v)


@pytest.mark.parametrize("normalize", [False, True])
def test_to_hf_rows_equal_shardset(tiny: Path, normalize: bool) -> None:
    ds = rhf.to_hf(tiny, "train", normalize=normalize)
    ss = ShardSet(tiny, "train", normalize=normalize)
    assert isinstance(ds, datasets.Dataset) and len(ds) == len(ss)
    for i in (0, len(ss) // 2, len(ss) - 1):
        _assert_same_row(ds[i], ss.sample(i))
    layers = ds[0]["layers"]
    assert layers.shape == (7, 128, 128) and layers.dtype == np.uint8 and layers.flags.writeable
    batch = ds[:3]  # a slice: one list of arrays per column
    np.testing.assert_array_equal(batch["future_xy"][2], ss.sample(2)["future_xy"])


def test_to_hf_wraps_the_memory_mapped_shards(tiny: Path) -> None:
    """No copy: the dataset's buffers lie in the shard files' memory maps, not in Arrow's memory pool."""
    before = pa.total_allocated_bytes()
    ds = rhf.to_hf(tiny, "train")
    shard_bytes = sum(p.stat().st_size for p in (tiny / "shards" / "train").glob("*.arrow"))
    assert pa.total_allocated_bytes() - before < shard_bytes / 10
    assert len(ds) == len(ShardSet(tiny, "train"))


def test_to_hf_streaming(tiny: Path) -> None:
    it = rhf.to_hf(tiny, "test", streaming=True)
    assert isinstance(it, datasets.IterableDataset)
    ss = ShardSet(tiny, "test", normalize=False)
    rows = list(it)
    assert len(rows) == len(ss)
    _assert_same_row(rows[-1], ss.sample(len(ss) - 1))


def test_to_hf_unknown_split(tiny: Path) -> None:
    with pytest.raises(InputError, match="split 'nope' has no shards"):
        rhf.to_hf(tiny, "nope")


def test_decoder_reads_any_described_column() -> None:
    """A column the decoder has never seen (another dtype, shape and encoding) decodes from its description."""
    import zstandard

    prior = np.arange(2 * 3 * 4, dtype="<f4").reshape(2, 3, 4)
    idx = np.array([5, -1, 7], "<i2")
    dec = rhf.Decoder({"route_prior": {"dtype": "<f4", "shape": [2, 3, 4], "encoding": "zstd"},
                       "lanes": {"dtype": "<i2", "shape": [-1], "encoding": "raw"}})
    out = dec({"route_prior": [zstandard.ZstdCompressor().compress(prior.tobytes())], "lanes": [idx.tobytes()],
               "event_id": ["e"]})
    np.testing.assert_array_equal(out["route_prior"][0], prior)
    assert out["lanes"][0].dtype == np.int64 and out["lanes"][0].tolist() == [5, -1, 7]
    assert out["event_id"] == ["e"]
    with pytest.raises(InputError, match="do not fit shape"):
        dec.decode("route_prior", zstandard.ZstdCompressor().compress(b"\0" * 8))


def test_export_loads_with_load_dataset(tiny: Path, exported: Path, tmp_path: Path) -> None:
    dd = datasets.load_dataset(str(exported), cache_dir=str(tmp_path / "cache"))
    info = ShardSet(tiny, "train").info
    assert {s: len(dd[s]) for s in dd} == {s: n for s, n in info.split_sizes.items() if n}
    for split in dd:
        ss = ShardSet(tiny, split, normalize=False)
        ds = dd[split].with_transform(rhf.decoder(exported))
        _assert_same_row(ds[len(ss) - 1], ss.sample(len(ss) - 1))
    # normalize=True from the exported scales: ShardSet's normalized row
    ds = dd["train"].with_transform(rhf.decoder(exported, normalize=True))
    _assert_same_row(ds[1], ShardSet(tiny, "train").sample(1))


def test_export_card_header(tiny: Path, exported: Path) -> None:
    text = (exported / "README.md").read_text(encoding="utf-8")
    assert text.startswith("---\n")
    head = yaml.safe_load(text.split("---\n")[1])
    assert head["license"] == "cc0-1.0"  # the tiny world's only source: the synthetic city
    assert head["task_categories"] and head["size_categories"] == ["n<1K"]
    [cfg] = head["configs"]
    assert {d["split"]: d["path"] for d in cfg["data_files"]} == {
        s: f"data/{s}-*.parquet" for s in ("train", "val", "test")}
    assert rhf.CARD_USAGE.format(src="THIS_REPO_OR_FOLDER") in text
    from datasets.utils.metadata import MetadataConfigs

    files = MetadataConfigs.from_dataset_card_data(head)["default"]["data_files"]  # how datasets reads it
    assert [d["split"] for d in files] == ["train", "val", "test"]
    hub = pytest.importorskip("huggingface_hub")
    card = hub.DatasetCard.load(exported / "README.md")
    assert card.data.license == "cc0-1.0" and card.data.configs == head["configs"]
    if os.environ.get("ROTR_HF_ONLINE") == "1":  # the Hub's own validation is a request to huggingface.co
        card.validate()


def test_hub_licence_and_size() -> None:
    assert rhf.hub_licence("CC BY-NC-SA 4.0 (Argoverse 2 terms of use)") == "cc-by-nc-sa-4.0"
    assert rhf.hub_licence("ODbL-1.0 (© OpenStreetMap contributors)") == "odbl"
    assert rhf.hub_licence("Waymo Open Dataset License for Non-Commercial Use") == "other"
    assert rhf.hub_licence("unknown (set the licence of your logs here)") == "unknown"
    assert [rhf.size_category(n) for n in (0, 999, 1000, 250_000)] == ["n<1K", "n<1K", "1K<n<10K", "100K<n<1M"]


def test_export_again_removes_stale_files_and_refuses_other_folders(tiny: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    rhf.export_hf(tiny, out)
    stale = out / "data" / "train-00001-of-00002.parquet"
    stale.write_bytes(b"old")
    res = rhf.export_hf(tiny, out, splits=["test"])
    assert sorted(p.name for p in (out / "data").iterdir()) == ["test-00000-of-00001.parquet"]
    assert res["rows"] == {"test": len(ShardSet(tiny, "test"))}
    foreign = tmp_path / "f"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    r = CliRunner().invoke(cli, ["export-hf", str(tiny), str(foreign)])
    assert r.exit_code != 0 and "not written by `rotr-data export-hf`" in str(r.exception)
    with pytest.raises(InputError, match="inside the dataset folder"):
        rhf.export_hf(tiny, tiny / "hf")


def test_export_never_writes_through_a_link(tiny: Path, tmp_path: Path) -> None:
    from rotr_data.safepath import LinkError

    out = tmp_path / "o"
    rhf.export_hf(tiny, out, splits=["test"])
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (out / "data").rename(tmp_path / "old_data")
    (out / "data").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(LinkError, match="is a symlink"):
        rhf.export_hf(tiny, out, splits=["test"])
    assert list(elsewhere.iterdir()) == []


def test_readme_shows_the_card_usage() -> None:
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("### Hugging Face datasets", 1)[1].split("\n## ", 1)[0]
    assert rhf.CARD_USAGE.format(src="hf/sample") in section
    assert 'rotr_data.hf.to_hf("data/sample", "train")' in section
    assert "rotr-data export-hf data/sample hf/sample" in section

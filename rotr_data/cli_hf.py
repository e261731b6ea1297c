"""``rotr-data export-hf`` (loaded by rotr_data.cli when it runs)."""

from __future__ import annotations

from pathlib import Path

import click

from rotr_data.cli_paths import absolute_paths
from rotr_data.hf import CARD_USAGE
from rotr_data.hf import export_hf as run_export


@click.command("export-hf")
@click.argument("dataset_dir", type=click.Path(path_type=Path), callback=absolute_paths)
@click.argument("out_dir", metavar="OUT", type=click.Path(path_type=Path, file_okay=False), callback=absolute_paths)
@click.option("--split", "splits", multiple=True, help="Export only this split (repeatable; default: every split).")
@click.option("--no-verify", is_flag=True, help="Skip the shards' sha256 check against manifest.json.")
def export_hf(dataset_dir: Path, out_dir: Path, splits: tuple[str, ...], no_verify: bool) -> None:
    """Write DATASET_DIR's shards as a Hugging Face Hub dataset folder OUT.

    OUT gets data/<split>-NNNNN-of-NNNNN.parquet (one file per shard: the same columns and bytes),
    rotr_shard.json (dtype, shape and encoding of each tensor column) and README.md, the dataset card with
    the YAML header the Hub reads (licence, task, size category, one config with a data-files entry per
    split). OUT must be new, empty, or an earlier export (its stale files are removed). Upload it with
    `huggingface-cli upload --repo-type dataset NAME OUT`; read it back with datasets.load_dataset and the
    decoder the card shows.

    \b
    Examples:
      rotr-data export-hf data/sample hf/sample
      rotr-data export-hf data/sample hf/sample-test --split test
      python -c 'import datasets; print(datasets.load_dataset("hf/sample"))'
    """

    res = run_export(dataset_dir, out_dir, splits=splits or None, verify=not no_verify)
    rows = ", ".join(f"{s} {n:,}" for s, n in res["rows"].items())
    click.echo(f"exported {rows} events to {res['out']} ({len(res['files'])} files; card: {res['out'] / 'README.md'})")
    click.echo("load: " + CARD_USAGE.format(src=res["out"]))

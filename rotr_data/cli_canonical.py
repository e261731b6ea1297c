"""``rotr-data schemas`` and ``rotr-data validate``: the canonical tables' schemas and contents (loaded by
rotr_data.cli when one of them runs)."""

from __future__ import annotations

from pathlib import Path

import click

from rotr_data.canonical.store import list_logs, list_maps, read_log, read_map
from rotr_data.cli_paths import absolute_paths
from rotr_data.errors import RotrError
from rotr_data.schema_docs import check_schema_dir, schema_documents, write_schema_dir


@click.command()
@click.option("--write", "write_dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              callback=absolute_paths, help="Write one JSON file per table into this folder.")
@click.option("--check", "check_dir", type=click.Path(path_type=Path, file_okay=False), default=None,
              callback=absolute_paths, help="Fail if the JSON files in this folder differ from the code's schemas.")
def schemas(write_dir: Path | None, check_dir: Path | None) -> None:
    """List the versioned schemas of every persisted table, or write/check their JSON documents.

    \b
    Examples:
      rotr-data schemas
      rotr-data schemas --write schemas/
      rotr-data schemas --check schemas/
    """


    if write_dir is not None:
        for p in write_schema_dir(write_dir):
            click.echo(f"wrote {p}")
        return
    if check_dir is not None:
        stale = check_schema_dir(check_dir)
        if stale:
            raise RotrError(
                f"schemas out of date in {check_dir}: {', '.join(stale)}; run `rotr-data schemas --write {check_dir}`"
            )
        click.echo(f"{check_dir}: up to date")
        return
    for name, doc in schema_documents().items():
        cols = doc.get("columns") or doc.get("properties") or []
        click.echo(f"{name:24s} v{doc.get('schema_version')}  {len(cols)} fields")


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
def validate(dataset_dir: Path) -> None:
    """Read and validate every canonical table of DATASET_DIR, and summarise quarantined rows.

    \b
    Examples:
      rotr-data validate data/sample
    """

    root = dataset_dir / "canonical"
    logs, maps = list_logs(root), list_maps(root)
    if not logs and not maps:
        raise RotrError(f"{dataset_dir}: no canonical logs or maps (expected {root}/logs/*/log.json)")
    for m in maps:
        vm = read_map(m)
        click.echo(f"map {vm.meta.map_id}: {vm.lanes.num_rows} lanes, {vm.intersections.num_rows} intersections, "
                   f"{vm.crosswalks.num_rows} crosswalks")
    for lg in logs:
        ld = read_log(lg)
        click.echo(f"log {ld.meta.log_id}: {len(ld.tracks):,} track rows, {len(ld.ego):,} ego poses, "
                   f"{len(ld.traffic_lights):,} light states, rejects {ld.rejects.counts() or 'none'}")
    click.echo("ok")

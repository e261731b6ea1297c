"""``rotr-data`` commands of the rasterize / normalize stages (loaded by rotr_data.cli when it runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from rotr_data.cli_options import executor_options as _executor_options
from rotr_data.cli_paths import absolute_paths
from rotr_data.executor import make_executor
from rotr_data.lock import output_lock
from rotr_data.manifest import manifest_path, read_manifest
from rotr_data.raster.spec import RasterConfig, frame_mismatch
from rotr_data.stages.normalize import run_normalize
from rotr_data.stages.rasterize import run_rasterize


def _raster_config(dataset_dir: Path, overrides: dict[str, Any]) -> Any:
    """The recipe's ``rasterize:`` section (when the recipe has one) with command-line overrides."""

    base = dict(read_manifest(dataset_dir).recipe.rasterize or {})
    base.update({k: v for k, v in overrides.items() if v is not None})
    return RasterConfig.from_dict(base)


def _options(f):  # type: ignore[no-untyped-def]
    f = _executor_options(f)
    f = click.option("--workers", "-j", type=click.IntRange(min=1), default=None,
                     help="Worker processes (default: all cores).")(f)
    f = click.option("--quiet", "-q", is_flag=True, help="No progress bars.")(f)
    f = click.option("--align", type=click.Choice(["map", "heading"]), default=None,
                     help="Raster axes: map axes (the paper, default) or the target's t0 heading as +x.")(f)
    f = click.option("--size-px", type=int, default=None, help="Raster size in pixels (128).")(f)
    f = click.option("--extent-m", type=float, default=None, help="Raster extent in metres (50).")(f)
    f = click.option("--grid-forward-offset-m", type=float, default=None,
                     help="With --align heading: occupancy grid centre this far ahead of the target.")(f)
    return f


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
@_options
def normalize(dataset_dir: Path, workers: int | None, quiet: bool, executor_kind: str, ray_address: str | None,
              **overrides: Any) -> None:
    """Compute the state-channel scales (99th percentiles) on the train split of DATASET_DIR.

    Writes them to manifest.json (stages.normalize); shards keep physical values and the loaders divide by
    these scales, so re-running this never invalidates a shard.

    \b
    Examples:
      rotr-data normalize data/sample
      rotr-data normalize data/sample --align heading -j 4
      rotr-data normalize data/sample --executor ray --ray-address auto
    """

    with output_lock(dataset_dir):
        entry = run_normalize(dataset_dir, _raster_config(dataset_dir, overrides),
                              make_executor(executor_kind, workers, ray_address, quiet))
    pairs = ", ".join(f"{n}={s:.3g}" for n, s in zip(entry["channels"], entry["scales"]))
    click.echo(f"normalize: {entry['train_events']} train events; scales {pairs}")


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
@_options
@click.option("--shard-mb", "shard_target_mb", type=float, default=None, help="Target shard size in MB (64).")
def rasterize(dataset_dir: Path, workers: int | None, quiet: bool, executor_kind: str, ray_address: str | None,
              **overrides: Any) -> None:
    """Rasterize the split events of DATASET_DIR into compressed shards (DATASET_DIR/shards/<split>/).

    Runs normalize first when manifest.json has no normalize entry or its scales were computed in another
    raster frame (align, extent, size, ego). Lists every shard with its sha256,
    rows and event-id range in manifest.json (stages.rasterize).

    \b
    Examples:
      rotr-data rasterize data/sample
      rotr-data rasterize data/sample --align heading --grid-forward-offset-m 10 --shard-mb 16
    """

    with output_lock(dataset_dir):
        cfg = _raster_config(dataset_dir, overrides)
        ex = make_executor(executor_kind, workers, ray_address, quiet)
        norm = read_manifest(dataset_dir).stages.normalize
        # Scales computed in another raster frame (e.g. map-aligned, now --align heading) do not apply.
        if not norm or frame_mismatch(norm.config.to_json() if norm.config else {}, cfg.to_json()):
            run_normalize(dataset_dir, cfg, ex)
        entry = run_rasterize(dataset_dir, cfg, ex, quiet=quiet)
    for split, s in entry["splits"].items():
        n = len(entry["shards"].get(split, []))
        click.echo(f"{split}: {s['rows']} events in {n} shard(s), {s['disk_bytes_per_event'] / 1e3:.1f} KB/event")
    click.echo(f"manifest: {manifest_path(dataset_dir)}")

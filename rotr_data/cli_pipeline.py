"""``rotr-data`` commands of the pipeline itself: ``build``, ``ingest``, ``events``, ``split``, ``stats`` and
``check`` (loaded by :mod:`rotr_data.cli` when one of them is run)."""

from __future__ import annotations

import shlex
from pathlib import Path

import click
import pyarrow.parquet as pq

from rotr_data.adapters.registry import load_adapter, sources_markdown
from rotr_data.build import BuildOptions, run_stage
from rotr_data.build import build as run_build
from rotr_data.canonical.io import read_json
from rotr_data.cli_options import executor_options as _executor_options
from rotr_data.cli_paths import absolute_paths, recipe_path
from rotr_data.config import SOURCE_TYPES, load_recipe
from rotr_data.errors import RotrError
from rotr_data.executor import make_executor
from rotr_data.lock import output_lock
from rotr_data.manifest import Stages
from rotr_data.reporting.statistics import _paper_row
from rotr_data.splitting.config import SplitConfig
from rotr_data.splitting.leakage import check_dataset
from rotr_data.storage import is_uri


def _echo_err(msg: str) -> None:
    click.echo(msg, err=True)


def _common_build_options(f):  # type: ignore[no-untyped-def]
    f = _executor_options(f)
    f = click.option("--workers", "-j", type=click.IntRange(min=1), default=None,
                     help="Worker processes (default: all cores).")(f)
    f = click.option("--quiet", "-q", is_flag=True, help="No progress bars.")(f)
    f = click.option("--allow-partial", is_flag=True,
                     help="Keep what truncated/corrupt logs yield instead of failing.")(f)
    f = click.option("--map", "map_override", type=str, default=None, callback=absolute_paths,
                     help="Lanelet2 .osm map for MCAP logs (overrides the attached map); a path or URI.")(f)
    f = click.option("--licence", default=None, help="Licence/provenance tag for all sources (default: per recipe).")(f)
    return f


def _print_build_summary(result, quiet: bool) -> None:  # type: ignore[no-untyped-def]
    stages = result.record.stages
    ing = stages.ingest
    rows = sum(lg.row_counts.get("tracks", 0) for lg in ing.logs)
    rejects = sum(sum(lg.reject_counts.values()) for lg in ing.logs)
    click.echo(
        f"ingested {len(ing.logs)} log(s), {len(ing.maps)} map(s), "
        f"{sum(m.intersections for m in ing.maps)} intersection(s), {rows:,} track rows, "
        f"{rejects:,} quarantined rows"
    )
    if stages.split is not None:
        rep = stages.split.report
        ev, it = rep.events, rep.intersections
        click.echo(f"events: train {ev['train']:,} / val {ev['val']:,} / test {ev['test']:,} "
                   f"(test fraction {rep.test_fraction_achieved:.3f}); intersections: train {it['train']} / "
                   f"val {it['val']} / test {it['test']}; capped {rep.capped:,}")
    if stages.has("stats"):
        _print_paper_table(result.manifest_path.parent, report_line=False)
    for w in result.warnings:
        _echo_err(f"warning: {w}")
    for e in result.errors:
        _echo_err(f"error: {e}")
    click.echo(f"manifest: {result.manifest_path}")
    if result.published:
        pub = result.published
        click.echo(f"published {pub['uri']}: {pub['uploaded']} object(s) uploaded ({pub['bytes'] / 1e6:,.1f} MB), "
                   f"{pub['unchanged']} unchanged, {pub['deleted']} stale deleted; manifest.json last")
    _print_next_steps(result.manifest_path.parent, stages)


def _print_next_steps(d: Path, stages: Stages | dict) -> None:  # type: ignore[type-arg]
    """Where the outputs are and what to run next (the last lines of `build`); ``stages``: the manifest's."""


    if isinstance(stages, dict):
        stages = Stages.model_validate(stages)

    if (d / "README.md").exists():
        click.echo(f"dataset card: {d / 'README.md'}")
    if (d / "stats" / "report.html").exists():
        click.echo(f"report: {d / 'stats' / 'report.html'} (open in a browser; one self-contained file)")
    shards = (stages.rasterize.shards if stages.rasterize else None) or {}
    if shards:
        click.echo("shards: " + ", ".join(f"{d / 'shards' / s} ({len(v)} file(s), {sum(x['rows'] for x in v):,} events)"
                                          for s, v in sorted(shards.items())))
    if not (d / "events.parquet").exists():
        return
    ev = pq.read_table(d / "events.parquet", columns=["event_id", "split"])
    ids = [e for e, s in zip(ev.column("event_id").to_pylist(), ev.column("split").to_pylist()) if s == "test"]
    eid = min(ids) if ids else (min(ev.column("event_id").to_pylist()) if ev.num_rows else "EVENT_ID")
    q = shlex.quote(str(d))  # the lines are meant to be pasted into a shell: a path with spaces stays one word
    cmds = [(f"rotr-data show {q} {shlex.quote(eid)} -o event.png", "draw an event (+ its channel grid)"),
            (f"rotr-data export-mcap {q} {shlex.quote(eid)} -o event.mcap", "open it in Foxglove")]
    if shards:
        cmds += [(f"rotr-model train {q} --model gaussian --out runs/gaussian", "train the paper's model"),
                 (f"rotr-model eval {q} --baseline linear", "a baseline's metrics")]
    width = max(len(c) for c, _ in cmds)
    click.echo("next:")
    for c, why in cmds:
        click.echo(f"  {c.ljust(width)}  # {why}")


def _print_paper_table(dataset_dir: Path, *, report_line: bool = True) -> None:

    stats = read_json(dataset_dir / "stats" / "stats.json")
    cols, vals = _paper_row(stats["paper_table"])
    widths = [max(len(c), len(v)) for c, v in zip(cols, vals)]
    click.echo("  ".join(c.rjust(w) for c, w in zip(cols, widths)))
    click.echo("  ".join(v.rjust(w) for v, w in zip(vals, widths)))
    if report_line:
        click.echo(f"report: {dataset_dir / 'stats' / 'report.html'}")


def _split_options(f):  # type: ignore[no-untyped-def]
    f = click.option("--seed", "split_seed", type=int, default=None, help="Split/cap seed (default: recipe, 0).")(f)
    f = click.option("--cap", type=click.IntRange(min=1), default=None,
                     help="Max events per intersection (default 5000).")(f)
    f = click.option("--test-fraction", type=float, default=None, help="Target share of test events (0.126).")(f)
    f = click.option("--val-fraction", type=float, default=None, help="Target share of validation events (0).")(f)
    f = click.option("--group-by", type=click.Choice(["intersection", "log"]), default=None,
                     help="Split unit: intersections, or groups of intersections sharing a log.")(f)
    f = click.option("--test-intersections", default=None,
                     help="Comma-separated global intersection ids (map_id/intersection_id) pinned to test.")(f)
    return f


def _split_overrides(opts: dict[str, object]) -> dict[str, object]:
    out: dict[str, object] = {}
    mapping = {"split_seed": "seed", "cap": "cap", "test_fraction": "test_fraction", "val_fraction": "val_fraction",
               "group_by": "group_by"}
    for k, name in mapping.items():
        if opts.get(k) is not None:
            out[name] = opts[k]
    if opts.get("test_intersections"):
        out["test_intersections"] = [x.strip() for x in str(opts["test_intersections"]).split(",") if x.strip()]
    if out:

        SplitConfig.from_dict(out)  # validate early, naming the field
    return out


@click.command()
@click.argument("inputs", nargs=-1, type=str, callback=absolute_paths)
@click.option("--out", "-o", "out_dir", type=str, required=True, callback=absolute_paths,
              help="Dataset folder to write, or an s3:// / gs:// / file:// URI (built in a local staging "
                   "folder, then published with manifest.json last).")
@click.option("--recipe", default=None, callback=recipe_path,
              help="Built-in recipe name (pipelines/*.yaml) or a YAML path. Default: sample_world without "
                   "INPUT, auto-detect with INPUT.")
@click.option("--source-type", type=click.Choice(list(SOURCE_TYPES)), default=None,
              help="Force the source type of every INPUT (default: detect).")
@_common_build_options
@_split_options
def build(inputs: tuple[str, ...], out_dir: str, recipe: str | None, source_type: str | None,
          workers: int | None, quiet: bool, allow_partial: bool, map_override: str | None,
          licence: str | None, executor_kind: str, ray_address: str | None, **split_opts: object) -> None:
    """Run every stage from raw INPUT to the dataset in --out.

    With no INPUT, generates the built-in sample world into OUT/raw first. INPUT may be MCAP files,
    Lanelet2 .osm maps, Argoverse 2 sensor log folders, or folders holding them; the source type of
    each is detected. INPUT and --out may be s3:// or gs:// URIs (objects are fetched into a local staging
    folder, $ROTR_STAGE_DIR or ~/.cache/rotr/stage; endpoint and credentials from the usual AWS_*
    variables, e.g. AWS_ENDPOINT_URL for MinIO) or file:// URIs.

    \b
    Examples:
      rotr-data build --out data/sample
      rotr-data build --recipe sample_world_tiny --out /tmp/tiny --workers 2
      rotr-data build drive_*.mcap --map town.osm --out data/fleet
      rotr-data build ../shared/data/av2-sensor --out data/av2
      rotr-data build raw/ --out data/fleet --executor ray --ray-address 10.0.0.5:6379
      rotr-data build s3://fleet-logs/2026-12/ --out s3://datasets/fleet-2026-12
    """

    rec = load_recipe(recipe or ("sample_world" if not inputs else "auto"))

    for item in (*inputs, out_dir):
        if "://" in item and not is_uri(item):
            raise click.UsageError(f"{item}: unsupported URI scheme (use s3://, gs://, gcs:// or file://)")
    opts = BuildOptions(list(inputs), out_dir, rec, source_type=source_type,  # type: ignore[arg-type]
                        map_override=map_override,  # type: ignore[arg-type]
                        workers=workers, quiet=quiet, allow_partial=allow_partial,
                        licence=licence, split_overrides=_split_overrides(split_opts), executor=executor_kind,
                        ray_address=ray_address)
    _print_build_summary(run_build(opts), quiet)


def _list_sources(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    """``--list-sources``: the registry as a Markdown table (docs/sources.md holds the same), then exit 0."""
    if not value or ctx.resilient_parsing:
        return
    click.echo(sources_markdown())
    ctx.exit(0)


@click.command()
@click.option("--list-sources", is_flag=True, is_eager=True, expose_value=False, callback=_list_sources,
              help="Print every source type (detection rule, default licence, pip extra) and exit.")
@click.argument("source_type", type=click.Choice(list(SOURCE_TYPES)))
@click.argument("paths", nargs=-1, required=True, type=str, callback=absolute_paths)
@click.option("--out", "-o", "out_dir", type=str, required=True, callback=absolute_paths,
              help="Dataset folder (or s3:// / gs:// / file:// URI); tables go to OUT/canonical.")
@_common_build_options
def ingest(source_type: str, paths: tuple[str, ...], out_dir: str, workers: int | None, quiet: bool,
           allow_partial: bool, map_override: str | None, licence: str | None, executor_kind: str,
           ray_address: str | None) -> None:
    """Convert raw PATHs of SOURCE_TYPE into validated canonical tables.

    \b
    Examples:
      rotr-data ingest autoware-mcap drive.mcap --out data/d1
      rotr-data ingest autoware-mcap drive.mcap --map town.osm --out data/d1
      rotr-data ingest lanelet2 ../shared/data/lanelet2/mapping_example.osm --out data/ka
      rotr-data ingest av2-sensor ../shared/data/av2-sensor --out data/av2
      rotr-data ingest av2-motion ../shared/data/av2-motion --out data/av2m
      rotr-data ingest interaction ../shared/data/interaction --out data/inter
      rotr-data ingest lyft-l5 ../shared/data/lyft-l5/single_scene.zarr --out data/lyft
      rotr-data ingest waymo-motion ../shared/data/waymo-motion --out data/womd
      rotr-data ingest scenarionet ../shared/data/nuscenes-mini-scenarionet --out data/nusc
      rotr-data ingest --list-sources   # every source type: detection rule, default licence, pip extra
    """

    rec = load_recipe(load_adapter(source_type).recipe)
    opts = BuildOptions(list(paths), out_dir, rec, source_type=source_type,  # type: ignore[arg-type]
                        map_override=map_override, workers=workers, quiet=quiet,  # type: ignore[arg-type]
                        allow_partial=allow_partial, licence=licence, stages=("ingest",), executor=executor_kind,
                        ray_address=ray_address)
    _print_build_summary(run_build(opts), quiet)


def _stage_command(stage: str, dataset_dir: Path, workers: int | None, quiet: bool, *, executor_kind: str = "local",
                   ray_address: str | None = None, **kw: object) -> None:

    with output_lock(dataset_dir):
        ex = make_executor(executor_kind, workers, ray_address, quiet)
        res = run_stage(dataset_dir, stage, ex, **kw)  # type: ignore[arg-type]
    for w in res.get("warnings", []):
        _echo_err(f"warning: {w}")
    for e in res.get("errors", []):
        _echo_err(f"error: {e}")


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
@click.option("--workers", "-j", type=click.IntRange(min=1), default=None, help="Processes (default: all cores).")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
@_executor_options
def events(dataset_dir: Path, workers: int | None, quiet: bool, executor_kind: str, ray_address: str | None) -> None:
    """Mine events near intersections from the canonical logs of DATASET_DIR (the recipe's events config).

    \b
    Examples:
      rotr-data events data/sample
    """
    _stage_command("events", dataset_dir, workers, quiet, executor_kind=executor_kind, ray_address=ray_address)

    total = read_json(dataset_dir / "events" / "funnel.json")["total"]
    click.echo("funnel: " + ", ".join(f"{k} {v:,}" for k, v in total.items()))


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
@click.option("--strict-logs", is_flag=True, help="Fail when train and test events share overlapping log windows.")
@_split_options
def split(dataset_dir: Path, strict_logs: bool, **split_opts: object) -> None:
    """Cap events per intersection and split DATASET_DIR by intersection (reusing its registry).

    \b
    Examples:
      rotr-data split data/sample
      rotr-data split data/sample --test-fraction 0.2 --val-fraction 0.1 --group-by log
      rotr-data split data/sample --test-intersections sample_town/1001,sample_town/1002
    """
    _stage_command("split", dataset_dir, 1, True, split_overrides=_split_overrides(split_opts), strict=strict_logs)

    rep = read_json(dataset_dir / "splits" / "report.json")
    click.echo(f"events {rep['events']}, intersections {rep['intersections']}, "
               f"test fraction {rep['test_fraction_achieved']:.3f}, capped {rep['capped']:,}")


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
def stats(dataset_dir: Path) -> None:
    """Write DATASET_DIR/stats/{stats.json, report.md, report.html} with plots, the dataset card
    DATASET_DIR/README.md, and print the paper's table. report.html is one self-contained page.

    \b
    Examples:
      rotr-data stats data/sample
    """
    _stage_command("stats", dataset_dir, 1, True)
    _print_paper_table(dataset_dir)

    stats = read_json(dataset_dir / "stats" / "stats.json")
    checks = stats.get("behaviour", {}).get("checks", [])
    if checks:
        click.echo("behaviour near intersections (events before the cap; sample-city target):")
        for c in checks:
            v = c["value"]
            val = "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else f"{v:,}")
            click.echo(f"  {c['figure']:<30} {val:>10}  {c['target']:<8} {'ok' if c['holds'] else 'not met'}")


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path, file_okay=False, exists=True),
                callback=absolute_paths)
@click.option("--strict-logs", is_flag=True, help="Make shared, overlapping log windows across splits an error.")
def check(dataset_dir: Path, strict_logs: bool) -> None:
    """Check DATASET_DIR for leakage between splits; exits 2 on failure.

    Fails when an intersection appears in two splits or an event_id repeats. Train and held-out events
    that share a log and overlapping time windows are a warning, or an error with --strict-logs.

    \b
    Examples:
      rotr-data check data/sample
      rotr-data check data/sample --strict-logs
    """

    rep = check_dataset(dataset_dir, strict_logs=strict_logs)
    for k, v in rep.counts.items():
        click.echo(f"{k}: {v:,}")
    for w in rep.warnings:
        _echo_err(f"warning: {w}")
    if rep.errors:
        raise RotrError("leakage check failed: " + "; ".join(rep.errors))
    click.echo("check passed")

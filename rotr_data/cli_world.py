"""``rotr-data sample-world`` (loaded by rotr_data.cli when it runs)."""

from __future__ import annotations

from pathlib import Path

import click

from rotr_data.cli_paths import absolute_paths
from rotr_data.errors import InputError
from rotr_data.executor import default_workers
from rotr_data.units import parse_duration_s


@click.command("sample-world")
@click.argument("out_dir", type=click.Path(path_type=Path, file_okay=False), callback=absolute_paths)
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (networks, demand, perception).")
@click.option("--duration", default="1h", show_default=True,
              help="Hours of recorded driving over all logs, e.g. 1h, 10m, 90s.")
@click.option("--networks", "generated", type=click.IntRange(min=0), default=5, show_default=True,
              help="Generated (netgenerate) networks, beside central Helsinki.")
@click.option("--egos", type=click.IntRange(min=1, max=64), default=6, show_default=True,
              help="Ego vehicles (one log each) per network.")
@click.option("--no-helsinki", is_flag=True, help="Leave out the built-in Helsinki network.")
@click.option("--net", "net_files", multiple=True, type=click.Path(path_type=Path, dir_okay=False),
              callback=absolute_paths,
              help="Simulate your own SUMO network (.net.xml); repeatable. Replaces the built-in networks.")
@click.option("--osm", "osm_files", multiple=True, type=click.Path(path_type=Path, dir_okay=False),
              callback=absolute_paths,
              help="Simulate your own OpenStreetMap extract (.osm or .osm.pbf); repeatable.")
@click.option("--legacy-autoware", is_flag=True, help="Write autoware_auto_perception_msgs (legacy) messages.")
@click.option("--workers", "-j", type=click.IntRange(min=1), default=None, help="Processes (default: all cores).")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
def sample_world(out_dir: Path, seed: int, duration: str, generated: int, egos: int, no_helsinki: bool,
                 net_files: tuple[Path, ...], osm_files: tuple[Path, ...], legacy_autoware: bool,
                 workers: int | None, quiet: bool) -> None:
    """Generate the built-in sample city: SUMO traffic on real and generated networks, as Autoware MCAP logs.

    Each network (central Helsinki from OpenStreetMap, generated random networks, or your own) is simulated
    once by Eclipse SUMO with several ego vehicles; each ego's perception is one log. Writes
    OUT_DIR/maps/<network>.osm (Lanelet2), OUT_DIR/logs/<network>_ego<k>.mcap, the SUMO networks under
    OUT_DIR/networks/ and OUT_DIR/world.json. The same seed gives byte-identical files.

    \b
    Examples:
      rotr-data sample-world raw/ --seed 0 --duration 1h
      rotr-data sample-world raw/ --duration 20m --networks 2 --egos 4
      rotr-data sample-world raw/ --net my_city.net.xml --duration 30m
      rotr-data sample-world raw/ --osm district.osm.pbf --duration 30m
    """
    duration_s = parse_duration_s(duration, field="--duration")
    for f in (*net_files, *osm_files):
        if not f.exists():
            raise InputError(f"{f}: no such file")
    from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world  # local: SUMO (traci, sumolib)

    cfg = SampleWorldConfig.from_dict({
        "seed": seed, "duration_s": duration_s, "legacy_autoware": legacy_autoware, "generated_networks": generated,
        "egos_per_network": egos, "helsinki": not no_helsinki, "net_files": [str(f) for f in net_files],
        "osm_files": [str(f) for f in osm_files],
    })
    res = generate_sample_world(out_dir, cfg, workers=workers or default_workers(), progress=not quiet)
    for n in res.networks:
        rtf = n.stats["real_time_factor"]
        click.echo(f"{n.name}: {n.n_intersections} intersections {n.intersection_controls}, "
                   f"{len(n.log_paths)} logs, SUMO {rtf}x real time, teleports {n.stats['teleports']}")
        for w in n.warnings:
            click.echo(f"warning: {n.name}: {w}", err=True)
    click.echo(f"maps: {out_dir / 'maps'}")
    click.echo(f"logs: {len(res.log_paths)} in {out_dir / 'logs'}")

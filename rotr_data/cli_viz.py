"""``rotr-data show`` and ``rotr-data export-mcap`` (loaded by rotr_data.cli when it runs)."""

from __future__ import annotations

from pathlib import Path

import click

from rotr_data.cli_paths import absolute_paths
from rotr_data.errors import InputError


@click.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path), callback=absolute_paths)
@click.argument("event_id")
@click.option("--out", "-o", "out_path", type=click.Path(path_type=Path, dir_okay=False), default=None,
              callback=absolute_paths, help="PNG of the scene (default: <EVENT_ID>.png).")
@click.option("--grid", "grid_path", type=click.Path(path_type=Path, dir_okay=False), default=None,
              callback=absolute_paths,
              help="PNG of the 20 channels x 6 frames decoded from the shard (default: <OUT stem>_channels.png "
                   "beside --out, skipped with a warning when the dataset has no shards).")
@click.option("--no-grid", is_flag=True, help="Do not draw the channel grid.")
@click.option("--predictions", type=click.Path(path_type=Path, dir_okay=False), default=None, callback=absolute_paths,
              help="Parquet of predicted modes: event_id, mode, prob, step, x_map, y_map, sigma_x_map, "
                   "sigma_y_map, rho (map frame, m).")
@click.option("--top-k", type=click.IntRange(min=1), default=3, show_default=True, help="Prediction modes to draw.")
@click.option("--align", type=click.Choice(["map", "heading"]), default=None,
              help="Frame of the view (default: the dataset's raster, map-aligned).")
@click.option("--extent", "extent_m", type=click.FloatRange(min=1.0), default=None,
              help="Window width in metres (default: the raster's, 50).")
@click.option("--size", "size_px", type=click.IntRange(min=200, max=4000), default=800, show_default=True,
              help="Scene image width and height in pixels.")
def show(dataset_dir: Path, event_id: str, out_path: Path | None, grid_path: Path | None, no_grid: bool,
         predictions: Path | None, top_k: int, align: str | None, extent_m: float | None, size_px: int) -> None:
    """Draw event EVENT_ID of DATASET_DIR as in the paper's Figure 1, plus its channel grid.

    The scene is drawn from the canonical tables and DATASET_DIR/events.parquet: road map and lane lines,
    the lanes governed by a traffic light in its colour at t0 (go green, yield amber, stop red), entities at
    t0 as oriented boxes by class (vehicles blue, pedestrians magenta, cyclists orange, ego green) with
    2.5 s history trails and 1 s velocity lines, the target in red with its true 5 s future in pink, in a
    window centred on the target (the raster's frame). Event ids are the event_id column of
    DATASET_DIR/events.parquet.

    Agents: "N other agents" is the events table's n_agents rule (other tracks whose centre at t0 lies in
    the raster's map-aligned square; the ego is not a track and is named apart). The raster marks
    n_agents entities, plus the ego when it is inside and moving (a stopped ego has an all-zero state);
    entities whose centres share a pixel add up there.

    \b
    Examples:
      rotr-data show data/sample 9d208000f7e05bc3 -o event.png
      rotr-data show data/sample 9d208000f7e05bc3 -o event.png --grid channels.png
      rotr-data show data/sample 9d208000f7e05bc3 --predictions preds.parquet --top-k 3
      rotr-data show data/sample 9d208000f7e05bc3 --align heading --no-grid
    """
    from rotr_data.viz import load_event, raster_settings  # local: rotr_data.viz imports matplotlib (heavy)
    from rotr_data.viz.show import (  # local: it imports matplotlib, which is heavy
        frame_labels,
        load_event_tensor,
        manifest_channel_names,
        raster_others,
        render_channel_grid,
        render_event,
    )

    ctx = load_event(dataset_dir, event_id, align=align)
    settings = raster_settings(dataset_dir)
    out_path = out_path or Path(f"{event_id}.png").absolute()
    info = render_event(ctx, out_path, predictions=predictions, top_k=top_k,
                        extent_m=extent_m or float(settings["extent_m"]), size_px=size_px)
    ego = " + the ego" if info.ego_in_window else " (the ego is outside it)"
    n_ev = ctx.event.get("n_agents")
    click.echo(f"scene: {info.path} ({info.size_px[0]}x{info.size_px[1]} px; {info.n_agents} other agents in the "
               f"raster's square{ego}; events n_agents {n_ev}"
               + (f"; {info.n_modes} predicted modes" if predictions else "") + ")")
    if no_grid:
        return
    explicit = grid_path is not None
    grid_path = grid_path or out_path.with_name(f"{out_path.stem}_channels.png")
    try:
        tensor = load_event_tensor(dataset_dir, event_id)
    except InputError as exc:
        if explicit:
            raise
        click.echo(f"warning: channel grid skipped: {exc}", err=True)
        return
    others = raster_others(tensor)
    render_channel_grid(tensor, grid_path, channel_names=manifest_channel_names(dataset_dir),
                        frame_labels=frame_labels(tensor.shape[0]),
                        title=f"event {event_id}: input tensor {tuple(tensor.shape)} (rows: frames, columns: channels; "
                              f"then D and R as RGB); other entities at t0: {others} pixel(s); rule: n_agents "
                              f"{info.n_agents}{' + moving ego' if info.raster_others > info.n_agents else ''} = "
                              f"{info.raster_others}, less any centres sharing a pixel")
    click.echo(f"channels: {grid_path} ({tensor.shape[0]} frames x {tensor.shape[1]} channels + D and R as RGB; "
               f"{others} other-entity pixel(s) at t0)")


@click.command("export-mcap")
@click.argument("dataset_dir", type=click.Path(path_type=Path), callback=absolute_paths)
@click.argument("id_value", metavar="EVENT_ID|LOG_ID")
@click.option("--out", "-o", "out_path", type=click.Path(path_type=Path, dir_okay=False), required=True,
              callback=absolute_paths, help="MCAP file to write.")
@click.option("--map-period", "map_period_s", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Re-send the static map every this many seconds (robust seeking in Foxglove).")
def export_mcap(dataset_dir: Path, id_value: str, out_path: Path, map_period_s: float) -> None:
    """Write an event (t0-2.5 s … t0+5 s) or a whole log of DATASET_DIR as Foxglove-viewable MCAP.

    Topics: /map (static map with lane centrelines, foxglove.SceneUpdate), /objects (10 Hz boxes coloured
    by class, the target red, the ego green), /target/future (an event's true future, pink), /lights
    (the junction lane connections each traffic light governs, coloured by its state: go green, yield
    amber, stop red), /tf (foxglove.FrameTransform map -> target for an event, map -> ego for a log).
    Open the file in Foxglove and add a 3D panel.
    Event ids are in DATASET_DIR/events.parquet, log ids in DATASET_DIR/canonical/logs/.

    \b
    Examples:
      rotr-data export-mcap data/sample 9d208000f7e05bc3 -o event.mcap
      rotr-data export-mcap data/sample sampleworld_s0_000 -o log.mcap
    """
    from rotr_data.viz.foxglove import export_mcap as run_export  # local: it imports matplotlib (heavy)

    info = run_export(dataset_dir, id_value, out_path, map_period_s=map_period_s)
    counts = ", ".join(f"{k} {v}" for k, v in info.messages.items())
    click.echo(f"{info.kind} {id_value}: {info.path} ({info.frames} frames at 10 Hz; messages: {counts})")



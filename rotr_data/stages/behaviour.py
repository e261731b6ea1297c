"""Behaviour figures of a built dataset: does its traffic carry the rules of the road?

Computed from persisted tables only (events before the cap in ``DIR/events/*.parquet``, the canonical
intersections, the t0 rows of the canonical tracks, ``stats/stats.json`` and the sample world's
``raw/world.json`` when present). ``rotr-data stats`` reports them and ``bench/bench_sample_city.py`` checks
them against the targets of the sample city.

Definitions (events before the cap):

* ``stationary_share``: maneuver ``stationary`` (final displacement < 2 m);
* ``moving_t0_speed_p50_mps``: median t0 speed of the other events;
* ``stopped_move_off_share``: of targets below 0.5 m/s at t0, those not stationary over the 5 s;
* ``busiest_intersection_share``: events at the intersection that holds the most;
* ``turn_share``: maneuver ``left`` or ``right``;
* ``signal_approach_light_share``: of targets outside a signalized intersection's polygon whose heading
  points at its centroid (within 45°), those with a ``tl_state``;
* ``accel_abs_p50_mps2``: median acceleration magnitude at t0 (perception noise shows here);
* ``accel_abs_moving_p50_mps2``: the same over targets faster than 0.5 m/s at t0 (comparable across datasets
  whatever their share of parked vehicles);
* ``intersections_with_events``; ``controls``: events per control type and split (after the split);
* ``js_tl_state`` / ``js_maneuver``: train/test Jensen-Shannon divergence (``stats.json``);
* ``teleports``: from the sample world's ``world.json`` (SUMO's count).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

TARGETS: dict[str, tuple[str, float]] = {
    "stationary_share": ("<=", 0.35),
    "moving_t0_speed_p50_mps": (">=", 4.0),
    "stopped_move_off_share": (">=", 0.30),
    "busiest_intersection_share": ("<=", 0.10),
    "turn_share": (">=", 0.20),
    "signal_approach_light_share": (">=", 0.95),
    "js_tl_state": ("<=", 0.05),
    "js_maneuver": ("<=", 0.05),
    "intersections_with_events": (">=", 60),
    "teleports": ("<=", 0),
    "accel_abs_p50_mps2": ("<=", 0.25),
}
"""The sample city's targets (default build): figure -> (comparison, bound)."""


def _read_events(out_dir: Path) -> pa.Table:
    files = sorted((out_dir / "events").glob("*.parquet"))
    if not files:
        return pa.table({})
    return pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")


def _t0_states(out_dir: Path, ev: pa.Table) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Target (x, y, yaw) at t0 per event row, map frame (m, rad), joined from the canonical tracks (NaN when
    not found)."""
    out = np.full((3, ev.num_rows), np.nan)
    logs = ev.column("log_id").to_numpy(zero_copy_only=False)
    rows = np.arange(ev.num_rows)
    for lid in np.unique(logs):
        sel = rows[logs == lid]
        path = out_dir / "canonical" / "logs" / str(lid) / "tracks.parquet"
        if not path.exists():
            continue
        tr = pq.read_table(path, columns=["timestamp_ns", "track_id", "x_m", "y_m", "yaw_rad"])
        key = pa.table({"timestamp_ns": ev.column("t0_ns").take(pa.array(sel)),
                        "track_id": ev.column("track_id").take(pa.array(sel)).cast(tr.schema.field("track_id").type),
                        "_row": pa.array(sel)})
        j = key.join(tr, ["timestamp_ns", "track_id"], join_type="left outer")
        r = j.column("_row").to_numpy()
        for k, name in enumerate(("x_m", "y_m", "yaw_rad")):
            out[k, r] = j.column(name).to_numpy(zero_copy_only=False).astype(float)
    return out[0], out[1], out[2]


def _intersections(out_dir: Path) -> pa.Table:
    parts = []
    for p in sorted((out_dir / "canonical" / "maps").glob("*/intersections.parquet")):
        t = pq.read_table(p, columns=["intersection_id", "control", "centroid_x_m", "centroid_y_m"]) \
            if "centroid_x_m" in pq.read_schema(p).names else None
        if t is None:
            continue
        mid = p.parent.name
        gid = pc.binary_join_element_wise(pa.array([mid] * t.num_rows, pa.string()),
                                     t.column("intersection_id").cast(pa.string()), "/")
        parts.append(pa.table({"intersection_id": gid, "control": t.column("control"),
                               "cx": t.column("centroid_x_m"), "cy": t.column("centroid_y_m")}))
    if not parts:
        return pa.table({"intersection_id": pa.array([], pa.string()), "control": pa.array([], pa.string()),
                         "cx": pa.array([], pa.float64()), "cy": pa.array([], pa.float64())})
    return pa.concat_tables(parts)


def behaviour_figures(out_dir: Path, js: dict[str, Any] | None = None) -> dict[str, Any]:
    """The figures above for the dataset in ``out_dir`` (values are None where undefined).

    ``js`` is the train/test divergence table (``stats.json``'s ``shift_js_divergence``); read from
    ``stats/stats.json`` when not given.
    """
    out_dir = Path(out_dir)
    ev = _read_events(out_dir)
    fig: dict[str, Any] = {"events_before_cap": ev.num_rows}
    if ev.num_rows == 0:
        return fig
    man = ev.column("maneuver").to_numpy(zero_copy_only=False).astype(str)
    speed = ev.column("speed_mps").to_numpy(zero_copy_only=False).astype(float)
    acc = ev.column("accel_mps2").to_numpy(zero_copy_only=False).astype(float)
    inter = ev.column("intersection_id").to_numpy(zero_copy_only=False).astype(str)
    tl = ev.column("tl_state").to_numpy(zero_copy_only=False).astype(str)
    stationary = man == "stationary"
    fig["stationary_share"] = float(stationary.mean())
    fig["moving_t0_speed_p50_mps"] = float(np.median(speed[~stationary])) if (~stationary).any() else None
    stopped = speed < 0.5
    fig["stopped_move_off_share"] = float((~stationary[stopped]).mean()) if stopped.any() else None
    _, counts = np.unique(inter, return_counts=True)
    fig["busiest_intersection_share"] = float(counts.max() / len(inter))
    fig["intersections_with_events"] = len(counts)
    fig["turn_share"] = float(np.isin(man, ["left", "right"]).mean())
    fig["accel_abs_p50_mps2"] = float(np.nanmedian(acc)) if np.isfinite(acc).any() else None
    mov = (speed >= 0.5) & np.isfinite(acc)
    fig["accel_abs_moving_p50_mps2"] = float(np.median(acc[mov])) if mov.any() else None
    fig["maneuver_counts"] = {str(k): int(v) for k, v in zip(*np.unique(man, return_counts=True))}
    # Light states on approaches to signalized intersections.
    it = _intersections(out_dir)
    ctrl = dict(zip(it.column("intersection_id").to_pylist(), it.column("control").to_pylist()))
    cxy = dict(zip(it.column("intersection_id").to_pylist(),
                   zip(it.column("cx").to_pylist(), it.column("cy").to_pylist())))
    control = np.array([ctrl.get(i, "unknown") for i in inter])
    sig = (control == "signalized") & (ev.column("distance_m").to_numpy(zero_copy_only=False) > 0)
    if sig.any():
        x0, y0, yaw = _t0_states(out_dir, ev)
        c = np.array([cxy.get(i, (np.nan, np.nan)) for i in inter], dtype=float)
        bearing = np.arctan2(c[:, 1] - y0, c[:, 0] - x0)
        dpsi = np.abs(np.arctan2(np.sin(bearing - yaw), np.cos(bearing - yaw)))
        approach = sig & (dpsi < np.radians(45))
        fig["signal_approach_events"] = int(approach.sum())
        fig["signal_approach_light_share"] = float((tl[approach] != "").mean()) if approach.any() else None
    else:
        fig["signal_approach_events"] = 0
        fig["signal_approach_light_share"] = None
    fig["events_per_control"] = {str(k): int(v) for k, v in zip(*np.unique(control, return_counts=True))}
    # After the split: control types per split.
    final = out_dir / "events.parquet"
    if final.exists():
        fe = pq.read_table(final, columns=["intersection_id", "split"])
        fc = np.array([ctrl.get(i, "unknown") for i in fe.column("intersection_id").to_pylist()])
        fs = fe.column("split").to_numpy(zero_copy_only=False).astype(str)
        fig["controls_per_split"] = {s: {str(k): int(v) for k, v in zip(*np.unique(fc[fs == s], return_counts=True))}
                                     for s in sorted(set(fs.tolist()))}
    stats = out_dir / "stats" / "stats.json"
    if js is None and stats.exists():
        js = json.loads(stats.read_text()).get("shift_js_divergence", {})
    if js is not None:
        fig["js_tl_state"] = js.get("tl_state")
        fig["js_maneuver"] = js.get("maneuver")
    world = out_dir / "raw" / "world.json"
    if world.exists():
        w = json.loads(world.read_text())
        fig["teleports"] = int(sum(n.get("teleports", 0) for n in w.get("networks", [])))
        fig["collisions"] = int(sum(n.get("collisions", 0) for n in w.get("networks", [])))
    return fig


def check_targets(fig: dict[str, Any], targets: dict[str, tuple[str, float]] | None = None,
                  ) -> list[tuple[str, Any, str, bool]]:
    """(figure, value, target text, holds) per target."""
    out = []
    for k, (op, bound) in (targets or TARGETS).items():
        v = fig.get(k)
        ok = v is not None and (v <= bound if op == "<=" else v >= bound)
        out.append((k, v, f"{op} {bound:g}", bool(ok)))
    return out

"""Ingest figures for the Waymo Open Motion (protobuf) and ScenarioNet (pickle) adapters, on one core.

For each real sample in ROTR_SHARED_DATA (default ../shared/data):

1. **Throughput** in track rows/s (rows = canonical track rows produced, i.e. valid non-ego states):
   * ``tracks``: decode (TFRecord + CRC + protobuf, or restricted unpickle) and convert tracks, ego and
     traffic lights to the canonical containers, as the adapter does;
   * ``adapter``: the whole adapter call, including the per-scenario map (derived boundaries and
     intersections; WOMD and ScenarioNet carry one map per scenario, so this is part of every scenario);
   * ``baseline``: the same decode, then a naive per-object Python conversion of the same outputs: one
     dict per valid state with every canonical column (``math`` for the yaw wrap), the acceleration by the
     same +-3-sample quadratic fit done per row with ``numpy.polyfit``, then ``pyarrow.Table.from_pylist``;
     run in the same process; the ratio ``tracks / baseline`` is printed.
   One core: the process pins itself to one CPU (``--cpu``, default the first it may use; OpenMP / OpenBLAS
   and pyarrow single-threaded), and the figure is rows per **CPU second** of this process
   (``time.process_time``), best of ``--repeat`` runs: on a shared, busy machine wall time also counts the
   time spent waiting for the CPU. Wall-clock rows/s (best of the same runs) are printed beside it.
2. **Map agreement**: the share of vehicle centres (vehicle, bus_truck, motorcyclist rows) inside the lane
   polygons (``left + reversed(right)`` of the derived boundaries) and inside the drivable areas.
3. **Events**: ``rotr-data build`` of the sample folder (every stage) and the events it finds, with the
   funnel.

    python bench/bench_ingest_sources.py [--repeat 20] [--no-build] [--shared DIR]
    python bench/bench_ingest_sources.py --smoke     # seconds: the first sample found, 1 repeat (skips without one)
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import shapely

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import smoke  # noqa: E402

from rotr_data.canonical.enums import VEHICLE_CLASSES  # noqa: E402
from rotr_data.canonical.store import polylines_to_numpy  # noqa: E402


def _best(fn: Callable[[], int], repeat: int) -> tuple[float, int, float]:
    """``(best CPU seconds, rows, best wall seconds)`` over ``repeat`` runs. CPU time of this pinned,
    single-threaded process is the figure: the machine is shared, so wall time also counts other jobs."""
    best, best_wall, rows = math.inf, math.inf, 0
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        rows = fn()
        best, best_wall = min(best, time.process_time() - c0), min(best_wall, time.perf_counter() - w0)
    return best, rows, best_wall


def _fig(r: dict[str, float]) -> str:
    """Rows per CPU second (the figure), with the CPU ms and the wall-clock figure beside it."""
    return (f"{r['rows_per_cpu_s']:,.0f} ({r['best_cpu_s'] * 1e3:.1f} ms CPU; wall "
            f"{r['rows_per_wall_s']:,.0f} rows/s, {r['best_wall_s'] * 1e3:.1f} ms)")


def _naive_accel(t_s: list[float], x: list[float], y: list[float]) -> list[tuple[float, float]]:
    """Per row: the +-3-sample quadratic fit (one-sided at the ends), 2 * c, with numpy.polyfit."""
    out = []
    n = len(t_s)
    for i in range(n):
        w = min(7, n)
        lo = min(max(i - 3, 0), n - w)
        if w < 3:
            out.append((math.nan, math.nan))
            continue
        tau = [t_s[j] - t_s[i] for j in range(lo, lo + w)]
        cx = np.polyfit(tau, x[lo:lo + w], 2)[0]
        cy = np.polyfit(tau, y[lo:lo + w], 2)[0]
        out.append((2 * cx, 2 * cy))
    return out


def _wrap(a: float) -> float:
    w = math.fmod(a + math.pi, 2 * math.pi)
    w = w + 2 * math.pi if w < 0 else w
    return w - math.pi if w - math.pi != -math.pi else math.pi


# ----------------------------------------------------------------------------------------- WOMD
def womd_fns(path: Path) -> dict[str, Callable[[], int]]:
    from rotr_data.adapters import waymo_motion as wm

    def tracks() -> int:
        n = 0
        for rec in wm.read_scenarios(path):
            t_ns = np.round(np.asarray(rec.scenario.timestamps_seconds) * 1e9).astype(np.int64)
            tr, _rec, _ego, _inv = wm._tracks_and_ego(rec.scenario, "b", t_ns, "bench")
            wm._traffic_lights(rec.scenario, "b", t_ns, "bench")
            n += len(tr)
        return n

    def adapter() -> int:
        return sum(len(log.tracks) for log, _m in wm.ingest_waymo_motion(path))

    def baseline() -> int:
        n = 0
        for rec in wm.read_scenarios(path):
            scn = rec.scenario
            rows = []
            for ti, track in enumerate(scn.tracks):
                if ti == scn.sdc_track_index:
                    continue
                label = wm.OBJECT_TYPE_NAMES.get(track.object_type, "")
                mine = []
                for k, st in enumerate(track.states):
                    if not st.valid:
                        continue
                    mine.append({"log_id": "b", "timestamp_ns": round(scn.timestamps_seconds[k] * 1e9),
                                 "track_id": str(track.id), "object_class": wm.WOMD_CLASS_MAP.get(label, ""),
                                 "source_label": label, "x_m": st.center_x, "y_m": st.center_y, "z_m": st.center_z,
                                 "yaw_rad": _wrap(st.heading), "vx_mps": st.velocity_x, "vy_mps": st.velocity_y,
                                 "length_m": st.length, "width_m": st.width, "height_m": st.height})
                acc = _naive_accel([r["timestamp_ns"] * 1e-9 for r in mine], [r["x_m"] for r in mine],
                                   [r["y_m"] for r in mine])
                for r, (ax, ay) in zip(mine, acc):
                    r["ax_mps2"], r["ay_mps2"] = ax, ay
                rows += mine
            n += pa.Table.from_pylist(rows).num_rows
        return n

    return {"tracks": tracks, "adapter": adapter, "baseline": baseline}


# ----------------------------------------------------------------------------------- ScenarioNet
def scenarionet_fns(path: Path) -> dict[str, Callable[[], int]]:
    from rotr_data.adapters import scenarionet as sn
    from rotr_data.formats.safe_pickle import load_pickle

    def tracks() -> int:
        scn = load_pickle(path)
        md = scn["metadata"]
        t_ns = np.round(np.asarray(md["ts"]) * 1e9).astype(np.int64)
        tr, _rec, _ego, _inv = sn._tracks_and_ego(scn, "b", t_ns, str(md["dataset"]), "bench")
        sn._traffic_lights(scn, "b", t_ns, "bench")
        return len(tr)

    def adapter() -> int:
        return len(sn.ingest_scenarionet(path)[0].tracks)

    def baseline() -> int:
        scn = load_pickle(path)
        md = scn["metadata"]
        rows = []
        for key, tr in scn["tracks"].items():
            if key == md["sdc_id"]:
                continue
            st = tr["state"]
            cat = str(tr["metadata"].get("type", ""))
            mine = []
            for k in range(len(md["ts"])):
                if st["valid"][k] <= 0.5:
                    continue
                mine.append({"log_id": "b", "timestamp_ns": round(float(md["ts"][k]) * 1e9),
                             "track_id": str(tr["metadata"].get("original_id", key)),
                             "object_class": sn._class_of(str(tr["type"]), cat), "source_label": cat,
                             "x_m": float(st["position"][k][0]), "y_m": float(st["position"][k][1]),
                             "z_m": float(st["position"][k][2]), "yaw_rad": _wrap(float(st["heading"][k])),
                             "vx_mps": float(st["velocity"][k][0]), "vy_mps": float(st["velocity"][k][1]),
                             "length_m": float(st["length"][k][0]), "width_m": float(st["width"][k][0]),
                             "height_m": float(st["height"][k][0])})
            acc = _naive_accel([r["timestamp_ns"] * 1e-9 for r in mine], [r["x_m"] for r in mine],
                               [r["y_m"] for r in mine])
            for r, (ax, ay) in zip(mine, acc):
                r["ax_mps2"], r["ay_mps2"] = ax, ay
            rows += mine
        return pa.Table.from_pylist(rows).num_rows

    return {"tracks": tracks, "adapter": adapter, "baseline": baseline}


# ------------------------------------------------------------------------------------ map figures
def map_shares(log, vmap) -> dict[str, float | int]:
    tr = log.tracks
    veh = np.isin(tr.object_class.astype(str), list(VEHICLE_CLASSES))
    pts = shapely.points(tr.x_m[veh], tr.y_m[veh])
    out: dict[str, float | int] = {"vehicle_rows": int(veh.sum())}
    lp, lo = polylines_to_numpy(vmap.lanes.column("left_boundary"), 3)
    rp, ro = polylines_to_numpy(vmap.lanes.column("right_boundary"), 3)
    polys = []
    for i in range(vmap.lanes.num_rows):
        ring = np.vstack([lp[lo[i]:lo[i + 1], :2], rp[ro[i]:ro[i + 1], :2][::-1]])
        if len(ring) >= 3:
            g = shapely.Polygon(ring)
            polys.append(g if g.is_valid else shapely.make_valid(g))
    lanes = shapely.union_all(polys)
    out["inside_lane_polygons"] = float(shapely.covers(lanes, pts).mean()) if len(pts) else float("nan")
    if vmap.drivable_areas.num_rows:
        dp, do = polylines_to_numpy(vmap.drivable_areas.column("polygon"), 2)
        da = shapely.union_all([shapely.make_valid(shapely.Polygon(dp[do[i]:do[i + 1]]))
                                for i in range(vmap.drivable_areas.num_rows)])
        out["inside_drivable_areas"] = float(shapely.covers(da, pts).mean()) if len(pts) else float("nan")
    else:
        out["inside_drivable_areas"] = "n/a (no drivable areas in the source)"  # type: ignore[assignment]
    return out


def build_events(folder: Path) -> dict:
    import pyarrow.parquet as pq

    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d"
        t0 = time.perf_counter()
        build(BuildOptions([folder], out, load_recipe("auto"), workers=1, quiet=True))
        wall = time.perf_counter() - t0
        ev = pq.read_table(out / "events.parquet")
        funnel = json.loads((out / "events" / "funnel.json").read_text())["total"]
        shards = len(list((out / "shards").rglob("*.arrow")))
    return {"events": ev.num_rows, "intersections": len(set(ev.column("intersection_id").to_pylist())),
            "funnel": funnel, "shards": shards, "build_wall_s": round(wall, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=None,
                    help="the real samples (default: $ROTR_SHARED_DATA, else ../shared/data)")
    # The former name of --shared; hidden, since --data names a built dataset in every other bench script.
    ap.add_argument("--data", type=Path, dest="shared", help=argparse.SUPPRESS)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--no-build", action="store_true", help="skip the end-to-end builds (events per sample)")
    ap.add_argument("--cpu", type=int, default=None, help="the CPU to pin to (default: the first allowed)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    args.data = smoke.shared_data(args.shared)
    if args.smoke:
        args.repeat = 1
    cpu = args.cpu if args.cpu is not None else sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {cpu})  # one core; the figures are CPU seconds of this process
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)
    from rotr_data.adapters.scenarionet import ingest_scenarionet
    from rotr_data.adapters.waymo_motion import ingest_waymo_motion

    samples = [
        ("waymo-motion (protobuf)", args.data / "waymo-motion" / "motion_data_one_scenario.tfrecord", womd_fns,
         lambda p: ingest_waymo_motion(p)[0]),
        ("scenarionet nuScenes (pickle)",
         args.data / "nuscenes-mini-scenarionet" / "sd_nuscenes_v1.0-mini_scene-0553.pkl", scenarionet_fns,
         ingest_scenarionet),
    ]
    if args.smoke:
        # One small sample is enough to run every step; without any, there is nothing to measure.
        samples = [s for s in samples if s[1].is_file()][:1]
        if not samples:
            smoke.skipped(f"no WOMD or ScenarioNet sample under {args.data} (set ROTR_SHARED_DATA)")
    report = {}
    for name, path, fns_of, ingest in samples:
        if not path.is_file():
            print(f"{name}: sample {path} not found, skipped")
            continue
        fns = fns_of(path)
        fns["adapter"]()  # warm imports and caches
        res = {}
        for key in ("tracks", "adapter", "baseline"):
            dt, rows, wall = _best(fns[key], args.repeat)
            res[key] = {"rows": rows, "best_cpu_s": dt, "rows_per_cpu_s": rows / dt, "best_wall_s": wall,
                        "rows_per_wall_s": rows / wall}
        log, vmap = ingest(path)
        ratio = res["tracks"]["rows_per_cpu_s"] / res["baseline"]["rows_per_cpu_s"]
        entry = {"throughput": res, "ratio_tracks_vs_baseline": ratio, "map": map_shares(log, vmap)}
        if not args.no_build:
            entry["build"] = build_events(path.parent)
        report[name] = entry
        t = res
        print(f"\n== {name}: {path.name}")
        print(f"  track rows per CPU second, one core (CPU {cpu}): tracks path {_fig(t['tracks'])} for "
              f"{t['tracks']['rows']:,} rows; whole adapter incl. map {_fig(t['adapter'])}; naive per-object baseline "
              f"{_fig(t['baseline'])}")
        print(f"  ratio tracks path / baseline (CPU): {entry['ratio_tracks_vs_baseline']:.1f}x   "
              f"(target >= 100,000 rows/s: {'met' if t['tracks']['rows_per_cpu_s'] >= 1e5 else 'NOT met'} on the "
              f"tracks path, {'met' if t['adapter']['rows_per_cpu_s'] >= 1e5 else 'NOT met'} for the whole adapter)")
        m = entry["map"]
        da = m["inside_drivable_areas"]
        da_text = f"{100 * da:.1f} %" if isinstance(da, float) else da
        print(f"  vehicle centres inside lane polygons: {100 * m['inside_lane_polygons']:.1f} %; "
              f"inside drivable areas: {da_text} ({m['vehicle_rows']:,} vehicle rows)")
        if "build" in entry:
            b = entry["build"]
            print(f"  rotr-data build: {b['events']} events at {b['intersections']} intersections, "
                  f"{b['shards']} shards, {b['build_wall_s']} s; funnel {b['funnel']}")
    print("\n" + json.dumps(report, indent=1, default=str))


if __name__ == "__main__":
    main()

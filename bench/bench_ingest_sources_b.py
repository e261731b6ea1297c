"""Ingest figures of the AV2 Motion, INTERACTION and Lyft L5 adapters.

    python bench/bench_ingest_sources_b.py [--shared ../shared/data] [--rows 500000] [--skip-build]
    python bench/bench_ingest_sources_b.py --smoke   # seconds: the first sample found, ~2,000 rows, 1 repeat
                                                     # (skips without one)

1. Throughput, one core: the process is pinned to one CPU and pyarrow uses one thread; the figure is rows per
   CPU second of this process, best of 5 (wall-clock rows/s are printed too; on a shared machine they include
   time spent waiting for the CPU). The real samples are tiny (2.3k, 170 and 20.8k track rows), so each is
   tiled to about ``--rows`` track rows in the source's own format (distinct track ids per copy) and written to
   a temporary folder; the adapter then reads that file and converts it to validated canonical Tracks (read +
   convert + derivative fit + quarantine). ``+write`` adds writing the canonical log (Parquet, validated).
   Baseline, same run, same file: a naive row-wise conversion of the same fields (the format's plain Python
   reader — pyarrow ``to_pylist`` for Parquet, ``csv.reader`` for CSV, ``ndarray.tolist`` after the zarr
   read — one dict lookup, wrap and append per row, central-difference acceleration per track in Python),
   best of 2. The ratio is printed.
2. Map fit per real sample: the share of vehicle centres inside the drivable areas and inside the lane
   polygons (``left + reversed(right)``) of the sample's own map.
3. Events per real sample: ``rotr-data build`` on the sample (1 worker); the events found, or the reason
   there are none (the funnel).
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import shapely
import smoke

from rotr_data.adapters.av2_motion import AV2M_CLASS_MAP, AV2M_EXTENT_M, ingest_av2_motion
from rotr_data.adapters.interaction import INTERACTION_CLASS_MAP, ingest_interaction
from rotr_data.adapters.lyft_l5 import LABEL_THRESHOLD, LYFT_CLASS_MAP, iter_lyft_l5
from rotr_data.canonical.enums import VEHICLE_CLASSES
from rotr_data.canonical.store import polylines_to_numpy, write_log


def best_of(fn: Callable[[], int], n: int = 3) -> tuple[float, int, float]:
    """``(best CPU seconds, rows, best wall seconds)`` over ``n`` runs. CPU time of this (single-threaded,
    pinned) process is the figure: the machine is shared, so wall time also counts other people's jobs."""
    best, best_wall, rows = float("inf"), float("inf"), 0
    for _ in range(n):
        c0, w0 = time.process_time(), time.perf_counter()
        rows = fn()
        best, best_wall = min(best, time.process_time() - c0), min(best_wall, time.perf_counter() - w0)
    return best, rows, best_wall


def _wrap(a: float) -> float:
    a = math.fmod(a + math.pi, 2 * math.pi)
    return (a + 2 * math.pi if a < 0 else a) - math.pi


def _naive_accel(rows: list[dict]) -> None:
    """Per-track central differences of velocity from positions, in Python (the baseline's fit)."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["track_id"], []).append(r)
    for tr in by.values():
        tr.sort(key=lambda r: r["t"])
        for i in range(1, len(tr) - 1):
            a, b, c = tr[i - 1], tr[i], tr[i + 1]
            dt1, dt2 = (b["t"] - a["t"]) * 1e-9, (c["t"] - b["t"]) * 1e-9
            if dt1 > 0 and dt2 > 0:
                b["ax"] = ((c["x"] - b["x"]) / dt2 - (b["x"] - a["x"]) / dt1) / (0.5 * (dt1 + dt2))
                b["ay"] = ((c["y"] - b["y"]) / dt2 - (b["y"] - a["y"]) / dt1) / (0.5 * (dt1 + dt2))


# ------------------------------------------------------------------------------- tiled inputs
def tile_av2_motion(src: Path, dst: Path, rows: int) -> Path:
    t = pq.read_table(next(src.glob("scenario_*.parquet")))
    tid = np.asarray(t.column("track_id").to_pylist(), dtype=object)
    ego = tid == "AV"
    k = max(1, math.ceil(rows / max(1, int((~ego).sum()))))
    parts = [t]
    other = t.filter(pa.array(~ego))
    cat = other.column("object_category").to_numpy()
    for i in range(1, k):
        p = other.set_column(other.schema.get_field_index("track_id"), "track_id",
                             pa.array([f"{i}_{x}" for x in tid[~ego]], pa.string()))
        # One focal track per scenario: the copies' focal track is "scored".
        p = p.set_column(p.schema.get_field_index("object_category"), "object_category",
                         pa.array(np.where(cat == 3, 2, cat)))
        parts.append(p)
    dst.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.concat_tables(parts), dst / next(src.glob("scenario_*.parquet")).name)
    shutil.copy(next(src.glob("log_map_archive_*.json")), dst)
    return dst


def tile_interaction(src_csv: Path, dst_root: Path, rows: int) -> Path:
    lines = src_csv.read_text().splitlines()
    header, body = lines[0], [ln.split(",") for ln in lines[1:]]
    k = max(1, math.ceil(rows / len(body)))
    folder = dst_root / "recorded_trackfiles" / "Bench"
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "vehicle_tracks_000.csv", "w") as fh:
        fh.write(header + "\n")
        for i in range(k):
            fh.writelines(",".join([str(int(r[0]) + 10 * i), *r[1:]]) + "\n" for r in body)
    return folder / "vehicle_tracks_000.csv"


def tile_lyft(src: Path, dst: Path, rows: int) -> Path:
    import zarr

    g = zarr.open_group(str(src), mode="r")
    frames, agents, faces, scenes = (g[a][:] for a in ("frames", "agents", "traffic_light_faces", "scenes"))
    k = max(1, math.ceil(rows / len(agents)))
    span = int(frames["timestamp"][-1] - frames["timestamp"][0]) + 100_000_000
    fr = np.concatenate([frames] * k)
    for i in range(k):
        s = slice(i * len(frames), (i + 1) * len(frames))
        fr["timestamp"][s] += i * span
        fr["agent_index_interval"][s] += i * len(agents)
        fr["traffic_light_faces_index_interval"][s] += i * len(faces)
    sc = scenes.copy()
    sc["frame_index_interval"][0] = (0, len(fr))
    (dst.parent).mkdir(parents=True, exist_ok=True)
    shutil.copy(src.parent / "meta.json", dst.parent / "meta.json")
    out = zarr.open_group(str(dst), mode="w")
    out.attrs.update(dict(g.attrs))
    for name, arr, chunk in (("frames", fr, 10000), ("agents", np.concatenate([agents] * k), 20000),
                             ("traffic_light_faces", np.concatenate([faces] * k), 10000), ("scenes", sc, 10000)):
        out.create_dataset(name, data=arr, chunks=(chunk,))
    return dst


# ------------------------------------------------------------------------------- naive baselines
def naive_av2_motion(folder: Path) -> int:
    out = []
    for r in pq.read_table(next(folder.glob("scenario_*.parquet"))).to_pylist():
        if r["track_id"] == "AV":
            continue
        ext = AV2M_EXTENT_M.get(r["object_type"], (1.0, 1.0, 1.0))
        dt = (r["end_timestamp"] - r["start_timestamp"]) / (r["num_timestamps"] - 1)
        out.append({"track_id": r["track_id"], "t": round(r["start_timestamp"]) + round(r["timestep"] * dt),
                    "cls": AV2M_CLASS_MAP.get(r["object_type"], ""), "x": r["position_x"], "y": r["position_y"],
                    "yaw": _wrap(r["heading"]), "vx": r["velocity_x"], "vy": r["velocity_y"], "l": ext[0],
                    "w": ext[1], "h": ext[2]})
    _naive_accel(out)
    return len(out)


def naive_interaction(path: Path) -> int:
    out = []
    with open(path, newline="") as fh:
        rd = csv.reader(fh)
        next(rd)
        for r in rd:
            out.append({"track_id": r[0], "t": int(r[2]) * 1_000_000, "cls": INTERACTION_CLASS_MAP.get(r[3], ""),
                        "x": float(r[4]), "y": float(r[5]), "vx": float(r[6]), "vy": float(r[7]),
                        "yaw": _wrap(float(r[8])), "l": float(r[9]), "w": float(r[10])})
    _naive_accel(out)
    return len(out)


def naive_lyft(path: Path) -> int:
    import zarr

    g = zarr.open_group(str(path), mode="r")
    labels = list(g.attrs["labels"])
    frames, agents = g["frames"][:], g["agents"][:]
    ts = np.repeat(frames["timestamp"], frames["agent_index_interval"][:, 1] - frames["agent_index_interval"][:, 0])
    out = []
    for t, (c, e, yaw, v, tid, p) in zip(ts.tolist(), agents.tolist()):
        best = max(range(len(p)), key=p.__getitem__)
        cls = LYFT_CLASS_MAP.get(labels[best], "")
        out.append({"track_id": tid, "t": t, "cls": cls if p[best] >= LABEL_THRESHOLD else "unknown",
                    "x": c[0], "y": c[1], "yaw": _wrap(yaw), "vx": v[0], "vy": v[1], "l": e[0], "w": e[1],
                    "h": e[2], "p": p[best]})
    _naive_accel(out)
    return len(out)


# ------------------------------------------------------------------------------- figures
SOURCES = ("av2-motion", "interaction", "lyft-l5")


def present(shared: Path) -> list[str]:
    """The sources of SOURCES whose real sample is under ``shared``."""
    found = {"av2-motion": bool(glob.glob(str(shared / "av2-motion" / "*" / "scenario_*.parquet"))),
             "interaction": (shared / "interaction").is_dir()
             and next((shared / "interaction").rglob("vehicle_tracks_*.csv"), None) is not None,
             "lyft-l5": (shared / "lyft-l5" / "single_scene.zarr").is_dir()}
    return [s for s in SOURCES if found[s]]


def throughput(shared: Path, rows: int, tmp: Path, sources: list[str], repeat: int | None = None) -> None:
    """``repeat``: runs per figure (default: best of 5 for the adapters, 3 for the write, 2 for the baseline)."""
    print(f"\n## Ingest throughput, one core (inputs tiled to ~{rows:,} track rows)\n")
    print("| source | track rows | adapter rows/s (CPU) | +write rows/s (CPU) | naive row-wise rows/s (CPU) | ratio "
          "| adapter / naive rows/s (wall) |")
    print("|---|---|---|---|---|---|---|")
    cases = []
    if "av2-motion" in sources:
        av2m_src = Path(glob.glob(str(shared / "av2-motion" / "*"))[0])
        av2m = tile_av2_motion(av2m_src, tmp / "av2m" / av2m_src.name, rows)
        cases.append(("av2-motion", lambda: ingest_av2_motion(av2m)[0], lambda: naive_av2_motion(av2m)))
    if "interaction" in sources:
        inter = tile_interaction(next((shared / "interaction").rglob("vehicle_tracks_*.csv")), tmp / "inter", rows)
        cases.append(("interaction", lambda: ingest_interaction(inter, map_id="m"), lambda: naive_interaction(inter)))
    if "lyft-l5" in sources:
        lyft = tile_lyft(shared / "lyft-l5" / "single_scene.zarr", tmp / "lyft" / "bench.zarr", rows)
        cases.append(("lyft-l5", lambda: next(iter_lyft_l5(lyft)), lambda: naive_lyft(lyft)))
    for name, ours, naive in cases:
        logs: list = []
        t_ours, n, w_ours = best_of(lambda: (logs.append(ours()), len(logs[-1].tracks))[1],  # noqa: B023
                                    n=repeat or 5)
        out = tmp / f"out_{name}"
        t_write, _, _ = best_of(lambda: (write_log(out, logs[-1]), len(logs[-1].tracks))[1],  # noqa: B023
                                n=repeat or 3)
        t_naive, n_naive, w_naive = best_of(naive, n=repeat or 2)
        r_ours, r_naive = n / t_ours, n_naive / t_naive
        print(f"| {name} | {n:,} | {r_ours:,.0f} | {n / (t_ours + t_write):,.0f} | {r_naive:,.0f} | "
              f"{r_ours / r_naive:.1f}x | {n / w_ours:,.0f} / {n_naive / w_naive:,.0f} |")
        sys.stdout.flush()


def _polys(table: pa.Table, column: str) -> list:
    pts, off = polylines_to_numpy(table.column(column), 2)
    return [shapely.Polygon(pts[off[i]:off[i + 1]]) for i in range(len(off) - 1) if off[i + 1] - off[i] >= 3]


def _lane_polys(lanes: pa.Table) -> list:
    lp, lo = polylines_to_numpy(lanes.column("left_boundary"), 3)
    rp, ro = polylines_to_numpy(lanes.column("right_boundary"), 3)
    out = []
    for i in range(len(lo) - 1):
        ring = np.vstack([lp[lo[i]:lo[i + 1], :2], rp[ro[i]:ro[i + 1], :2][::-1]])
        p = shapely.Polygon(ring)
        out.append(p if p.is_valid else shapely.make_valid(p))
    return out


def samples(shared: Path, tmp: Path, sources: list[str]) -> None:
    from rotr_data.build import BuildOptions, build
    from rotr_data.canonical.store import list_logs, read_log, read_map
    from rotr_data.config import load_recipe
    from rotr_data.errors import RotrError

    print("\n## Real samples: map fit and events (`rotr-data build SAMPLE`, 1 worker)\n")
    print("| sample | vehicle rows | in drivable areas | in lane polygons | moving (> 1 m/s) in lane polygons | events "
          "| funnel / note |")
    print("|---|---|---|---|---|---|---|")
    for name in sources:
        out = tmp / f"build_{name}"
        note = ""
        try:
            build(BuildOptions([shared / name], out, load_recipe("auto"), workers=1, quiet=True))
        except RotrError as exc:
            note = f"build stops: {exc}".replace(str(out), "DIR")
        funnel_p = out / "events" / "funnel.json"
        funnel = json.loads(funnel_p.read_text())["total"] if funnel_p.exists() else {}
        veh_rows, in_da, in_lane, in_lane_mov = 0, "n/a (no map)", "n/a (no map)", "n/a (no map)"
        for lp in list_logs(out / "canonical"):
            log = read_log(lp)
            veh = np.isin(log.tracks.object_class.astype(str), list(VEHICLE_CLASSES))
            veh_rows += int(veh.sum())
            mdir = out / "canonical" / "maps" / log.meta.map_id
            if log.meta.map_id and (mdir / "map.json").exists():
                vmap = read_map(mdir)
                x, y = log.tracks.x_m[veh], log.tracks.y_m[veh]
                da = shapely.union_all(_polys(vmap.drivable_areas, "polygon"))
                in_da = f"{shapely.contains_xy(da, x, y).mean():.1%}"
                lanes = shapely.union_all(_lane_polys(vmap.lanes))
                in_lane = f"{shapely.contains_xy(lanes, x, y).mean():.1%}"
                mov = np.hypot(log.tracks.vx_mps[veh], log.tracks.vy_mps[veh]) > 1.0
                in_lane_mov = f"{shapely.contains_xy(lanes, x[mov], y[mov]).mean():.1%}" if mov.any() else "-"
        events = funnel.get("accepted", 0)
        keys = ("candidates", "not_vehicle", "incomplete_history", "incomplete_future", "far_from_intersection",
                "no_map")
        fun = ", ".join(f"{k} {funnel[k]}" for k in keys if funnel.get(k))
        sep = "; " if fun and note else ""
        print(f"| {name} | {veh_rows:,} | {in_da} | {in_lane} | {in_lane_mov} | {events} | {fun}{sep}{note} |")
        sys.stdout.flush()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=None,
                    help="the real samples (default: $ROTR_SHARED_DATA, else ../shared/data)")
    ap.add_argument("--rows", type=int, default=500_000, help="track rows each sample is tiled to")
    ap.add_argument("--skip-build", action="store_true", help="only the throughput table")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    shared = smoke.shared_data(args.shared)
    sources = present(shared) if args.smoke else list(SOURCES)
    if args.smoke:
        # One small sample is enough to run every step; without any, there is nothing to measure.
        if not sources:
            smoke.skipped(f"no AV2 Motion, INTERACTION or Lyft L5 sample under {shared} (set ROTR_SHARED_DATA)")
        sources, args.rows = sources[:1], min(args.rows, 2_000)
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)
    with tempfile.TemporaryDirectory(prefix="rotr_bench_b_") as d:
        tmp = Path(d)
        throughput(shared, args.rows, tmp, sources, repeat=1 if args.smoke else None)
        if not args.skip_build:
            samples(shared, tmp, sources)


if __name__ == "__main__":
    main()

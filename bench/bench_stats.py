"""Statistics-report speed on a synthetic 1 M-event dataset (target: under a minute on this machine).

    python bench/bench_stats.py [--events 1000000] [--logs 200] [--out /tmp/rotr_bench_stats]
    python bench/bench_stats.py --smoke --out /tmp/stats_smoke   # seconds: 2,000 events, 3 logs x 200 tracks

Synthesizes `events.parquet`, the split report, the funnel and per-log `track_summary.parquet` /
`log.json` files (the tables the report reads), then times `rotr_data.reporting.statistics.write_report`. Baseline: the
target of under 60 s for 1 M events (no former implementation is kept to run beside it).
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import smoke

from rotr_data.canonical.io import write_json, write_table
from rotr_data.canonical.store import LogMeta
from rotr_data.canonical.tables import TRACK_SUMMARY
from rotr_data.mining.schema import EVENTS, MANEUVERS
from rotr_data.reporting.statistics import write_report


def synthesize(out: Path, n_events: int, n_logs: int, seed: int = 0, n_tracks: int = 5000) -> None:
    rng = np.random.default_rng(seed)
    n_inter = max(10, n_events // 2500)
    inter = rng.integers(0, n_inter, n_events)
    log = rng.integers(0, n_logs, n_events)
    split = np.where(inter % 8 == 0, "test", "train")
    t0 = rng.integers(0, 3600 * 10**9, n_events) + log * 4 * 3600 * 10**9
    track = rng.integers(0, 5000, n_events)
    ev = pa.table({
        "event_id": pa.array([f"{i:016x}" for i in range(n_events)]),
        "log_id": pa.array([f"log{v:04d}" for v in log]),
        "map_id": pa.array(["m"] * n_events),
        "intersection_id": pa.array([f"m/{v}" for v in inter]),
        "split": pa.array(split),
        "t0_ns": pa.array(t0, pa.int64()),
        "track_id": pa.array([f"t{v}" for v in track]),
        "object_class": pa.array(["vehicle"] * n_events),
        "distance_m": pa.array(rng.uniform(0, 20, n_events).astype(np.float32)),
        "speed_mps": pa.array(rng.gamma(2, 3, n_events).astype(np.float32)),
        "accel_mps2": pa.array(rng.gamma(1, 0.5, n_events).astype(np.float32)),
        "accel_lon_mps2": pa.array(rng.normal(0, 0.8, n_events).astype(np.float32)),
        "maneuver": pa.array(np.array(MANEUVERS)[rng.integers(0, len(MANEUVERS), n_events)]),
        "n_agents": pa.array(rng.poisson(12, n_events).astype(np.int32)),
        "tl_state": pa.array(np.array(["go", "stop", "yield", ""])[rng.integers(0, 4, n_events)]),
        "licence": pa.array(["CC0"] * n_events),
    })
    write_table(EVENTS, ev, out / "events.parquet")
    write_json(out / "splits" / "report.json", {"capped": 0, "config": {"cap": 5000}})
    write_json(out / "events" / "funnel.json", {"total": {"candidates": n_events * 5, "accepted": n_events}})
    for k in range(n_logs):
        lid = f"log{k:04d}"
        d = out / "canonical" / "logs" / lid
        n_tr = n_tracks
        ts = pa.table({
            "log_id": pa.array([lid] * n_tr), "track_id": pa.array([f"t{i}" for i in range(n_tr)]),
            "object_class": pa.array(["vehicle"] * n_tr), "first_ns": pa.array(np.zeros(n_tr, np.int64)),
            "last_ns": pa.array(np.full(n_tr, 10**10, np.int64)), "n_rows": pa.array(np.full(n_tr, 100, np.int64)),
            "longest_run_s": pa.array(rng.uniform(0, 20, n_tr)), "path_length_m": pa.array(rng.uniform(0, 200, n_tr)),
        })
        write_table(TRACK_SUMMARY, ts, d / "track_summary.parquet")
        meta = LogMeta(log_id=lid, map_id="m", frame="m/map", source_type="synthetic", licence="CC0",
                       provenance="bench", t_start_ns=0, t_end_ns=3600 * 10**9, row_counts={"frames": 36000})
        write_json(d / "log.json", meta.to_json())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--events", type=int, default=1_000_000)
    ap.add_argument("--logs", type=int, default=200)
    ap.add_argument("--tracks", type=int, default=5000, help="track summaries per log (default 5,000)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/rotr_bench_stats"),
                    help="the synthetic dataset's folder (removed first)")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.smoke:
        a.events, a.logs, a.tracks = min(a.events, 2_000), min(a.logs, 3), min(a.tracks, 200)
    shutil.rmtree(a.out, ignore_errors=True)
    t = time.perf_counter()
    synthesize(a.out, a.events, a.logs, n_tracks=a.tracks)
    dt = time.perf_counter() - t
    print(f"synthesized {a.events:,} events and {a.logs} logs x {a.tracks:,} track summaries in {dt:.1f} s")
    t = time.perf_counter()
    # The synthetic logs have no tracks to draw: no gallery (its cost is bounded, 4 thumbnails per group).
    stats = write_report(a.out, gallery_per_group=0)
    dt = time.perf_counter() - t
    print(f"stats report over {a.events:,} events: {dt:.1f} s (target < 60 s); "
          f"events.train={stats['paper_table']['events.train']:,} events.test={stats['paper_table']['events.test']:,}")


if __name__ == "__main__":
    main()

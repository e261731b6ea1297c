"""Event-mining throughput: canonical track rows mined per second on one core.

Reads every canonical log of the dataset once (not timed), then times `mine_events` over all of them,
repeated, and prints track rows per second. Baseline: the target, >= 1,000,000 rows/s/core (no former
implementation is kept to run beside it).

    python bench/bench_events.py DIR                  # a built dataset (rotr-data build --out DIR)
    python bench/bench_events.py                      # builds the 1 h sample world in /tmp/rotr_bench_1h first
    python bench/bench_events.py --smoke --data DIR   # seconds, on the tiny world (built when DIR is not given)
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time
from pathlib import Path

import smoke

from rotr_data.canonical.store import list_logs, read_log, read_map
from rotr_data.mining.config import EventsConfig
from rotr_data.mining.mine import mine_events

DEFAULT_DIR = Path("/tmp/rotr_bench_1h")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset_dir", type=Path, nargs="?", default=None,
                    help=f"a built dataset (default: {DEFAULT_DIR}, built there with the 1 h sample world if absent)")
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--repeat", type=int, default=3, help="timed passes over all logs; the best counts (default 3)")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.dataset_dir and a.data and a.dataset_dir != a.data:
        ap.error("give the dataset once: DATASET_DIR or --data DIR")
    if a.smoke:
        ds = smoke.dataset(a.dataset_dir or a.data, True)
        a.repeat = 1
    else:
        ds = a.dataset_dir or a.data or DEFAULT_DIR
        if not (ds / "canonical").exists():
            subprocess.run(["rotr-data", "build", "--out", str(ds), "--quiet"], check=True)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    logs = [read_log(p) for p in list_logs(ds / "canonical")]
    maps = {m: read_map(ds / "canonical" / "maps" / m) for m in {lg.meta.map_id for lg in logs}}
    cfg = EventsConfig()
    rows = sum(len(lg.tracks) for lg in logs)
    best = float("inf")
    n_events = 0
    for _ in range(max(1, a.repeat)):
        t0 = time.perf_counter()
        n_events = sum(mine_events(lg, maps[lg.meta.map_id], cfg).table.num_rows for lg in logs)
        best = min(best, time.perf_counter() - t0)
    print(f"mined {n_events:,} events from {rows:,} track rows in {best:.3f} s (best of {max(1, a.repeat)}, 1 core): "
          f"{rows / best:,.0f} rows/s")


if __name__ == "__main__":
    main()

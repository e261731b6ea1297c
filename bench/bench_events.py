"""Event-mining throughput: canonical track rows mined per second on one core.

Usage: python bench/bench_events.py [DATASET_DIR]   (default: builds the 1 h sample world in /tmp/rotr_bench_1h)

Reads every canonical log of the dataset once (not timed), then times `mine_events` over all of them,
repeated, and prints track rows per second. Target: >= 1,000,000 rows/s/core.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from rotr_data.canonical.store import list_logs, read_log, read_map
from rotr_data.stages.events import EventsConfig, mine_events


def main() -> None:
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    ds = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("/tmp/rotr_bench_1h")
    if not (ds / "canonical").exists():
        subprocess.run(["rotr-data", "build", "--out", str(ds), "--quiet"], check=True)
    logs = [read_log(p) for p in list_logs(ds / "canonical")]
    maps = {m: read_map(ds / "canonical" / "maps" / m) for m in {lg.meta.map_id for lg in logs}}
    cfg = EventsConfig()
    rows = sum(len(lg.tracks) for lg in logs)
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        n_events = sum(mine_events(lg, maps[lg.meta.map_id], cfg).table.num_rows for lg in logs)
        best = min(best, time.perf_counter() - t0)
    print(f"mined {n_events:,} events from {rows:,} track rows in {best:.3f} s (best of 3, 1 core): "
          f"{rows / best:,.0f} rows/s")


if __name__ == "__main__":
    main()

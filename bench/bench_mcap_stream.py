"""Streaming MCAP ingest: peak RSS and throughput on a large log with a lidar-sized topic beside the three
Autoware topics, against the whole-file recovery scanner (the former only path) in the same run.

Generates ``--gb`` GB (default 4.2) of MCAP: objects, signals and odometry at 10 Hz plus ``/sensing/lidar``
(``--blob-mb`` MB of incompressible bytes per message at 10 Hz, interleaved in the same chunks, as a
recorder writes them). Each reader runs in a fresh subprocess, which reports its peak RSS
(``ru_maxrss``) and wall time of what ingest does with the file (find the attached map and the
``rotr.log`` metadata, then read and decode the three topics); MB/s is the file size over the wall time.

    python bench/bench_mcap_stream.py --out /tmp/big.mcap            # 4.2 GB, both readers
    python bench/bench_mcap_stream.py --out /tmp/big.mcap --skip-baseline
    python bench/bench_mcap_stream.py --out /tmp/small.mcap --smoke  # seconds: 4 MB (10 s of 40 KB blobs)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import smoke

CHILD = r"""
import json, resource, sys, tempfile, time
from pathlib import Path
from rotr_data.ros2 import reader, mcapio
from rotr_data.adapters import autoware_mcap
path, mode = sys.argv[1], sys.argv[2]
if mode == "recovery":
    reader.stream_scan = lambda *a, **k: None
    mcapio.stream_scan = lambda *a, **k: None
t0 = time.perf_counter()
autoware_mcap.extract_mcap_map(Path(path), Path(tempfile.mkdtemp()))  # what ingest does first: the attached map
log = reader.read_autoware_mcap(path)
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "objects": int(len(log.objects_index)), "signals": int(len(log.signals_index)),
                  "odometry": int(len(log.odometry_index))}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="Where to write the generated MCAP")
    ap.add_argument("--gb", type=float, default=4.2)
    ap.add_argument("--blob-mb", type=float, default=2.0)
    ap.add_argument("--skip-baseline", action="store_true", help="Do not run the whole-file scanner")
    ap.add_argument("--keep", action="store_true", help="Keep the generated file")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        args.gb, args.blob_mb = min(args.gb, 0.004), min(args.blob_mb, 0.04)
    from rotr_data.ros2.synthetic import write_log_with_blob_topic

    blob = int(args.blob_mb * 1e6)
    seconds = args.gb * 1e9 / (blob * 10.0)
    if not args.out.exists():
        t0 = time.perf_counter()
        counts = write_log_with_blob_topic(str(args.out), seconds=seconds, blob_bytes=blob, chunk_size=4 << 20)
        print(f"generated {args.out}: {counts} in {time.perf_counter() - t0:.0f} s", flush=True)
    size_mb = args.out.stat().st_size / 1e6
    print(f"file: {size_mb:,.0f} MB ({seconds:.0f} s of log; lidar {args.blob_mb:g} MB x 10 Hz)", flush=True)
    res = {}
    for mode in ("stream",) + (() if args.skip_baseline else ("recovery",)):
        out = subprocess.run([sys.executable, "-c", CHILD, str(args.out), mode], check=True, capture_output=True,
                             text=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        res[mode] = r
        print(f"{mode:9s}: peak RSS {r['rss_mb']:,.0f} MB, {r['wall_s']:.1f} s, {size_mb / r['wall_s']:,.0f} MB/s; "
              f"decoded {r['objects']} objects / {r['signals']} signals / {r['odometry']} odometry messages",
              flush=True)
    if "recovery" in res:
        s, b = res["stream"], res["recovery"]
        same = all(s[k] == b[k] for k in ("objects", "signals", "odometry"))
        print(f"stream vs whole-file scanner: RSS {b['rss_mb'] / s['rss_mb']:.1f}x lower, "
              f"{b['wall_s'] / s['wall_s']:.1f}x the speed; same messages decoded: {same}")
    print(f"peak RSS under 1 GB (target): {'PASS' if res['stream']['rss_mb'] < 1024 else 'FAIL'}")
    if not args.keep:
        args.out.unlink()
    return 0 if res["stream"]["rss_mb"] < 1024 else 1


if __name__ == "__main__":
    raise SystemExit(main())

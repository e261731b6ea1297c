"""Rasterizer memory against log length: one log tiled in time to 1 h and 8 h, rasterized whole.

``LogRasterizer`` samples each track only in the windows its time span overlaps (a per-window CSR), so its
memory is linear in log length. The former layout sampled every track of the log at every window (a dense
windows x tracks x frames table: quadratic); its size is computed for both lengths, and at 1 h that dense
sampling is also run, in the same process, as the measured baseline.

The log with the most events of ``--data`` (a built dataset, e.g. ``rotr-data build --out DIR``) is repeated
back to back with fresh track and event ids. Each length runs in a fresh subprocess, which reports its peak
RSS (``ru_maxrss``), the RSS once its inputs are in memory, and the bytes of the rasterizer's own tables.

    python bench/bench_raster_memory.py --data DIR                 # 1 h and 8 h
    python bench/bench_raster_memory.py --data DIR --hours 1,4,8,16
    python bench/bench_raster_memory.py --smoke --data DIR     # seconds: the tiny world's log tiled to 3 and 6 min
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import smoke

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
import numpy as np, pyarrow as pa, pyarrow.compute as pc
from rotr_data.canonical.containers import EgoPoses, Tracks, TrafficLightStates
from rotr_data.canonical.io import read_table
from rotr_data.manifest import EventsEntry, read_manifest
from rotr_data.canonical.store import LogData, read_log, read_map
from rotr_data.raster.render import LogRasterizer
from rotr_data.raster.spec import RasterConfig
from rotr_data.mining.config import EventsConfig
from rotr_data.mining.sampling import sample_states
from rotr_data.mining.schema import EVENTS

root, log_id, hours, dense = Path(sys.argv[1]), sys.argv[2], float(sys.argv[3]), sys.argv[4] == "1"
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
ev = read_table(EVENTS, root / "events.parquet")
ev = ev.filter(pc.and_(pc.equal(ev.column("log_id"), log_id), pc.not_equal(ev.column("split"), "")))
log = read_log(root / "canonical" / "logs" / log_id)
vmap = read_map(root / "canonical" / "maps" / log.meta.map_id)
tr = log.tracks
t_lo, t_hi = int(tr.timestamp_ns.min()), int(tr.timestamp_ns.max())
period = t_hi - t_lo + 10**9
copies = max(1, int(np.ceil(hours * 3600e9 / period)))

def shift(soa, c, ids=()):
    import dataclasses
    d = {f.name: getattr(soa, f.name) for f in dataclasses.fields(soa)}
    d["timestamp_ns"] = d["timestamp_ns"] + c * period
    for k in ids:
        d[k] = np.char.add(d[k].astype(str), f"~{c}").astype(object)
    return type(soa)(**d)

tracks = Tracks.concat([shift(tr, c, ("track_id",)) for c in range(copies)])
ego = EgoPoses.concat([shift(log.ego, c) for c in range(copies)])
tl = TrafficLightStates.concat([shift(log.traffic_lights, c) for c in range(copies)])
big = LogData(meta=log.meta, tracks=tracks, ego=ego, traffic_lights=tl, rejects=log.rejects)
parts = []
for c in range(copies):
    parts.append(ev.set_column(ev.schema.get_field_index("t0_ns"), "t0_ns", pc.add(ev.column("t0_ns"), c * period))
                   .set_column(ev.schema.get_field_index("track_id"), "track_id",
                               pc.binary_join_element_wise(ev.column("track_id"), pa.scalar(f"{c}"), "~"))
                   .set_column(ev.schema.get_field_index("event_id"), "event_id",
                               pc.binary_join_element_wise(ev.column("event_id"), pa.scalar(f"{c}"), "~")))
events = pa.concat_tables(parts)
ecfg = (read_manifest(root).stages.events or EventsEntry()).config or EventsConfig()
rss_inputs = rss()
t0 = time.perf_counter()
ras = LogRasterizer(big, vmap, events, ecfg, RasterConfig())
own = sum(a.nbytes for a in (ras.p_code, ras.p_row, ras.p_x, ras.p_y, ras.w_off, ras.th_row, ras.th_x, ras.th_y))
for i in range(len(ras)):
    ras.render(i)
wall = time.perf_counter() - t0
n_u, n_k, n_t = len(ras.u_t0), len(ras.track_ids), len(ras.hist)
out = {"hours": copies * period / 3600e9, "events": len(ras), "tracks": n_k, "windows": n_u, "track_rows": len(tracks),
       "rss_inputs_mb": rss_inputs, "rss_peak_mb": rss(), "own_mb": own / 1e6, "wall_s": wall,
       "dense_mb": n_u * n_k * n_t * 24 / 1e6}
if dense:
    q = np.repeat(ras.u_t0[:, None] + ras.hist[None, :], n_k, axis=0)
    qc = np.tile(np.arange(n_k), n_u)
    st = sample_states(ras.codes, ras._sorted_t, ras._sorted_x, ras._sorted_y, qc, q, ecfg)  # the sorted columns
    out["dense_rss_peak_mb"] = rss()
print(json.dumps(out))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--hours", default="1,8")
    ap.add_argument("--log", default=None, help="Log to tile (default: the one with the most events)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    args.data = smoke.dataset(args.data, args.smoke)
    if args.smoke:
        args.hours = "0.05,0.1"
    import pyarrow.parquet as pq

    ev = pq.read_table(args.data / "events.parquet", columns=["log_id", "split"]).to_pydict()
    logs: dict[str, int] = {}
    for lg, sp in zip(ev["log_id"], ev["split"]):
        if sp:
            logs[lg] = logs.get(lg, 0) + 1
    log_id = args.log or max(sorted(logs), key=lambda k: logs[k])
    hours = [float(h) for h in args.hours.split(",")]
    print(f"log {log_id} ({logs.get(log_id, 0)} events) tiled to {hours} h", flush=True)
    rows = []
    for k, h in enumerate(hours):
        out = subprocess.run([sys.executable, "-c", CHILD, str(args.data), log_id, str(h), "1" if k == 0 else "0"],
                             check=True, capture_output=True, text=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(r)
        extra = (f"; the former dense sampling run here: peak RSS {r['dense_rss_peak_mb']:,.0f} MB"
                 if "dense_rss_peak_mb" in r else "")
        print(f"{r['hours']:.2f} h: {r['events']:,} events, {r['tracks']:,} tracks, {r['track_rows']:,} track rows; "
              f"rasterizer tables {r['own_mb']:,.1f} MB ({r['own_mb'] / r['hours']:,.1f} MB per hour), "
              f"peak RSS {r['rss_peak_mb']:,.0f} MB (inputs loaded: {r['rss_inputs_mb']:,.0f} MB), "
              f"{r['events'] / r['wall_s']:,.0f} events/s; former dense table {r['dense_mb']:,.0f} MB "
              f"({r['dense_mb'] / r['hours']:,.0f} MB per hour){extra}", flush=True)
    a, b = rows[0], rows[-1]
    growth = (b["own_mb"] / b["hours"]) / (a["own_mb"] / a["hours"])
    print(f"rasterizer memory per hour of log, {b['hours']:.3g} h vs {a['hours']:.3g} h: {growth:.2f}x "
          f"(flat: 1.0; the former layout: {(b['dense_mb'] / b['hours']) / (a['dense_mb'] / a['hours']):.1f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Route prior per event: the rasterize stage's batched pass (``rotr_data.raster.route``, one lane match for a
chunk of a log's events, then their joins and resampling as arrays) beside the per-event path that reads the canonical
maps at training time (``rotr_model.context.RoutePrior``, what v1 shards still use), in the same run, on the same
events, on one core. Both start each repeat from a fresh lane graph per map (its memo of lane paths empty) that is
already built (the graph build, once per map and process in both, is printed apart; the stage's timing includes
the key of each log's map folder that finds its cached graph); the per-event path's event cache is emptied too.
Checks that both give the same values, bit for bit (and the same as the shards' route prior columns).

    rotr-data build --out /tmp/ds1h --workers 2 --quiet   # the default 1 h sample world
    python bench/bench_route_prior.py --data /tmp/ds1h
    python bench/bench_route_prior.py --smoke             # seconds, on the tiny world (built when --data is not given)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))

import smoke

from rotr_data.canonical import read_log, read_map
from rotr_data.manifest import read_manifest
from rotr_data.raster import route as R
from rotr_data.raster.render import LogRasterizer
from rotr_data.raster.route import LogRoutePrior, route_inputs
from rotr_model import baselines as B
from rotr_model import context as C
from rotr_model.data import open_dataset, to_numpy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats of each path; the best is kept (default 5)")
    ap.add_argument("--max-logs", type=int, default=0, help="the first N logs only (0: all)")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    d = smoke.dataset(a.data, a.smoke)
    if a.smoke:
        a.repeats = 1
    m = read_manifest(d)
    ecfg = m.stages.events.config
    cfg = m.stages.rasterize.config
    ev = pq.read_table(d / "events.parquet")
    ev = ev.filter(pc.not_equal(ev.column("split"), ""))
    logs = sorted(set(ev.column("log_id").to_pylist()))
    if a.max_logs:
        logs = logs[:a.max_logs]
    if a.smoke:
        logs = logs[:2]

    # The stage's inputs: each log's rendered events (rendering is not timed here: bench/bench_raster.py).
    per_log, graphs, keys, t_graph = [], {}, {}, 0.0
    for log_id in logs:
        log = read_log(d / "canonical" / "logs" / log_id)
        vmap = read_map(d / "canonical" / "maps" / log.meta.map_id)
        e = ev.filter(pc.equal(ev.column("log_id"), log_id))
        ras = LogRasterizer(log, vmap, e, ecfg, cfg)
        inputs = [route_inputs(ras.render(i)) for i in range(len(ras))]
        if log.meta.map_id not in graphs:
            t = time.perf_counter()
            graphs[log.meta.map_id] = B.lane_graph(vmap.lanes, vmap.road_lines, vmap.traffic_light_lanes)
            t_graph += time.perf_counter() - t
            keys[log.meta.map_id] = R.map_dir_key(d / "canonical" / "maps" / log.meta.map_id)
        per_log.append((log.meta.map_id, vmap, e.column("event_id").to_pylist(), e.column("tl_state").to_pylist(),
                        inputs))
    n = sum(len(x[4]) for x in per_log)
    if n == 0:
        smoke.fail(f"{d}: no split events")

    def fresh(map_id: str) -> B.LaneGraph:
        return dataclasses.replace(graphs[map_id], memo={})

    def batched() -> dict[str, tuple[np.ndarray, ...]]:
        # as in the stage: the logs of a map share its cached graph (rotr_data.raster.route.map_graph), seeded
        # here with a fresh copy of the built graph (its memo empty), so the build is not timed
        R._GRAPHS.clear()
        for map_id in graphs:
            R._GRAPHS[keys[map_id]] = fresh(map_id)
        out = {}
        for map_id, vmap, ids, tl, inputs in per_log:
            lp = LogRoutePrior(vmap, cfg.extent_m, R.map_dir_key(d / "canonical" / "maps" / map_id))
            cols = lp.columns(inputs, tl)
            for j, eid in enumerate(ids):
                out[eid] = (cols["route_xy"][j], cols["route_feat"][j], cols["route_halt_m"][j])
        return out

    # The per-event path on the same events as a loader gives them (the shards' batches), headings included.
    src = open_dataset(d)
    want = {x for lg in per_log for x in lg[2]}
    batches = [b for split in ("train", "val", "test") for b in src.batches(split, 256)]

    def per_event() -> dict[str, tuple[np.ndarray, ...]]:
        prior = C.RoutePrior(d)
        prior._graphs = {k: fresh(k) for k in graphs}
        out = {}
        for b in batches:
            keep = [i for i, eid in enumerate(b["event_id"]) if eid in want]
            if not keep:
                continue
            sub = {k: [b[k][i] for i in keep] for k in ("event_id", "map_id")}
            sub.update({k: b[k][keep] for k in ("t0_vel", "history_xy", "history_valid", "layers",
                                                 "map_from_raster")})  # what headings and RoutePrior read
            u, known = C.headings(sub, src.info)
            xy, rf, halt = prior.batch(sub, u, known)
            for j, eid in enumerate(sub["event_id"]):
                out[eid] = (xy[j], rf[j], halt[j])
        return out

    best_old = best_new = np.inf
    for _ in range(a.repeats):  # interleaved, so drift of the machine hits both alike
        t = time.perf_counter()
        old = per_event()
        best_old = min(best_old, time.perf_counter() - t)
        t = time.perf_counter()
        new = batched()
        best_new = min(best_new, time.perf_counter() - t)
    same = old.keys() == new.keys() and all(all(np.array_equal(x, y) for x, y in zip(old[k], new[k])) for k in old)
    stored = {}
    for b in batches:
        for j, eid in enumerate(b["event_id"]):
            if eid in want and "route_xy" in b:
                stored[eid] = tuple(to_numpy(b[k])[j] for k in ("route_xy", "route_feat", "route_halt_m"))
    same_shards = bool(stored) and all(all(np.array_equal(x, y) for x, y in zip(stored[k], new[k])) for k in stored)
    res = {
        "events": n, "logs": len(per_log), "maps": len(graphs),
        "per_event_ms_per_event": round(best_old / n * 1e3, 4),
        "batched_ms_per_event": round(best_new / n * 1e3, 4),
        "ratio_per_event_over_batched": round(best_old / best_new, 2),
        "lane_graph_build_ms_per_map": round(t_graph / len(graphs) * 1e3, 2),
        "identical": bool(same), "shards_identical": same_shards,
    }
    print(json.dumps(res, indent=1))
    print(f"route prior: {res['batched_ms_per_event']} ms/event batched (rasterize) vs "
          f"{res['per_event_ms_per_event']} ms/event per event (canonical maps): "
          f"{res['ratio_per_event_over_batched']}x; identical: {same}")
    if not same:
        smoke.fail("the batched route prior differs from the per-event one")


if __name__ == "__main__":
    main()

"""Raster / shard / loader benchmarks on one core, each beside the baseline of bench/baseline_raster.py (and the
raster kernel also beside the previous kernel, checked to give the same bytes: bench/baseline_render.py takes it
from git history at run time; without the history its rows are left out with a note).

Prints a JSON object of every figure (kernel, end to end, loaders, storage formats), then the ratios of the
raster kernel to the previous kernel and to the baseline, and of the end-to-end path to the baseline.

    rotr-data build --out /tmp/ds1h --workers 2 --quiet   # the default 1 h sample world
    python bench/bench_raster.py /tmp/ds1h
    python bench/bench_raster.py --smoke --data DIR       # seconds, on the tiny world (built when DIR is not given)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

cv2.setNumThreads(1)
pa.set_cpu_count(1)
pa.set_io_thread_count(1)
sys.path.insert(0, str(Path(__file__).resolve().parent))

import baseline_render  # noqa: E402
import gitref  # noqa: E402
import smoke  # noqa: E402
from baseline_raster import render_dense, write_dense_shard  # noqa: E402

from rotr_data.canonical import read_log, read_map  # noqa: E402
from rotr_data.executor import LocalProcessExecutor  # noqa: E402
from rotr_data.loaders import iter_batches  # noqa: E402
from rotr_data.manifest import MANIFEST_FILE, read_manifest  # noqa: E402
from rotr_data.mining.config import EventsConfig  # noqa: E402
from rotr_data.raster.render import LogRasterizer  # noqa: E402
from rotr_data.raster.spec import RasterConfig  # noqa: E402
from rotr_data.stages.normalize import run_normalize  # noqa: E402
from rotr_data.stages.rasterize import run_rasterize  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset_dir", type=Path, nargs="?", default=None, help="a built dataset (or --data DIR)")
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--baseline-events", type=int, default=40, help="events rendered by the baseline (default 40)")
    ap.add_argument("--passes", type=int, default=3, help="kernel passes over every log; the best counts (default 3)")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.dataset_dir and a.data and a.dataset_dir != a.data:
        ap.error("give the dataset once: DATASET_DIR or --data DIR")
    d = smoke.dataset(a.dataset_dir or a.data, a.smoke, "DATASET_DIR (or --data DIR)")
    if a.smoke:
        a.baseline_events = min(a.baseline_events, 2)
        a.passes = 1
    res: dict[str, object] = {}
    ecfg = read_manifest(d).stages.events.config
    cfg = RasterConfig()
    ev = pq.read_table(d / "events.parquet")
    lid = ev.column("log_id")[0].as_py()
    e = ev.filter(pc.equal(ev.column("log_id"), lid))
    log = read_log(d / "canonical" / "logs" / lid)
    vmap = read_map(d / "canonical" / "maps" / log.meta.map_id)

    res.update(_kernel_rates(d, ev, ecfg, cfg, a.passes))  # 1. the raster kernel (and the previous kernel)
    ras = LogRasterizer(log, vmap, e, ecfg, cfg)
    out = [ras.render(i) for i in range(len(ras))]
    nb = min(a.baseline_events, len(ras))
    t = time.perf_counter()
    dense = [render_dense(ras, i) for i in range(nb)]
    res["baseline_kernel_events_per_s"] = round(nb / (time.perf_counter() - t), 1)

    # 2. end to end: canonical tables -> shard bytes on disk (the rasterize stage, inline, one process)
    tmp = Path(tempfile.mkdtemp(prefix="rotr_bench_"))
    try:
        for name in (MANIFEST_FILE, "events.parquet"):
            shutil.copy(d / name, tmp / name)
        shutil.copytree(d / "canonical", tmp / "canonical")
        ex = LocalProcessExecutor(1, quiet=True)
        run_normalize(tmp, cfg, ex)
        t = time.perf_counter()
        entry = run_rasterize(tmp, cfg, ex, quiet=True)
        dt = time.perf_counter() - t
        n_all = sum(s["rows"] for s in entry["splits"].values())
        res["end_to_end_events_per_s"] = round(n_all / dt, 1)
        res["events"] = n_all
        res["disk_bytes_per_event"] = {s: v["disk_bytes_per_event"] for s, v in entry["splits"].items()}
        t = time.perf_counter()
        bras = LogRasterizer(log, vmap, e.slice(0, nb), ecfg, cfg)
        bd = [render_dense(bras, i) for i in range(nb)]
        size = write_dense_shard(str(tmp / "dense.arrow"), bd, [str(x) for x in range(nb)])
        res["baseline_end_to_end_events_per_s"] = round(nb / (time.perf_counter() - t), 1)
        res["baseline_dense_zstd_bytes_per_event"] = round(size / nb, 1)

        res.update(_loaders(tmp, nb, bd[0].shape))  # 3. loaders

        # 4. formats over the same compact rows (first log): bytes/event, write and read events/s
        res["formats"] = formats(out, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    del dense
    print(json.dumps(res, indent=1))
    _print_ratios(res)


def _previous_kernel() -> type | None:
    """The previous kernel's ``LogRasterizer``, or None (with a printed note) without the git history."""
    try:
        return baseline_render.LogRasterizer
    except gitref.HistoryUnavailableError as exc:
        print(f"note: the previous kernel is left out: {exc}", flush=True)
        return None


def _kernel_rates(d: Path, ev: pa.Table, ecfg: EventsConfig, cfg: RasterConfig, passes: int) -> dict[str, float]:
    """Raster kernel: the compact tensor of every event of every log, including each log's setup and tile renders
    (canonical tables and maps are read beforehand, untimed; fresh map objects per pass, so no pass reuses
    another's tiles), beside the previous kernel (bench/baseline_render.py), log by log interleaved, its bytes
    checked equal; the best of ``passes`` passes of each."""
    logs = {lg: read_log(d / "canonical" / "logs" / lg) for lg in sorted(set(ev.column("log_id").to_pylist()))}
    ev_of = {lg_id: ev.filter(pc.equal(ev.column("log_id"), lg_id)) for lg_id in logs}
    map_ids = {lg.meta.map_id for lg in logs.values()}
    kernels: dict[str, type] = {"kernel": LogRasterizer}
    previous = _previous_kernel()
    if previous is not None:
        kernels["previous_kernel"] = previous
    best = dict.fromkeys(kernels, 0.0)
    best_cpu = dict.fromkeys(kernels, 0.0)  # process CPU time: less sensitive to other work on a shared core
    for pas in range(passes):
        maps_of = {k: {m_id: read_map(d / "canonical" / "maps" / m_id) for m_id in map_ids} for k in kernels}
        n_k, dt, dc = 0, dict.fromkeys(kernels, 0.0), dict.fromkeys(kernels, 0.0)
        for lg_id, lg in logs.items():
            outs = {}
            for k, kernel in kernels.items():
                t, c = time.perf_counter(), time.process_time()
                ras_k = kernel(lg, maps_of[k][lg.meta.map_id], ev_of[lg_id], ecfg, cfg)
                outs[k] = [ras_k.render(i) for i in range(len(ras_k))]
                dt[k] += time.perf_counter() - t
                dc[k] += time.process_time() - c
            n_k += len(outs["kernel"])
            if pas == 0 and previous is not None and \
                    not all(_same(x, y) for x, y in zip(outs["kernel"], outs["previous_kernel"])):
                raise SystemExit(f"error: {d}: log {lg_id}: the kernel and the previous kernel differ")
        for k in kernels:
            best[k] = max(best[k], n_k / dt[k])
            best_cpu[k] = max(best_cpu[k], n_k / max(dc[k], 1e-9))
    return {**{f"{k}_events_per_s": round(best[k], 1) for k in kernels},
            **{f"{k}_events_per_cpu_s": round(best_cpu[k], 1) for k in kernels}}


def _loaders(tmp: Path, nb: int, dense_shape: tuple[int, ...]) -> dict[str, float]:
    """Loaders over the rasterized shards of ``tmp`` (torch compact, torch dense float32, numpy compact) and the
    baseline's dense zstd shard (``tmp/dense.arrow``, ``nb`` events)."""
    import torch  # local: torch is heavy
    from torch.utils.data import DataLoader  # local: torch is heavy

    from rotr_data.torch import ShardDataset, collate_compact, densify  # local: imports torch

    res = {}
    torch.set_num_threads(1)
    ds = ShardDataset(tmp, "train")
    dl = DataLoader(ds, batch_size=64, collate_fn=collate_compact, num_workers=0)
    for _ in dl:  # first pass opens and verifies the shards
        pass
    rates = []
    for _ in range(3):  # one pass is tens of ms: the best of three, as for the kernel
        t = time.perf_counter()
        n = sum(len(b["event_id"]) for b in dl)
        rates.append(n / (time.perf_counter() - t))
    res["loader_torch_compact_events_per_s"] = round(max(rates), 1)
    t = time.perf_counter()
    n = 0
    for k, b in enumerate(dl):
        densify(b)
        n += len(b["event_id"])
        if k == 3:
            break
    res["loader_torch_dense_float32_events_per_s"] = round(n / (time.perf_counter() - t), 1)
    t = time.perf_counter()
    n = sum(len(b["event_id"]) for b in iter_batches(tmp, "train", 64, dense=False))
    res["loader_numpy_compact_events_per_s"] = round(n / (time.perf_counter() - t), 1)
    t = time.perf_counter()
    ids = [str(i) for i in range(nb)]
    tb = pa.ipc.open_file(pa.memory_map(str(tmp / "dense.arrow"))).read_all()
    col = tb.column("tensor")
    arrs = [torch.from_numpy(np.frombuffer(col[i].as_buffer(), np.float32).reshape(dense_shape))
            for i in range(len(ids))]
    res["baseline_loader_dense_zstd_events_per_s"] = round(len(arrs) / (time.perf_counter() - t), 1)
    return res


def _print_ratios(res: dict) -> None:
    kps, kc = res["kernel_events_per_s"], res["kernel_events_per_cpu_s"]
    if "previous_kernel_events_per_s" in res:
        pps, pc_ = res["previous_kernel_events_per_s"], res["previous_kernel_events_per_cpu_s"]
        prev = f"vs the previous kernel {pps:,} ({pc_:,}; {kps / pps:.2f}x, {kc / pc_:.2f}x per CPU second) and"
    else:
        prev = "(the previous kernel left out) vs"
    print(f"raster kernel {kps:,} events/s ({kc:,} per CPU second) {prev} "
          f"the dense baseline {res['baseline_kernel_events_per_s']:,} "
          f"({res['kernel_events_per_s'] / res['baseline_kernel_events_per_s']:.1f}x); end to end "
          f"{res['end_to_end_events_per_s']:,} vs {res['baseline_end_to_end_events_per_s']:,} events/s "
          f"({res['end_to_end_events_per_s'] / res['baseline_end_to_end_events_per_s']:.1f}x)")


def _same(x: object, y: object) -> bool:
    """Two EventRasters (of either kernel) hold the same bytes, field by field."""
    fx, fy = vars(x), vars(y)
    return fx.keys() == fy.keys() and all(
        a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
        for a, b in ((np.asarray(fx[k]), np.asarray(fy[k])) for k in fx))


def formats(out: list, tmp: Path) -> dict[str, dict[str, float]]:
    import zstandard

    n = len(out)
    lw = out[0].layers.nbytes
    table_raw = {
        "layers": pa.array([r.layers.tobytes() for r in out], pa.binary(lw)),
        "others_index": pa.array([r.others_index.tobytes() for r in out], pa.binary()),
        "others_state": pa.array([r.others_state.tobytes() for r in out], pa.binary()),
        "target_state": pa.array([r.target_state.tobytes() for r in out], pa.binary(out[0].target_state.nbytes)),
    }
    result: dict[str, dict[str, float]] = {}

    def rec(name: str, path: Path, wt: float, reader) -> None:  # type: ignore[no-untyped-def]
        t = time.perf_counter()
        reader(path)
        rt = time.perf_counter() - t
        result[name] = {"bytes_per_event": round(path.stat().st_size / n, 1), "write_events_per_s": round(n / wt, 1),
                        "read_events_per_s": round(n / rt, 1)}

    # (a) chosen: uncompressed IPC, one zstd frame per row for the layers
    cctx, dctx = zstandard.ZstdCompressor(level=3), zstandard.ZstdDecompressor()
    t = time.perf_counter()
    tab = pa.table({**table_raw, "layers": pa.array([cctx.compress(r.layers.tobytes()) for r in out], pa.binary())})
    p = tmp / "a.arrow"
    with pa.OSFile(str(p), "wb") as f, pa.ipc.new_file(f, tab.schema) as w:
        w.write_table(tab, max_chunksize=256)
    wt = time.perf_counter() - t

    def read_a(path: Path) -> None:
        tb = pa.ipc.open_file(pa.memory_map(str(path))).read_all()
        for x in tb.column("layers").chunks:
            for v in x:
                np.frombuffer(dctx.decompress(v.as_buffer()), np.uint8)
    rec("ipc_rowzstd_compact (chosen)", p, wt, read_a)

    # (b) IPC with IPC-level zstd-3 over fixed-size binary (batches of 64 rows)
    for name, fmt in (("ipc_zstd3_fixed_binary_compact", "ipc"), ("parquet_zstd3_fixed_binary_compact", "pq")):
        t = time.perf_counter()
        tab = pa.table(table_raw)
        p = tmp / f"b.{fmt}"
        if fmt == "ipc":
            with pa.OSFile(str(p), "wb") as f, pa.ipc.new_file(
                    f, tab.schema, options=pa.ipc.IpcWriteOptions(compression=pa.Codec("zstd", 3))) as w:
                w.write_table(tab, max_chunksize=64)
        else:
            pq.write_table(tab, str(p), compression="zstd", compression_level=3, row_group_size=64)
        wt = time.perf_counter() - t

        def read_b(path: Path, fmt: str = fmt) -> None:
            tb = pa.ipc.open_file(pa.memory_map(str(path))).read_all() if fmt == "ipc" else pq.read_table(str(path))
            for x in tb.column("layers").chunks:
                np.frombuffer(x.buffers()[1], np.uint8).reshape(len(x), -1)
        rec(name, p, wt, read_b)
    return result


if __name__ == "__main__":
    main()

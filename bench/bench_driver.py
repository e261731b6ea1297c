"""Driver-side steps, columnar against the former per-group loops: the per-intersection cap and the leakage
checks (``rotr_data.splitting.assign.cap_events``, ``rotr_data.splitting.leakage.check_events``), and the rasterize
stage's shard merge (``ShardWriter.add_batch`` on Arrow slices against the former row-by-row ``add`` of Python
row dicts; same output bytes, checked here and in ``tests/test_shards.py``).

The former loops (kept as references in ``tests/test_columnar_driver.py``, where their outputs are shown equal)
cost O(groups x events); they run at the smaller size only, beside the columnar code, and the ratio is printed.
The columnar code then runs at the issue's size.

    python bench/bench_driver.py                      # 100k events x 1,000 intersections, then 1 M x 10,000
    python bench/bench_driver.py --events 200000 --intersections 2000 --large-events 0
    python bench/bench_driver.py --merge-rows 50000    # shard merge of 50k rows (~4 KB of layers each)
    python bench/bench_driver.py --smoke               # seconds: 2,000 / 5,000 events, 200 merge rows, 1 repeat
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import smoke

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_columnar_driver import _cap_reference, _check_reference, _events

from rotr_data.mining.config import NS
from rotr_data.splitting.assign import cap_events
from rotr_data.splitting.config import SplitConfig
from rotr_data.splitting.leakage import check_events


def _best(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--events", type=int, default=100_000)
    ap.add_argument("--intersections", type=int, default=1_000)
    ap.add_argument("--logs", type=int, default=500)
    ap.add_argument("--large-events", type=int, default=1_000_000)
    ap.add_argument("--large-intersections", type=int, default=10_000)
    ap.add_argument("--cap", type=int, default=150)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--merge-rows", type=int, default=20_000, help="rows of the shard-merge comparison (0: skip)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        args.events, args.intersections, args.logs, args.repeat = 2_000, 50, 20, 1
        args.large_events, args.large_intersections, args.merge_rows = 5_000, 200, 200
    cfg = SplitConfig(cap=args.cap)
    w = round(7.5 * NS)
    ev = _events(np.random.default_rng(0), args.events, args.intersections, args.logs)
    print(f"{args.events:,} events, {args.intersections:,} intersections, {args.logs} logs, cap {args.cap}")
    for name, new, old in (
        ("cap", lambda: cap_events(ev, cfg), lambda: _cap_reference(ev, cfg)),
        ("check", lambda: check_events(ev, window_ns=w), lambda: _check_reference(ev, window_ns=w)),
    ):
        t_new, t_old = _best(new, args.repeat), _best(old, 1)
        print(f"  {name}: columnar {t_new:.3f} s, former loop {t_old:.3f} s ({t_old / t_new:.1f}x)")
    if args.large_events:
        big = _events(np.random.default_rng(1), args.large_events, args.large_intersections, 20 * args.logs)
        print(f"{args.large_events:,} events, {args.large_intersections:,} intersections, {20 * args.logs} logs "
              "(columnar only)")
        print(f"  cap: {_best(lambda: cap_events(big, cfg), args.repeat):.3f} s")
        print(f"  check: {_best(lambda: check_events(big, window_ns=w), args.repeat):.3f} s")
    if args.merge_rows:
        merge(args.merge_rows)
    return 0


def merge(n: int) -> None:
    """Shard merge of ``n`` synthetic rows (default raster geometry), row-wise against columnar."""
    import hashlib
    import tempfile

    import pyarrow as pa

    from rotr_data.shards import ShardWriter, shard_schema, tensor_columns

    cols = tensor_columns(6, 5, 128, 128)
    meta = {"version": 1, "columns": cols}
    schema = shard_schema(cols)
    rng = np.random.default_rng(0)
    arrays = []
    for f in schema:
        if pa.types.is_string(f.type):
            arrays.append(pa.array([f"{f.name}-{i % 997:04d}" for i in range(n)]))
        elif pa.types.is_integer(f.type):
            arrays.append(pa.array(np.arange(n, dtype=np.int64)))
        elif pa.types.is_fixed_size_binary(f.type):
            w = f.type.byte_width
            arrays.append(pa.FixedSizeBinaryArray.from_buffers(f.type, n, [None, pa.py_buffer(
                rng.integers(0, 255, n * w, dtype=np.uint8).tobytes())]))
        else:  # layers: a zstd frame of about 4 KB per row
            sizes = rng.integers(2000, 6000, n)
            off = np.r_[0, np.cumsum(sizes)].astype(np.int32)
            data = rng.integers(0, 255, int(off[-1]), dtype=np.uint8).tobytes()
            arrays.append(pa.Array.from_buffers(f.type, n, [None, pa.py_buffer(off.tobytes()), pa.py_buffer(data)]))
    table = pa.Table.from_arrays(arrays, schema=schema)
    print(f"shard merge: {n:,} rows, {table.nbytes / 1e6:,.0f} MB, 256-row batches, 64 MB shards")
    times, digests = {}, {}
    for mode in ("row-wise add", "columnar add_batch"):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            w = ShardWriter(Path(tmp), "train", meta, 64_000_000)
            if mode == "row-wise add":
                # The former merge built one dict of Python values per row from the parts' views.
                for r in table.to_pylist():
                    w.add(r)
            else:
                for bt in table.to_batches(max_chunksize=256):
                    w.add_batch(bt)
            shards = w.close()
            times[mode] = time.perf_counter() - t0
            digests[mode] = hashlib.sha256("".join(s["sha256"] for s in shards).encode()).hexdigest()
    same = digests["row-wise add"] == digests["columnar add_batch"]
    print(f"  columnar {times['columnar add_batch']:.2f} s, row-wise {times['row-wise add']:.2f} s "
          f"({times['row-wise add'] / times['columnar add_batch']:.1f}x); identical shards: {same}")


if __name__ == "__main__":
    raise SystemExit(main())

"""Time the sample world: ``duration_s`` of driving (default one hour) on one worker, MCAP writing included.

Usage: ``python bench/bench_sample_world.py [--duration 3600] [--workers 1] [--out DIR]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rotr_data.sampleworld import SampleWorldConfig, generate_sample_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=3600.0, help="simulated driving, s")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()
    cfg = SampleWorldConfig(seed=args.seed, duration_s=args.duration)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        t0 = time.perf_counter()
        res = generate_sample_world(out, cfg, workers=args.workers, progress=False)
        dt = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in res.log_paths)
    print(f"sample world: {args.duration:.0f} s of driving in {dt:.1f} s with {args.workers} worker(s) "
          f"= {args.duration / dt:.0f}x real time; {len(res.log_paths)} logs, {res.n_messages} messages, "
          f"{res.n_object_observations} object observations, {size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()

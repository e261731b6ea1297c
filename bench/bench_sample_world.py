"""Time the sample city: generation cost per hour of logs and SUMO's real-time factor.

Generates a recipe's sample world (default: the built-in 1 h ``sample_world``) and prints, per network, SUMO's
real-time factor (simulated seconds per wall second of the whole simulation: SUMO, perception and MCAP writing
of all its egos), then the wall time per hour of logs for the worker count used.

Usage: ``python bench/bench_sample_world.py [--recipe sample_world] [--workers 1] [--out DIR]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rotr_data.config import load_recipe
from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--recipe", default="sample_world")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one)")
    args = ap.parse_args()
    cfg = SampleWorldConfig.from_dict(load_recipe(args.recipe).sample_world or {})
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        t0 = time.perf_counter()
        res = generate_sample_world(out, cfg, workers=args.workers, progress=False)
        dt = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in res.log_paths)
    hours = len(res.log_paths) * cfg.log_duration_s / 3600.0
    for n in res.networks:
        print(f"{n.name}: {n.n_intersections} intersections, {len(n.log_paths)} logs, simulated "
              f"{n.stats['sim_seconds']:.0f} s in {n.stats['wall_seconds']:.1f} s = {n.stats['real_time_factor']:.1f}x "
              f"real time, teleports {n.stats['teleports']}, peak {n.stats['max_vehicles']} vehicles")
    print(f"sample city ({args.recipe}): {hours:.2f} h of logs in {dt:.1f} s with {args.workers} worker(s) = "
          f"{dt / hours:.0f} s per hour of logs; {res.n_messages:,} messages, {size / 1e6:.0f} MB")


if __name__ == "__main__":
    main()

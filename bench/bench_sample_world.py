"""Time the sample city: generation cost per hour of logs and SUMO's real-time factor.

Generates a recipe's sample world (default: the built-in 1 h ``sample_world``) and prints, per network, SUMO's
real-time factor (simulated seconds per wall second of the whole simulation: SUMO, perception and MCAP writing
of all its egos), then the wall time per hour of logs for the worker count used. Baseline: real time (a
real-time factor of 1 generates as slowly as the egos drive).

    python bench/bench_sample_world.py [--recipe sample_world] [--workers 1] [--out DIR]
    python bench/bench_sample_world.py --smoke    # seconds: the tiny world cut to 40 s of logs, short warm-up
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import smoke

from rotr_data.config import load_recipe
from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recipe", default="sample_world", help="a recipe name or file (default: sample_world)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a temporary one)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    sw = dict(load_recipe("sample_world_tiny" if args.smoke else args.recipe).sample_world or {})
    if args.smoke:  # the same generation, over less simulated time: 2 logs of 20 s after a 30 s warm-up
        args.recipe = "sample_world_tiny, smoke"
        sw.update(duration_s=40.0, warmup_s=30.0)
    cfg = SampleWorldConfig.from_dict(sw)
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

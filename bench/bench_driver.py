"""Driver-side steps, columnar against the former per-group loops: the per-intersection cap and the leakage
checks (``rotr_data.stages.split.cap_events``, ``rotr_data.stages.check.check_events``).

The former loops (kept as references in ``tests/test_columnar_driver.py``, where their outputs are shown equal)
cost O(groups x events); they run at the smaller size only, beside the columnar code, and the ratio is printed.
The columnar code then runs at the issue's size.

    python bench/bench_driver.py                      # 100k events x 1,000 intersections, then 1 M x 10,000
    python bench/bench_driver.py --events 200000 --intersections 2000 --large-events 0
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_columnar_driver import _cap_reference, _check_reference, _events

from rotr_data.stages.check import check_events
from rotr_data.stages.events import NS
from rotr_data.stages.split import SplitConfig, cap_events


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
    args = ap.parse_args()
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Time the subset-sum split (``best_subset`` in rotr_data.splitting.subset) against the former implementation.

    python bench/bench_split.py [--units 10000] [--events 1000000] [--baseline-units 1000]
                                [--baseline-events 100000] [--seed 0]
    python bench/bench_split.py --smoke     # seconds: 200 units / 20,000 events, small hard cases, 100-unit baseline

1. The scale case: ``--units`` intersections holding ``--events`` events in all, with realistic skewed sizes
   (log-normal, capped at 5000 as the cap stage does), split to the paper's 12.6 % test fraction; prints the
   time, the method (``exact_dp`` or the fallback) and the gap to the target. The former implementation
   cannot do this size exactly (it would keep one big-int table of ``events`` bits per unit: 10,000 x 1 M bits
   = 1.25 GB), so it switches to its greedy fill; its time and gap are printed beside. Then harder inputs
   without small units (up to 20,000 units and 80 M events), where the table never closes early.
2. A size the former DP does exactly (``--baseline-units`` x ``--baseline-events``): both are timed on the same
   input, must pick the same subset, and the ratio is printed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import smoke

from rotr_data.splitting.subset import best_subset

FORMER_MAX_DP_BITS = 1 << 27


def former_best_subset(sizes: np.ndarray, target: int, *, order: np.ndarray | None = None,
                       proper: bool = False) -> np.ndarray:
    """``best_subset`` as it was before the scalable DP (verbatim): full tables, greedy past 2**27 cells."""
    sizes = np.asarray(sizes, dtype=np.int64)
    k = len(sizes)
    if k == 0 or (target <= 0 and not (proper and k >= 2)):
        return np.zeros(0, dtype=np.int64)
    proper = proper and k >= 2
    perm = np.arange(k) if order is None else np.asarray(order)
    s = sizes[perm]
    total = int(s.sum())
    if k * (total + 1) > FORMER_MAX_DP_BITS:
        chosen: list[int] = []
        acc = 0
        for i in np.argsort(-s, kind="stable"):
            if abs(acc + int(s[i]) - target) < abs(acc - target) or (proper and not chosen):
                chosen.append(int(i))
                acc += int(s[i])
        return np.sort(perm[np.asarray(chosen, dtype=np.int64)])
    mask = (1 << (total + 1)) - 1
    tables = [1]
    for v in s:
        tables.append((tables[-1] | (tables[-1] << int(v))) & mask)
    reach = tables[-1]
    best, best_err = 0, None
    for cand in range(total + 1):
        if proper and cand in (0, total):
            continue
        if (reach >> cand) & 1:
            err = abs(cand - target)
            if best_err is None or err < best_err:
                best, best_err = cand, err
    chosen = []
    cur = best
    for i in range(k - 1, -1, -1):
        if not (tables[i] >> cur) & 1:
            chosen.append(i)
            cur -= int(s[i])
    assert cur == 0
    return np.sort(perm[np.asarray(chosen, dtype=np.int64)])


def skewed_sizes(units: int, events: int, seed: int, cap: int = 5000) -> np.ndarray:
    """``units`` positive sizes summing to exactly ``events``: log-normal (a few busy intersections, many
    quiet ones), each at most ``cap``."""
    rng = np.random.default_rng(seed)
    w = rng.lognormal(mean=0.0, sigma=1.5, size=units)
    sizes = np.maximum(1, np.floor(w / w.sum() * events)).astype(np.int64)
    sizes = np.minimum(sizes, cap)
    short = events - int(sizes.sum())
    i = 0
    order = rng.permutation(units)
    while short != 0:  # spread the rounding remainder one event at a time, within the cap and >= 1
        u = order[i % units]
        if short > 0 and sizes[u] < cap:
            sizes[u] += 1
            short -= 1
        elif short < 0 and sizes[u] > 1:
            sizes[u] -= 1
            short += 1
        i += 1
    return sizes


def timed(fn, *args, **kw):  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--units", type=int, default=10_000, help="intersections of the scale case")
    ap.add_argument("--events", type=int, default=1_000_000, help="events of the scale case")
    ap.add_argument("--baseline-units", type=int, default=1000, help="units of the case both DPs solve exactly")
    ap.add_argument("--baseline-events", type=int, default=100_000, help="events of that case")
    ap.add_argument("--test-fraction", type=float, default=0.126)
    ap.add_argument("--seed", type=int, default=0)
    smoke.add_smoke(ap)
    a = ap.parse_args()
    # The harder inputs: (units, smallest, largest unit size).
    hard_cases = ((6_000, 2000, 5000), (10_000, 2000, 5000), (20_000, 3000, 5000))
    if a.smoke:
        a.units, a.events, a.baseline_units, a.baseline_events = 200, 20_000, 100, 2_000
        hard_cases = ((60, 200, 500), (100, 300, 500))
    rng = np.random.default_rng(a.seed + 1)

    sizes = skewed_sizes(a.units, a.events, a.seed)
    target = round(a.test_fraction * int(sizes.sum()))
    order = rng.permutation(len(sizes))
    print(f"scale case: {len(sizes):,} units, {int(sizes.sum()):,} events (largest {int(sizes.max())}, median "
          f"{int(np.median(sizes))}), target {target:,}")
    info: dict = {}
    new, t_new = timed(best_subset, sizes, target, order=order, proper=True, info=info)
    print(f"  best_subset:        {t_new:8.3f} s  method {info['method']}, sum {int(sizes[new].sum()):,}, "
          f"gap {info['gap']}")
    old, t_old = timed(former_best_subset, sizes, target, order=order, proper=True)
    print(f"  former (greedy past 2^27 cells): {t_old:8.3f} s  sum {int(sizes[old].sum()):,}, "
          f"gap {abs(int(sizes[old].sum()) - target)}")

    # Harder inputs: no tiny units, so the table never closes early. Exact while within the DP's budget,
    # else the greedy + neighbourhood-DP fallback (with its proven lower bound on the gap).
    for units, lo, hi in hard_cases:
        hard = np.random.default_rng(a.seed + units).integers(lo, hi + 1, units)
        htarget = round(a.test_fraction * int(hard.sum()))
        hinfo: dict = {}
        _, t_hard = timed(best_subset, hard, htarget, order=rng.permutation(units), proper=True, info=hinfo)
        extra = (f", greedy gap {hinfo['greedy_gap']}, proven lower bound {hinfo['gap_lower_bound']}"
                 if "greedy_gap" in hinfo else "")
        print(f"  hard: {units:,} units of {lo}-{hi} events ({int(hard.sum()):,} events): {t_hard:7.3f} s, method "
              f"{hinfo['method']}, gap {hinfo['gap']}{extra}")

    bsizes = skewed_sizes(a.baseline_units, a.baseline_events, a.seed + 2)
    btarget = round(a.test_fraction * int(bsizes.sum()))
    border = rng.permutation(len(bsizes))
    cells = len(bsizes) * (int(bsizes.sum()) + 1)
    assert cells <= FORMER_MAX_DP_BITS, "the baseline size must be one the former DP solves exactly"
    print(f"baseline case: {len(bsizes):,} units, {int(bsizes.sum()):,} events, {cells:,} DP cells "
          f"(former limit {FORMER_MAX_DP_BITS:,})")
    old_b, t_old_b = timed(former_best_subset, bsizes, btarget, order=border, proper=True)
    new_b, t_new_b = timed(best_subset, bsizes, btarget, order=border, proper=True)
    same = np.array_equal(old_b, new_b)
    print(f"  former exact DP: {t_old_b:8.3f} s   best_subset: {t_new_b:8.3f} s   same subset: {same}")
    print(f"  ratio former / new: {t_old_b / max(t_new_b, 1e-9):.1f}x")
    # The same comparison where the table never closes early (no unit under 100 events).
    wsizes = np.random.default_rng(a.seed + 3).integers(100, 2001, a.baseline_units // 4)
    wtarget = round(a.test_fraction * int(wsizes.sum()))
    worder = rng.permutation(len(wsizes))
    assert len(wsizes) * (int(wsizes.sum()) + 1) <= FORMER_MAX_DP_BITS
    old_w, t_old_w = timed(former_best_subset, wsizes, wtarget, order=worder, proper=True)
    new_w, t_new_w = timed(best_subset, wsizes, wtarget, order=worder, proper=True)
    same_w = np.array_equal(old_w, new_w)
    print(f"baseline without small units: {len(wsizes):,} units of 100-2000, {int(wsizes.sum()):,} events: former "
          f"{t_old_w:.3f} s, best_subset {t_new_w:.3f} s, same subset: {same_w}, ratio "
          f"{t_old_w / max(t_new_w, 1e-9):.1f}x")
    if not (same and same_w):
        raise SystemExit("error: the two exact methods chose different subsets")


if __name__ == "__main__":
    main()

"""The subset of split units whose event count is closest to a target: an exact subset-sum by bitset dynamic
programming within work and memory budgets, else a greedy + swap subset refined by an exact DP over a
neighbourhood of it."""

from __future__ import annotations

from typing import Any

import numpy as np

DP_MAX_WORK = 1 << 35
"""Most bit operations (units x reachable sums) the exact subset-sum DP may spend (about 10-25 s on a
loaded 2-core machine, reconstruction included) before :func:`best_subset` falls back; deterministic, as it
counts work, not time."""
DP_MAX_BYTES = 1 << 28
"""Most memory (bytes) for the DP's checkpointed tables."""


def _exact_dp(s: np.ndarray, target: int, proper: bool, hi: int) -> tuple[np.ndarray, dict[str, Any]] | None:
    """The subset of positive sizes ``s`` (positions, in order) with sum closest to ``target`` among sums
    ``<= hi`` (ties: smaller sum; ``proper``: neither 0 nor the total), or None past the DP's budgets.

    Bitset DP over reachable sums on ``s / gcd(s)``, one Python int per step, stopped once the table is closed
    under every remaining unit. The reconstruction keeps every ``sqrt(k)``-th table and recomputes one block at
    a time (memory ``2 sqrt(k)`` tables, time twice the forward pass). Walking back, a unit is left out whenever
    the remaining sum is reachable without it: the subset the former full-table DP chose.
    """
    k = len(s)
    total = int(s.sum())
    g = int(np.gcd.reduce(s)) or 1  # every sum is a multiple of g: g times fewer bits, the same subsets
    r = s // g
    hi_r, total_r = hi // g, total // g
    width = hi_r + 1
    max_tables = DP_MAX_BYTES // (width // 8 + 8)
    if hi < 0 or max_tables < 4:
        return None
    block = max(1, min(int(np.ceil(np.sqrt(k))), max_tables // 2))
    # A DP that may not finish within the budget gets an eighth of it to close early (see below), so that
    # giving up wastes little.
    budget = DP_MAX_WORK if k * width <= DP_MAX_WORK else DP_MAX_WORK // 8
    mask = (1 << width) - 1
    rest_min = np.minimum.accumulate(r[::-1])[::-1]  # smallest size among units i..k-1
    checkpoints: list[int] = []
    reach = 1
    n_used = k
    work = 0
    for i in range(k):
        if i % block == 0:
            if len(checkpoints) + block > max_tables:
                return None
            checkpoints.append(reach)
        reach = (reach | (reach << int(r[i]))) & mask
        work += width
        # Closed: every sum from `full_from` to hi is reachable and no later unit is smaller than `full_from`,
        # so a later unit maps reachable sums only onto reachable sums (or past hi): the table is final, and
        # the walk back skips every later unit. Checked every 4th step (a later stop chooses the same subset).
        if i % 4 == 3 and i + 1 < k and int(rest_min[i + 1]) >= (mask & ~reach).bit_length():
            n_used = i + 1
            break
        if work > budget:
            return None
    ok = reach & ~1  # a sum of 0 is the empty subset
    if proper and hi_r == total_r:
        ok &= ~(1 << total_r)  # only everything sums to the total
    t_r = min(max(int(target), 0), hi) // g
    below = (ok & ((1 << (t_r + 1)) - 1)).bit_length() - 1  # highest reachable sum <= t_r (-1: none)
    above_bits = ok >> (t_r + 1)
    above = (above_bits & -above_bits).bit_length() - 1 + t_r + 1 if above_bits else -1
    cands = [c for c in (below, above) if c > 0] + ([0] if not proper else [])
    stats = {"gcd": g, "dp_units": n_used, "dp_sums": width}
    if not cands:  # only when fewer than two units exist (the caller's greedy subset bounds the range)
        return np.zeros(0, dtype=np.int64), stats
    best = min(cands, key=lambda c: (abs(g * c - target), c))
    chosen: list[int] = []
    cur = best
    for b in range((n_used - 1) // block, -1, -1):
        if cur == 0:
            break
        lo_i, hi_i = b * block, min(n_used, (b + 1) * block)
        tables = [checkpoints[b]]
        for i in range(lo_i, hi_i - 1):
            tables.append((tables[-1] | (tables[-1] << int(r[i]))) & mask)
        for i in range(hi_i - 1, lo_i - 1, -1):
            if not (tables[i - lo_i] >> cur) & 1:
                chosen.append(i)
                cur -= int(r[i])
                if cur == 0:
                    break
    assert cur == 0
    return np.sort(np.asarray(chosen, dtype=np.int64)), stats


def _greedy_swap(s: np.ndarray, target: int, proper: bool) -> np.ndarray:
    """Greedy largest-first fill, then single add/remove and pairwise-swap moves while they strictly reduce
    ``|sum - target|`` (each move is found with a sorted search, O(k log k)). Returns a boolean mask; with
    ``proper`` the subset is neither empty nor everything."""
    k = len(s)
    take = np.zeros(k, dtype=bool)
    acc = 0
    for i in np.argsort(-s, kind="stable"):
        v = int(s[i])
        if abs(acc + v - target) < abs(acc - target) or (proper and not take.any()):
            take[i] = True
            acc += v
    if proper and take.all():
        take[int(np.argsort(s, kind="stable")[0])] = False
        acc = int(s[take].sum())
    for _ in range(64):
        err = acc - target
        best_err, move = abs(err), None
        inn, out = np.flatnonzero(take), np.flatnonzero(~take)
        if len(inn) > (1 if proper else 0):  # remove one
            j = int(inn[int(np.argmin(np.abs(err - s[inn])))])
            if abs(err - int(s[j])) < best_err:
                best_err, move = abs(err - int(s[j])), (j, None)
        if len(out) > (1 if proper else 0):  # add one
            j = int(out[int(np.argmin(np.abs(err + s[out])))])
            if abs(err + int(s[j])) < best_err:
                best_err, move = abs(err + int(s[j])), (None, j)
        if len(inn) and len(out):  # swap: for each outside unit, the inside unit nearest to err + its size
            o_in = inn[np.argsort(s[inn], kind="stable")]
            want = err + s[out]
            pos = np.searchsorted(s[o_in], want)
            for cand in (np.clip(pos - 1, 0, len(o_in) - 1), np.clip(pos, 0, len(o_in) - 1)):
                e2 = np.abs(want - s[o_in[cand]])
                m = int(np.argmin(e2))
                if int(e2[m]) < best_err:
                    best_err, move = int(e2[m]), (int(o_in[cand[m]]), int(out[m]))
        if move is None:
            break
        rem, add = move
        if rem is not None:
            take[rem] = False
            acc -= int(s[rem])
        if add is not None:
            take[add] = True
            acc += int(s[add])
    return take


NEIGHBOURHOOD_UNITS = 256
"""Units per side that the fallback re-decides exactly: the smallest chosen and the largest and smallest
unchosen ones of the greedy subset."""


def _neighbourhood_dp(s: np.ndarray, take: np.ndarray, target: int, proper: bool) -> np.ndarray:
    """Improve a subset by re-deciding a neighbourhood of it exactly: keep every other unit as it is and run
    the DP over the pool's sizes against the remaining target. Never worse than ``take`` (``take`` restricted
    to the pool is one of the pool's subsets)."""
    inn, out = np.flatnonzero(take), np.flatnonzero(~take)
    o_in = inn[np.argsort(s[inn], kind="stable")]
    o_out = out[np.argsort(-s[out], kind="stable")]
    m = NEIGHBOURHOOD_UNITS
    pool = np.unique(np.concatenate([o_in[:m], o_out[: m // 2], o_out[len(o_out) - m // 2:]]))
    fixed = take.copy()
    fixed[pool] = False
    rest = target - int(s[fixed].sum())
    cur = abs(int(s[take].sum()) - target)
    got = _exact_dp(s[pool], rest, False, min(int(s[pool].sum()), max(rest, 0) + cur))
    if got is None:
        return take
    new = fixed.copy()
    new[pool[got[0]]] = True
    if abs(int(s[new].sum()) - target) >= cur or (proper and (not new.any() or new.all())):
        return take
    return new


def best_subset(
    sizes: np.ndarray, target: int, *, order: np.ndarray | None = None, proper: bool = False,
    info: dict[str, Any] | None = None,
) -> np.ndarray:
    """Indices of a subset of ``sizes`` whose sum is closest to ``target`` (exact; ties: smaller sum).

    With ``proper`` (and at least two units) the subset is neither empty nor everything, so both sides of
    the split keep data even when the target is tiny or huge. Units of size 0 change no sum and are never
    chosen. ``order`` permutes the units before the DP, which breaks ties between equally good subsets
    (seeded by the caller).

    Exact by :func:`_exact_dp`, over sums up to ``target + d`` where ``d`` is the error of a greedy + swap
    solution (a better subset never sums higher, and every partial sum of it is lower still). When the DP
    would exceed :data:`DP_MAX_WORK` or :data:`DP_MAX_BYTES`, the greedy + swap subset is refined by an exact
    DP over a neighbourhood of it (:func:`_neighbourhood_dp`): method ``greedy_neighbourhood_dp``.

    ``info``, when given, is filled with the ``method`` (``exact_dp`` or ``greedy_neighbourhood_dp``), the
    target, the achieved sum and their ``gap``; the fallback also records ``gap_lower_bound``, a proven lower
    bound on the optimum's gap (the target's distance to the nearest multiple of the sizes' gcd, or its excess
    over the total), so ``gap - gap_lower_bound`` bounds how far from optimal it is (``proven_optimal`` when
    they are equal).
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    k = len(sizes)
    rec: dict[str, Any] = {"method": "exact_dp", "units": k, "target": int(target)}

    def done(chosen: np.ndarray) -> np.ndarray:
        got = int(sizes[chosen].sum())
        rec.update(sum=got, gap=abs(got - int(target)))
        if "gap_lower_bound" in rec:
            rec["proven_optimal"] = rec["gap"] <= rec["gap_lower_bound"]
        if info is not None:
            info.clear()
            info.update(rec)
        return chosen

    if k == 0 or (target <= 0 and not (proper and k >= 2)):
        return done(np.zeros(0, dtype=np.int64))
    perm = np.arange(k) if order is None else np.asarray(order)
    s = sizes[perm]
    if (s <= 0).any():  # an empty unit changes no sum: never chosen (``proper`` counts the others)
        keep = np.flatnonzero(s > 0)
        sub = best_subset(s[keep], target, proper=proper, info=info)
        return np.sort(perm[keep[sub]])
    proper = proper and k >= 2
    total = int(s.sum())
    greedy = _greedy_swap(s, target, proper)
    d0 = abs(int(s[greedy].sum()) - target)
    got = _exact_dp(s, target, proper, min(total, target + d0))
    if got is not None:
        rec.update(got[1])
        return done(np.sort(perm[got[0]]))
    take = _neighbourhood_dp(s, greedy, target, proper)
    g = int(np.gcd.reduce(s))
    lb = max(min(int(target) % g, -int(target) % g), int(target) - total, 0)
    rec.update(method="greedy_neighbourhood_dp", greedy_gap=d0, gap_lower_bound=lb)
    return done(np.sort(perm[np.flatnonzero(take)]))

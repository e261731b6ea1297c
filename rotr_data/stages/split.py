"""Caps and intersection-disjoint splits.

Order: cap first, then split (the paper caps events per intersection to reduce the bias of any one
place, then holds out whole intersections).

* **Cap.** Per intersection at most ``cap`` events. The kept events are a seeded hash-uniform subsample
  stratified over strata (log, hour of day): each stratum keeps a share proportional to its size
  (largest remainder), and within a stratum the events with the smallest ``sha256(seed|event_id)`` win.
* **Split.** Units are intersections (or, with ``group_by: log``, groups of intersections that share a
  log, so that no log spans two splits). The test set is the subset of units whose event count is closest
  to ``test_fraction`` of all events: an exact subset-sum by bitset dynamic programming (ties broken by a
  seeded unit order), not a random coin per unit. Validation, when asked, follows the same rule on the
  remaining units. Pinned test intersections go to test first and the rest fill the remaining gap.
* **Stability.** The intersection → split registry is persisted with the dataset. A rebuild keeps every
  registered intersection in its split and balances only new intersections against the remaining gap, so
  a new test set never holds old train data. The fraction guarantee holds for fresh builds.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from pydantic import BeforeValidator, Field, model_validator

from rotr_data.canonical.spec import FieldSpec, TableSpec
from rotr_data.columnar import segment_rank, sorted_codes
from rotr_data.configmodel import PositiveInt, StrictConfig, StrTuple, seq_to_tuple
from rotr_data.errors import ConfigError

SPLITS = ("train", "val", "test")
DP_MAX_WORK = 1 << 35
"""Most bit operations (units x reachable sums) the exact subset-sum DP may spend (about 10-25 s on a
loaded 2-core machine, reconstruction included) before :func:`best_subset` falls back; deterministic, as it
counts work, not time."""
DP_MAX_BYTES = 1 << 28
"""Most memory (bytes) for the DP's checkpointed tables."""


class SplitConfig(StrictConfig):
    """Split settings (``split:`` in a recipe); a strict model (:mod:`rotr_data.configmodel`)."""

    section: ClassVar[str] = "split"

    seed: Annotated[int, Field(ge=0)] = 0
    cap: PositiveInt = 5000
    test_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.126
    val_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.0
    tolerance: Annotated[float, Field(ge=0, lt=1)] = 0.02
    """Warn when the achieved test (or validation) fraction is further than this from its target."""
    group_by: Literal["intersection", "log"] = "intersection"
    test_intersections: StrTuple = ()
    """Global intersection ids (``map_id/intersection_id``) pinned to test; a list in YAML."""
    stratify_by: Annotated[tuple[Literal["control", "source"], ...], BeforeValidator(seq_to_tuple)] = ()
    """Split each stratum separately: ``control`` (the intersection's control type) and/or ``source`` (the
    events' licence tag, i.e. the source network), so that train, val and test see the same mix."""

    @model_validator(mode="after")
    def _consistent(self) -> SplitConfig:
        if self.val_fraction + self.test_fraction >= 1.0:
            raise ConfigError(f"split.val_fraction: must lie in [0, 1 - test_fraction), got {self.val_fraction!r} "
                              f"with test_fraction {self.test_fraction!r}")
        bad = [i for i in self.test_intersections if "/" not in i.strip("/")]
        if bad:
            raise ConfigError(f"split.test_intersections: {bad[0]!r} is not a global intersection id "
                              "(map_id/intersection_id)")
        if len(set(self.stratify_by)) != len(self.stratify_by):
            raise ConfigError(f"split.stratify_by: repeats a key, got {list(self.stratify_by)!r}")
        return self


def _hash_uniform(seed: int, keys: list[str]) -> np.ndarray:
    """Deterministic uniform [0, 1) per key from sha256(seed|key)."""
    out = np.empty(len(keys), dtype=np.float64)
    for i, k in enumerate(keys):
        out[i] = int.from_bytes(hashlib.sha256(f"{seed}|{k}".encode()).digest()[:8], "big") / 2.0**64
    return out


def cap_events(events: pa.Table, cfg: SplitConfig) -> tuple[pa.Table, int]:
    """Keep at most ``cfg.cap`` events per intersection; returns (kept events, number capped).

    Columnar: intersections and strata are dictionary codes, quotas and picks are sorts over them; only the
    events of capped intersections are hashed.
    """
    n = events.num_rows
    if n == 0:
        return events, 0
    inter, _ = sorted_codes(events.column("intersection_id"))
    sizes_i = np.bincount(inter)
    over = sizes_i[inter] > cfg.cap
    keep = ~over
    rows = np.flatnonzero(over)
    if len(rows):
        sub = events.take(pa.array(rows))
        hour = (sub.column("t0_ns").to_numpy() // (3600 * 10**9)) % 24
        strata_s = pc.binary_join_element_wise(sub.column("log_id").cast(pa.string()),
                                               pa.array(hour.astype(str)), "|")
        strata, _ = sorted_codes(strata_s)
        g = inter[rows]
        # (intersection, stratum) cells in (intersection, stratum name) order.
        n_strata = int(strata.max()) + 1
        key = g * n_strata + strata
        cells, cell_of, sizes = np.unique(key, return_inverse=True, return_counts=True)
        cell_g = cells // n_strata
        quota = sizes * cfg.cap / sizes_i[cell_g]
        alloc = np.floor(quota).astype(np.int64)
        rest = cfg.cap - np.bincount(cell_g, weights=alloc, minlength=len(sizes_i)).astype(np.int64)
        # Largest remainder per intersection, ties by stratum name, so the allocation is deterministic.
        order = np.lexsort((np.arange(len(cells)), -(quota - alloc), cell_g))
        r = segment_rank(cell_g[order])
        alloc[order[r < rest[cell_g[order]]]] += 1
        # Within a cell the events with the smallest hash win (ties by row order).
        h = _hash_uniform(cfg.seed, sub.column("event_id").to_pylist())
        pos = np.arange(len(rows))
        o = np.lexsort((pos, h, cell_of))
        pick = o[segment_rank(cell_of[o]) < alloc[cell_of[o]]]
        keep[rows[pick]] = True
    return events.filter(pa.array(keep)), int(n - keep.sum())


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


@dataclass
class SplitResult:
    """Events with ``split`` filled, the registry and a report."""

    events: pa.Table
    registry: dict[str, str]
    """Global intersection id -> split."""
    report: dict[str, Any]


def _units(
    events: pa.Table, group_by: str, same_place: list[list[str]] | None = None
) -> tuple[list[str], dict[str, int]]:
    """Map each intersection to a unit index.

    ``same_place`` lists groups of global intersection ids that are one physical place (overlapping
    polygons in one metric frame, from different maps: e.g. the cropped per-log maps of one AV2 city); each
    group is always one unit. ``group_by == "log"`` also unions intersections that share a log.
    """
    # Distinct values and pairs (Arrow), never a Python list of the event column.
    uniq = sorted(pc.unique(events.column("intersection_id")).to_pylist())
    if group_by == "intersection" and not same_place:
        return uniq, {u: i for i, u in enumerate(uniq)}
    parent = {u: u for u in uniq}
    for group in same_place or []:
        members = sorted(g for g in group if g in parent)
        for g in members[1:]:
            ra, rb = members[0], g
            while parent[ra] != ra:
                ra = parent[ra]
            while parent[rb] != rb:
                rb = parent[rb]
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)

    def find(a: str) -> str:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    by_log: dict[str, str] = {}
    # Union with the first intersection of each log: the components (rooted at their smallest id) do not depend
    # on the order of the pairs, so distinct (intersection, log) pairs in sorted order suffice.
    pairs = (events.select(["intersection_id", "log_id"]).group_by(["intersection_id", "log_id"]).aggregate([])
             .sort_by([("log_id", "ascending"), ("intersection_id", "ascending")]) if group_by == "log" else None)
    for i, lg in (zip(pairs.column("intersection_id").to_pylist(), pairs.column("log_id").to_pylist())
                  if pairs is not None else ()):
        if lg in by_log:
            ra, rb = find(i), find(by_log[lg])
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        else:
            by_log[lg] = i
    roots = sorted({find(u) for u in uniq})
    ridx = {r: j for j, r in enumerate(roots)}
    return roots, {u: ridx[find(u)] for u in uniq}


def assign_splits(
    events: pa.Table, cfg: SplitConfig, registry: dict[str, str] | None = None,
    same_place: list[list[str]] | None = None, stratum_of: dict[str, str] | None = None,
    registry_path: str = "splits/registry.parquet", dataset_dir: str | None = None,
) -> SplitResult:
    """Assign every event's split by its intersection (see the module docstring and :func:`_units`).

    ``stratum_of`` (intersection id -> stratum key) splits each stratum on its own, each to the target
    fractions; a unit takes the stratum of its smallest intersection id. ``registry_path`` is where
    ``registry`` was read from and ``dataset_dir`` the dataset split (named, with the command that splits it
    afresh, in the warning when the registry keeps a split off its target).
    """
    prior = dict(registry or {})
    registry = dict(prior)
    # Events per intersection from one dictionary encoding (Arrow), in first-appearance order as before.
    enc = pc.dictionary_encode(events.column("intersection_id").combine_chunks())
    names = enc.dictionary.to_pylist()
    per = np.bincount(np.asarray(enc.indices), minlength=len(names)) if len(names) else np.zeros(0, np.int64)
    counts: dict[str, int] = {str(k): int(c) for k, c in zip(names, per.tolist())}
    n = events.num_rows
    unknown_pins = sorted(set(cfg.test_intersections) - set(counts) - set(registry))
    if unknown_pins:
        raise ConfigError(f"split.test_intersections: unknown intersection id(s) {unknown_pins}")
    for pin in cfg.test_intersections:
        if registry.get(pin, "test") != "test":
            raise ConfigError(f"split.test_intersections: {pin} is registered as {registry[pin]}; a registered "
                              "intersection keeps its split")
        registry.setdefault(pin, "test")
    units, unit_of = _units(events, cfg.group_by, same_place)
    unit_size = np.zeros(len(units), dtype=np.int64)
    unit_fixed: list[str | None] = [None] * len(units)
    for i, c in counts.items():
        unit_size[unit_of[i]] += c
        if i in registry:
            s = registry[i]
            u = unit_of[i]
            if unit_fixed[u] not in (None, s):
                raise ConfigError(f"intersection {i} is registered as {s} but shares a split unit (the same "
                                  f"place in another map, or a log group) with intersections registered as "
                                  f"{unit_fixed[u]}")
            unit_fixed[u] = s
    fixed_count = {s: int(sum(unit_size[u] for u in range(len(units)) if unit_fixed[u] == s)) for s in SPLITS}
    free = np.array([u for u in range(len(units)) if unit_fixed[u] is None], dtype=np.int64)
    unit_split = [unit_fixed[u] or "train" for u in range(len(units))]
    unit_stratum = [""] * len(units)
    if stratum_of:
        for i in sorted(counts, reverse=True):
            unit_stratum[unit_of[i]] = stratum_of.get(i, "")
    # A fresh build always gets a non-empty test set and keeps some training data (per stratum).
    fresh_proper = fixed_count["test"] == 0 and fixed_count["train"] == 0
    strata = sorted(set(unit_stratum))
    subset_runs: list[dict[str, Any]] = []  # how each subset-sum was solved (best_subset's info)
    for stratum in strata:
        members = np.array([u for u in range(len(units)) if unit_stratum[u] == stratum], dtype=np.int64)
        n_s = int(unit_size[members].sum())
        fixed_s = {sp: int(sum(unit_size[u] for u in members if unit_fixed[u] == sp)) for sp in SPLITS}
        free = np.array([u for u in members if unit_fixed[u] is None], dtype=np.int64)
        order_key = _hash_uniform(cfg.seed, [units[u] for u in free])
        seeded = np.argsort(order_key, kind="stable")
        test_target = round(cfg.test_fraction * n_s) - fixed_s["test"]
        proper = fresh_proper and (len(strata) == 1 or len(free) >= 3)
        chosen = np.zeros(0, int)
        if len(free):
            how: dict[str, Any] = {}
            chosen = free[best_subset(unit_size[free], test_target, order=seeded, proper=proper, info=how)]
            subset_runs.append({"split": "test", "stratum": stratum, **how})
        for u in chosen:
            unit_split[u] = "test"
        if cfg.val_fraction > 0:
            rest = np.array([u for u in free if unit_split[u] == "train"], dtype=np.int64)
            val_target = round(cfg.val_fraction * n_s) - fixed_s["val"]
            vk = _hash_uniform(cfg.seed + 1, [units[u] for u in rest])
            vproper = len(strata) > 1 and fresh_proper and len(rest) >= 3
            vhow: dict[str, Any] = {}
            vchosen = rest[best_subset(unit_size[rest], val_target, order=np.argsort(vk, kind="stable"),
                                       proper=vproper, info=vhow)]
            subset_runs.append({"split": "val", "stratum": stratum, **vhow})
            for u in vchosen:
                unit_split[u] = "val"
    new_registry = dict(registry)
    for i in counts:
        new_registry.setdefault(i, unit_split[unit_of[i]])
    # Each event's split through the dictionary: one value per intersection, taken by code.
    split_of = pa.array([new_registry[str(k)] for k in names], pa.string())
    split_arr = split_of.take(enc.indices) if len(names) else pa.array([], pa.string())
    out = events.set_column(events.schema.get_field_index("split"), "split", split_arr)
    achieved = {s: int(per[np.asarray([new_registry[str(k)] == s for k in names], bool)].sum()) if len(names)
                else 0 for s in SPLITS}
    frac = achieved["test"] / n if n else 0.0
    report = {
        "events": achieved,
        "intersections": {s: sum(1 for i in counts if new_registry[i] == s) for s in SPLITS},
        "test_fraction_target": cfg.test_fraction,
        "test_fraction_achieved": frac,
        "units": len(units),
        "group_by": cfg.group_by,
        "strata": {st: {sp: int(sum(unit_size[u] for u in range(len(units))
                                    if unit_stratum[u] == st and unit_split[u] == sp)) for sp in SPLITS}
                   for st in strata} if stratum_of else {},
        "reused_registry_entries": sum(1 for i in counts if i in (registry or {})),
        "subset_sum": {"method": next((r["method"] for r in subset_runs if r.get("method") != "exact_dp"),
                                      "exact_dp"), "runs": subset_runs},
    }
    msgs = _fraction_warnings(achieved, n, cfg, prior, registry_path, dataset_dir)
    if msgs:
        for msg in msgs:
            warnings.warn(msg, stacklevel=2)
        report["warning"] = "; ".join(msgs)
    return SplitResult(out, new_registry, report)


def _fresh_split_command(cfg: SplitConfig, registry_path: str, dataset_dir: str | None) -> str:
    """The shell command that discards the registry and splits ``dataset_dir`` afresh at ``cfg``'s fractions
    (paths shell-quoted: the line is meant to be pasted)."""
    import shlex

    cmd = f"rm {shlex.quote(registry_path)}"
    if dataset_dir is None:
        return cmd
    cmd += f" && rotr-data split {shlex.quote(str(dataset_dir))} --test-fraction {cfg.test_fraction:g}"
    if cfg.val_fraction:
        cmd += f" --val-fraction {cfg.val_fraction:g}"
    return cmd


def _fraction_warnings(achieved: dict[str, int], n: int, cfg: SplitConfig, prior: dict[str, str],
                       registry_path: str, dataset_dir: str | None = None) -> list[str]:
    """One warning per split (test, and val when asked for or present) whose achieved share of the ``n`` events
    is further than ``cfg.tolerance`` from its target. With a registry (``prior``: the intersections assigned
    before this run), the warning says that its entries keep their split and how to start afresh: a registry
    pins every intersection it holds, so a changed fraction only applies to new intersections."""
    if not n:
        return []
    out = []
    for name, target in (("test", cfg.test_fraction), ("val", cfg.val_fraction)):
        frac = achieved[name] / n
        if name == "val" and target == 0 and not achieved[name]:
            continue
        if abs(frac - target) <= cfg.tolerance:
            continue
        head = (f"{name} fraction {frac:.3f} is {abs(frac - target):.3f} from the target {target:.3f} "
                f"(tolerance {cfg.tolerance})")
        if prior:
            per = {s: sum(1 for v in prior.values() if v == s) for s in SPLITS}
            out.append(f"{head}: the split registry {registry_path} holds {len(prior)} intersection(s) already "
                       f"assigned (train {per['train']} / val {per['val']} / test {per['test']}), which keep their "
                       f"split; only new intersections are balanced against the target. To start a fresh split, "
                       f"delete the registry and rerun: {_fresh_split_command(cfg, registry_path, dataset_dir)}")
        else:
            out.append(f"{head}; whole intersections allow no closer split")
    return out


def split_mask(events: pa.Table, split: str) -> pa.ChunkedArray:
    return pc.equal(events.column("split"), split)


# ------------------------------------------------------------------------------------- stage driver
REGISTRY = TableSpec(
    name="split_registry",
    version=1,
    description="Intersection -> split assignments of a dataset, reused by rebuilds.",
    sort_by=("intersection_id",),
    fields=(
        FieldSpec("intersection_id", pa.string(), "", "Global intersection id map_id/intersection_id"),
        FieldSpec("split", pa.string(), "", "Assigned split", allowed=SPLITS),
    ),
)


def place_frame(meta: Any) -> tuple[str, tuple[str, float, float] | None]:
    """Where a map's coordinates live, for comparing places across maps.

    Returns ``(key, anchor)``. A map whose ``map.json`` projection records a CRS and the origin's easting
    and northing (geodetic sources, and local frames anchored by a projector file or by their nodes'
    lat/lon) is in the shared key ``"geodetic"`` with ``anchor = (crs, easting_m, northing_m)``: its
    absolute position is ``(x + easting, y + northing)`` in ``crs``. Any other map is compared only with
    maps of the same declared frame identity (``frame``, e.g. ``av2/PIT_city`` or ``local/<frame_id>``).
    """
    pr = meta.projection
    if pr.crs and pr.origin_easting_m is not None and pr.origin_northing_m is not None:
        return "geodetic", (str(pr.crs), float(pr.origin_easting_m), float(pr.origin_northing_m))
    return f"frame:{meta.frame}", None


def same_place_groups(dataset_dir: str, map_ids: list[str]) -> list[list[str]]:
    """Pairs of global intersection ids of *different* maps whose polygons overlap in a common frame.

    The same physical intersection can appear under several map ids: the cropped per-log maps of an AV2
    city, or two versions of one Lanelet2 map. Splitting them apart would leak a test place into
    training. Maps are compared in a common CRS when their ``map.json`` records a geodetic anchor
    (:func:`place_frame`; geodetic maps in different UTM zones are reprojected with pyproj into the zone of
    the first), else by their declared frame identity, never by file name.
    """
    from pathlib import Path

    import pyproj
    import shapely

    from rotr_data.canonical.store import polylines_to_numpy, read_map

    by_frame: dict[str, list[tuple[str, Any]]] = {}
    common_crs: str | None = None
    for mid in sorted(set(map_ids)):
        d = Path(dataset_dir) / "canonical" / "maps" / mid
        if not (d / "map.json").exists():
            continue
        vm = read_map(d)
        key, anchor = place_frame(vm.meta)
        pts, off = polylines_to_numpy(vm.intersections.column("polygon"), 2)
        pts = np.asarray(pts, dtype=np.float64)
        if anchor is not None and len(pts):
            crs, e0, n0 = anchor
            pts = pts + np.array([e0, n0])
            if common_crs is None:
                common_crs = crs
            if crs != common_crs:
                tf = pyproj.Transformer.from_crs(crs, common_crs, always_xy=True)
                x, y = tf.transform(pts[:, 0], pts[:, 1])
                pts = np.stack([np.asarray(x), np.asarray(y)], 1)
        for k, iid in enumerate(vm.intersections.column("intersection_id").to_pylist()):
            poly = shapely.make_valid(shapely.Polygon(pts[off[k]:off[k + 1]]))
            by_frame.setdefault(key, []).append((f"{mid}/{iid}", poly))
    groups: list[list[str]] = []
    for items in by_frame.values():
        maps = {gid.rsplit("/", 1)[0] for gid, _ in items}
        if len(items) < 2 or len(maps) < 2:
            continue
        tree = shapely.STRtree([p for _, p in items])
        a_idx, b_idx = tree.query([p for _, p in items], predicate="intersects")
        for a_, b_ in zip(a_idx.tolist(), b_idx.tolist()):
            ga, gb = items[a_][0], items[b_][0]
            if a_ < b_ and ga.rsplit("/", 1)[0] != gb.rsplit("/", 1)[0]:
                groups.append([ga, gb])
    return groups


def intersection_strata(root: Any, events: pa.Table, keys: tuple[str, ...]) -> dict[str, str]:
    """Stratum key per global intersection id: its control type (from the canonical intersections table)
    and/or its events' licence tag (the source network), joined by ``|``."""
    import pyarrow.parquet as pq

    control: dict[str, str] = {}
    if "control" in keys:
        for mid in sorted(pc.unique(events.column("map_id")).to_pylist()):
            p = root / "canonical" / "maps" / mid / "intersections.parquet"
            if p.exists():
                t = pq.read_table(p, columns=["intersection_id", "control"])
                for iid, c in zip(t.column("intersection_id").to_pylist(), t.column("control").to_pylist()):
                    control[f"{mid}/{iid}"] = str(c)
    source: dict[str, str] = {}
    if "source" in keys:
        # The licence of each intersection's first event (in table order), from one ordered aggregation.
        first = events.select(["intersection_id", "licence"]).group_by("intersection_id", use_threads=False) \
            .aggregate([("licence", "first")])
        source = {str(i): str(lic) for i, lic in zip(first.column("intersection_id").to_pylist(),
                                                     first.column("licence_first").to_pylist())}
    out = {}
    for iid in pc.unique(events.column("intersection_id")).to_pylist():
        parts = [control.get(iid, "unknown") if k == "control" else source.get(iid, "") for k in keys]
        out[iid] = "|".join(parts)
    return out


def run_split(dataset_dir: str, cfg: SplitConfig, event_files: list[str], *,
              registry_path: str | None = None) -> dict[str, Any]:
    """Cap, split and write ``DIR/events.parquet``, ``DIR/splits/registry.parquet`` and ``report.json``.

    ``event_files`` are the per-log files of the events stage (relative to DIR), in sorted log order.
    An existing registry (``registry_path``, default ``DIR/splits/registry.parquet``) is reused.
    """
    from pathlib import Path

    from rotr_data.canonical.io import read_table, sha256_file, write_json, write_table
    from rotr_data.stages.events import EVENTS

    root = Path(dataset_dir)
    parts = [read_table(EVENTS, root / f) for f in event_files]
    events = pa.concat_tables(parts) if parts else EVENTS.schema.empty_table()
    capped_events, n_capped = cap_events(events, cfg)
    reg_file = Path(registry_path) if registry_path else root / "splits" / "registry.parquet"
    registry: dict[str, str] = {}
    if reg_file.exists():
        reg = read_table(REGISTRY, reg_file)
        registry = dict(zip(reg.column("intersection_id").to_pylist(), reg.column("split").to_pylist()))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        same = same_place_groups(dataset_dir, pc.unique(capped_events.column("map_id")).to_pylist())
        strata = intersection_strata(root, capped_events, cfg.stratify_by) if cfg.stratify_by else None
        res = assign_splits(capped_events, cfg, registry, same_place=same, stratum_of=strata,
                            registry_path=str(reg_file), dataset_dir=str(dataset_dir))
    res.report["same_place_pairs"] = len(same)
    res.report["capped"] = n_capped
    res.report["config"] = cfg.to_json()
    out_events = root / "events.parquet"
    rows = write_table(EVENTS, res.events, out_events)
    reg_tab = pa.table({"intersection_id": list(res.registry), "split": list(res.registry.values())})
    write_table(REGISTRY, reg_tab, root / "splits" / "registry.parquet")
    write_json(root / "splits" / "report.json", res.report)
    return {
        "events": {"path": "events.parquet", "rows": rows, "sha256": sha256_file(out_events)},
        "registry": {"path": "splits/registry.parquet", "rows": reg_tab.num_rows,
                     "sha256": sha256_file(root / "splits" / "registry.parquet")},
        "report": res.report,
        "warnings": [str(w.message) for w in caught],
    }


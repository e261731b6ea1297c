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
import shlex
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.columnar import segment_rank, sorted_codes
from rotr_data.errors import ConfigError
from rotr_data.splitting.config import SPLITS, SplitConfig
from rotr_data.splitting.subset import best_subset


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


def _unit_sizes(counts: dict[str, int], unit_of: dict[str, int], n_units: int,
                registry: dict[str, str]) -> tuple[np.ndarray, list[str | None]]:
    """Events per unit, and the split each unit is fixed to by the registry (None: free)."""
    unit_size = np.zeros(n_units, dtype=np.int64)
    unit_fixed: list[str | None] = [None] * n_units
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
    return unit_size, unit_fixed


def _split_stratum(cfg: SplitConfig, units: list[str], unit_size: np.ndarray, unit_fixed: list[str | None],
                   unit_split: list[str], members: np.ndarray, stratum: str, *, fresh_proper: bool,
                   single: bool) -> list[dict[str, Any]]:
    """Assign the free units of one stratum (``members``) to test, then val, in ``unit_split``; returns how
    each subset-sum was solved (:func:`best_subset`'s info). ``single``: the only stratum."""
    runs: list[dict[str, Any]] = []
    n_s = int(unit_size[members].sum())
    fixed_s = {sp: int(sum(unit_size[u] for u in members if unit_fixed[u] == sp)) for sp in SPLITS}
    free = np.array([u for u in members if unit_fixed[u] is None], dtype=np.int64)
    order_key = _hash_uniform(cfg.seed, [units[u] for u in free])
    seeded = np.argsort(order_key, kind="stable")
    test_target = round(cfg.test_fraction * n_s) - fixed_s["test"]
    proper = fresh_proper and (single or len(free) >= 3)
    chosen = np.zeros(0, int)
    if len(free):
        how: dict[str, Any] = {}
        chosen = free[best_subset(unit_size[free], test_target, order=seeded, proper=proper, info=how)]
        runs.append({"split": "test", "stratum": stratum, **how})
    for u in chosen:
        unit_split[u] = "test"
    if cfg.val_fraction > 0:
        rest = np.array([u for u in free if unit_split[u] == "train"], dtype=np.int64)
        val_target = round(cfg.val_fraction * n_s) - fixed_s["val"]
        vk = _hash_uniform(cfg.seed + 1, [units[u] for u in rest])
        vproper = not single and fresh_proper and len(rest) >= 3
        vhow: dict[str, Any] = {}
        vchosen = rest[best_subset(unit_size[rest], val_target, order=np.argsort(vk, kind="stable"),
                                   proper=vproper, info=vhow)]
        runs.append({"split": "val", "stratum": stratum, **vhow})
        for u in vchosen:
            unit_split[u] = "val"
    return runs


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
    unit_size, unit_fixed = _unit_sizes(counts, unit_of, len(units), registry)
    fixed_count = {s: int(sum(unit_size[u] for u in range(len(units)) if unit_fixed[u] == s)) for s in SPLITS}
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
        subset_runs += _split_stratum(cfg, units, unit_size, unit_fixed, unit_split, members, stratum,
                                      fresh_proper=fresh_proper, single=len(strata) == 1)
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

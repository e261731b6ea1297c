"""How well the t0 traffic-light state reaches the model: decode D along each target's true path.

For every event with a ``tl_state`` (events.parquet), the t0 frame's light bits of its shard row are read along
the target's true path through the junction (``rotr_data.raster.spec.light_probe_path``: t0 position -> valid
future positions, extended to 25 m along the last direction for targets that stop or wait) and the most
frequent light colour there (``light_along_path``) is compared with ``tl_state``.

    python bench/bench_light.py DIR [--split test]            # the shards of DIR as built
    python bench/bench_light.py DIR --variants                # also re-render in memory: lane polygons (the old
                                                              # encoding) and centre strips of several widths
    python bench/bench_light.py --smoke --data DIR            # seconds: every split and variant of the tiny world
                                                              # (built when DIR is not given)

Events count when their own intersection (``intersection_id``, the nearest at t0, from the map) is signalized,
its centre lies inside the raster and not behind the target (a moving target that has left it takes the light
of the next junction along its lane, usually outside the raster); the first line reports every event with a
tl_state, for reference. A stationary target's box axis is oriented towards its intersection.
Prints, per variant, the share of events whose decoded colour equals tl_state, overall and per state.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np
import smoke

RULE = ["first"]


def decode_event(layer_t0: np.ndarray, future_xy: np.ndarray, future_valid: np.ndarray, t0_vel: np.ndarray,
                 extent_m: float, rule: str = "first", toward: np.ndarray | None = None) -> str:
    """The light colour read along the event's path (``LIGHT_CODES`` name). ``toward`` (2,) raster m: the
    event's intersection, which orients the box axis of a stationary target (the axis has no sign)."""
    from rotr_data.raster.spec import (
        DYN_LIGHT_MASK,
        DYN_LIGHT_SHIFT,
        DYN_TARGET_SHIFT,
        LIGHT_CODES,
        box_axis,
        light_along_path,
        light_probe_path,
    )

    light = (layer_t0 >> DYN_LIGHT_SHIFT) & DYN_LIGHT_MASK
    axis = box_axis(((layer_t0 >> DYN_TARGET_SHIFT) & 1).astype(bool))
    if axis is not None and toward is not None and float(axis @ toward) < 0:
        axis = -axis
    path = light_probe_path(future_xy, future_valid, t0_vel, axis)
    return LIGHT_CODES[light_along_path(light, path, extent_m, rule=rule)]


def heading_dir(future_xy: np.ndarray, future_valid: np.ndarray, t0_vel: np.ndarray) -> np.ndarray | None:
    """Direction of travel (2,) at t0 from the velocity (>= 1 m/s) or the last valid position (>= 2 m); None for
    a stationary target."""
    if np.hypot(*t0_vel) >= 1.0:
        return np.asarray(t0_vel, np.float64)
    last = future_xy[np.flatnonzero(future_valid)[-1]] if future_valid.any() else np.zeros(2)
    return np.asarray(last, np.float64) if np.hypot(*last) >= 2.0 else None


def approaching(centre_raster: np.ndarray, direction: np.ndarray | None, extent_m: float) -> bool:
    """The event's intersection centre lies inside the raster and not behind the target."""
    if not (np.abs(centre_raster) < extent_m / 2).all():
        return False
    return direction is None or float(centre_raster @ direction) > 0


def signalized(dataset: Path) -> dict[str, np.ndarray]:
    """Global id (map_id/intersection_id) -> centroid (2,) map m of the signalized intersections of DIR."""
    import pyarrow.parquet as pq

    out: dict[str, np.ndarray] = {}
    for f in sorted((dataset / "canonical" / "maps").glob("*/intersections.parquet")):
        t = pq.read_table(f, columns=["intersection_id", "control", "centroid_x_m", "centroid_y_m"])
        for i, c, x, y in zip(*(t.column(k).to_pylist() for k in t.column_names)):
            if c == "signalized":
                out[f"{f.parent.name}/{i}"] = np.array([x, y])
    return out


def tl_events(dataset: Path, at_signal: bool = True) -> dict[str, tuple[str, np.ndarray | None]]:
    """event_id -> (tl_state, centroid of its intersection or None) of the events with a tl_state;
    ``at_signal``: only events whose own intersection (the nearest at t0, the one the event is mined for) is
    signalized."""
    from rotr_data.canonical.io import read_table
    from rotr_data.mining.schema import EVENTS

    ev = read_table(EVENTS, dataset / "events.parquet")
    sig = signalized(dataset)
    return {e: (s, sig.get(i)) for e, s, i in zip(ev.column("event_id").to_pylist(), ev.column("tl_state").to_pylist(),
                                                 ev.column("intersection_id").to_pylist())
            if s in ("go", "yield", "stop") and (i in sig or not at_signal)}


def to_raster_frame(map_from_raster: np.ndarray, xy: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(np.asarray(map_from_raster, np.float64))
    return (inv @ np.r_[xy, 1.0])[:2]


def keep_event(c_map: np.ndarray | None, m2r: np.ndarray, fut: np.ndarray, val: np.ndarray, vel: np.ndarray,
               extent_m: float, at_signal: bool) -> tuple[bool, np.ndarray | None]:
    if c_map is None:
        return (not at_signal), None
    c = to_raster_frame(m2r, c_map)
    return (approaching(c, heading_dir(fut, val, vel), extent_m) or not at_signal), c


def from_shards(dataset: Path, split: str, at_signal: bool = True) -> list[tuple[str, str]]:
    """(tl_state, decoded) per counted event of the split (module docstring), from the built shards."""
    from rotr_data.loaders import ShardSet
    from rotr_data.shards import read_dataset_info

    if split not in read_dataset_info(dataset).shards:
        return []
    states = tl_events(dataset, at_signal)
    ss = ShardSet(dataset, split, normalize=False)
    out = []
    for i in range(len(ss)):
        s = ss.sample(i)
        hit = states.get(str(s["event_id"]))
        if hit is None:
            continue
        ok, c = keep_event(hit[1], s["map_from_raster"], s["future_xy"], s["future_valid"], s["t0_vel"],
                           ss.info.extent_m, at_signal)
        if ok:
            out.append((hit[0], decode_event(s["layers"][-1], s["future_xy"], s["future_valid"], s["t0_vel"],
                                             ss.info.extent_m, RULE[0], c)))
    return out


def from_render(dataset: Path, split: str, cfg_kw: dict, at_signal: bool = True) -> list[tuple[str, str]]:
    """The same, re-rendering the split's events in memory with a modified raster config."""

    import pyarrow as pa
    import pyarrow.compute as pc

    from rotr_data.canonical.io import read_table
    from rotr_data.canonical.store import read_log, read_map
    from rotr_data.manifest import read_manifest
    from rotr_data.mining.schema import EVENTS
    from rotr_data.raster.render import LogRasterizer
    from rotr_data.raster.spec import RasterConfig

    man = read_manifest(dataset).stages
    ecfg = man.events.config
    cfg = RasterConfig.from_dict({**man.rasterize.config.to_json(), **cfg_kw})  # strict model: re-validated
    keep = tl_events(dataset, at_signal)
    ev = read_table(EVENTS, dataset / "events.parquet")
    ev = ev.filter(pc.and_(pc.equal(ev.column("split"), split),
                           pc.is_in(ev.column("event_id"), value_set=pa.array(sorted(keep)))))
    out = []
    for lg in sorted(set(ev.column("log_id").to_pylist())):
        sub = ev.filter(pc.equal(ev.column("log_id"), lg))
        log = read_log(dataset / "canonical" / "logs" / lg)
        vmap = read_map(dataset / "canonical" / "maps" / log.meta.map_id)
        ras = LogRasterizer(log, vmap, sub, ecfg, cfg)
        ids = sub.column("event_id").to_pylist()
        for i in range(len(ras)):
            r = ras.render(i)
            st, cm = keep[ids[i]]
            ok, c = keep_event(cm, r.map_from_raster, r.future_xy, r.future_valid, r.t0_vel, cfg.extent_m, at_signal)
            if ok:
                out.append((st, decode_event(r.layers[-1], r.future_xy, r.future_valid, r.t0_vel, cfg.extent_m,
                                             RULE[0], c)))
    return out


def report(name: str, pairs: list[tuple[str, str]]) -> float:
    ok = [a == b for a, b in pairs]
    share = float(np.mean(ok)) if ok else float("nan")
    per = []
    for st in ("go", "yield", "stop"):
        sel = [b for a, b in pairs if a == st]
        if sel:
            c = Counter(sel)
            per.append(f"{st} {c[st] / len(sel):.1%} of {len(sel)} (read as: "
                       + ", ".join(f"{k} {v}" for k, v in c.most_common()) + ")")
    print(f"{name:45s} readable {share:.1%} of {len(pairs)} events; " + "; ".join(per), flush=True)
    return share


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path, nargs="?", default=None, help="a built dataset (or --data DIR)")
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--split", default="test", help="train, val, test or all")
    ap.add_argument("--variants", action="store_true", help="Also re-render with other light encodings.")
    ap.add_argument("--rule", choices=["first", "majority"], default="first",
                    help="Reading rule along the path (rotr_data.raster.spec.light_along_path).")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.dataset and a.data and a.dataset != a.data:
        ap.error("give the dataset once: DATASET or --data DIR")
    a.dataset = smoke.dataset(a.dataset or a.data, a.smoke, "DATASET (or --data DIR)")
    if a.smoke:  # the tiny world is small enough for every split and every variant
        a.split, a.variants = "all", True
    RULE[0] = a.rule
    t = time.perf_counter()
    splits = ("train", "val", "test") if a.split == "all" else (a.split,)
    report("shards as built, every event with tl_state", [x for sp in splits for x in from_shards(a.dataset, sp,
                                                                                                   False)])
    report("shards as built", [x for sp in splits for x in from_shards(a.dataset, sp)])
    if a.variants:
        R, P, E = ({"light_order": "restrictive_on_top"}, {"light_order": "permissive_on_top"},
                   {"light_order": "entry_on_top"})
        for name, kw in (("lane polygons, restrictive on top (old)", {"light_mask": "lane", **R}),
                         ("lane polygons, permissive on top", {"light_mask": "lane", **P}),
                         ("strips 2 m, restrictive on top", {"light_mask": "strip", "light_entry_m": 0.0, **R}),
                         ("strips 2 m, permissive on top", {"light_mask": "strip", "light_entry_m": 0.0, **P}),
                         ("strips 2 m, entry on top", {"light_mask": "strip", "light_entry_m": 0.0, **E}),
                         ("strips 2 m, permissive, 3 m entry stubs", {"light_mask": "strip", "light_entry_m": 3.0,
                                                                     **P}),
                         ("strips 2 m, permissive, 5 m entry stubs", {"light_mask": "strip", "light_entry_m": 5.0,
                                                                     **P}),
                         ("strips 2 m, restrictive, 3 m entry stubs", {"light_mask": "strip", "light_entry_m": 3.0,
                                                                      **R}),
                         ("strips 1.5 m, permissive, 3 m entry stubs", {"light_mask": "strip",
                                                                       "light_strip_m": 1.5, "light_entry_m": 3.0,
                                                                       **P})):
            report(name, [x for sp in splits for x in from_render(a.dataset, sp, kw)])
    print(f"({time.perf_counter() - t:.0f} s)")


if __name__ == "__main__":
    main()

"""Dataset statistics report (``rotr-data stats DIR``).

Reads only persisted tables: ``events.parquet``, ``events/funnel.json``, ``splits/report.json``, the per-log
``track_summary.parquet`` and ``log.json`` files written at ingest, and the canonical maps (for the map of
the split and the gallery's drawings). Never re-reads raw logs.

Writes ``DIR/stats/stats.json`` (keys in docs/events-and-splits.md), ``report.md`` with PNG plots beside it, and
``report.html``: one self-contained file (every image embedded as a ``data:`` URI, no script, no external
resource) that holds every table of ``report.md``, the warnings, the plots, the map of the split and a
gallery of test events. Both reports are byte-identical for the same dataset.

``tracks_over_3s``: the paper compares datasets by the number of tracks observed continuously for more
than 3 s. We report it twice: ``tracks_over_3s`` counts every vehicle track of the canonical logs whose
longest continuous run exceeds 3 s; ``tracks_over_3s.<split>`` counts the distinct target tracks of that
split's events that satisfy the same condition (in the paper's row this equals its train events).

Histograms use bins fitted to the data of all splits together (so the splits stay comparable and the
train/test divergence is defined): from the 0.1 % to the 99.9 % quantile, widened to whole bins of the
column's width (doubled until there are at most ``MAX_BINS``); the few values outside are counted into the
end bins and reported as ``clipped``.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.enums import VEHICLE_CLASSES
from rotr_data.canonical.io import read_json, read_table, write_json
from rotr_data.canonical.store import list_logs, list_maps, read_log_meta
from rotr_data.canonical.tables import TRACK_SUMMARY
from rotr_data.errors import InputError
from rotr_data.manifest import Manifest, has_manifest, read_manifest
from rotr_data.mining.schema import EVENTS, MANEUVERS, REJECT_REASONS
from rotr_data.reporting.behaviour import behaviour_figures, check_targets

STATS_VERSION = 2
SPLIT_ORDER = ("train", "val", "test")
TL_STATES = ("go", "yield", "stop", "unknown", "")
HIST_COLUMNS: dict[str, tuple[float, float | None]] = {
    "speed_mps": (0.5, 0.0),
    "accel_lon_mps2": (0.25, None),
    "accel_mps2": (0.25, 0.0),
    "distance_m": (1.0, 0.0),
    "n_agents": (1.0, 0.0),
}
"""Histogrammed event columns: (bin width in the column's unit, lowest possible value or None)."""
MAX_BINS = 60
WARN_INTERSECTION_SHARE = 0.10
"""An intersection holding more than this share of a split's events is flagged."""
WARN_JS = 0.10
"""A train/test Jensen-Shannon divergence above this is flagged."""


def _js_divergence(p: np.ndarray, q: np.ndarray) -> float:
    """Jensen-Shannon divergence (base 2, in [0, 1]) of two count vectors."""
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.sum() == 0 or q.sum() == 0:
        return float("nan")
    p, q = p / p.sum(), q / q.sum()
    m = 0.5 * (p + q)

    def kl(a: np.ndarray, b: np.ndarray) -> float:
        nz = a > 0
        return float((a[nz] * np.log2(a[nz] / b[nz])).sum())

    return 0.5 * kl(p, m) + 0.5 * kl(q, m)


def fit_bins(values: np.ndarray, width: float, floor: float | None) -> np.ndarray:
    """Bin edges covering the 0.1 %–99.9 % quantiles of ``values`` in whole bins of ``width`` (see module doc)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        lo = 0.0 if floor is None else floor
        return np.array([lo, lo + width])
    lo_q, hi_q = np.quantile(v, [0.001, 0.999])
    while True:
        lo = np.floor(lo_q / width) * width
        if floor is not None:
            lo = max(lo, floor)
        hi = (np.floor(hi_q / width) + 1) * width
        n = round((hi - lo) / width)
        if n <= MAX_BINS:
            break
        width *= 2
    return lo + width * np.arange(n + 1)


@dataclass
class _Inputs:
    events: pa.Table
    summaries: pa.Table
    log_hours: dict[str, float]
    log_frames: dict[str, int]
    funnel: dict[str, int]
    cap: int | None
    n_maps: int
    raster: dict[str, Any]
    """The rasterize stage's per-split summary (outside-grid shares, light states), or {} before it ran."""
    window_s: float = 7.5
    split_config: dict[str, Any] = field(default_factory=dict)
    recipe: str = ""


def _load(dataset_dir: Path) -> _Inputs:
    ev_path = dataset_dir / "events.parquet"
    if not ev_path.exists():
        raise InputError(f"{dataset_dir}: no events.parquet (run `rotr-data build` or the events and split stages)")
    events = read_table(EVENTS, ev_path)
    canonical = dataset_dir / "canonical"
    sums, hours, frames = [], {}, {}
    manifest = read_manifest(dataset_dir) if has_manifest(dataset_dir) else None
    stages = (manifest or Manifest()).stages
    ingested = stages.ingest.logs if manifest and stages.ingest else None
    log_dirs = ([canonical / "logs" / str(lg.log_id) for lg in ingested] if ingested is not None
                else list_logs(canonical))
    for d in log_dirs:
        meta = read_log_meta(d)
        hours[meta.log_id] = (meta.t_end_ns - meta.t_start_ns) / 3.6e12
        frames[meta.log_id] = int(meta.row_counts.get("frames", 0))
        p = d / "track_summary.parquet"
        if p.exists():
            sums.append(read_table(TRACK_SUMMARY, p))
    summaries = pa.concat_tables(sums) if sums else TRACK_SUMMARY.schema.empty_table()
    funnel_path = dataset_dir / "events" / "funnel.json"
    funnel = read_json(funnel_path)["total"] if funnel_path.exists() else {}
    report_path = dataset_dir / "splits" / "report.json"
    cap, split_config = None, {}
    if report_path.exists():
        rep = read_json(report_path)
        split_config = rep.get("config", {})
        cap = split_config.get("cap")
        funnel = {**funnel, "capped": rep.get("capped", 0)}
    n_maps = len(stages.ingest.maps) if stages.ingest and ingested is not None else len(list_maps(canonical))
    raster = stages.rasterize.splits if stages.rasterize else {}
    ev_cfg = stages.events.config if stages.events else None
    window_s = float(ev_cfg.window_s if ev_cfg else 7.5)
    return _Inputs(events, summaries, hours, frames, funnel, cap, n_maps, raster, window_s, split_config,
                   str(manifest.recipe.name or "") if manifest else "")


def _codes(table: pa.Table, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(distinct values as str (K,), code per row (N,) int64) of a string column, via Arrow's dictionary
    encoding (no per-row Python objects)."""
    enc = pc.dictionary_encode(table.column(name).combine_chunks())
    values = np.asarray(enc.dictionary.to_pylist(), dtype=object).astype(str)
    return values, np.asarray(enc.indices.fill_null(-1)).astype(np.int64)


def _str_col(table: pa.Table, name: str) -> np.ndarray:
    values, codes = _codes(table, name)
    return values[codes] if len(values) else np.zeros(len(codes), dtype=str)


def _paper_table(inp: _Inputs, split: np.ndarray, inter: np.ndarray, splits: list[str]) -> dict[str, Any]:
    """The paper's comparison row: events, intersections, vehicles and tracks over 3 s per split, and size."""
    ev = inp.events
    logs = _str_col(ev, "log_id")
    track = _str_col(ev, "track_id")
    table: dict[str, Any] = {}
    for s in splits:
        m = split == s
        table[f"events.{s}"] = int(m.sum())
        table[f"intersections.{s}"] = len(np.unique(inter[m]))
    summ = inp.summaries
    s_cls = _str_col(summ, "object_class")
    s_key = np.char.add(np.char.add(_str_col(summ, "log_id"), "|"), _str_col(summ, "track_id"))
    s_run = summ.column("longest_run_s").to_numpy()
    is_veh = np.isin(s_cls, list(VEHICLE_CLASSES))
    table["unique_vehicles"] = int(is_veh.sum())
    table["tracks_over_3s"] = int((is_veh & (s_run > 3.0)).sum())
    # Each split's tracks looked up in the sorted summary keys (a sorted join, no dict over tracks).
    by_key = np.argsort(s_key, kind="stable")
    sorted_keys, sorted_run = s_key[by_key], s_run[by_key]
    ev_key = np.char.add(np.char.add(logs, "|"), track)
    for s in splits:
        keys = np.unique(ev_key[split == s])
        table[f"unique_vehicles.{s}"] = len(keys)
        if len(sorted_keys):
            pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
            # (log, track) is unique in the summary, so a hit is that track's row.
            over = (sorted_keys[pos] == keys) & (sorted_run[pos] > 3.0)
        else:
            over = np.zeros(len(keys), bool)
        table[f"tracks_over_3s.{s}"] = int(over.sum())
    table["hours"] = float(sum(inp.log_hours.values()))
    table["frames"] = int(sum(inp.log_frames.values()))
    table["logs"] = len(inp.log_hours)
    table["maps"] = inp.n_maps
    return table


def _distributions(ev: pa.Table, split: np.ndarray, inter: np.ndarray, splits: list[str]) -> dict[str, Any]:
    """Per split: events per intersection, maneuvers, light states and the histograms of :data:`HIST_COLUMNS`."""
    values = {col: ev.column(col).to_numpy(zero_copy_only=False).astype(np.float64) for col in HIST_COLUMNS}
    bins = {col: fit_bins(values[col], *HIST_COLUMNS[col]) for col in HIST_COLUMNS}
    man_all = _str_col(ev, "maneuver")
    tl_all = _str_col(ev, "tl_state")
    dists: dict[str, Any] = {}
    for s in splits:
        m = split == s
        d: dict[str, Any] = {}
        iu, ic = np.unique(inter[m], return_counts=True)
        d["events_per_intersection"] = {k: int(v) for k, v in zip(iu, ic)}
        d["maneuver"] = {k: int((man_all[m] == k).sum()) for k in MANEUVERS}
        d["tl_state"] = {(k or "none"): int((tl_all[m] == k).sum()) for k in TL_STATES}
        for col, edges in bins.items():
            v = values[col][m]
            v = v[np.isfinite(v)]
            counts, _ = np.histogram(np.clip(v, edges[0], edges[-1] - 1e-9), bins=edges)
            d[col] = {"bin_edges": edges.tolist(), "counts": counts.tolist(),
                      "clipped": int(((v < edges[0]) | (v >= edges[-1])).sum()),
                      "unknown": int(m.sum() - len(v)),
                      "mean": float(v.mean()) if len(v) else None,
                      "p50": float(np.median(v)) if len(v) else None}
        dists[s] = d
    return dists


def _shift(dists: dict[str, Any]) -> dict[str, float]:
    """Train/test Jensen-Shannon divergence of each distribution (empty without both splits)."""
    shift: dict[str, float] = {}
    if "train" in dists and "test" in dists:
        a, b = dists["train"], dists["test"]
        for key in ("maneuver", "tl_state"):
            shift[key] = _js_divergence(np.array(list(a[key].values())), np.array(list(b[key].values())))
        for col in HIST_COLUMNS:
            shift[col] = _js_divergence(np.array(a[col]["counts"]), np.array(b[col]["counts"]))
    return shift


def _coverage(inp: _Inputs, split: np.ndarray, inter: np.ndarray, splits: list[str]) -> dict[str, Any]:
    """Events per log and split, and per split its logs, log hours and distinct windows."""
    ev = inp.events
    t0 = ev.column("t0_ns").to_numpy()
    # Per log and split counts by integer codes: one bincount, not a string comparison per log.
    log_values, log_code = _codes(ev, "log_id")
    split_code = np.searchsorted(np.array(SPLIT_ORDER), split)
    split_code[~np.isin(split, SPLIT_ORDER)] = len(SPLIT_ORDER)
    grid = np.bincount(log_code * (len(SPLIT_ORDER) + 1) + split_code,
                       minlength=len(log_values) * (len(SPLIT_ORDER) + 1)).reshape(len(log_values), -1)
    row_of = {lg: i for i, lg in enumerate(log_values.tolist())}
    per_log = []
    for lg in sorted(inp.log_hours):
        c = grid[row_of[lg]] if lg in row_of else np.zeros(len(SPLIT_ORDER) + 1, dtype=np.int64)
        per_log.append({"log_id": lg, "hours": inp.log_hours[lg], "frames": inp.log_frames.get(lg, 0),
                        "events": int(c.sum()),
                        **{f"events.{s}": int(c[SPLIT_ORDER.index(s)]) for s in splits}})
    per_split = {}
    for s in splits:
        m = split == s
        slogs = [lg for lg in log_values.tolist() if grid[row_of[lg], SPLIT_ORDER.index(s)]]
        # Distinct (log, t0) windows, on integers.
        n_windows = len(np.unique(np.stack([log_code[m], t0[m]], axis=1), axis=0)) if m.any() else 0
        per_split[s] = {"events": int(m.sum()), "intersections": len(np.unique(inter[m])), "logs": len(slogs),
                        "log_hours": float(sum(inp.log_hours.get(lg, 0.0) for lg in slogs)),
                        "windows": n_windows, "window_hours": n_windows * inp.window_s / 3600.0}
    return {"per_log": per_log, "per_split": per_split, "window_s": inp.window_s}


def _funnel(inp: _Inputs) -> dict[str, Any]:
    """The candidate funnel in the documented order; reasons beyond it under ``other_rejections``."""
    funnel: dict[str, Any] = {"candidates": int(inp.funnel.get("candidates", 0)),
                              **{r: int(inp.funnel.get(r, 0)) for r in REJECT_REASONS},
                              "accepted_before_cap": int(inp.funnel.get("accepted", 0)),
                              "events": int(inp.events.num_rows)}
    extra = {k: int(v) for k, v in sorted(inp.funnel.items())
             if k not in funnel and k not in ("accepted", "candidates")}
    if extra:  # e.g. not_selected_one_per_window: reasons beyond the documented chain are kept, not dropped
        funnel["other_rejections"] = extra
    return funnel


def compute_stats(inp: _Inputs) -> dict[str, Any]:
    ev = inp.events
    split = _str_col(ev, "split")
    inter = _str_col(ev, "intersection_id")
    splits = [s for s in SPLIT_ORDER if (split == s).any() or s != "val"]
    dists = _distributions(ev, split, inter, splits)
    shift = _shift(dists)
    stats = {
        "stats_version": STATS_VERSION,
        "recipe": inp.recipe,
        "paper_table": _paper_table(inp, split, inter, splits),
        "cap": inp.cap,
        "distributions": dists,
        "shift_js_divergence": {k: (None if np.isnan(v) else v) for k, v in shift.items()},
        "funnel": _funnel(inp),
        "coverage": _coverage(inp, split, inter, splits),
        "outside_grid_share": {s: v.get("outside_grid", {}) for s, v in sorted(inp.raster.items())},
        "raster_light_signals": {s: v.get("light_frame_signals", {}) for s, v in sorted(inp.raster.items())},
        "raster_bytes_per_event": {s: v.get("disk_bytes_per_event") for s, v in sorted(inp.raster.items())},
    }
    stats["warnings"] = dataset_warnings(stats, inp.split_config)
    return stats


def dataset_warnings(stats: dict[str, Any], split_config: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """What a user should know before training: ``{"kind", "message", ...}`` per finding.

    Kinds: ``dominant_intersection`` (one intersection holds more than 10 % of a split's events),
    ``shift`` (train/test Jensen-Shannon divergence above 0.1), ``empty_val`` (no validation split).
    """
    out: list[dict[str, Any]] = []
    for s, d in stats["distributions"].items():
        per = d["events_per_intersection"]
        total = sum(per.values())
        for iid, n in sorted(per.items(), key=lambda kv: (-kv[1], kv[0])):
            share = n / total if total else 0.0
            if share > WARN_INTERSECTION_SHARE:
                out.append({"kind": "dominant_intersection", "split": s, "intersection_id": iid, "events": n,
                            "share": share,
                            "message": f"intersection {iid} holds {n:,} of {total:,} {s} events ({share:.1%} > "
                                       f"{WARN_INTERSECTION_SHARE:.0%})"})
    for key, v in stats["shift_js_divergence"].items():
        if v is not None and v > WARN_JS:
            out.append({"kind": "shift", "distribution": key, "js": v,
                        "message": f"train/test shift of {key}: Jensen-Shannon divergence {v:.3f} > {WARN_JS}"})
    if stats["paper_table"].get("events.val", 0) == 0:
        frac = (split_config or {}).get("val_fraction", 0.0)
        out.append({"kind": "empty_val", "split": "val",
                    "message": f"the validation split is empty (val_fraction {frac}); model selection would use "
                               "the test split: rebuild with --val-fraction 0.1"})
    return out


def _paper_row(t: dict[str, Any]) -> tuple[list[str], list[str]]:
    cols = ["events.train", "events.test", "intersections.train", "intersections.test", "unique_vehicles",
            "tracks_over_3s", "hours", "frames", "logs", "maps"]
    if "events.val" in t:
        cols.insert(1, "events.val")
    vals = [f"{t[c]:.2f}" if isinstance(t[c], float) else f"{t[c]:,}" for c in cols]
    return cols, vals


def report_tables(stats: dict[str, Any]) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """Every table of the reports as ``(anchor, title, header, rows)``; ``report.md`` and ``report.html`` both
    render exactly these, so neither can drop one."""
    tables = []
    cols, vals = _paper_row(stats["paper_table"])
    tables.append(("paper", "Dataset table (paper layout)", cols, [vals]))
    f = stats["funnel"]
    cand = max(f["candidates"], 1)
    rows = [[k, f"{v:,}", f"{v / cand:.1%}"] for k, v in f.items() if not isinstance(v, dict)]
    rows += [[k, f"{v:,}", f"{v / cand:.1%}"] for k, v in f.get("other_rejections", {}).items()]
    tables.append(("funnel", "Event funnel", ["stage", "count", "share of candidates"], rows))
    per_split = stats["coverage"]["per_split"]
    tables.append(("coverage-splits", "Coverage per split",
                   ["split", "events", "intersections", "logs", "hours of those logs", "event windows",
                    "hours of event windows"],
                   [[s, f"{c['events']:,}", str(c["intersections"]), str(c["logs"]), f"{c['log_hours']:.2f}",
                     f"{c['windows']:,}", f"{c['window_hours']:.2f}"] for s, c in per_split.items()]))
    splits = list(per_split)
    tables.append(("coverage-logs", "Per-log coverage",
                   ["log", "hours", "frames", "events", *[f"events {s}" for s in splits]],
                   [[p["log_id"], f"{p['hours']:.3f}", f"{p['frames']:,}", f"{p['events']:,}",
                     *[f"{p.get(f'events.{s}', 0):,}" for s in splits]] for p in stats["coverage"]["per_log"]]))
    tables.append(("shift", "Train vs test shift (Jensen-Shannon divergence, base 2)",
                   ["distribution", "JS", f"> {WARN_JS}"],
                   [[k, "n/a" if v is None else f"{v:.4f}", "yes" if v is not None and v > WARN_JS else ""]
                    for k, v in stats["shift_js_divergence"].items()]))
    dists = stats["distributions"]
    for key, title in (("maneuver", "Maneuvers"), ("tl_state", "Traffic-light state of the target's lane")):
        labels = list(next(iter(dists.values()))[key]) if dists else []
        tables.append((key, f"{title} (events per split)", ["split", *labels],
                       [[s, *[f"{dists[s][key][k]:,}" for k in labels]] for s in dists]))
    og = stats["outside_grid_share"]
    if og:
        horizons = sorted({h for v in og.values() for h in v}, key=float)
        tables.append(("outside-grid", "Future steps outside the 64 x 64 output grid (share of valid steps)",
                       ["split", *[f"t0+{h} s" for h in horizons]],
                       [[s, *[f"{v.get(h, 0) or 0:.3f}" for h in horizons]] for s, v in og.items()]))
    ls = stats["raster_light_signals"]
    if ls:
        states = sorted({k for v in ls.values() for k in v})
        tables.append(("light-signals", "Traffic-light signals drawn in the rasters (history frames x signals; "
                       "unknown is counted, not drawn)", ["split", *states],
                       [[s, *[f"{v.get(k, 0):,}" for k in states]] for s, v in ls.items()]))
    bpe = {s: v for s, v in stats["raster_bytes_per_event"].items() if v is not None}
    if bpe:
        tables.append(("shard-bytes", "Shard bytes per event", ["split", "bytes"],
                       [[s, f"{v:,.0f}"] for s, v in bpe.items()]))
    beh = stats.get("behaviour")
    if beh and beh.get("checks"):
        def fmt(v: Any) -> str:
            return "—" if v is None else (f"{v:.3f}" if isinstance(v, float) else f"{v:,}")

        tables.append(("behaviour", "Behaviour near intersections (events before the cap; targets of the sample "
                       "city)", ["figure", "value", "sample-city target", "holds"],
                       [[c["figure"], fmt(c["value"]), c["target"], "yes" if c["holds"] else "no"]
                        for c in beh["checks"]]))
    return tables


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    esc = [[c.replace("|", "\\|") for c in r] for r in [header, *rows]]
    return ["| " + " | ".join(esc[0]) + " |", "|" + "---|" * len(header),
            *["| " + " | ".join(r) + " |" for r in esc[1:]]]


def write_report(dataset_dir: Path, *, gallery_per_group: int = 4, parallel: bool = False) -> dict[str, Any]:
    """Compute the statistics and write ``stats.json``, the plots, ``report.md`` and ``report.html``.

    ``gallery_per_group`` test events are drawn per maneuver and per light state (0: no gallery). With
    ``parallel`` the gallery is drawn in a second process while this one computes the statistics and draws
    the plots (the same files: the gallery reads the dataset, not the statistics).
    """
    from rotr_data.viz.report import draw_gallery  # local: it imports matplotlib, which is heavy

    dataset_dir = Path(dataset_dir)
    out = dataset_dir / "stats"
    out.mkdir(parents=True, exist_ok=True)
    with _side_process(parallel and gallery_per_group > 0) as side:
        later = None
        if side is not None:
            fut = side.submit(draw_gallery, dataset_dir, out, gallery_per_group)
            later = fut.result
        return _write_report(dataset_dir, out, gallery_per_group, later)


@contextmanager
def _side_process(wanted: bool) -> Iterator[Any]:
    """A one-process pool (forkserver where available, as the build's pool), or None when not wanted."""
    if not wanted:
        yield None
        return
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    with ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context(method)) as pool:
        yield pool


def _write_report(dataset_dir: Path, out: Path, gallery_per_group: int,
                  drawn_elsewhere: Callable[[], Any] | None) -> dict[str, Any]:
    """:func:`write_report` past the gallery's start (``drawn_elsewhere``: the gallery's result when another
    process draws it; None: drawn here)."""
    from rotr_data.viz.html import render_html  # local: the report modules import matplotlib, which is heavy
    from rotr_data.viz.report import report_figures  # local: it imports matplotlib, which is heavy

    stats = compute_stats(_load(dataset_dir))
    beh = behaviour_figures(dataset_dir, js=stats["shift_js_divergence"])
    beh["checks"] = [{"figure": k, "value": v, "target": t, "holds": ok} for k, v, t, ok in check_targets(beh)]
    stats["behaviour"] = beh
    write_json(out / "stats.json", stats)
    figures, gallery = report_figures(dataset_dir, stats, out, gallery_per_group=gallery_per_group,
                                      gallery=drawn_elsewhere)
    md = ["# Dataset statistics", ""]
    md += ["## Warnings", ""] + ([f"- {w['message']}" for w in stats["warnings"]] or ["None."]) + [""]
    for _anchor, title, header, rows in report_tables(stats):
        md += [f"## {title}", "", *_md_table(header, rows), ""]
    md += ["`tracks_over_3s` counts every vehicle track observed continuously for more than 3 s; per split it "
           "counts the split's distinct targets that satisfy it.", "", "## Plots", ""]
    md += [f"![{fig.title}]({fig.path.relative_to(out).as_posix()})\n\n{fig.caption}\n" for fig in figures]
    if gallery:
        md += ["## Gallery: test events", ""]
        for group in gallery:
            md += [f"### {group.title}", ""]
            md += [f"[![{t.event_id}]({t.path.relative_to(out).as_posix()})](#{t.event_id}) `{t.event_id}`"
                   for t in group.items] or ["No test events."]
            md.append("")
    (out / "report.md").write_text("\n".join(md) + "\n")
    (out / "report.html").write_text(render_html(dataset_dir, stats, report_tables(stats), figures, gallery))
    return stats

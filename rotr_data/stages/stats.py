"""Dataset statistics report (``rotr-data stats DIR``).

Reads only persisted tables: ``events.parquet``, ``events/funnel.json``, the per-log
``track_summary.parquet`` and ``log.json`` files written at ingest. Never re-reads raw logs.

Writes ``DIR/stats/stats.json`` (keys documented in the README), ``report.md`` and ``report.html``
with PNG plots beside them.

``tracks_over_3s``: the paper compares datasets by the number of tracks observed continuously for more
than 3 s. We report it twice: ``tracks_over_3s`` counts every vehicle track of the canonical logs whose
longest continuous run exceeds 3 s; ``tracks_over_3s.<split>`` counts the distinct target tracks of that
split's events that satisfy the same condition (in the paper's row this equals its train events).
"""

from __future__ import annotations

import html
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.enums import VEHICLE_CLASSES
from rotr_data.canonical.io import read_json, read_table, write_json
from rotr_data.canonical.store import list_logs, list_maps, read_log_meta
from rotr_data.canonical.tables import TRACK_SUMMARY
from rotr_data.stages.events import EVENTS, MANEUVERS, REJECT_REASONS

STATS_VERSION = 1
SPLIT_ORDER = ("train", "val", "test")
TL_STATES = ("go", "yield", "stop", "unknown", "")
HIST_BINS = {
    "speed_mps": np.linspace(0, 30, 31),
    "accel_mps2": np.linspace(0, 6, 25),
    "distance_m": np.linspace(0, 20, 21),
    "n_agents": np.arange(0, 61, 2),
}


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


def _load(dataset_dir: Path) -> _Inputs:
    from rotr_data.errors import InputError

    ev_path = dataset_dir / "events.parquet"
    if not ev_path.exists():
        raise InputError(f"{dataset_dir}: no events.parquet (run `rotr-data build` or the events and split stages)")
    events = read_table(EVENTS, ev_path)
    canonical = dataset_dir / "canonical"
    sums, hours, frames = [], {}, {}
    manifest_path = dataset_dir / "manifest.json"
    ingested = (read_json(manifest_path).get("stages", {}).get("ingest", {}).get("logs")
                if manifest_path.exists() else None)
    log_dirs = ([canonical / "logs" / lg["log_id"] for lg in ingested] if ingested is not None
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
    cap = None
    if report_path.exists():
        rep = read_json(report_path)
        cap = rep.get("config", {}).get("cap")
        funnel = {**funnel, "capped": rep.get("capped", 0)}
    n_maps = (len(read_json(manifest_path)["stages"]["ingest"]["maps"]) if ingested is not None
              else len(list_maps(canonical)))
    raster = (read_json(manifest_path).get("stages", {}).get("rasterize", {}).get("splits", {})
              if manifest_path.exists() else {})
    return _Inputs(events, summaries, hours, frames, funnel, cap, n_maps, raster)


def compute_stats(inp: _Inputs) -> dict[str, Any]:
    ev = inp.events
    split = np.asarray(ev.column("split").to_pylist(), dtype=object).astype(str)
    inter = np.asarray(ev.column("intersection_id").to_pylist(), dtype=object).astype(str)
    logs = np.asarray(ev.column("log_id").to_pylist(), dtype=object).astype(str)
    track = np.asarray(ev.column("track_id").to_pylist(), dtype=object).astype(str)
    splits = [s for s in SPLIT_ORDER if (split == s).any() or s != "val"]
    table: dict[str, Any] = {}
    for s in splits:
        m = split == s
        table[f"events.{s}"] = int(m.sum())
        table[f"intersections.{s}"] = len(np.unique(inter[m]))
    summ = inp.summaries
    s_cls = np.asarray(summ.column("object_class").to_pylist(), dtype=object).astype(str)
    s_key = np.char.add(np.char.add(np.asarray(summ.column("log_id").to_pylist(), dtype=str), "|"),
                        np.asarray(summ.column("track_id").to_pylist(), dtype=str))
    s_run = summ.column("longest_run_s").to_numpy()
    is_veh = np.isin(s_cls, list(VEHICLE_CLASSES))
    table["unique_vehicles"] = int(is_veh.sum())
    table["tracks_over_3s"] = int((is_veh & (s_run > 3.0)).sum())
    run_of = dict(zip(s_key, s_run))
    ev_key = np.char.add(np.char.add(logs, "|"), track)
    for s in splits:
        keys = np.unique(ev_key[split == s])
        table[f"unique_vehicles.{s}"] = len(keys)
        table[f"tracks_over_3s.{s}"] = int(sum(1 for k in keys if run_of.get(k, 0.0) > 3.0))
    table["hours"] = float(sum(inp.log_hours.values()))
    table["frames"] = int(sum(inp.log_frames.values()))
    table["logs"] = len(inp.log_hours)
    table["maps"] = inp.n_maps

    dists: dict[str, Any] = {}
    for s in splits:
        m = split == s
        d: dict[str, Any] = {}
        iu, ic = np.unique(inter[m], return_counts=True)
        d["events_per_intersection"] = {k: int(v) for k, v in zip(iu, ic)}
        man = np.asarray(pc.filter(ev.column("maneuver"), pa.array(m)).to_pylist(), dtype=object).astype(str)
        d["maneuver"] = {k: int((man == k).sum()) for k in MANEUVERS}
        tl = np.asarray(pc.filter(ev.column("tl_state"), pa.array(m)).to_pylist(), dtype=object).astype(str)
        d["tl_state"] = {(k or "none"): int((tl == k).sum()) for k in TL_STATES}
        for col, bins in HIST_BINS.items():
            v = pc.filter(ev.column(col), pa.array(m)).to_numpy(zero_copy_only=False).astype(np.float64)
            v = v[np.isfinite(v)]
            counts, _ = np.histogram(np.clip(v, bins[0], bins[-1] - 1e-9), bins=bins)
            d[col] = {"bin_edges": bins.tolist(), "counts": counts.tolist(),
                      "mean": float(v.mean()) if len(v) else None,
                      "p50": float(np.median(v)) if len(v) else None}
        dists[s] = d
    shift: dict[str, float] = {}
    if "train" in dists and "test" in dists:
        a, b = dists["train"], dists["test"]
        for key in ("maneuver", "tl_state"):
            shift[key] = _js_divergence(np.array(list(a[key].values())), np.array(list(b[key].values())))
        for col in HIST_BINS:
            shift[col] = _js_divergence(np.array(a[col]["counts"]), np.array(b[col]["counts"]))
    per_log = []
    for lg in sorted(inp.log_hours):
        m = logs == lg
        per_log.append({"log_id": lg, "hours": inp.log_hours[lg], "frames": inp.log_frames.get(lg, 0),
                        "events": int(m.sum()), **{f"events.{s}": int((m & (split == s)).sum()) for s in splits}})
    funnel = {"candidates": int(inp.funnel.get("candidates", 0)),
              **{r: int(inp.funnel.get(r, 0)) for r in REJECT_REASONS},
              "accepted_before_cap": int(inp.funnel.get("accepted", 0)), "events": int(ev.num_rows)}
    return {
        "stats_version": STATS_VERSION,
        "paper_table": table,
        "cap": inp.cap,
        "distributions": dists,
        "shift_js_divergence": {k: (None if np.isnan(v) else v) for k, v in shift.items()},
        "funnel": funnel,
        "coverage": {"per_log": per_log},
        "outside_grid_share": {s: v.get("outside_grid", {}) for s, v in sorted(inp.raster.items())},
        "raster_light_signals": {s: v.get("light_frame_signals", {}) for s, v in sorted(inp.raster.items())},
        "raster_bytes_per_event": {s: v.get("disk_bytes_per_event") for s, v in sorted(inp.raster.items())},
    }


def _plots(stats: dict[str, Any], out: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs: list[tuple[str, str]] = []
    dists = stats["distributions"]
    splits = list(dists)
    colors = {"train": "#1f77b4", "val": "#2ca02c", "test": "#d62728"}

    def save(fig: Any, name: str, title: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=90, metadata={"Software": None})
        plt.close(fig)
        figs.append((name, title))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    allc = [c for s in splits for c in dists[s]["events_per_intersection"].values()]
    bins = np.linspace(0, max([*allc, stats["cap"] or 1]) * 1.05, 30)
    for s in splits:
        ax.hist(list(dists[s]["events_per_intersection"].values()), bins=bins, alpha=0.6, label=s, color=colors[s])
    if stats["cap"]:
        ax.axvline(stats["cap"], color="k", ls="--", label=f"cap {stats['cap']}")
    ax.set_xlabel("events per intersection")
    ax.set_ylabel("intersections")
    ax.legend()
    ax.set_title("Events per intersection")
    save(fig, "events_per_intersection.png", "Events per intersection, with the cap")

    for key, title in (("maneuver", "Maneuvers"), ("tl_state", "Traffic-light state of the target's lane")):
        fig, ax = plt.subplots(figsize=(7, 3.2))
        labels = list(dists[splits[0]][key])
        w = 0.8 / max(1, len(splits))
        for j, s in enumerate(splits):
            v = np.array([dists[s][key][k] for k in labels], dtype=float)
            ax.bar(np.arange(len(labels)) + j * w, v / max(v.sum(), 1), width=w, label=s, color=colors[s])
        ax.set_xticks(np.arange(len(labels)) + w * (len(splits) - 1) / 2, labels)
        ax.set_ylabel("share of events")
        ax.set_title(title)
        ax.legend()
        save(fig, f"{key}.png", f"{title} per split")

    for col, title in (("speed_mps", "Speed at t0 (m/s)"), ("accel_mps2", "Acceleration at t0 (m/s²)"),
                       ("distance_m", "Distance to intersection at t0 (m)"), ("n_agents", "Other agents per event")):
        fig, ax = plt.subplots(figsize=(7, 3.2))
        for s in splits:
            e = np.array(dists[s][col]["bin_edges"])
            c = np.array(dists[s][col]["counts"], dtype=float)
            ax.stairs(c / max(c.sum(), 1), e, label=s, color=colors[s], lw=2)
        ax.set_xlabel(title)
        ax.set_ylabel("share of events")
        ax.set_title(title)
        ax.legend()
        save(fig, f"{col}.png", f"{title} per split")

    fig, ax = plt.subplots(figsize=(7, 3.2))
    f = stats["funnel"]
    keys = ["candidates", *REJECT_REASONS, "events"]
    ax.barh(keys[::-1], [f.get(k, 0) for k in keys[::-1]], color="#555")
    ax.set_xscale("symlog")
    ax.set_title("Event funnel: candidates, rejections by reason, final events")
    save(fig, "funnel.png", "Event funnel")

    fig, ax = plt.subplots(figsize=(7, max(2.5, 0.25 * len(stats["coverage"]["per_log"]))))
    pl = stats["coverage"]["per_log"]
    ax.barh([p["log_id"][:24] for p in pl], [p["events"] for p in pl], color="#1f77b4")
    ax.set_xlabel("events")
    ax.set_title("Events per log")
    save(fig, "coverage.png", "Per-log coverage")
    return figs


def _paper_row(t: dict[str, Any]) -> tuple[list[str], list[str]]:
    cols = ["events.train", "events.test", "intersections.train", "intersections.test", "unique_vehicles",
            "tracks_over_3s", "hours", "frames", "logs", "maps"]
    if "events.val" in t:
        cols.insert(1, "events.val")
    vals = [f"{t[c]:.2f}" if isinstance(t[c], float) else f"{t[c]:,}" for c in cols]
    return cols, vals


def write_report(dataset_dir: Path) -> dict[str, Any]:
    """Compute the statistics and write ``stats.json``, ``report.md``, ``report.html`` and the plots."""
    dataset_dir = Path(dataset_dir)
    stats = compute_stats(_load(dataset_dir))
    out = dataset_dir / "stats"
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "stats.json", stats)
    figs = _plots(stats, out)
    cols, vals = _paper_row(stats["paper_table"])
    md = ["# Dataset statistics", "", "## Dataset table (paper layout)", "",
          "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols), "| " + " | ".join(vals) + " |", "",
          "`tracks_over_3s` counts every vehicle track observed continuously for more than 3 s; per split it "
          "counts the split's distinct targets that satisfy it.", "", "## Funnel", "", "| stage | count |",
          "|---|---|"]
    md += [f"| {k} | {v:,} |" for k, v in stats["funnel"].items()]
    md += ["", "## Train vs test shift (Jensen-Shannon divergence, base 2)", "", "| distribution | JS |", "|---|---|"]
    md += [f"| {k} | {'n/a' if v is None else f'{v:.4f}'} |" for k, v in stats["shift_js_divergence"].items()]
    if stats["outside_grid_share"]:
        horizons = sorted({h for v in stats["outside_grid_share"].values() for h in v}, key=float)
        md += ["", "## Future steps outside the 64 x 64 output grid (share of valid steps)", "",
               "| split | " + " | ".join(f"t0+{h} s" for h in horizons) + " |", "|---" * (len(horizons) + 1) + "|"]
        for sp, v in stats["outside_grid_share"].items():
            md.append(f"| {sp} | " + " | ".join(f"{v.get(h, 0) or 0:.3f}" for h in horizons) + " |")
        md += ["", "Traffic-light signals drawn per split (history frames x signals; `unknown` is counted, not "
               "drawn): " + "; ".join(f"{sp}: {v}" for sp, v in stats["raster_light_signals"].items())]
    md += ["", "## Per-log coverage", "", "| log | hours | events |", "|---|---|---|"]
    md += [f"| {p['log_id']} | {p['hours']:.3f} | {p['events']:,} |" for p in stats["coverage"]["per_log"]]
    md += ["", "## Plots", ""] + [f"![{t}]({n})" for n, t in figs]
    (out / "report.md").write_text("\n".join(md) + "\n")
    rows = "".join(f"<td>{html.escape(v)}</td>" for v in vals)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    imgs = "".join(f"<figure><img src='{n}' alt='{html.escape(t)}'><figcaption>{html.escape(t)}</figcaption></figure>"
                   for n, t in figs)
    (out / "report.html").write_text(
        "<!doctype html><meta charset='utf-8'><title>rotr dataset statistics</title>"
        "<style>body{font-family:sans-serif;max-width:960px;margin:auto}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:4px 8px}</style>"
        f"<h1>Dataset statistics</h1><table><tr>{head}</tr><tr>{rows}</tr></table>{imgs}\n"
    )
    return stats

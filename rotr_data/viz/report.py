"""Plots, the map of the split and the gallery of the statistics report (its HTML: :mod:`rotr_data.viz.html`).

Called by :func:`rotr_data.reporting.statistics.write_report`; everything here is drawn from ``stats.json`` (computed
from the persisted tables), the canonical maps and, for the gallery, the canonical logs of a few test events.

Colours: train blue, val green, test red everywhere (bars, map, tables). PNGs carry no software version, so
the same dataset gives the same bytes; the HTML embeds them as ``data:image/png;base64`` URIs and has no
script and no external resource, so it can be moved, mailed or opened offline.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless and deterministic; must precede pyplot

import matplotlib.pyplot as plt
import numpy as np
import pyarrow.parquet as pq
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.patches import Patch

from rotr_data.canonical.io import read_json, read_table
from rotr_data.canonical.tables import INTERSECTIONS, LANES
from rotr_data.mining.schema import MANEUVERS, REJECT_REASONS
from rotr_data.viz import _split, event_context, load_log
from rotr_data.viz.show import render_event

SPLIT_COLORS = {"train": "#1f77b4", "val": "#2ca02c", "test": "#d62728"}
NO_EVENTS_COLOR = "#ffffff"
PNG_METADATA = {"Software": None}
MAX_LOG_BARS = 40
"""Logs drawn in the per-log coverage plot (the most eventful; the table lists every log)."""
GALLERY_PX = 300
"""Width and height of a gallery thumbnail (px)."""


@dataclass
class Figure:
    """One plot of the report: its PNG, a title, and a caption telling how to read it."""

    path: Path
    title: str
    caption: str
    section: str
    """``distributions``, ``splits`` or ``map``: where the HTML puts it."""


@dataclass
class Thumb:
    event_id: str
    path: Path
    caption: str


@dataclass
class GalleryGroup:
    title: str
    key: str
    items: list[Thumb] = field(default_factory=list)


def _save(fig: Any, path: Path, figs: list[Figure], title: str, caption: str, section: str) -> None:
    fig.savefig(path, dpi=90, metadata=PNG_METADATA, bbox_inches="tight", pad_inches=0.08)
    plt.close(fig)
    figs.append(Figure(path, title, caption, section))


# ------------------------------------------------------------------------------------------ plots
def _events_per_intersection(stats: dict[str, Any], out: Path, figs: list[Figure]) -> None:
    dists = stats["distributions"]
    rows = sorted(((n, s, iid) for s, d in dists.items() for iid, n in d["events_per_intersection"].items()),
                  key=lambda r: (-r[0], r[2]))
    if not rows:
        return
    n_bars = len(rows)
    fig, ax = plt.subplots(figsize=(min(14.0, max(6.0, 0.32 * n_bars + 2.0)), 3.8))
    x = np.arange(n_bars)
    counts = np.array([r[0] for r in rows], dtype=float)
    ax.bar(x, counts, color=[SPLIT_COLORS.get(r[1], "#777") for r in rows], width=0.8, edgecolor="white", lw=0.4)
    top = counts.max()
    cap = stats.get("cap")
    ymax = top * 1.18
    if cap and cap <= top * 1.6:
        ymax = max(ymax, cap * 1.08)
        ax.axhline(cap, color="k", ls="--", lw=1.2)
        ax.text(n_bars - 0.5, cap, f"cap {cap:,}", ha="right", va="bottom", fontsize=8)
    elif cap:
        # Drawing a far-away cap would squash every bar into the floor: say where it is instead.
        ax.annotate(f"cap {cap:,} per intersection is off the scale (the largest holds {int(top):,})",
                    xy=(0.99, 0.97), xycoords="axes fraction", ha="right", va="top", fontsize=8,
                    bbox={"boxstyle": "round", "fc": "white", "ec": "#999"})
    ax.set_ylim(0, ymax)
    ax.set_xlim(-0.6, n_bars - 0.4)
    totals = {s: sum(d["events_per_intersection"].values()) for s, d in dists.items()}
    if n_bars <= 60:
        for i, (n, s, _iid) in enumerate(rows):
            share = n / totals[s] if totals[s] else 0
            ax.text(i, n, f"{n:,}\n{share:.0%}", ha="center", va="bottom", fontsize=6.5 if n_bars <= 30 else 5,
                    color="#a00" if share > 0.10 else "#333")
        ax.set_xticks(x, [r[2].split("/")[-1] for r in rows], rotation=90, fontsize=7)
        ax.set_xlabel("intersection (id within its map), largest first")
    else:
        ax.set_xticks([])
        ax.set_xlabel(f"{n_bars} intersections, largest first")
    ax.set_ylabel("events")
    handles = [Patch(color=SPLIT_COLORS[s],
                     label=f"{s}: {totals[s]:,} events, {len(dists[s]['events_per_intersection'])} intersections")
               for s in dists if totals[s]]
    ax.legend(handles=handles, fontsize=8, loc="center right")
    ax.set_title("Events per intersection (label: events and share of its split; red above 10 %)")
    cap_txt = ("the dashed line is the cap" if cap and cap <= top * 1.6 else
               f"the cap ({cap:,}) lies far above every bar, so it is noted in the box instead of drawn" if cap else
               "no cap was applied")
    _save(fig, out / "events_per_intersection.png", figs, "Events per intersection",
          f"One bar per intersection, sorted, coloured by the split it belongs to; {cap_txt}.", "splits")


def _funnel(stats: dict[str, Any], out: Path, figs: list[Figure]) -> None:
    f = stats["funnel"]
    cand = f["candidates"]
    steps = [("candidates", cand, 0)]
    left = cand
    for r in REJECT_REASONS:
        if r == "capped":
            continue
        left -= f.get(r, 0)
        steps.append((f"after {r.replace('_', ' ')}", left, f.get(r, 0)))
    for k, v in (f.get("other_rejections") or {}).items():
        left -= v
        steps.append((f"after {k.replace('_', ' ')}", left, v))
    left -= f.get("capped", 0)
    steps.append(("after the cap = events", f["events"], f.get("capped", 0)))
    fig, ax = plt.subplots(figsize=(8, 0.42 * len(steps) + 1.2))
    y = np.arange(len(steps))[::-1]
    vals = np.array([s[1] for s in steps], dtype=float)
    ax.barh(y, vals, color=["#555"] + ["#1f77b4"] * (len(steps) - 2) + ["#2a9d8f"], height=0.7)
    for yi, (_label, v, rej) in zip(y, steps):
        txt = f"{int(v):,}" + (f" ({v / cand:.0%})" if cand else "") + (f"   −{rej:,}" if rej else "")
        ax.text(v + cand * 0.01, yi, txt, va="center", fontsize=8)
    ax.set_yticks(y, [s[0] for s in steps], fontsize=8)
    ax.set_xlim(0, max(cand, 1) * 1.32)
    ax.set_xlabel("(window, track) pairs remaining (linear)")
    ax.set_title("Event funnel: candidates, then each rejection in order")
    _save(fig, out / "funnel.png", figs, "Event funnel",
          "Bars are what remains after each rejection reason, in the order the events stage applies them; "
          "the number after the minus sign is what that reason removed.", "splits")


def _coverage(stats: dict[str, Any], out: Path, figs: list[Figure]) -> None:
    pl_all = stats["coverage"]["per_log"]
    if not pl_all:
        return
    # A bar per log stays readable up to a few dozen logs; beyond, the logs with most events (the table has all).
    pl = sorted(pl_all, key=lambda p: (-p["events"], p["log_id"]))[:MAX_LOG_BARS] if len(pl_all) > MAX_LOG_BARS \
        else pl_all
    splits = list(stats["coverage"]["per_split"])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, max(2.4, 0.3 * len(pl) + 1.3)), sharey=True,
                                 gridspec_kw={"width_ratios": [1, 1.6]})
    names = [p["log_id"] if len(p["log_id"]) <= 28 else p["log_id"][:12] + "…" + p["log_id"][-12:] for p in pl]
    y = np.arange(len(pl))[::-1]
    hours = np.array([p["hours"] for p in pl])
    a1.barh(y, hours, color="#777", height=0.7)
    for yi, h in zip(y, hours):
        a1.text(h, yi, f" {h:.2f}", va="center", fontsize=7)
    a1.set_xlim(0, hours.max() * 1.3 if hours.max() > 0 else 1)
    a1.set_yticks(y, names, fontsize=7)
    a1.set_xlabel("hours of log")
    a1.set_title("Log length")
    left = np.zeros(len(pl))
    for s in splits:
        v = np.array([p.get(f"events.{s}", 0) for p in pl], dtype=float)
        if v.sum() == 0:
            continue
        a2.barh(y, v, left=left, color=SPLIT_COLORS.get(s, "#777"), height=0.7, label=s)
        left += v
    for yi, tot in zip(y, left):
        a2.text(tot, yi, f" {int(tot):,}", va="center", fontsize=7)
    a2.set_xlim(0, left.max() * 1.15 if left.max() > 0 else 1)
    a2.set_xlabel("events, by split")
    a2.set_title("Events per log")
    a2.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    shown = f" The {len(pl)} logs with most events of {len(pl_all)}." if len(pl) < len(pl_all) else ""
    _save(fig, out / "coverage.png", figs, "Per-log coverage",
          "Left: the hours each log covers; right: its events, stacked by split." + shown, "splits")


def _categorical(stats: dict[str, Any], key: str, title: str, out: Path, figs: list[Figure]) -> None:
    dists = stats["distributions"]
    splits = [s for s in dists if sum(dists[s][key].values())]
    if not splits:
        return
    labels = list(dists[splits[0]][key])
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    w = 0.8 / len(splits)
    for j, s in enumerate(splits):
        v = np.array([dists[s][key][k] for k in labels], dtype=float)
        share = v / max(v.sum(), 1)
        xs = np.arange(len(labels)) + (j - (len(splits) - 1) / 2) * w
        ax.bar(xs, share, width=w, label=f"{s} ({int(v.sum()):,})", color=SPLIT_COLORS.get(s, "#777"))
        for xi, sh, n in zip(xs, share, v):
            ax.text(xi, sh, f"{int(n):,}", ha="center", va="bottom", fontsize=6.5)
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_ylabel("share of the split's events")
    ax.set_ylim(0, ax.get_ylim()[1] * 1.1)
    ax.set_title(f"{title} (label: events)")
    ax.legend(fontsize=8)
    js = stats["shift_js_divergence"].get(key)
    _save(fig, out / f"{key}.png", figs, title,
          "Share of each split's events per category, counts on the bars"
          + (f"; train/test Jensen-Shannon divergence {js:.3f}." if js is not None else "."), "distributions")


HIST_TITLES = {
    "speed_mps": ("Speed at t0", "m/s"),
    "accel_lon_mps2": ("Longitudinal acceleration at t0 (negative = braking)", "m/s²"),
    "distance_m": ("Distance to the intersection polygon at t0", "m"),
    "n_agents": ("Other agents in the 50 m raster square at t0", "agents"),
}


def _histogram(stats: dict[str, Any], col: str, out: Path, figs: list[Figure]) -> None:
    dists = stats["distributions"]
    splits = [s for s in dists if col in dists[s] and sum(dists[s][col]["counts"])]
    if not splits:
        return
    title, unit = HIST_TITLES[col]
    fig, ax = plt.subplots(figsize=(7.5, 3.4))
    e = np.array(dists[splits[0]][col]["bin_edges"])
    for s in splits:
        c = np.array(dists[s][col]["counts"], dtype=float)
        d = dists[s][col]
        ax.stairs(c / max(c.sum(), 1), e, label=f"{s}: mean {d['mean']:.2f}, median {d['p50']:.2f}",
                  color=SPLIT_COLORS.get(s, "#777"), lw=2)
    ax.set_xlim(e[0], e[-1])
    ax.set_ylim(0, ax.get_ylim()[1] * 1.25)  # room for the legend above the curves
    if col == "accel_lon_mps2" and e[0] < 0 < e[-1]:
        ax.axvline(0, color="#444", lw=0.8)
        ax.text(0.01, 0.95, "← braking", transform=ax.transAxes, fontsize=8, va="top")
        ax.text(0.99, 0.95, "speeding up →", transform=ax.transAxes, fontsize=8, va="top", ha="right")
    ax.set_xlabel(f"{title} ({unit})")
    ax.set_ylabel("share of the split's events")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper center" if col == "accel_lon_mps2" else "best")
    clipped = sum(dists[s][col]["clipped"] for s in splits)
    unknown = sum(dists[s][col]["unknown"] for s in splits)
    js = stats["shift_js_divergence"].get(col)
    note = f"Axis fitted to the data ({e[0]:g} … {e[-1]:g} {unit})"
    if clipped:
        note += f"; {clipped:,} value(s) beyond it counted in the end bins"
    if unknown:
        note += f"; {unknown:,} unknown (NaN) not drawn"
    if js is not None:
        note += f"; train/test JS {js:.3f}"
    _save(fig, out / f"{col}.png", figs, title, note + ".", "distributions")


# -------------------------------------------------------------------------------------- split map
def _split_map(dataset_dir: Path, stats: dict[str, Any], out: Path, figs: list[Figure]) -> None:
    """One plot per map frame: every intersection polygon coloured by its split, a disc sized by its events,
    lanes in grey (maps sharing a frame, like the per-log crops of one AV2 city, are drawn together)."""

    split_of: dict[str, str] = {}
    events_of: dict[str, int] = {}
    for s, d in stats["distributions"].items():
        for iid, n in d["events_per_intersection"].items():
            split_of[iid], events_of[iid] = s, n
    maps_dir = dataset_dir / "canonical" / "maps"
    frames: dict[str, list[Path]] = {}
    for d in sorted(p for p in maps_dir.iterdir() if (p / "map.json").exists()) if maps_dir.is_dir() else []:
        frames.setdefault(str(read_json(d / "map.json").get("frame", d.name)), []).append(d)
    n_max = max(events_of.values(), default=1)
    for k, (frame, dirs) in enumerate(sorted(frames.items())):
        lanes, polys, pcolor, cent, sizes, labels = [], [], [], [], [], []
        for d in dirs:
            map_id = d.name
            ln = read_table(LANES, d / "lanes.parquet") if (d / "lanes.parquet").exists() else None
            if ln is not None:
                lanes += [c for c in _split(ln.column("centerline"), 3) if len(c) >= 2]
            it = read_table(INTERSECTIONS, d / "intersections.parquet")
            for iid, poly, cx, cy in zip(it.column("intersection_id").to_pylist(), _split(it.column("polygon"), 2),
                                         it.column("centroid_x_m").to_numpy(), it.column("centroid_y_m").to_numpy()):
                gid = f"{map_id}/{iid}"
                if len(poly) >= 3:
                    polys.append(poly)
                    pcolor.append(SPLIT_COLORS.get(split_of.get(gid, ""), NO_EVENTS_COLOR))
                n = events_of.get(gid, 0)
                if n:
                    cent.append((cx, cy))
                    sizes.append(30 + 900 * n / n_max)
                    labels.append((cx, cy, f"{n:,}", SPLIT_COLORS[split_of[gid]]))
        pts = np.vstack(lanes + polys) if lanes or polys else np.zeros((1, 2))
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        span = np.maximum(hi - lo, 1.0)
        w = 9.0
        h = float(np.clip(w * span[1] / span[0], 3.0, 7.5))
        fig, ax = plt.subplots(figsize=(w, h + 0.8))
        ax.set_facecolor("#fbfbf8")
        if lanes:
            ax.add_collection(LineCollection(lanes, colors="#b5b5b5", linewidths=0.6, zorder=1))
        if polys:
            ax.add_collection(PolyCollection(polys, facecolors=pcolor, edgecolors="#333", linewidths=0.7, alpha=0.55,
                                             zorder=2))
        if cent:
            c = np.array(cent)
            ax.scatter(c[:, 0], c[:, 1], s=sizes, c=[lab[3] for lab in labels], alpha=0.35, edgecolors="#222",
                       linewidths=0.6, zorder=3)
            for (cx, cy, txt, _col), sz in zip(labels, sizes):
                # Beside the disc (radius from its area in points^2), so the polygon stays visible.
                ax.annotate(txt, (cx, cy), xytext=(0, np.sqrt(sz) / 2 + 2), textcoords="offset points", ha="center",
                            va="bottom", fontsize=7, zorder=4, fontweight="bold")
        pad = 0.04 * span
        ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
        ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
        ax.set_aspect("equal")
        ax.set_xlabel(f"x (m, frame {frame})")
        ax.set_ylabel("y (m)")
        used = {split_of.get(f"{d.name}/{i}", "") for d in dirs for i in
                read_table(INTERSECTIONS, d / "intersections.parquet").column("intersection_id").to_pylist()}
        handles = [Patch(facecolor=SPLIT_COLORS[s], alpha=0.6, edgecolor="#333", label=s) for s in SPLIT_COLORS
                   if s in used]
        if "" in used:
            handles.append(Patch(facecolor=NO_EVENTS_COLOR, edgecolor="#333", label="no events"))
        ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        ax.set_title(f"Split map: {len(dirs)} map(s) in frame {frame}; disc area ∝ events (labels)")
        name = "split_map.png" if len(frames) == 1 else f"split_map_{k:02d}.png"
        _save(fig, out / name, figs, f"Map of the split ({frame})",
              "Every intersection polygon coloured by its split (white: no events), with a disc sized by its "
              "events; lanes in grey. Train and test never share an intersection.", "map")


# ------------------------------------------------------------------------------------------- gallery
def _gallery(dataset_dir: Path, out: Path, per_group: int) -> list[GalleryGroup]:
    """Up to ``per_group`` test events per maneuver and per light state, drawn as Figure-1 thumbnails.

    Events are taken in event-id order (a hash of log, t0 and track: a fair, stable sample)."""

    if per_group <= 0:
        return []
    ev = pq.read_table(dataset_dir / "events.parquet", filters=[("split", "=", "test")]).sort_by("event_id")
    if ev.num_rows == 0:
        return []
    rows = ev.to_pylist()
    groups = [GalleryGroup(f"Maneuver: {m}", f"maneuver={m}") for m in MANEUVERS]
    groups += [GalleryGroup(f"Light state: {s or 'none'}", f"tl_state={s}")
               for s in ("go", "yield", "stop", "unknown", "")]
    picks: list[tuple[GalleryGroup, dict[str, Any]]] = []
    for g in groups:
        col, val = g.key.split("=", 1)
        picks += [(g, r) for r in [r for r in rows if str(r[col] or "") == val][:per_group]]
    gdir = out / "gallery"
    gdir.mkdir(parents=True, exist_ok=True)
    for old in gdir.glob("*.png"):
        old.unlink()
    by_log: dict[str, list[tuple[GalleryGroup, dict[str, Any]]]] = {}
    for g, r in picks:
        by_log.setdefault(str(r["log_id"]), []).append((g, r))
    for log_id in sorted(by_log):
        log, vmap = load_log(dataset_dir, log_id)  # read once per log, not per thumbnail
        for g, r in by_log[log_id]:
            ctx = event_context(dataset_dir, r, log, vmap)
            path = gdir / f"{r['event_id']}.png"
            if not path.exists():
                render_event(ctx, path, size_px=GALLERY_PX, thumbnail=True)
            cap = (f"{r['maneuver']} · light {r['tl_state'] or 'none'} · {float(r['speed_mps']):.1f} m/s · "
                   f"{r['intersection_id']}")
            g.items.append(Thumb(str(r["event_id"]), path, cap))
    for g in groups:
        g.items.sort(key=lambda t: t.event_id)
    return [g for g in groups if g.items]


def draw_gallery(dataset_dir: Path, out: Path, per_group: int) -> list[GalleryGroup]:
    """The gallery alone (``out/gallery``): it reads the dataset, not ``stats.json``, so it can be drawn in
    another process while the plots are drawn (:func:`report_figures` with ``gallery=``)."""
    return _gallery(Path(dataset_dir), Path(out), per_group)


def report_figures(dataset_dir: Path, stats: dict[str, Any], out: Path, *, gallery_per_group: int = 4,
                   gallery: Callable[[], list[GalleryGroup]] | None = None) -> tuple[list[Figure], list[GalleryGroup]]:
    """Draw every plot of the report into ``out`` and the gallery into ``out/gallery`` (``gallery``: a call
    that returns the gallery drawn elsewhere, after the plots, instead of drawing it here)."""
    for old in [*out.glob("split_map*.png"), out / "accel_mps2.png"]:
        old.unlink(missing_ok=True)  # stale files of an earlier report (another frame count, old plot names)
    figs: list[Figure] = []
    _funnel(stats, out, figs)
    _events_per_intersection(stats, out, figs)
    _coverage(stats, out, figs)
    _categorical(stats, "maneuver", "Maneuvers", out, figs)
    _categorical(stats, "tl_state", "Traffic-light state of the target's lane", out, figs)
    for col in HIST_TITLES:
        _histogram(stats, col, out, figs)
    _split_map(Path(dataset_dir), stats, out, figs)
    return figs, gallery() if gallery is not None else _gallery(Path(dataset_dir), out, gallery_per_group)


# ---------------------------------------------------------------------------------------------- HTML

"""The self-contained HTML of the statistics report: the tables, the figures of :mod:`rotr_data.viz.report`
embedded as ``data:image/png;base64`` URIs, no script and no external resource, so it can be moved, mailed or
opened offline."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

from rotr_data.viz.report import SPLIT_COLORS, Figure, GalleryGroup

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;max-width:1180px;margin:0 auto;
padding:0 16px 40px;color:#1d1d1f;line-height:1.4}
h1{margin:18px 0 4px}h2{margin-top:34px;border-bottom:2px solid #e3e3e3;padding-bottom:4px}
nav{position:sticky;top:0;background:#fff;padding:6px 0;border-bottom:1px solid #eee;font-size:14px;z-index:2}
nav a{margin-right:12px;color:#0a58ca;text-decoration:none}
table{border-collapse:collapse;margin:8px 0 14px;font-size:13px}
td,th{border:1px solid #d6d6d6;padding:3px 8px;text-align:right}th{background:#f4f4f4}
td:first-child,th:first-child{text-align:left}
.warn{background:#fff4e5;border-left:5px solid #e8590c;padding:8px 14px;margin:8px 0}
.ok{background:#ebfbee;border-left:5px solid #2f9e44;padding:8px 14px}
.warn li{margin:2px 0}.hl{background:#ffe3e3}
figure{margin:14px 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:13px;color:#555}
.gallery{display:flex;flex-wrap:wrap;gap:10px}
.thumb{width:220px;margin:0;font-size:11.5px}.thumb img{width:220px;height:220px;display:block}
.thumb code{font-size:11.5px}.muted{color:#666;font-size:13px}
.legend span{display:inline-block;padding:1px 8px;margin-right:6px;color:#fff;border-radius:3px;font-size:12px}
"""


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _html_table(header: list[str], rows: list[list[str]], highlight: set[int] | None = None) -> str:
    esc = html.escape
    head = "".join(f"<th>{esc(c)}</th>" for c in header)
    body = "".join(
        f"<tr{' class=hl' if highlight and i in highlight else ''}>"
        + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for i, r in enumerate(rows))
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def render_html(dataset_dir: Path, stats: dict[str, Any], tables: list[tuple[str, str, list[str], list[list[str]]]],
                figures: list[Figure], gallery: list[GalleryGroup]) -> str:
    """The whole report as one HTML document (see the module docstring)."""
    esc = html.escape
    by_anchor = {a: (t, h, r) for a, t, h, r in tables}
    used: set[str] = set()

    def table(anchor: str) -> str:
        if anchor not in by_anchor:
            return ""
        used.add(anchor)
        title, header, rows = by_anchor[anchor]
        hl = {i for i, r in enumerate(rows) if r and r[-1] == "yes"} if anchor == "shift" else None
        return f"<h3 id='{anchor}'>{esc(title)}</h3>" + _html_table(header, rows, hl)

    def figs(section: str) -> str:
        return "".join(
            f"<figure><img src='{_data_uri(f.path)}' alt='{esc(f.title)}'><figcaption><b>{esc(f.title)}.</b> "
            f"{esc(f.caption)}</figcaption></figure>" for f in figures if f.section == section)

    # Named by the recipe, not the folder, so the page is the same wherever the dataset is built.
    name = f"recipe {stats.get('recipe') or '?'}"
    warnings = stats.get("warnings", [])
    if warnings:
        warn_html = ("<div class='warn'><b>" + f"{len(warnings)} warning(s)</b><ul>"
                     + "".join(f"<li>{esc(w['message'])}</li>" for w in warnings) + "</ul></div>")
    else:
        warn_html = "<div class='ok'>No warnings.</div>"
    legend = "<p class='legend'>" + "".join(
        f"<span style='background:{c}'>{s}</span>" for s, c in SPLIT_COLORS.items()) + "</p>"
    parts = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>rotr dataset statistics: {esc(name)}</title><style>{CSS}</style></head><body>",
        f"<h1>Dataset statistics: {esc(name)}</h1>",
        "<p class='muted'>Written by <code>rotr-data stats</code> from the persisted tables of this dataset; "
        "one self-contained file (images embedded). The dataset card is <code>README.md</code> in the dataset "
        "folder.</p>",
        "<nav><a href='#summary'>Summary</a><a href='#warnings'>Warnings</a><a href='#splits'>Splits &amp; "
        "coverage</a><a href='#map'>Split map</a><a href='#distributions'>Distributions &amp; shift</a>"
        "<a href='#raster'>Raster</a><a href='#gallery'>Gallery</a></nav>",
        "<h2 id='summary'>Summary</h2>", table("paper"),
        "<p class='muted'><code>tracks_over_3s</code> counts every vehicle track observed continuously for more than "
        "3 s; per split it counts the split's distinct targets that satisfy it.</p>",
        f"<h2 id='warnings'>Warnings</h2>{warn_html}",
        f"<h2 id='splits'>Splits &amp; coverage</h2>{legend}", table("funnel"), table("coverage-splits"),
        figs("splits"), table("coverage-logs"),
        "<h2 id='map'>Map of the split</h2>", figs("map"),
        "<h2 id='distributions'>Distributions &amp; train/test shift</h2>", table("shift"), table("maneuver"),
        table("tl_state"), figs("distributions"),
        "<h2 id='raster'>Raster</h2>", table("outside-grid"), table("light-signals"), table("shard-bytes"),
    ]
    if not {"outside-grid", "light-signals"} & set(by_anchor):
        parts.append("<p class='muted'>The dataset was not rasterized (no shards): run <code>rotr-data rasterize"
                     "</code>.</p>")
    rest = [a for a, *_ in tables if a not in used]  # a table added later still appears, never dropped
    parts += [table(a) for a in rest]
    parts.append("<h2 id='gallery'>Gallery: test events</h2>")
    if gallery:
        parts.append("<p class='muted'>Figure-1 drawings (target red, its true 5 s future pink, vehicles blue, "
                     "pedestrians magenta, cyclists orange, ego green; lanes coloured by their light). Draw one in "
                     "full with <code>rotr-data show DIR EVENT_ID</code>.</p>")
        for g in gallery:
            parts.append(f"<h3>{esc(g.title)}</h3><div class='gallery'>")
            for t in g.items:
                parts.append(
                    f"<figure class='thumb' id='event-{esc(t.event_id)}'><a href='#event-{esc(t.event_id)}' "
                    f"title='rotr-data show DIR {esc(t.event_id)}'><img src='{_data_uri(t.path)}' "
                    f"alt='event {esc(t.event_id)}' width='220' height='220'></a><figcaption><code>{esc(t.event_id)}"
                    f"</code><br>{esc(t.caption)}</figcaption></figure>")
            parts.append("</div>")
    else:
        parts.append("<p class='muted'>No test events to draw.</p>")
    parts.append("</body></html>\n")
    return "".join(parts)

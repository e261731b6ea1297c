"""Statistics: warnings, fitted histogram bins, the signed longitudinal acceleration, the report files and card."""

from __future__ import annotations

import base64
import json
import re
from html import escape
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from eventlib import make_log, make_tracks, square_map, straight_track

from rotr_data.canonical.tables import TRACK_SUMMARY
from rotr_data.mining.config import EventsConfig
from rotr_data.mining.mine import mine_events
from rotr_data.mining.schema import EVENTS
from rotr_data.reporting.statistics import _Inputs, compute_stats, fit_bins, report_tables


def _events(per_split: dict[str, dict[str, int]], *, accel: float = 0.0, speed: float = 5.0,
            tl: str = "") -> pa.Table:
    rows = []
    k = 0
    for split, per_inter in per_split.items():
        for iid, n in per_inter.items():
            for _ in range(n):
                rows.append({"event_id": f"{k:016x}", "log_id": "L", "map_id": "m", "intersection_id": iid,
                             "split": split, "t0_ns": k * 10**9, "track_id": f"t{k}", "object_class": "vehicle",
                             "distance_m": 3.0, "speed_mps": speed + 0.01 * k, "accel_mps2": abs(accel),
                             "accel_lon_mps2": accel, "maneuver": "straight", "n_agents": 4, "tl_state": tl,
                             "licence": "CC0"})
                k += 1
    return EVENTS.conform(pa.Table.from_pylist(rows), source="test")


def _inputs(events: pa.Table, funnel: dict[str, int] | None = None) -> _Inputs:
    return _Inputs(events, TRACK_SUMMARY.schema.empty_table(), {"L": 1.0}, {"L": 36000},
                   funnel or {"candidates": events.num_rows, "accepted": events.num_rows}, 5000, 1, {})


def test_warnings_flag_dominant_intersections_shift_and_empty_val() -> None:
    ev = pa.concat_tables([
        _events({"train": {"m/A": 90, **{f"m/B{i}": 1 for i in range(10)}}}, tl="go"),
        _events({"test": {f"m/C{i}": 10 for i in range(10)}}, tl="stop"),
    ])
    stats = compute_stats(_inputs(ev))
    kinds = [(w["kind"], w.get("split"), w.get("intersection_id"), w.get("distribution")) for w in stats["warnings"]]
    # m/A holds 90 of 100 train events; every test intersection holds exactly 10 % (not more): no warning.
    assert ("dominant_intersection", "train", "m/A", None) in kinds
    assert not any(k[0] == "dominant_intersection" and k[1] == "test" for k in kinds)
    assert ("shift", None, None, "tl_state") in kinds  # go in train, stop in test: JS = 1
    assert stats["shift_js_divergence"]["tl_state"] == pytest.approx(1.0)
    assert ("empty_val", "val", None, None) in kinds
    msg = next(w["message"] for w in stats["warnings"] if w.get("intersection_id") == "m/A")
    assert "90 of 100 train events" in msg


def test_no_warnings_for_a_balanced_dataset() -> None:
    per = {f"m/I{i}": 10 for i in range(20)}
    ev = pa.concat_tables([_events({"train": per}), _events({"val": {f"m/V{i}": 10 for i in range(20)}}),
                           _events({"test": {f"m/T{i}": 10 for i in range(20)}})])
    stats = compute_stats(_inputs(ev))
    assert [w for w in stats["warnings"] if w["kind"] != "shift"] == []


def test_bins_are_fitted_to_the_data() -> None:
    e = fit_bins(np.r_[np.linspace(0.2, 12.7, 1000)], 0.5, 0.0)
    assert e[0] == 0.0 and 12.7 < e[-1] <= 13.0 and np.allclose(np.diff(e), 0.5)  # not to 30 m/s
    signed = fit_bins(np.linspace(-3.1, 1.2, 1000), 0.25, None)
    assert signed[0] == pytest.approx(-3.25) and signed[-1] == pytest.approx(1.25)
    wide = fit_bins(np.linspace(0, 1000, 1000), 1.0, 0.0)
    assert len(wide) - 1 <= 60 and wide[-1] >= 999
    assert fit_bins(np.array([np.nan]), 1.0, 0.0).tolist() == [0.0, 1.0]


def test_signed_acceleration_histogram_keeps_braking() -> None:
    ev = pa.concat_tables([_events({"train": {"m/A": 50}}, accel=-2.0), _events({"test": {"m/B": 50}}, accel=1.5)])
    d = compute_stats(_inputs(ev))["distributions"]
    edges = np.array(d["train"]["accel_lon_mps2"]["bin_edges"])
    assert edges[0] <= -2.0 < edges[-1] and edges[0] < 1.5 < edges[-1]
    c_train = np.array(d["train"]["accel_lon_mps2"]["counts"])
    assert c_train.sum() == 50 and c_train[edges[:-1] < 0].sum() == 50  # every train event brakes
    assert d["train"]["accel_lon_mps2"]["mean"] == pytest.approx(-2.0)
    assert d["test"]["accel_lon_mps2"]["mean"] == pytest.approx(1.5)


def test_longitudinal_acceleration_is_signed_along_the_velocity() -> None:
    """A target braking while driving -x, and one speeding up while driving +y: the sign follows the motion."""
    rows = straight_track("a", 0, 9.9, 170, -4.0) + straight_track("b", 0, 9.9, 145, 0.0)
    tr = make_tracks(rows)
    a, b = tr.track_id.astype(str) == "a", tr.track_id.astype(str) == "b"
    tr.vx_mps[a], tr.ax_mps2[a] = -4.0, 1.5  # moving -x, acceleration +x: braking
    tr.ax_mps2[a] += 0.0
    tr.y_m[b] = np.linspace(-5, 5, b.sum())
    tr.vy_mps[b], tr.ay_mps2[b], tr.ax_mps2[b] = 1.0, 0.8, 0.3  # moving +y, speeding up; lateral 0.3 ignored
    res = mine_events(make_log(tr), square_map(), EventsConfig())
    got = {r["track_id"]: r for r in res.table.to_pylist() if r["t0_ns"] == 2_500_000_000}
    assert got["a"]["accel_lon_mps2"] == pytest.approx(-1.5)
    assert got["a"]["accel_mps2"] == pytest.approx(1.5)  # the magnitude hides the sign
    assert got["b"]["accel_lon_mps2"] == pytest.approx(0.8, abs=1e-6)


def test_events_v1_tables_migrate(tmp_path: Path) -> None:
    from rotr_data.canonical.io import read_table

    ev = _events({"train": {"m/A": 3}}).drop_columns(["accel_lon_mps2"])
    meta = {b"rotr.table": b"events", b"rotr.schema_version": b"1"}
    pq.write_table(ev.replace_schema_metadata(meta), tmp_path / "old.parquet")
    got = read_table(EVENTS, tmp_path / "old.parquet")
    assert got.column_names == EVENTS.column_names and np.isnan(got.column("accel_lon_mps2").to_numpy()).all()


def test_report_tables_cover_report_md_sections() -> None:
    ev = pa.concat_tables([_events({"train": {"m/A": 5}}), _events({"test": {"m/B": 5}})])
    stats = compute_stats(_inputs(ev, {"candidates": 20, "not_vehicle": 10, "accepted": 10,
                                       "not_selected_one_per_window": 0}))
    anchors = [a for a, *_ in report_tables(stats)]
    assert anchors[:5] == ["paper", "funnel", "coverage-splits", "coverage-logs", "shift"]
    funnel = next(r for a, _t, _h, r in report_tables(stats) if a == "funnel")
    assert ["not_vehicle", "10", "50.0%"] in funnel


# ------------------------------------------------------------------------------- the built report
@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_viz import tiny_dataset_dir

    return tiny_dataset_dir(tmp_path_factory)


def test_report_html_is_self_contained_and_complete(tiny: Path) -> None:
    html = (tiny / "stats" / "report.html").read_text()
    md = (tiny / "stats" / "report.md").read_text()
    stats = json.loads((tiny / "stats" / "stats.json").read_text())
    # No external resource: every src/href is a data URI or an in-page anchor.
    refs = re.findall(r"""(?:src|href)\s*=\s*['"]([^'"]*)['"]""", html)
    assert refs and all(r.startswith(("data:image/png;base64,", "#")) for r in refs), \
        [r[:40] for r in refs if not r.startswith(("data:", "#"))]
    assert "<script" not in html.lower() and "url(" not in html
    for uri in re.findall(r"src='data:image/png;base64,([^']+)'", html):
        assert base64.b64decode(uri)[:8] == b"\x89PNG\r\n\x1a\n"
    # Every report.md section title is in the HTML, and the warnings are listed.
    for title in re.findall(r"^## (.+)$", md, flags=re.M):
        if title not in ("Plots",):
            assert escape(title) in html, title
    for w in stats["warnings"]:
        assert escape(w["message"]) in html
    # The empty-val warning appears exactly when the split has no validation events.
    empty_val = stats["paper_table"].get("events.val", 0) == 0
    assert any(w["kind"] == "empty_val" for w in stats["warnings"]) == empty_val
    for section in ("id='warnings'", "id='map'", "id='gallery'", "id='funnel'", "id='shift'", "id='outside-grid'",
                    "id='light-signals'", "id='coverage-logs'"):
        assert section in html
    # The gallery: thumbnails of test events only, each linked to its event id.
    ev = pq.read_table(tiny / "events.parquet").to_pydict()
    split_of = dict(zip(ev["event_id"], ev["split"]))
    ids = re.findall(r"<figure class='thumb' id='event-([0-9a-f]{16})'><a href='#event-\1'", html)
    assert ids and all(split_of[i] == "test" for i in ids)
    assert "split_map.png" in md and (tiny / "stats" / "split_map.png").exists()


def test_report_is_deterministic(tiny: Path, tmp_path: Path) -> None:
    import shutil

    from rotr_data.reporting.statistics import write_report

    copy = tmp_path / "elsewhere"  # another folder: the reports do not depend on where the dataset is
    shutil.copytree(tiny, copy)
    write_report(copy)
    for name in ("report.html", "report.md", "stats.json"):
        assert (copy / "stats" / name).read_bytes() == (tiny / "stats" / name).read_bytes(), name


def test_report_with_the_gallery_in_a_second_process_is_the_same(tiny: Path, tmp_path: Path) -> None:
    """``parallel=True`` (what a build with two workers does) writes the same files as drawing it all here."""
    import shutil

    from rotr_data.reporting.statistics import write_report

    a, b = tmp_path / "here", tmp_path / "side"
    shutil.copytree(tiny, a)
    shutil.copytree(tiny, b)
    write_report(a, parallel=False)
    write_report(b, parallel=True)
    files = sorted(p.relative_to(a / "stats") for p in (a / "stats").rglob("*") if p.is_file())
    assert any(f.parts[0] == "gallery" for f in files)
    assert files == sorted(p.relative_to(b / "stats") for p in (b / "stats").rglob("*") if p.is_file())
    for f in files:
        assert (a / "stats" / f).read_bytes() == (b / "stats" / f).read_bytes(), f


def test_dataset_card(tiny: Path) -> None:
    from rotr_data.reporting.card import licence_rank

    card = (tiny / "README.md").read_text()
    for needle in ("## Sources and licences", "## Splits", "## Config", "## Loading", "## Citation",
                   "Rules of the Road", "@inproceedings{hong2019rules", "ShardDataset", "pyarrow"):
        assert needle in card, needle
    stats = json.loads((tiny / "stats" / "stats.json").read_text())
    assert f"| train | {stats['paper_table']['events.train']:,} |" in card
    assert str(tiny) not in card  # no absolute path: the card moves with the dataset
    assert (licence_rank("unknown (set the licence of your logs here)")
            < licence_rank("CC BY-NC-SA 4.0 (Argoverse 2 terms of use; non-commercial)")
            < licence_rank("CC BY 4.0") < licence_rank("CC0-1.0 (rotr synthetic sample world)"))


def test_dataset_card_orders_licences(tmp_path: Path) -> None:
    from rotr_data.reporting.card import render_card

    manifest = {"recipe": {"name": "auto"}, "stages": {"ingest": {
        "maps": [{"map_id": "m1", "licence": "CC0-1.0", "provenance": "synthetic"}],
        "logs": [{"log_id": "a", "licence": "CC0-1.0", "provenance": "synthetic"},
                 {"log_id": "b", "licence": "CC BY-NC-SA 4.0", "provenance": "av2"}]}}}
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    card = render_card(tmp_path)
    assert "bind the whole dataset: CC BY-NC-SA 4.0" in card
    assert card.index("| CC BY-NC-SA 4.0 |") < card.index("| CC0-1.0 |")


def test_dataset_card_snippets_run(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The card's Python blocks run as written, from the dataset folder."""
    pytest.importorskip("torch")
    card = (tiny / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", card, flags=re.S)
    assert len(blocks) == 3
    monkeypatch.chdir(tiny)
    scope: dict = {}
    for b in blocks:
        exec(compile(b, "README.md", "exec"), scope)
    assert scope["layers"].dtype == np.uint8 and scope["future_xy"].shape[1] == 2
    assert scope["x"].ndim == 5 and scope["x"].shape[2] == 20

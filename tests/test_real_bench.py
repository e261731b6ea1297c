"""bench/real.py's pieces on the real pool, built from every real sample into a temporary folder (skipped when
the shared data, ``ROTR_SHARED_DATA``, is absent)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import real  # noqa: E402

SHARED = Path(os.environ.get("ROTR_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="module")
def pool_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if not all((SHARED / n).is_dir() for n in real.INPUTS):
        pytest.skip(f"real samples not found in {SHARED} (ROTR_SHARED_DATA)")
    dest, absent = real.build_pool(tmp_path_factory.mktemp("real") / "pool", SHARED, log=lambda m: None)
    assert absent == []
    return dest


@pytest.fixture(scope="module")
def facts(pool_dir: Path) -> tuple[object, real.Pool]:
    from rotr_model.data import open_dataset

    src = open_dataset(pool_dir)
    return src, real.pool_facts(src, pool_dir)


def test_every_source_is_listed_with_events_or_a_reason(pool_dir: Path, facts: tuple[object, real.Pool]) -> None:
    _, pool = facts
    listing = {r["source"]: r for r in real.source_listing(pool_dir, pool.log_id)}
    assert set(listing) == set(real.SOURCES)
    for s in ("av2-sensor", "av2-motion", "waymo", "nuscenes"):
        assert listing[s]["events"] > 0 and "reason" not in listing[s]
    assert listing["waymo"]["logs"] == 2  # WOMD TFRecord + ScenarioNet: one family
    assert sum(r["events"] for r in listing.values()) == len(pool.event_ids)
    assert listing["lyft"]["events"] == 0 and "no map" in listing["lyft"]["reason"]
    assert "no_map" in listing["lyft"]["reason"]
    assert listing["interaction"]["events"] == 0 and "no intersections" in listing["interaction"]["reason"]


def test_absent_inputs_are_listed(pool_dir: Path, facts: tuple[object, real.Pool]) -> None:
    _, pool = facts
    listing = real.source_listing(pool_dir, pool.log_id, ["lyft-l5"])
    assert listing[-1]["source"] == "lyft-l5" and "not an input" in listing[-1]["reason"]
    assert real.absent_inputs(pool_dir) == []


def test_per_source_tables_and_missing_checkpoints(facts: tuple[object, real.Pool], tmp_path: Path) -> None:
    src, pool = facts
    rows, missing, _ = real.evaluate_rows(src, pool, tmp_path, boot=20, log=lambda m: None)
    assert set(rows) == {"linear", "cv", "rules"}
    assert [m["key"] for m in missing] == list(real.MODEL_KEYS)
    assert all("no checkpoint" in m["reason"] for m in missing)
    by = real.per_source(rows, pool, boot=20)
    assert {"av2-sensor", "av2-motion", "waymo", "nuscenes", "AV2"} <= set(by)
    n = {s: by[s]["cv"].summary["n_events"] for s in by}
    assert n["av2-sensor"] + n["av2-motion"] + n["waymo"] + n["nuscenes"] == len(pool.event_ids)
    assert n["AV2"] == n["av2-sensor"] + n["av2-motion"]
    # a per-source row is the pooled row's events of that source
    m = pool.source == "nuscenes"
    assert by["nuscenes"]["cv"].comps["l2_5s"][0].tolist() == rows["cv"].comps["l2_5s"][0][m].tolist()
    checks, _ = real.must_hold(rows, by, boot=20)
    gauss = [c for c in checks if "Gaussian" in c["check"] or "GMM" in c["check"]]
    assert gauss and all(c["pass"] is None and "missing" in c["detail"] for c in gauss)
    rules = next(c for c in checks if c["check"].startswith("Rules vs CV"))
    assert rules["pass"] is not None


def test_resampling_unit_falls_back_to_scenes(facts: tuple[object, real.Pool]) -> None:
    from rotr_model.metrics import resampling_units

    src, pool = facts
    u = resampling_units(["a/1", "", None], ["log1", "log2", "log3"])
    assert u.tolist() == ["a/1", "scene:log2", "scene:log3"]
    # a source without intersection ids: its events are resampled by scene (log)
    w = pool.source == "waymo"
    units = pool.units.copy()
    units[w] = resampling_units([""] * int(w.sum()), np.asarray(pool.log_id)[w])
    p2 = real.Pool(**{**vars(pool), "units": units})
    assert real.unit_note(p2, w).startswith("2 scenes")
    rows, _, _ = real.evaluate_rows(src, p2, None, boot=20, log=lambda m: None)
    by = real.per_source(rows, p2, boot=20)
    assert by["waymo"]["cv"].summary["n_intersections"] == 2  # the two Waymo scenes
    assert by["nuscenes"]["cv"].summary["n_intersections"] == len(set(pool.units[pool.source == "nuscenes"]))


def test_report_runs_on_the_pool(pool_dir: Path, tmp_path: Path) -> None:
    doc, text = real.report(pool_dir, None, boot=20, log=lambda m: None)
    real.write(tmp_path, doc, text)
    assert (tmp_path / "real_results.json").is_file() and (tmp_path / "real.md").is_file()
    assert "| lyft | 1 | 0 |" in text and "per difficulty bin" in text
    assert set(doc["difficulty"]["bins"]) >= {"easy", "medium", "hard"}
    assert [r["name"] for r in doc["rows"]][:3] == ["Linear", "Constant velocity", "Rules (lane follower)"]


def test_zero_acceleration_probe_zeroes_only_the_targets_acceleration(monkeypatch: pytest.MonkeyPatch) -> None:
    """``--zero-acceleration``: the kinematics input keeps the velocity and loses the acceleration, and the
    raster loses the target's ax/ay channels (2, 3) in every frame and nothing else."""
    import torch

    import rotr_model.evaluate as ev

    monkeypatch.setattr(ev, "kinematics", ev.kinematics)  # restored after the test
    monkeypatch.setattr(ev, "dense_input", lambda s, b, c, d: torch.ones(2, 6, 20, 4, 4))
    real.zero_acceleration_inputs()
    batch = {"t0_vel": np.array([[3.0, 1.0], [0.5, -2.0]], np.float32),
             "t0_acc": np.array([[1.0, -0.5], [2.0, 0.25]], np.float32)}
    kin = ev.kinematics(batch, "cpu")
    assert kin[:, :2].tolist() == [[3.0, 1.0], [0.5, -2.0]] and not kin[:, 2:].any()

    class Cfg:
        channels = ("target", "other", "dynamic", "road")

    x = ev.dense_input(None, batch, Cfg(), "cpu")
    assert not x[:, :, 2:4].any() and bool((x[:, :, :2] == 1).all()) and bool((x[:, :, 4:] == 1).all())
    Cfg.channels = ("other", "road")
    assert bool((ev.dense_input(None, batch, Cfg(), "cpu") == 1).all())  # no target group: nothing to zero

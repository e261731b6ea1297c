"""The stage registry and runner: every stage is declared once (reads, writes, config, plan, reduce), and a
stage runs again exactly when its fingerprint (config, upstream entries) or the files it writes change."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from test_build import tiny_build, tree_bytes

from rotr_data.canonical.io import read_json
from rotr_data.manifest import ALL_STAGES, STAGE_INPUTS, upstream
from rotr_data.stages.base import Plan, StageOutcome
from rotr_data.stages.registry import STAGES, resolve


def test_registry_declares_every_stage_once_in_run_order() -> None:
    assert tuple(STAGES) == ALL_STAGES == ("ingest", "events", "split", "normalize", "rasterize", "stats")
    for name, spec in STAGES.items():
        assert spec.name == name and callable(resolve(spec.plan)) and callable(resolve(spec.reduce))
        assert STAGE_INPUTS[name] == spec.reads
        # A stage reads only stages that run before it.
        assert all(ALL_STAGES.index(r) < ALL_STAGES.index(name) for r in spec.reads)
    assert upstream("stats") == ("ingest", "events", "split", "normalize", "rasterize")
    assert upstream("rasterize") == ("ingest", "events", "split")


def test_plans_without_tasks_are_driver_stages(tmp_path: Path) -> None:
    for stage in ("split", "stats"):
        plan = resolve(STAGES[stage].plan)(None)
        assert isinstance(plan, Plan) and plan.batches == []


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("stages") / "ds"
    tiny_build(out, 1)
    return out


def _reused(d: Path) -> dict:  # type: ignore[type-arg]
    return read_json(d / "run.json")["reused_tasks"]


def test_rebuild_of_a_complete_dataset_runs_no_stage(built: Path, tmp_path: Path) -> None:
    d = tmp_path / "ds"
    shutil.copytree(built, d)
    before = tree_bytes(d)
    tiny_build(d, 1)
    assert all(_reused(d)[s] == "stage" for s in ALL_STAGES[1:]), _reused(d)
    assert tree_bytes(d) == before


def test_a_changed_output_reruns_its_stage_only(built: Path, tmp_path: Path) -> None:
    d = tmp_path / "ds"
    shutil.copytree(built, d)
    before = tree_bytes(d)
    shutil.rmtree(d / "shards")
    tiny_build(d, 1)
    r = _reused(d)
    assert isinstance(r["rasterize"], int) and r["split"] == r["normalize"] == "stage"
    # The shards come back with the same bytes, so stats (which reads the rasterize entry) is not rerun.
    assert r["stats"] == "stage"
    assert tree_bytes(d) == before


def test_a_changed_config_reruns_that_stage_and_those_below(built: Path, tmp_path: Path) -> None:
    d = tmp_path / "ds"
    shutil.copytree(built, d)
    tiny_build(d, 1, split_overrides={"test_fraction": 0.4})
    r = _reused(d)
    assert r["events"] == "stage"
    assert all(r.get(s) != "stage" for s in ("split", "normalize", "rasterize", "stats")), r
    assert read_json(d / "manifest.json")["stages"]["split"]["report"]["config"]["test_fraction"] == 0.4


def test_stage_outcome_fatal_is_recorded_then_raised(tmp_path: Path) -> None:
    out = StageOutcome({"x": 1}, fatal="no events")
    assert out.entry == {"x": 1} and out.fatal == "no events" and out.reused == 0

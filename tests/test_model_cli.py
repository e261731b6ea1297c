"""rotr-model CLI on a real tiny dataset (rotr-data build --recipe sample_world_tiny + rasterize)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from rotr_model.cli import cli


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("tiny") / "ds"
    exe = [sys.executable, "-m", "rotr_data"]
    subprocess.run([*exe, "build", "--recipe", "sample_world_tiny", "--out", str(d), "-j", "2", "-q"], check=True,
                   capture_output=True)
    subprocess.run([*exe, "rasterize", str(d), "-j", "2", "-q"], check=True, capture_output=True)
    return d


def _ok(args: list[str]) -> str:
    r = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return r.output


def _metrics(path: Path) -> dict:
    return json.loads(path.read_text())["metrics"]


def test_help_has_examples() -> None:
    for cmd in ([], ["train"], ["eval"], ["ablation"], ["info"]):
        assert "Examples:" in _ok([*cmd, "--help"])


def test_user_errors_exit_2(tmp_path: Path) -> None:
    r = CliRunner().invoke(cli, ["eval", str(tmp_path / "nope"), "--baseline", "linear"])
    assert r.exit_code == 2
    assert r.output.strip().startswith("error:") and len(r.output.strip().splitlines()) == 1


def test_baseline_eval_deterministic_and_round_trip(dataset: Path, tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    out = _ok(["eval", str(dataset), "--baseline", "linear", "--out", str(a), "--quiet", "--boot", "50"])
    assert "| linear |" in out and "L2 5s" in out
    _ok(["eval", str(dataset), "--baseline", "linear", "--out", str(b), "--quiet", "--boot", "50"])
    assert _metrics(a / "metrics.json") == _metrics(b / "metrics.json")
    doc = json.loads((a / "metrics.json").read_text())
    assert {"l2_5s", "rmse", "hit_1s", "min_ade1", "brier_min_fde1", "outside_share"} <= set(doc["metrics"])
    assert doc["by_maneuver"]
    _ok(["eval", str(dataset), "--predictions", str(a / "predictions.parquet"), "--out", str(c), "--quiet",
         "--boot", "50"])
    ma, mc = _metrics(a / "metrics.json"), _metrics(c / "metrics.json")
    for k in ma:
        assert mc[k]["value"] == pytest.approx(ma[k]["value"], rel=1e-6, nan_ok=True), k


def test_rules_and_cv_baselines(dataset: Path, tmp_path: Path) -> None:
    for name in ("rules", "cv"):
        _ok(["eval", str(dataset), "--baseline", name, "--out", str(tmp_path / name), "--quiet", "--boot", "20"])
        assert (tmp_path / name / "predictions.parquet").is_file()


def test_train_checkpoint_eval_resume(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    base = ["train", str(dataset), "--model", "gaussian", "--size", "tiny", "--max-batches", "2", "--batch-size",
            "8", "--quiet", "--device", "cpu", "--out", str(run)]
    _ok([*base, "--epochs", "1"])
    ck = torch.load(run / "last.pt", weights_only=True)
    assert ck["epoch"] == 1 and "state_dict" in ck
    assert (run / "config.json").is_file() and (run / "epochs.csv").is_file() and (run / "epochs.json").is_file()
    r = CliRunner().invoke(cli, [*base, "--epochs", "2"])
    assert r.exit_code == 2 and "--resume" in r.output
    _ok([*base, "--epochs", "2", "--resume"])
    assert len(json.loads((run / "epochs.json").read_text())) == 2
    out = _ok(["eval", str(dataset), "--checkpoint", str(run / "best.pt"), "--quiet", "--boot", "20",
               "--device", "cpu"])
    assert "run" in out
    assert "nll" in _metrics(run / "eval-test" / "metrics.json")


def test_grid_model_eval(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "grid"
    _ok(["train", str(dataset), "--model", "grid", "--decoder", "gru", "--size", "tiny", "--max-batches", "1",
         "--epochs", "1", "--quiet", "--device", "cpu", "--out", str(run), "--channels", "target,road"])
    out = _ok(["eval", str(dataset), "--checkpoint", str(run / "best.pt"), "--quiet", "--boot", "20",
               "--max-events", "2", "--top-k", "2", "--device", "cpu"])
    assert "oracle top-2" in out
    doc = json.loads((run / "eval-test" / "metrics.json").read_text())
    assert doc["n_events"] == 2 and "grid_nll" in doc["extra"]


def test_ablation_gaussian(dataset: Path, tmp_path: Path) -> None:
    out = _ok(["ablation", str(dataset), "--heads", "gaussian", "--size", "tiny", "--epochs", "1", "--max-batches",
               "1", "--quiet", "--device", "cpu", "--boot", "20", "--out", str(tmp_path / "abl")])
    text = (tmp_path / "abl" / "ablation.md").read_text()
    for row in ("target", "+ other", "+ road", "+ road, GRU decoder"):
        assert f"| gaussian | {row} |" in text
    assert "L2 5s" in out

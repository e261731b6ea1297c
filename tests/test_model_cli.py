"""rotr-model CLI on a real tiny dataset (rotr-data build --recipe sample_world_tiny + rasterize)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rotr_model.cli import cli


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import tiny_world_copy

    return tiny_world_copy(tmp_path_factory, "tiny")  # the session's tiny dataset (built and rasterized), a copy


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


def test_init_fine_tunes_a_checkpoint_with_its_scales(dataset: Path, tmp_path: Path) -> None:
    from rotr_model.data import open_dataset
    from rotr_model.train import load_checkpoint, train

    base_run, ft = tmp_path / "base", tmp_path / "ft"
    _ok(["train", str(dataset), "--model", "gaussian", "--preset", "cpu", "--size", "tiny", "--max-batches", "2",
         "--batch-size", "8", "--epochs", "1", "--quiet", "--device", "cpu", "--out", str(base_run)])
    m0, ck0 = load_checkpoint(base_run / "best.pt")
    # Model options left out take the checkpoint's (cpu preset, tiny size); a learning rate of ~0 keeps the
    # weights, which shows the run started from them rather than from a random init.
    _ok(["train", str(dataset), "--model", "gaussian", "--init", str(base_run / "best.pt"), "--lr", "1e-12",
         "--max-batches", "1", "--batch-size", "8", "--epochs", "1", "--quiet", "--device", "cpu", "--out", str(ft)])
    m1, ck1 = load_checkpoint(ft / "best.pt")
    assert ck1["model_config"] == ck0["model_config"]
    w0 = {k: v for k, v in m0.state_dict().items() if k.endswith("weight")}
    w1 = m1.state_dict()
    assert w0 and all(torch.allclose(w0[k], w1[k], atol=1e-6) for k in w0)
    cfg = json.loads((ft / "config.json").read_text())
    assert cfg["init"]["path"] == str(base_run / "best.pt") and len(cfg["init"]["sha256"]) == 64
    assert cfg["init"]["epochs"] == 1
    # A dataset with other normalization scales is trained under the checkpoint's, which the result records.
    src = open_dataset(dataset)
    other = src.with_scales(np.asarray(ck0["dataset"]["scales"], np.float32) * 3.0)
    from rotr_model.cli import _configs

    mcfg = m0.cfg
    _, tcfg = _configs(other, "gaussian", "oneshot", "target,other,dynamic,road", "tiny", "3,4", 6, preset="cpu",
                       epochs=1, batch_size=8, lr=None, sgd_lr=1e-5, plateau_patience=None,
                       mse_pretrain_epochs=None, select_by=None, schedule=None, augment=None, max_batches=1,
                       max_seconds=0.0, threads=0, seed=0, no_amp=False, tensorboard=False)
    train(other, mcfg, tcfg, tmp_path / "ft2", device="cpu", progress=False, log=lambda m: None,
          init=base_run / "best.pt")
    _, ck2 = load_checkpoint(tmp_path / "ft2" / "best.pt")
    np.testing.assert_allclose(ck2["dataset"]["scales"], ck0["dataset"]["scales"], rtol=1e-6)
    # --resume of a fine-tune keeps its init record.
    _ok(["train", str(dataset), "--model", "gaussian", "--init", str(base_run / "best.pt"), "--max-batches", "1",
         "--batch-size", "8", "--epochs", "2", "--quiet", "--device", "cpu", "--out", str(ft), "--resume"])
    assert json.loads((ft / "config.json").read_text())["init"]["sha256"] == cfg["init"]["sha256"]


def test_init_with_an_incompatible_checkpoint_is_one_error_line(dataset: Path, tmp_path: Path) -> None:
    from rotr_model.checkpoint import InitMismatchError, fine_tune_config, load_checkpoint
    from rotr_model.models import ModelConfig

    run = tmp_path / "g"
    _ok(["train", str(dataset), "--model", "gaussian", "--size", "tiny", "--max-batches", "1", "--batch-size", "8",
         "--epochs", "1", "--quiet", "--device", "cpu", "--out", str(run)])
    for extra, needle in ((["--model", "grid"], "--model: checkpoint head 'gaussian', asked 'grid'"),
                          (["--model", "gaussian", "--size", "small"], "--size: checkpoint widths"),
                          (["--model", "gaussian", "--channels", "target"], "--channels")):
        r = CliRunner().invoke(cli, ["train", str(dataset), *extra, "--init", str(run / "best.pt"), "--quiet",
                                     "--device", "cpu", "--epochs", "1", "--out", str(tmp_path / "x")])
        assert r.exit_code == 2, r.output
        line = r.output.strip()
        assert line.startswith("error:") and len(line.splitlines()) == 1 and needle in line, line
        assert "cannot fine-tune" in line and str(run / "best.pt") in line
        assert not (tmp_path / "x" / "config.json").exists()
    _, ck = load_checkpoint(run / "best.pt")
    other_raster = ModelConfig.from_json({**ck["model_config"], "size_px": 64})
    with pytest.raises(InitMismatchError, match="raster size_px: checkpoint 128, dataset 64"):
        fine_tune_config(ck["model_config"], other_raster, set(), "ck.pt")
    r = CliRunner().invoke(cli, ["train", str(dataset), "--model", "gaussian", "--init", str(tmp_path / "no.pt"),
                                 "--quiet", "--out", str(tmp_path / "y")])
    assert r.exit_code == 2 and r.output.startswith("error:") and "no such checkpoint" in r.output

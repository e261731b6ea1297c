"""Training recipe, presets, bad input, cross-source evaluation and the exact 90° augmentation."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rotr_model import evaluate as E
from rotr_model.cli import SIZE_HELP, cli
from rotr_model.context import SIGNED_ROUTE_FEATURES, mirror_x
from rotr_model.data import VECTOR_CHANNEL_PAIRS, rotate90
from rotr_model.gridmap import GridGeometry
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.models.model import SIZES
from rotr_model.testing import FakeSource
from rotr_model.train import TrainConfig, train
from rotr_model.train_config import PRESETS


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("tiny-recipe") / "ds"
    # Without a validation split: what train and eval do then is what these tests check.
    subprocess.run([sys.executable, "-m", "rotr_data", "build", "--recipe", "sample_world_tiny", "--out", str(d),
                    "--val-fraction", "0", "-j", "2", "-q"], check=True, capture_output=True)
    return d


def _invoke(args: list[str]):
    return CliRunner().invoke(cli, args, catch_exceptions=False)


def _one_error_line(r, *words: str) -> None:
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_train_bad_preset_and_learning_rate(dataset: Path, tmp_path: Path) -> None:
    base = ["train", str(dataset), "--model", "gaussian", "--size", "tiny", "--quiet", "--out", str(tmp_path / "r")]
    _one_error_line(_invoke([*base, "--preset", "fast"]), "--preset", "'fast'", "paper", "cpu")
    _one_error_line(_invoke([*base, "--lr", "0"]), "--lr", "positive")
    _one_error_line(_invoke([*base, "--lr", "-1e-3"]), "--lr")
    _one_error_line(_invoke([*base, "--size", "huge"]), "--size", "paper")
    _one_error_line(_invoke(["train", str(dataset), "--model", "grid", "--residual", "cv", "--size", "tiny",
                             "--out", str(tmp_path / "g")]), "--residual")
    _one_error_line(_invoke(["train", str(dataset), "--model", "grid", "--residual", "route", "--size", "tiny",
                             "--out", str(tmp_path / "g")]), "--residual route")
    _one_error_line(_invoke([*base, "--grid-prior"]), "--grid-prior", "grid head")
    assert not (tmp_path / "r").exists()


def test_size_help_lists_every_preset() -> None:
    assert set(SIZE_HELP) == set(SIZES)
    text = " ".join(_invoke(["train", "--help"]).output.split())
    for name in SIZES:
        assert f"{name}:" in text
    assert "--max-seconds" in text and "--preset" in text


def test_eval_split_without_events_is_a_named_error(dataset: Path, tmp_path: Path) -> None:
    for method in (["--baseline", "linear"], ["--baseline", "cv"], ["--baseline", "rules"]):
        _one_error_line(_invoke(["eval", str(dataset), *method, "--split", "val", "--quiet", "--out",
                                 str(tmp_path / "e")]), "split 'val' has no events", "train (")


def test_no_val_split_warns_and_does_not_select_on_train(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    r = _invoke(["train", str(dataset), "--model", "gaussian", "--size", "tiny", "--preset", "cpu", "--epochs", "2",
                 "--max-batches", "2", "--batch-size", "8", "--quiet", "--device", "cpu", "--out", str(run)])
    assert r.exit_code == 0, r.output
    assert "WARNING: the dataset has no val split" in r.stderr
    hist = json.loads((run / "epochs.json").read_text())
    assert all(h["val_split"].startswith("none") for h in hist)
    best = torch.load(run / "best.pt", weights_only=True)
    assert best["epoch"] == 2  # the last epoch, not the one with the lowest training loss
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"]["kinematics"] and cfg["model"]["residual"] == "route" and cfg["model"]["context"]
    assert cfg["train"]["schedule"] == "cosine" and cfg["train"]["augment"] == "rot90-mirror"


def test_grid_eval_prints_expected_time(dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "grid"
    r = _invoke(["train", str(dataset), "--model", "grid", "--size", "tiny", "--max-batches", "1", "--epochs", "1",
                 "--quiet", "--device", "cpu", "--out", str(run)])
    assert r.exit_code == 0, r.output
    monkeypatch.setattr(E, "GRID_ETA_EVENTS", 2)
    r = _invoke(["eval", str(dataset), "--checkpoint", str(run / "best.pt"), "--quiet", "--boot", "10",
                 "--top-k", "2", "--device", "cpu"])
    assert r.exit_code == 0, r.output
    assert "grid decoding:" in r.stderr and "expected" in r.stderr and "--max-events" in r.stderr
    r = _invoke(["eval", str(dataset), "--checkpoint", str(run / "best.pt"), "--quiet", "--boot", "10",
                 "--top-k", "2", "--device", "cpu", "--max-events", "2"])
    assert "grid decoding:" not in r.stderr


def _copy(src: Path, dst: Path, edit) -> Path:
    shutil.copytree(src, dst)
    m = json.loads((dst / "manifest.json").read_text())
    edit(m["stages"])
    (dst / "manifest.json").write_text(json.dumps(m, indent=1))
    return dst


def test_checkpoint_carries_scales_and_raster_config(dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "g"
    r = _invoke(["train", str(dataset), "--model", "gaussian", "--size", "tiny", "--max-batches", "2", "--epochs",
                 "1", "--quiet", "--device", "cpu", "--out", str(run)])
    assert r.exit_code == 0, r.output
    ck = torch.load(run / "best.pt", weights_only=True)
    rec = json.loads(ck["dataset"])
    man = json.loads((dataset / "manifest.json").read_text())["stages"]
    assert rec["scales"] == pytest.approx(man["normalize"]["scales"])
    assert rec["raster"]["size_px"] == 128 and rec["raster"]["align"] == "map"

    def scaled(st: dict) -> None:
        st["normalize"]["scales"] = [10 * s for s in st["normalize"]["scales"]]

    other = _copy(dataset, tmp_path / "other", scaled)
    base = ["--checkpoint", str(run / "best.pt"), "--quiet", "--boot", "10", "--device", "cpu"]
    assert _invoke(["eval", str(dataset), *base, "--out", str(tmp_path / "a")]).exit_code == 0
    assert _invoke(["eval", str(other), *base, "--out", str(tmp_path / "b")]).exit_code == 0
    ma = json.loads((tmp_path / "a" / "metrics.json").read_text())["metrics"]
    mb = json.loads((tmp_path / "b" / "metrics.json").read_text())["metrics"]
    # the other dataset's own scales would change the inputs tenfold; the checkpoint's make them identical
    assert mb["l2_5s"]["value"] == pytest.approx(ma["l2_5s"]["value"], rel=1e-6)

    def wider(st: dict) -> None:
        # A consistent dataset rasterized wider: shards and scales in one frame, not the checkpoint's.
        st["rasterize"]["config"]["extent_m"] = 60.0
        if "extent_m" in st["normalize"].get("config", {}):
            st["normalize"]["config"]["extent_m"] = 60.0

    bad = _copy(dataset, tmp_path / "bad", wider)
    _one_error_line(_invoke(["eval", str(bad), *base, "--out", str(tmp_path / "c")]),
                    "raster config incompatible", "extent_m")


def _augment_case(g: int, seed: int, masked: tuple[int, int]) -> tuple[
        GridGeometry, np.random.Generator, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A (3, 5) future (one step ``masked`` off the grid) and an (3, 2, 20, 8, 8) raster with vx = 1 and a road
    colour of 0.5 at pixel (2, 5): (geometry, the generator that drew it, xy, cells, raster)."""
    geo = GridGeometry(g, 50.0)
    rng = np.random.default_rng(seed)
    xy = torch.as_tensor(rng.uniform(-20, 20, (3, 5, 2)), dtype=torch.float32)
    cell = torch.as_tensor(geo.xy_to_cell(xy.numpy()))
    cell[masked] = -1
    x = torch.zeros(3, 2, 20, 8, 8)
    x[0, 1, 0, 2, 5] = 1.0  # vx = 1 at pixel (2, 5)
    x[0, 1, 17, 2, 5] = 0.5  # road colour follows the pixel
    return geo, rng, xy, cell, x


def test_rotate90_is_exact() -> None:
    g = 64
    geo, _rng, xy, cell, x = _augment_case(g, 0, (0, 4))
    kin = torch.tensor([[1.0, 0.0, 0.0, 2.0]] * 3)
    xr, tr, kr = rotate90(x, {"future_xy": xy, "future_cell": cell}, kin, 1, g)
    # a counter-clockwise quarter turn: pixel (r, c) -> (W - 1 - c, r), (x, y) -> (-y, x)
    assert xr[0, 1, 0, 2, 2] == 0 and xr[0, 1, 1, 2, 2] == 1.0 and xr[0, 1, 17, 2, 2] == 0.5
    assert torch.allclose(tr["future_xy"], torch.stack([-xy[..., 1], xy[..., 0]], -1))
    want = torch.as_tensor(geo.xy_to_cell(tr["future_xy"].numpy()))
    want[0, 4] = -1
    assert torch.equal(tr["future_cell"], want)
    assert torch.allclose(kr[0], torch.tensor([0.0, 1.0, -2.0, 0.0]))
    x4, t4, k4 = x, {"future_xy": xy, "future_cell": cell}, kin
    for _ in range(4):
        x4, t4, k4 = rotate90(x4, t4, k4, 1, g)
    assert torch.equal(x4, x) and torch.equal(t4["future_cell"], cell) and torch.allclose(k4, kin)
    assert len(VECTOR_CHANNEL_PAIRS) == 4


def test_mirror_is_exact_and_turns_right_hand_into_left_hand_traffic() -> None:
    from rotr_model.context import CONTEXT_FEATURES, LEAD_FEATURES

    g = 64
    geo, rng, xy, cell, x = _augment_case(g, 1, (1, 2))
    x[0, 1, 1, 2, 5] = 0.25  # vy
    kin = torch.tensor([[1.0, 2.0, 3.0, 4.0]] * 3)
    feat = torch.as_tensor(rng.uniform(-1, 1, (3, CONTEXT_FEATURES)), dtype=torch.float32)
    route = torch.as_tensor(rng.uniform(-20, 20, (3, 41, 2)), dtype=torch.float32)
    ctx = {"feat": feat, "route_xy": route, "route_s": torch.ones(3, 5)}
    xm, tm, km, cm = mirror_x(x, {"future_xy": xy, "future_cell": cell}, kin, g, ctx)
    # column c -> W - 1 - c, vx -> -vx, vy and the colours kept
    assert xm[0, 1, 0, 2, 2] == -1.0 and xm[0, 1, 1, 2, 2] == 0.25 and xm[0, 1, 17, 2, 2] == 0.5
    assert xm[0, 1, 0, 2, 5] == 0
    assert torch.allclose(tm["future_xy"], xy * torch.tensor([-1.0, 1.0]))
    want = torch.as_tensor(geo.xy_to_cell(tm["future_xy"].numpy()))
    want[1, 2] = -1
    assert torch.equal(tm["future_cell"], want)
    assert torch.allclose(km[0], torch.tensor([-1.0, 2.0, -3.0, 4.0]))
    assert torch.allclose(cm["route_xy"], route * torch.tensor([-1.0, 1.0]))
    signed = [LEAD_FEATURES + j for j in SIGNED_ROUTE_FEATURES]
    others = [j for j in range(CONTEXT_FEATURES) if j not in signed]
    assert torch.equal(cm["feat"][:, signed], -feat[:, signed]) and torch.equal(cm["feat"][:, others], feat[:, others])
    assert torch.equal(ctx["feat"], feat)  # the input batch is not modified
    x2, t2, k2, c2 = mirror_x(xm, tm, km, g, cm)
    assert torch.equal(x2, x) and torch.equal(t2["future_cell"], cell) and torch.equal(k2, kin)
    assert torch.equal(c2["feat"], feat) and torch.equal(c2["route_xy"], route)
    # With the quarter turns: the 8 symmetries of the square, all distinct on a generic image.
    img = torch.as_tensor(rng.uniform(size=(1, 1, 20, 8, 8)), dtype=torch.float32)
    t0 = {"future_xy": xy[:1], "future_cell": cell[:1]}
    seen = set()
    for k in range(4):
        xr, tr, _ = rotate90(img, t0, None, k, g)
        for m in (False, True):
            xx = mirror_x(xr, tr, None, g)[0] if m else xr
            seen.add(tuple(np.round(xx[0, 0, 17].numpy().ravel(), 6)))
    assert len(seen) == 8


def test_training_with_the_mirror_augmentation(tmp_path: Path) -> None:
    src = FakeSource({"train": 16, "val": 8})
    cfg = ModelConfig.from_dataset(src.info, size="tiny", kinematics=True)
    for aug in ("mirror", "rot90-mirror"):
        rec = train(src, cfg, TrainConfig(epochs=1, batch_size=4, augment=aug, threads=1), tmp_path / aug,
                    device="cpu", progress=False, log=lambda *_: None)
        assert rec["epoch"] == 1
    r = CliRunner().invoke(cli, ["train", str(tmp_path), "--model", "gaussian", "--augment", "flip", "--out",
                                 str(tmp_path / "x")])
    assert r.exit_code == 2 and "flip" in r.output


def test_residual_over_constant_velocity_and_kinematics() -> None:
    src = FakeSource({"train": 8, "val": 4})
    cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="cv", kinematics=True)
    m = RotrModel(cfg).eval()
    torch.nn.init.zeros_(m.gauss.fc.weight)
    torch.nn.init.zeros_(m.gauss.fc.bias)
    x = torch.rand(2, cfg.history_frames, 20, cfg.size_px, cfg.size_px)
    kin = torch.tensor([[3.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    mu = m.predict(x, kin=kin)["mu"][:, 0]
    ts = torch.arange(1, cfg.future_steps + 1, dtype=torch.float32) * cfg.future_dt_s
    assert torch.allclose(mu, kin[:, None, :2] * ts[None, :, None], atol=1e-6)
    with pytest.raises(ValueError, match="kin"):
        m.predict(x)


def test_presets_and_cosine_schedule(tmp_path: Path) -> None:
    assert set(PRESETS) == {"paper", "cpu"}
    assert PRESETS["paper"]["lr"] == 1e-4 and not PRESETS["paper"]["kinematics"]
    src = FakeSource({"train": 16, "val": 8})
    cfg = ModelConfig.from_dataset(src.info, size="tiny", kinematics=True)
    rec = train(src, cfg, TrainConfig(epochs=2, batch_size=4, lr=1e-3, schedule="cosine", augment="rot90",
                                      threads=1), tmp_path / "r", device="cpu", progress=False, log=lambda *_: None)
    assert rec["epoch"] == 2 and rec["lr"] < 1e-3 * 0.2  # annealed towards 0 by the end of the run
    assert rec["val_split"] == "val"


def test_kinematics_clip_an_impossible_acceleration() -> None:
    from rotr_model.data import ACCEL_LIMIT_MPS2, kinematics

    b = {"t0_vel": np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]], np.float32),
         "t0_acc": np.array([[0.6, -0.8], [0.0, -16.0], [np.nan, 0.0]], np.float32)}
    k = kinematics(b, "cpu")
    assert torch.allclose(k[0], torch.tensor([3.0, 4.0, 0.6, -0.8]))  # a plausible one is kept as is
    assert torch.allclose(k[1], torch.tensor([0.0, 0.0, 0.0, -ACCEL_LIMIT_MPS2]))  # 16 m/s²: a tracking error
    assert torch.isfinite(k).all()

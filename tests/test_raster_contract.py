"""The raster contract (``rotr_data.raster.contract``): one definition for the dataset, the model config and
the checkpoint/dataset compatibility check; checkpoints in the format written before it still load."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from rotr_data.configmodel import StrictConfig  # noqa: E402
from rotr_data.errors import ConfigError  # noqa: E402
from rotr_data.raster.contract import RasterContract  # noqa: E402
from rotr_data.shards import DatasetInfo  # noqa: E402
from rotr_model.checkpoint import (  # noqa: E402
    RasterConfigMismatchError,
    checkpoint_view,
    dataset_record,
    load_checkpoint,
)
from rotr_model.models import ModelConfig, RotrModel  # noqa: E402
from rotr_model.testing import FakeSource  # noqa: E402
from rotr_model.train import TrainConfig  # noqa: E402

# What the code before the contract wrote (ModelConfig.to_json(), dataclasses.asdict(TrainConfig()) and the
# dataset record of a FakeSource), kept literally: these files must keep loading, and keep being written so.
OLD_MODEL_CONFIG = {
    "head": "gaussian", "decoder": "oneshot", "history_frames": 6, "in_channels": 20, "size_px": 128,
    "future_steps": 5, "grid_cells": 64, "extent_m": 50.0, "widths": [4, 8, 8, 16, 16], "depths": [1, 1, 1, 1, 1],
    "latent": 32, "temporal_kernels": [3, 4], "modes": 6, "gumbel_tau": 0.5, "pos_scale_m": 10.0,
    "grid_channels": 8, "stem_pool": 1, "channels": ["target", "other", "dynamic", "road"], "kinematics": False,
    "residual": "none", "context": False, "grid_prior": False, "future_dt_s": 1.0}
OLD_TRAIN_CONFIG = {
    "epochs": 10, "batch_size": 16, "lr": 0.0001, "sgd_lr": 1e-05, "sgd_momentum": 0.9, "plateau_patience": 2,
    "mse_pretrain_epochs": 0, "select_by": "loss", "weight_decay": 0.0, "seed": 0, "max_batches": 0,
    "max_seconds": 0.0, "amp": True, "tensorboard": False, "threads": 0, "schedule": "plateau", "mean_loss": "nll",
    "augment": "none"}
OLD_DATASET_RECORD = {
    "raster": {"history_frames": 6, "channels": 20, "size_px": 128, "extent_m": 50.0, "future_steps": 5,
               "future_dt_s": 1.0, "grid_cells": 64, "grid_forward_offset_m": 0.0, "align": "map"},
    "scales": None}


def test_dataset_info_holds_the_contract() -> None:
    raster = RasterContract(size_px=64, extent_m=40.0, align="heading", grid_forward_offset_m=5.0)
    info = DatasetInfo("d", raster, scales=np.ones(14, np.float32))
    assert (info.size_px, info.extent_m, info.align, info.grid_forward_offset_m) == (64, 40.0, "heading", 5.0)
    assert info.history_frames == 6 and info.channels == 20
    flat = DatasetInfo("d", size_px=64, extent_m=40.0, align="heading", grid_forward_offset_m=5.0,
                       scales=np.ones(14, np.float32))
    assert flat.raster == raster
    # data.ShardSource.with_scales copies the info with dataclasses.replace
    other = dataclasses.replace(info, scales=np.full(14, 2.0, np.float32))
    assert other.raster == raster and float(other.scales[0]) == 2.0
    with pytest.raises(TypeError, match="size_pix"):
        DatasetInfo("d", size_pix=64)
    assert RasterContract.of(info) is raster


def test_contract_record_is_the_checkpoint_record() -> None:
    assert dataset_record(FakeSource({"train": 4}).info) == OLD_DATASET_RECORD
    assert RasterContract().to_record() == OLD_DATASET_RECORD["raster"]
    assert RasterContract().mismatches({**OLD_DATASET_RECORD["raster"], "size_px": 64, "later_key": 1}) == [
        "size_px: checkpoint 64, dataset 128"]


def test_configs_are_strict_models_writing_the_same_json() -> None:
    assert issubclass(ModelConfig, StrictConfig) and issubclass(TrainConfig, StrictConfig)
    cfg = ModelConfig.from_json(OLD_MODEL_CONFIG)
    assert cfg.to_json() == OLD_MODEL_CONFIG
    assert json.dumps(cfg.to_json()) == json.dumps(OLD_MODEL_CONFIG)
    assert json.dumps(TrainConfig().to_json()) == json.dumps(OLD_TRAIN_CONFIG)
    assert ModelConfig.from_dataset(DatasetInfo("d", size_px=64, future_dt_s=0.5), size="tiny").raster_fields()[
        "size_px"] == 64
    with pytest.raises(ConfigError, match="widht"):
        ModelConfig(widht=3)
    with pytest.raises(Exception, match="frozen"):
        cfg.head = "grid"  # type: ignore[misc]


def _old_checkpoint(path: Path) -> Path:
    """A best.pt as the code before the contract wrote it (format rotr_model.checkpoint/1)."""
    torch.manual_seed(0)
    model = RotrModel(ModelConfig.from_json(OLD_MODEL_CONFIG))
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    ck = {"format": "rotr_model.checkpoint/1", "model_config": json.dumps(OLD_MODEL_CONFIG),
          "train_config": json.dumps(OLD_TRAIN_CONFIG), "state_dict": model.state_dict(),
          "optimizer": opt.state_dict(), "history": json.dumps([{"epoch": 1, "val_loss": 1.0}]),
          "dataset": json.dumps(OLD_DATASET_RECORD), "epoch": 1, "phase": "adam", "best_val": 1.0,
          "bad_epochs": 0}
    torch.save(ck, path)
    return path


def test_old_checkpoint_loads_and_is_checked_against_the_contract(tmp_path: Path) -> None:
    path = _old_checkpoint(tmp_path / "best.pt")
    model, ck = load_checkpoint(path)
    assert model.cfg.to_json() == OLD_MODEL_CONFIG and ck["train_config"] == OLD_TRAIN_CONFIG
    ref = RotrModel(ModelConfig.from_json(OLD_MODEL_CONFIG))
    ref.load_state_dict(torch.load(path, weights_only=True)["state_dict"])
    x = torch.randn(2, 6, 20, 128, 128)
    model.eval()
    ref.eval()
    with torch.no_grad():
        assert torch.equal(model(x)["mu"], ref(x)["mu"])
    same = FakeSource({"train": 4})
    assert checkpoint_view(same, ck, path) is same
    other = FakeSource({"train": 4}, info=DatasetInfo("", RasterContract(size_px=64), scales={}))
    with pytest.raises(RasterConfigMismatchError, match="size_px: checkpoint 128, dataset 64"):
        checkpoint_view(other, ck, path)

"""rotr_model.lightning with the real Lightning: RotrDataModule + RotrLightningModule, Trainer(max_steps=3)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

L = pytest.importorskip("lightning", reason="lightning (a test dependency) is not installed")

from rotr_model.lightning import RotrDataModule, RotrLightningModule  # noqa: E402
from rotr_model.models import ModelConfig  # noqa: E402
from rotr_model.train import batch_loss  # noqa: E402


def test_trainer_three_steps(tiny_world: Path, tmp_path: Path) -> None:
    dm = RotrDataModule(tiny_world, batch_size=4)
    cfg = ModelConfig.from_dataset(dm.source.info, size="tiny", head="gaussian")
    torch.manual_seed(0)
    module = RotrLightningModule(cfg, dm.source, lr=1e-3)
    before = {k: v.clone() for k, v in module.model.state_dict().items()}
    trainer = L.Trainer(max_steps=3, limit_val_batches=1, accelerator="cpu", devices=1, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, default_root_dir=tmp_path)
    trainer.fit(module, dm)
    assert trainer.global_step == 3
    assert torch.isfinite(trainer.callback_metrics["train_loss"])
    val = trainer.validate(module, dm, verbose=False)
    assert val and torch.isfinite(torch.tensor(val[0]["val_loss"]))
    assert any(not torch.equal(before[k], v) for k, v in module.model.state_dict().items())
    # the validation loss is rotr-model train's loss on the same batch
    module.eval()
    batch = next(iter(dm.val_dataloader()))
    with torch.no_grad():
        ours, _ = module._loss(batch, "none")
        ref, _, _ = batch_loss(module.model, dm.source, batch, torch.device("cpu"))
    assert torch.allclose(ours, ref)
    res = trainer.test(module, dm, verbose=False)
    assert res and torch.isfinite(torch.tensor(res[0]["test_loss"]))

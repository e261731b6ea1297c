"""Optional PyTorch Lightning wrappers (``pip install 'rotr[lightning]'``).

* :class:`RotrDataModule`: the train / val / test splits of a dataset folder or object-store URI, as
  DataLoaders of compact batches (:class:`rotr_data.torch.ShardDataset` + ``collate_compact``, as
  ``rotr-model train`` reads them).
* :class:`RotrLightningModule`: a :class:`~rotr_model.models.RotrModel` (any head) whose training and
  validation steps are :func:`rotr_model.train.batch_loss`, the loss of ``rotr-model train``; Adam at ``lr``.

::

    dm = RotrDataModule("data/city", batch_size=16)
    module = RotrLightningModule(ModelConfig.from_dataset(dm.source.info, head="gaussian"), dm.source)
    lightning.Trainer(max_steps=1000).fit(module, dm)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader

from rotr_data.torch import collate_compact
from rotr_model.data import ShardSource, open_dataset
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.train import batch_loss

__all__ = ["RotrDataModule", "RotrLightningModule"]


class RotrDataModule(L.LightningDataModule):
    """DataLoaders of compact batches over the ``train``, ``val`` and ``test`` splits of ``dataset``."""

    def __init__(self, dataset: str | Path, *, batch_size: int = 16, num_workers: int = 0, seed: int = 0) -> None:
        super().__init__()
        self.source: ShardSource = open_dataset(dataset)  # type: ignore[assignment]
        self.batch_size, self.num_workers, self.seed = batch_size, num_workers, seed

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        return DataLoader(self.source._dataset(split), batch_size=self.batch_size, shuffle=shuffle,
                          generator=torch.Generator().manual_seed(self.seed), collate_fn=collate_compact,
                          num_workers=self.num_workers, drop_last=shuffle)  # BatchNorm needs two samples

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", True)

    def val_dataloader(self) -> DataLoader | list:
        return self._loader("val", False) if self.source.num_events("val") else []

    def test_dataloader(self) -> DataLoader | list:
        return self._loader("test", False) if self.source.num_events("test") else []


class RotrLightningModule(L.LightningModule):
    """A ``RotrModel`` of ``model_cfg`` trained on ``source``'s batches with ``rotr-model train``'s loss.

    ``mean_loss``, ``augment``: as ``TrainConfig``'s. ``source``: the dataset the batches come from (its
    scales, raster geometry and, for context models, its maps), e.g. ``RotrDataModule.source``."""

    def __init__(self, model_cfg: ModelConfig, source: Any, *, lr: float = 1e-4, mean_loss: str = "nll",
                 augment: str = "none", seed: int = 0) -> None:
        super().__init__()
        self.model = RotrModel(model_cfg)
        self.source = source
        self.lr, self.mean_loss, self.augment = lr, mean_loss, augment
        self._rng = np.random.default_rng(seed)

    def forward(self, *args: Any, **kw: Any) -> Any:
        return self.model(*args, **kw)

    def _loss(self, batch: dict, augment: str) -> tuple[torch.Tensor, int]:
        loss, _, bsz = batch_loss(self.model, self.source, batch, self.device, mean_loss=self.mean_loss,
                                  augment=augment, rng=self._rng)
        return loss, bsz

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, bsz = self._loss(batch, self.augment)
        self.log("train_loss", loss, batch_size=bsz, prog_bar=True)
        return loss

    def validation_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, bsz = self._loss(batch, "none")
        self.log("val_loss", loss, batch_size=bsz, prog_bar=True)
        return loss

    def test_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, bsz = self._loss(batch, "none")
        self.log("test_loss", loss, batch_size=bsz)
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.model.parameters(), lr=self.lr)

"""``TrainConfig``, the training recipes (``PRESETS``) and the checks of the training options; importable
without torch (``rotr_model.train`` runs them)."""

from __future__ import annotations

import math
from typing import Any

from pydantic import ConfigDict

from rotr_data.configmodel import StrictConfig
from rotr_model.errors import UserError


class TrainConfig(StrictConfig):
    """Training settings (``config.json``'s ``train``); a strict model (:mod:`rotr_data.configmodel`) whose
    values :func:`check_train_config` checks, naming the option."""

    # inf / nan pass the type check so that check_train_config names the option (``--lr``) refusing them.
    model_config = ConfigDict(allow_inf_nan=True)  # merged with StrictConfig's

    epochs: int = 10
    batch_size: int = 16
    lr: float = 1e-4
    sgd_lr: float = 1e-5
    sgd_momentum: float = 0.9
    plateau_patience: int = 2
    mse_pretrain_epochs: int = 0
    select_by: str = "loss"
    """What "improved" means, for best.pt and the plateau: ``loss`` (validation loss, the paper's) or ``l2``
    (validation L2 at the last future step; Gaussian/GMM only). The NLL rewards confident stationary
    predictions, and on traffic with many stopped vehicles it can prefer an epoch whose means are worse."""
    weight_decay: float = 0.0
    seed: int = 0
    max_batches: int = 0
    """Cap on training batches per epoch (0: all)."""
    max_seconds: float = 0.0
    """Wall-time budget of the run (0: none): no new epoch starts once the elapsed time plus the longest epoch
    so far would exceed it (the last epoch is never cut, so every checkpoint is a whole epoch)."""
    amp: bool = True
    """Mixed precision on CUDA (ignored on CPU)."""
    tensorboard: bool = False
    threads: int = 0
    """torch.set_num_threads for the run (0: torch's default, one per core). On a small shared CPU, 1 can beat 2:
    OpenMP threads that spin-wait for a busy core slow every op down (bench/bench_model.py --threads)."""
    schedule: str = "plateau"
    """``plateau`` (the paper's: Adam at ``lr`` until the validation plateau, then SGD at ``sgd_lr``) or
    ``cosine`` (departure: Adam with the learning rate annealed from ``lr`` to 0 by a cosine over the run, the
    run being ``epochs`` epochs or ``max_seconds``, whichever ends first; no SGD phase). A short budget never
    reaches the paper's plateau, and a fixed 1e-4 learns too slowly in it."""
    mean_loss: str = "nll"
    """Gaussian/GMM means: ``nll`` (the paper's: the Gaussian NLL trains means and covariances together) or
    ``l2`` (departure: the means on the Euclidean distance, the covariances on the NLL with the means held;
    ``rotr_model.models.heads.gaussian_loss``). The benchmark's metric is the mean L2, whose minimiser is the
    spatial median, not the mean the NLL learns."""
    augment: str = "none"
    """``rot90`` (departure): each training batch is rotated by a random multiple of 90° about the target
    (exact on the pixel grid; inputs, vector channels, targets and kinematics), so the few training
    intersections are seen in four orientations. Map-aligned rasters only. ``none``: the paper's.
    ``mirror``: each batch is mirrored (x -> −x, ``rotr_model.context.mirror_x``) with probability ½, so
    right-hand traffic is also seen as left-hand traffic (Singapore, the UK, Japan). ``rot90-mirror``: both, i.e.
    each batch gets one of the 8 symmetries of the pixel grid."""


AUGMENTS = ("none", "rot90", "mirror", "rot90-mirror")
"""``TrainConfig.augment`` values."""

PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"size": "paper", "lr": 1e-4, "batch_size": 16, "schedule": "plateau", "kinematics": False,
              "residual": "none", "augment": "none", "mse_pretrain_epochs": 0, "select_by": "loss",
              "plateau_patience": 2, "context": False, "grid_prior": False, "mean_loss": "nll"},
    "cpu": {"size": "cpu", "lr": 1e-3, "batch_size": 32, "schedule": "cosine", "kinematics": True,
            "residual": "route", "augment": "rot90-mirror", "mse_pretrain_epochs": 0, "select_by": "l2",
            "plateau_patience": 6, "context": True, "grid_prior": True, "mean_loss": "l2"},
}
"""Training recipes (``rotr-model train --preset``). ``paper``: the paper's configuration (VGG16 widths, Adam 1e-4
then SGD 1e-5 on the validation plateau, NLL from the start, the raw rasters only). ``cpu``: what learns on a
2-core CPU in minutes; every departure is its own flag (``--size``, ``--lr``, ``--schedule``, ``--kinematics``,
``--residual``, ``--context``, ``--grid-prior``, ``--mean-loss``, ``--augment``, ``--select-by``) so an
ablation row can switch it back: the ``cpu`` size (small widths after a 2×2 pool), lr 1e-3 with a cosine
schedule over the budget, the t0 kinematics fed to the head, Gaussian/GMM means along the route prior
(``rotr_model.context``) at a learned arc length, the context features of the model's own groups fed to the
head, the grid head's route-prior maps, means trained on the Euclidean distance, augmentation by the 8
symmetries of the pixel grid (quarter turns, and mirrors that show right-hand traffic as left-hand traffic),
and checkpoints selected by validation L2 at the last step. Explicit flags override the preset; ``residual``
does not apply to the grid head, ``grid_prior`` only to it, and ``augment`` not to heading-aligned rasters
(each falls back to ``none`` with a note)."""


def resolve_preset(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise UserError(f"--preset: unknown preset {name!r}; presets: {', '.join(PRESETS)}")
    return dict(PRESETS[name])


def check_train_config(cfg: TrainConfig) -> None:
    """Refuse impossible values with a message naming the option (``UserError``)."""
    if not (cfg.lr > 0 and math.isfinite(cfg.lr)):
        raise UserError(f"--lr: the learning rate must be positive, got {cfg.lr!r}")
    if not (cfg.sgd_lr > 0 and math.isfinite(cfg.sgd_lr)):
        raise UserError(f"--sgd-lr: the learning rate must be positive, got {cfg.sgd_lr!r}")
    if cfg.schedule not in ("plateau", "cosine"):
        raise UserError(f"--schedule must be plateau or cosine, got {cfg.schedule!r}")
    if cfg.augment not in AUGMENTS:
        raise UserError(f"--augment must be one of {', '.join(AUGMENTS)}, got {cfg.augment!r}")
    if cfg.mean_loss not in ("nll", "l2"):
        raise UserError(f"--mean-loss must be nll or l2, got {cfg.mean_loss!r}")
    if cfg.select_by not in ("loss", "l2"):
        raise UserError(f"--select-by must be loss or l2, got {cfg.select_by!r}")
    if cfg.max_seconds < 0:
        raise UserError(f"--max-seconds must be >= 0, got {cfg.max_seconds!r}")

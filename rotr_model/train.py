"""Training loop: Adam, then SGD after a validation plateau (the paper's schedule), checkpoints, resume.

Run folder (``--out RUN_DIR``):

* ``config.json``: model and training configuration (``ModelConfig`` / ``TrainConfig``) and the dataset;
* ``last.pt`` (every epoch) and ``best.pt`` (lowest validation loss): ``torch.save`` of a dict of tensors and
  plain values only (model ``state_dict``, optimizer state, schedule state, configs as JSON strings), so they
  load with ``torch.load(..., weights_only=True)``;
* ``epochs.csv`` / ``epochs.json``: per-epoch metrics (train/val loss, val L2 at the horizons for Gaussian and
  GMM heads, learning rate, optimizer phase, seconds);
* ``tensorboard/`` with ``--tensorboard`` when the tensorboard package is installed;
* ``init`` in ``config.json`` (``--init CKPT``): the checkpoint a fine-tune started from (path, sha256, its
  epochs) — see :func:`fine_tune_config`;
* ``.rotr.lock``: the folder's lock while a run writes it. A folder that holds another run is refused unless
  ``resume`` or ``overwrite``; no file is written through a link (:mod:`rotr_model.runs`).

Recipes: ``PRESETS`` (``--preset paper|cpu``; every departure of ``cpu`` from the paper is its own option).
Schedule ``plateau`` (the paper's): Adam (lr 1e-4) until the validation loss has not improved for
``plateau_patience`` epochs, then SGD (lr 1e-5, momentum 0.9) for the remaining epochs; ``cosine``: Adam annealed
over the run or its time budget. Selection uses the val split only; without one, best.pt is the last epoch and a
WARNING says so. Optional MSE pretraining of the mean for the first
``mse_pretrain_epochs`` epochs (Gaussian / GMM). Mixed precision (bf16 where supported, else fp16 with a
GradScaler) on CUDA.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rotr_model.context import context_inputs, mirror_x
from rotr_model.data import Source, dense_input, kinematics, rotate90, rotate_xy, to_numpy
from rotr_model.errors import UserError
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.runs import RUN_FILES, check_is_folder, refuse_another_run, remove_run, run_folder, write_text

CHECKPOINT_FORMAT = "rotr_model.checkpoint/1"


@dataclass
class TrainConfig:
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


def dataset_record(info: Any) -> dict[str, Any]:
    """What a checkpoint must know about the data it was trained on: the raster geometry (checked when it is
    evaluated elsewhere) and the normalization scales (applied there instead of the other dataset's)."""
    return {
        "raster": {k: (float(getattr(info, k)) if isinstance(getattr(info, k), float) else getattr(info, k))
                   for k in RASTER_KEYS if hasattr(info, k)},
        "scales": _scales_list(getattr(info, "scales", None)),
    }


def _scales_list(scales: Any) -> list[float] | None:
    if scales is None or isinstance(scales, dict) or not np.size(scales):
        return None
    return [float(x) for x in np.asarray(scales, np.float64).reshape(-1)]


RASTER_KEYS = ("history_frames", "channels", "size_px", "extent_m", "future_steps", "future_dt_s", "grid_cells",
               "grid_forward_offset_m", "align")
"""Raster settings that a model depends on; a dataset evaluated with a checkpoint must match all of them."""


class RasterConfigMismatchError(UserError):
    """The evaluated dataset's rasters differ from those the checkpoint was trained on."""


def check_compatible(trained: dict[str, Any], info: Any, where: str) -> None:
    """Raise ``RasterConfigMismatchError`` naming every raster setting that differs."""
    diffs = []
    for k, v in (trained.get("raster") or {}).items():
        got = getattr(info, k, None)
        if got is None:
            continue
        same = abs(float(got) - float(v)) <= 1e-9 if isinstance(v, (int, float)) and not isinstance(v, bool) \
            else got == v
        if not same:
            diffs.append(f"{k}: checkpoint {v!r}, dataset {got!r}")
    if diffs:
        raise RasterConfigMismatchError(f"{where}: raster config incompatible with the checkpoint ({'; '.join(diffs)});"
                                   " rasterize the dataset with the checkpoint's settings")


ARCH_OPTIONS: dict[str, tuple[str, ...]] = {
    "model": ("head",), "decoder": ("decoder",), "channels": ("channels",),
    "size": ("widths", "depths", "latent", "stem_pool", "grid_channels", "pos_scale_m", "gumbel_tau"),
    "temporal_kernels": ("temporal_kernels",), "modes": ("modes",), "kinematics": ("kinematics",),
    "residual": ("residual",), "context": ("context",), "grid_prior": ("grid_prior",),
}
"""``rotr-model train`` option -> the ``ModelConfig`` fields it sets (what a fine-tune must keep)."""

DATASET_FIELDS = ("history_frames", "in_channels", "size_px", "future_steps", "grid_cells", "extent_m",
                  "future_dt_s")
"""``ModelConfig`` fields that come from the dataset's rasters rather than from an option."""


class InitMismatchError(UserError):
    """``--init``: the checkpoint's model cannot be fine-tuned as asked (another head, architecture or raster)."""


def fine_tune_config(init_cfg: dict[str, Any], requested: ModelConfig, explicit: set[str], where: str
                     ) -> ModelConfig:
    """The model config of a fine-tune from a checkpoint whose config is ``init_cfg``: the checkpoint's.

    ``requested`` is the config the options and the new dataset give; ``explicit`` the option names the user
    gave (keys of :data:`ARCH_OPTIONS`). An explicit option that asks for another architecture (another head,
    width, channel set, decoder, …) and a dataset whose rasters differ from the checkpoint's
    (:data:`DATASET_FIELDS`) raise :class:`InitMismatchError` naming each difference; options left at their
    defaults take the checkpoint's values."""
    ck = ModelConfig.from_json(init_cfg)
    want, have = requested.to_json(), ck.to_json()
    diffs = []
    for opt in sorted(explicit & set(ARCH_OPTIONS)):
        for f in ARCH_OPTIONS[opt]:
            if want.get(f) != have.get(f):
                diffs.append(f"--{opt.replace('_', '-')}: checkpoint {f} {have.get(f)!r}, asked {want.get(f)!r}")
    for f in DATASET_FIELDS:
        a, b = want.get(f), have.get(f)
        if a is not None and b is not None and abs(float(a) - float(b)) > 1e-9:
            diffs.append(f"raster {f}: checkpoint {b!r}, dataset {a!r}")
    if diffs:
        raise InitMismatchError(f"{where}: cannot fine-tune this checkpoint ({'; '.join(diffs)}); a fine-tune keeps "
                                "the checkpoint's head, architecture and raster settings")
    return ck


def checkpoint_view(source: Source, ck: dict[str, Any], path: Any) -> Source:
    """The source as the checkpoint's model must see it: raster settings checked (``RasterConfigMismatchError``)
    and the state channels divided by the *training* dataset's normalization scales (its ``dataset`` record)."""
    rec = ck.get("dataset") or {}
    if not rec:
        return source  # a checkpoint written before the record existed: nothing to check or apply
    check_compatible(rec, source.info, f"{getattr(source, 'dataset_dir', 'dataset')} with {path}")
    if rec.get("scales") is not None and hasattr(source, "with_scales"):
        return source.with_scales(np.asarray(rec["scales"], np.float32))
    return source


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: CUDA is not available on this machine")
    if name not in ("cpu", "cuda"):
        raise UserError(f"--device must be auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def reuse_large_allocations(enable: bool = True) -> bool:
    """Make glibc's malloc keep freed blocks of up to 1 GiB for reuse (``mallopt``) instead of returning each to
    the kernel. Every training batch allocates dense inputs (tens of MB) and activations of the same sizes again;
    above glibc's threshold (which settles at 32 MB) each one is a fresh ``mmap`` whose pages the kernel faults in
    and zeroes on first touch, which costs as much as building the tensor. Process-wide, and the process's
    resident memory then stays at its peak. ``enable=False``: the thresholds glibc's own adaptation settles at
    (32 MB, trim 64 MB), the reference of bench/bench_model.py's ``base`` rows. Returns False where this is not
    glibc (nothing changed)."""
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return False
    mmap_b, trim_b = (1 << 30, 1 << 30) if enable else (32 << 20, 64 << 20)
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        return bool(libc.mallopt(m_mmap_threshold, mmap_b)) and bool(libc.mallopt(m_trim_threshold, trim_b))
    except (OSError, AttributeError):
        return False


def _batch_to(b: dict, device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(to_numpy(b[k])).to(device) for k in ("future_xy", "future_valid", "future_cell")}


def batch_inputs(source: Source, b: dict, model_cfg: ModelConfig, device: torch.device, *, augment: str = "none",
                 rng: np.random.Generator | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor], Any, Any]:
    """The model inputs of a compact batch: dense rasters, targets, kinematics and context on ``device``, with
    ``augment`` (``TrainConfig.augment``) drawn from ``rng``."""
    x = dense_input(source, b, model_cfg, device)
    t = _batch_to(b, device)
    kin = kinematics(b, device)
    ctx = context_inputs(source, b, model_cfg, device)
    if augment in ("rot90", "rot90-mirror"):
        assert rng is not None
        k_rot = int(rng.integers(4))
        x, t, kin = rotate90(x, t, kin, k_rot, model_cfg.grid_cells)
        if ctx is not None:  # the context features are rotation invariant; the route is a path
            ctx["route_xy"] = rotate_xy(ctx["route_xy"], k_rot)
    if augment in ("mirror", "rot90-mirror"):
        assert rng is not None
        if rng.random() < 0.5:
            x, t, kin, ctx = mirror_x(x, t, kin, model_cfg.grid_cells, ctx)
    return x, t, kin, ctx


def batch_loss(model: RotrModel, source: Source, b: dict, device: torch.device, *, mse: bool = False,
               mean_loss: str = "nll", augment: str = "none", rng: np.random.Generator | None = None,
               amp_ctx: Any = None, forward: Any = None) -> tuple[torch.Tensor, dict[str, Any], int]:
    """The training loss of one compact batch (the training step's forward pass): ``(loss, parts, batch
    size)``. ``forward``: the module to call instead of ``model`` (a ``DistributedDataParallel`` wrapper of
    it); the loss is ``model.loss``."""
    x, t, kin, ctx = batch_inputs(source, b, model.cfg, device, augment=augment, rng=rng)
    with amp_ctx() if amp_ctx is not None else torch.autocast(device.type, enabled=False):
        out = (forward or model)(x, t["future_xy"], t["future_valid"], kin=kin, ctx=ctx)
    loss, parts = model.loss(out, t, mse=mse, mean_loss=mean_loss)
    return loss, parts, int(x.shape[0])


def _make_optimizer(model: torch.nn.Module, cfg: TrainConfig, phase: str) -> torch.optim.Optimizer:
    if phase == "adam":
        return torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(model.parameters(), lr=cfg.sgd_lr, momentum=cfg.sgd_momentum,
                           weight_decay=cfg.weight_decay)


_TORCH_ADVICE = ("weights_only", "Weights only load failed", "Please file an issue", "Check the documentation",
                 "arbitrary code execution", "trusted source")
"""Lines of torch's refusal text that advise rather than say what is wrong (among them, to load with
``weights_only=False``, which would execute whatever the file holds: never what rotr suggests)."""


def _load_failure(exc: BaseException) -> str:
    """The line of a ``torch.load`` failure that says what is wrong with the file (e.g. ``Unsupported operand
    250``, ``Trying to load unsupported GLOBAL posix.system``), without torch's advice around it."""
    import pickle

    for line in str(exc).splitlines():
        line = line.strip()
        if line.startswith("WeightsUnpickler error:"):
            line = line.removeprefix("WeightsUnpickler error:").strip()
        if line and not any(a in line for a in _TORCH_ADVICE):
            # torch's own refusals are UnpicklingErrors; anything else (KeyError(101) for a file that is no zip
            # nor pickle) means little without its type.
            return line if isinstance(exc, pickle.UnpicklingError) else f"{type(exc).__name__}: {line}"
    return type(exc).__name__


def load_checkpoint(path: str | Path, map_location: Any = "cpu") -> tuple[RotrModel, dict[str, Any]]:
    """Rebuild the model of a checkpoint (``weights_only=True``). Returns (model, checkpoint dict with the
    configs parsed)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such checkpoint")
    try:
        with warnings.catch_warnings():
            # torch warns about the pickle protocol of a foreign file, asking to file an issue: its error
            # below says all there is to say.
            warnings.simplefilter("ignore", UserWarning)
            ck = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise UserError(f"{path}: not a rotr checkpoint (damaged, or not a file rotr-model train wrote: "
                        f"{_load_failure(exc)})") from exc
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        fmt = ck.get("format") if isinstance(ck, dict) else None
        raise UserError(f"{path}: not a rotr_model checkpoint (format {fmt!r})")
    ck = dict(ck)
    ck["model_config"] = json.loads(ck["model_config"])
    ck["train_config"] = json.loads(ck["train_config"])
    ck["dataset"] = json.loads(ck["dataset"]) if isinstance(ck.get("dataset"), str) else {}
    model = RotrModel(ModelConfig.from_json(ck["model_config"]))
    model.load_state_dict(ck["state_dict"])
    return model, ck


def _val_metrics(model: RotrModel, source: Source, split: str, device: torch.device, bs: int, amp_ctx: Any,
                 mse: bool, mean_loss: str = "nll") -> dict[str, float]:
    model.eval()
    tot, n = 0.0, 0
    l2 = np.zeros(model.cfg.future_steps)
    cnt = np.zeros(model.cfg.future_steps)
    with torch.inference_mode():
        for b in source.batches(split, bs, shuffle=False):
            x, t, kin, ctx = batch_inputs(source, b, model.cfg, device)
            with amp_ctx():
                out = model(x, t["future_xy"], t["future_valid"], kin=kin, ctx=ctx)
            loss, _ = model.loss(out, t, mse=mse, mean_loss=mean_loss)
            bsz = x.shape[0]
            tot += float(loss) * bsz
            n += bsz
            if model.cfg.head != "grid":
                if model.cfg.head == "gaussian":  # the training outputs are the test-time ones: no second pass
                    mu = out["mu"].float()
                else:
                    p = model.predict(x, kin=kin, ctx=ctx)
                    best = p["prob"].argmax(1)
                    mu = p["mu"][torch.arange(bsz), best]
                err = (mu - t["future_xy"]).norm(dim=-1)
                v = t["future_valid"]
                l2 += to_numpy((err * v).sum(0))
                cnt += to_numpy(v.sum(0)).astype(float)
    res = {"val_loss": tot / n if n else math.nan}
    if cnt.any():
        for j in range(len(l2)):
            res[f"val_l2_step{j + 1}"] = float(l2[j] / cnt[j]) if cnt[j] else math.nan
    return res


def train(source: Source, model_cfg: ModelConfig, cfg: TrainConfig, out_dir: Path, *, device: str = "auto",
          resume: bool = False, overwrite: bool = False, progress: bool = True, log: Any = print,
          init: str | Path | None = None) -> dict[str, Any]:
    """Train and write the run folder (module docstring), holding its lock. Returns the last epoch's record.

    A folder that holds another run (:data:`rotr_model.runs.RUN_FILES`) is refused unless ``resume`` (continue
    from its ``last.pt``; a folder without one starts afresh) or ``overwrite`` (the old run's files are deleted
    first).

    ``init``: fine-tune the weights of this checkpoint (``weights_only`` load) instead of a random start. Its
    model config must equal ``model_cfg`` (:func:`fine_tune_config` builds it) and its rasters the dataset's
    (:class:`InitMismatchError` otherwise). The state channels are divided by the *checkpoint's* normalization
    scales, so every input keeps the meaning the weights learnt, and the fine-tuned checkpoints record those
    scales (evaluation elsewhere applies them, as for any checkpoint). The optimizer, schedule and epochs start
    afresh. With ``resume`` and a ``last.pt`` in the folder, the run continues from it and ``init`` is not read
    again."""
    if resume and overwrite:
        raise UserError("--resume and --overwrite exclude each other: continue the run in --out, or replace it")
    out_dir = Path(out_dir)
    check_is_folder(out_dir)
    if source.num_events("train") == 0:
        raise UserError("the dataset's train split has no events")
    with run_folder(out_dir):
        refuse_another_run(out_dir, overwrite=overwrite or resume, hint=", --resume to continue it")
        if overwrite:
            remove_run(out_dir, RUN_FILES, eval_folders=True)
        return _train(source, model_cfg, cfg, out_dir, device=device, resume=resume, progress=progress, log=log,
                      init=Path(init) if init is not None else None)


def _file_sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _train(source: Source, model_cfg: ModelConfig, cfg: TrainConfig, out_dir: Path, *, device: str,
           resume: bool, progress: bool, log: Any, init: Path | None = None) -> dict[str, Any]:

    dev = resolve_device(device)
    check_train_config(cfg)
    if cfg.augment != "none" and (getattr(source.info, "align", "map") != "map"
                                  or float(getattr(source.info, "grid_forward_offset_m", 0.0))):
        log(f"note: --augment {cfg.augment} needs map-aligned rasters with a centred grid; training without it")
        cfg = TrainConfig(**{**asdict(cfg), "augment": "none"})
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if dev.type == "cpu":
        reuse_large_allocations()
    out_dir = Path(out_dir)
    last = out_dir / "last.pt"
    torch.manual_seed(cfg.seed)
    model = RotrModel(model_cfg)
    state = {"epoch": 0, "phase": "adam", "best_val": math.inf, "bad_epochs": 0}
    history: list[dict[str, Any]] = []
    opt_state = None
    init_rec = None
    if resume and last.exists():
        m2, ck = load_checkpoint(last)
        if ck["model_config"] != model_cfg.to_json():
            log(f"note: resuming with the checkpoint's model config ({out_dir / 'config.json'})")
        model = m2
        model_cfg = model.cfg
        state = {k: ck[k] for k in state}
        history = json.loads(ck["history"])
        opt_state = ck["optimizer"]
        # A fine-tune trains under its initial checkpoint's scales, which last.pt records: keep them.
        source = checkpoint_view(source, ck, last)
        prev = (out_dir / "config.json")
        if prev.is_file():
            init_rec = json.loads(prev.read_text()).get("init")
    elif init is not None:
        m_init, ck_init = load_checkpoint(init)
        fine_tune_config(ck_init["model_config"], model_cfg, set(ARCH_OPTIONS), str(init))
        source = checkpoint_view(source, ck_init, init)
        model = m_init
        model_cfg = model.cfg
        init_rec = {"path": str(init), "sha256": _file_sha256(init),
                    "epochs": len(json.loads(ck_init.get("history") or "[]"))}
        log(f"fine-tuning {init} ({model_cfg.head}, {init_rec['epochs']} epochs trained; its normalization "
            "scales)")
    model.to(dev)
    opt = _make_optimizer(model, cfg, state["phase"])
    if opt_state is not None:
        opt.load_state_dict(opt_state)
    use_amp = cfg.amp and dev.type == "cuda"
    amp_dtype = torch.bfloat16 if use_amp and torch.cuda.is_bf16_supported() else torch.float16

    def amp_ctx() -> Any:
        return torch.autocast("cuda", dtype=amp_dtype) if use_amp else torch.autocast("cpu", enabled=False)

    scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)
    write_text(out_dir / "config.json", json.dumps({
        "model": model_cfg.to_json(), "train": asdict(cfg), "device": str(dev),
        "dataset": str(source.dataset_dir) if source.dataset_dir else None,
        **({"init": init_rec} if init_rec else {}),
        "dataset_info": {k: getattr(source.info, k) for k in ("history_frames", "channels", "size_px", "extent_m",
                                                              "future_steps", "future_dt_s", "grid_cells")},
    }, indent=1, default=str) + "\n")
    writer = None
    if cfg.tensorboard:
        try:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(out_dir / "tensorboard"))
        except ImportError:
            log("note: tensorboard is not installed; --tensorboard ignored")
    from tqdm import tqdm

    n_train = source.num_events("train")
    val_split = "val" if source.num_events("val") else None
    if val_split is None:
        # Never select on train: without a val split, best.pt is simply the last epoch, and only the plateau
        # switch (paper schedule) follows the training loss.
        log("WARNING: the dataset has no val split: checkpoints are NOT selected (best.pt = the last epoch) and "
            "the Adam -> SGD plateau follows the training loss. Rebuild with `rotr-data split DIR --val-fraction "
            "0.1` (intersection-disjoint) to select on validation.")
    n_per_epoch = math.ceil(n_train / cfg.batch_size)
    if cfg.max_batches:
        n_per_epoch = min(n_per_epoch, cfg.max_batches)
    total_steps = max(1, n_per_epoch * cfg.epochs)
    step = sum(int(h.get("batches", n_per_epoch)) for h in history)
    rng_aug = np.random.default_rng(cfg.seed + 7919 * (state["epoch"] + 1))
    record: dict[str, Any] = history[-1] if history else {}
    state_epoch0 = state["epoch"]
    t_start = time.perf_counter()
    step0 = step
    longest = 0.0
    for epoch in range(state["epoch"], cfg.epochs):
        t0 = time.perf_counter()
        if cfg.max_seconds and epoch > state_epoch0 and t0 - t_start + longest > cfg.max_seconds:
            log(f"stopping after epoch {epoch}: time budget {cfg.max_seconds:.0f} s")
            break
        mse = epoch < cfg.mse_pretrain_epochs and model_cfg.head != "grid"
        model.train()
        total, seen, nb = 0.0, 0, 0
        n_batches = math.ceil(n_train / cfg.batch_size)
        if cfg.max_batches:
            n_batches = min(n_batches, cfg.max_batches)
        bar = tqdm(total=n_batches, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
        for b in source.batches("train", cfg.batch_size, shuffle=True, seed=cfg.seed * 1000 + epoch):
            if len(b["event_id"]) < 2:
                continue  # BatchNorm needs two samples
            if cfg.schedule == "cosine":
                frac = step / total_steps
                if cfg.max_seconds:
                    frac = max(frac, (time.perf_counter() - t_start) / cfg.max_seconds)
                for g in opt.param_groups:
                    g["lr"] = cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(frac, 1.0)))
            loss, parts, bsz = batch_loss(model, source, b, dev, mse=mse, mean_loss=cfg.mean_loss,
                                          augment=cfg.augment, rng=rng_aug, amp_ctx=amp_ctx)
            if not torch.isfinite(loss):
                raise RuntimeError(f"non-finite loss at epoch {epoch + 1}: {parts}")
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.unscale_(opt)
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            scaler.step(opt)
            scaler.update()
            total += float(loss.detach()) * bsz
            seen += bsz
            nb += 1
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{total / seen:.3f}", run_eta=_eta(t_start, step - step0, total_steps - step,
                                                                     cfg.max_seconds))
            if cfg.max_batches and nb >= cfg.max_batches:
                break
        bar.close()
        if val_split:
            val = _val_metrics(model, source, val_split, dev, cfg.batch_size, amp_ctx, mse, cfg.mean_loss)
        else:
            val = {"val_loss": total / max(seen, 1)}
        record = {"epoch": epoch + 1, "phase": state["phase"], "objective": "mse" if mse else "main",
                  "lr": opt.param_groups[0]["lr"], "train_loss": total / max(seen, 1), **val,
                  "val_split": val_split or "none (train loss; no selection)", "batches": nb,
                  "seconds": round(time.perf_counter() - t0, 2)}
        history.append(record)
        longest = max(longest, time.perf_counter() - t0)
        last_l2 = f"val_l2_step{model_cfg.future_steps}"
        score = val.get(last_l2, math.nan) if cfg.select_by == "l2" else val["val_loss"]
        if not math.isfinite(score):
            score = val["val_loss"]
        improved = not mse and score < state["best_val"]
        select = val_split is not None
        if improved:
            state["best_val"] = score
            state["bad_epochs"] = 0
        elif not mse:
            state["bad_epochs"] += 1
        state["epoch"] = epoch + 1
        if cfg.schedule == "plateau" and state["phase"] == "adam" and state["bad_epochs"] >= cfg.plateau_patience:
            state["phase"] = "sgd"
            state["bad_epochs"] = 0
            opt = _make_optimizer(model, cfg, "sgd")
            log(f"epoch {epoch + 1}: validation plateau, switching to SGD lr {cfg.sgd_lr:g}")
        ck = {"format": CHECKPOINT_FORMAT, "model_config": json.dumps(model_cfg.to_json()),
              "train_config": json.dumps(asdict(cfg)), "state_dict": model.state_dict(),
              "optimizer": opt.state_dict(), "history": json.dumps(history),
              "dataset": json.dumps(dataset_record(source.info)), **state}
        _atomic_save(ck, last)
        if (improved and select) or not select or not (out_dir / "best.pt").exists():
            _atomic_save(ck, out_dir / "best.pt")
        _write_history(out_dir, history)
        if writer is not None:
            for k, v in record.items():
                if isinstance(v, float):
                    writer.add_scalar(k, v, epoch + 1)
        if progress:
            log(f"epoch {epoch + 1}: train {record['train_loss']:.4f}  val {val['val_loss']:.4f}  "
                f"({record['seconds']:.1f} s)")
    if writer is not None:
        writer.close()
    return record


def _eta(t_start: float, done: int, left: int, max_seconds: float) -> str:
    """Remaining run time from the mean step time so far (capped by the time budget), as ``12m34s``."""
    el = time.perf_counter() - t_start
    if done <= 0:
        return "?"
    rem = el / done * max(left, 0)
    if max_seconds:
        rem = min(rem, max(0.0, max_seconds - el))
    m, sec = divmod(int(rem), 60)
    return f"{m}m{sec:02d}s"


def _atomic_save(obj: dict[str, Any], path: Path) -> None:
    from rotr_data import safepath

    tmp = safepath.check_inside(path.with_name(path.name + ".tmp"), path.parent)
    torch.save(obj, tmp)
    tmp.replace(path)


def _write_history(out_dir: Path, history: list[dict[str, Any]]) -> None:
    write_text(out_dir / "epochs.json", json.dumps(history, indent=1) + "\n")
    keys: list[str] = []
    for r in history:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(history)
    write_text(out_dir / "epochs.csv", buf.getvalue())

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
  epochs) — see :func:`rotr_model.checkpoint.fine_tune_config`;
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
import ctypes
import ctypes.util
import io
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from rotr_data.raster.contract import RasterContract
from rotr_model.checkpoint import (
    ARCH_OPTIONS,
    CHECKPOINT_FORMAT,
    atomic_save,
    checkpoint_view,
    dataset_record,
    file_sha256,
    fine_tune_config,
    load_checkpoint,
)
from rotr_model.context import context_inputs, mirror_x
from rotr_model.data import Source, dense_input, kinematics, rotate90, rotate_xy, to_numpy
from rotr_model.errors import UserError
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.runs import RUN_FILES, check_is_folder, refuse_another_run, remove_run, run_folder, write_text
from rotr_model.train_config import TrainConfig, check_train_config

DATASET_INFO_KEYS = tuple(k for k in RasterContract.field_names() if k not in ("grid_forward_offset_m", "align"))
"""The raster contract's settings that ``config.json`` lists under ``dataset_info``."""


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


@dataclass
class _Start:
    """Where a run starts: the model, the schedule state, the history and the optimizer state (from ``last.pt``
    on resume), the source as the model sees it, and the ``init`` record of a fine-tune."""

    model: RotrModel
    source: Source
    state: dict[str, Any]
    history: list[dict[str, Any]] = field(default_factory=list)
    opt_state: Any = None
    init_rec: dict[str, Any] | None = None


def _start(source: Source, model_cfg: ModelConfig, cfg: TrainConfig, out_dir: Path, *, resume: bool,
           init: Path | None, log: Any) -> _Start:
    last = out_dir / "last.pt"
    torch.manual_seed(cfg.seed)
    start = _Start(RotrModel(model_cfg), source, {"epoch": 0, "phase": "adam", "best_val": math.inf,
                                                  "bad_epochs": 0})
    if resume and last.exists():
        m2, ck = load_checkpoint(last)
        if ck["model_config"] != model_cfg.to_json():
            log(f"note: resuming with the checkpoint's model config ({out_dir / 'config.json'})")
        start.model = m2
        start.state = {k: ck[k] for k in start.state}
        start.history = json.loads(ck["history"])
        start.opt_state = ck["optimizer"]
        # A fine-tune trains under its initial checkpoint's scales, which last.pt records: keep them.
        start.source = checkpoint_view(source, ck, last)
        prev = (out_dir / "config.json")
        if prev.is_file():
            start.init_rec = json.loads(prev.read_text()).get("init")
    elif init is not None:
        m_init, ck_init = load_checkpoint(init)
        fine_tune_config(ck_init["model_config"], model_cfg, set(ARCH_OPTIONS), str(init))
        start.source = checkpoint_view(source, ck_init, init)
        start.model = m_init
        start.init_rec = {"path": str(init), "sha256": file_sha256(init),
                          "epochs": len(json.loads(ck_init.get("history") or "[]"))}
        log(f"fine-tuning {init} ({m_init.cfg.head}, {start.init_rec['epochs']} epochs trained; its normalization "
            "scales)")
    return start


def _amp(cfg: TrainConfig, dev: torch.device) -> tuple[Callable[[], Any], torch.amp.GradScaler]:
    """The autocast context of the run (bf16 where supported, else fp16; off on CPU) and its GradScaler."""
    use_amp = cfg.amp and dev.type == "cuda"
    amp_dtype = torch.bfloat16 if use_amp and torch.cuda.is_bf16_supported() else torch.float16

    def amp_ctx() -> Any:
        return torch.autocast("cuda", dtype=amp_dtype) if use_amp else torch.autocast("cpu", enabled=False)

    return amp_ctx, torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)


def _write_run_config(out_dir: Path, model_cfg: ModelConfig, cfg: TrainConfig, dev: torch.device, source: Source,
                      init_rec: dict[str, Any] | None) -> None:
    raster = RasterContract.of(source.info)
    write_text(out_dir / "config.json", json.dumps({
        "model": model_cfg.to_json(), "train": cfg.to_json(), "device": str(dev),
        "dataset": str(source.dataset_dir) if source.dataset_dir else None,
        **({"init": init_rec} if init_rec else {}),
        "dataset_info": {k: getattr(raster, k) for k in DATASET_INFO_KEYS},
    }, indent=1, default=str) + "\n")


def _summary_writer(cfg: TrainConfig, out_dir: Path, log: Any) -> Any:
    if not cfg.tensorboard:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter  # local: optional (the tensorboard package)
    except ImportError:
        log("note: tensorboard is not installed; --tensorboard ignored")
        return None
    return SummaryWriter(str(out_dir / "tensorboard"))


def _val_split(source: Source, log: Any) -> str | None:
    if source.num_events("val"):
        return "val"
    # Never select on train: without a val split, best.pt is simply the last epoch, and only the plateau
    # switch (paper schedule) follows the training loss.
    log("WARNING: the dataset has no val split: checkpoints are NOT selected (best.pt = the last epoch) and "
        "the Adam -> SGD plateau follows the training loss. Rebuild with `rotr-data split DIR --val-fraction "
        "0.1` (intersection-disjoint) to select on validation.")
    return None


@dataclass
class _Clock:
    """Steps and wall time of the run: the cosine schedule's position and the progress bar's ETA."""

    step: int
    total_steps: int
    t_start: float
    step0: int


def _train_epoch(model: RotrModel, source: Source, opt: torch.optim.Optimizer, scaler: torch.amp.GradScaler,
                 cfg: TrainConfig, dev: torch.device, epoch: int, mse: bool, clock: _Clock,
                 rng_aug: np.random.Generator, amp_ctx: Callable[[], Any], progress: bool) -> tuple[float, int, int]:
    """One epoch of training batches: (summed loss x batch size, samples seen, batches)."""
    model.train()
    total, seen, nb = 0.0, 0, 0
    n_batches = math.ceil(source.num_events("train") / cfg.batch_size)
    if cfg.max_batches:
        n_batches = min(n_batches, cfg.max_batches)
    bar = tqdm(total=n_batches, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
    for b in source.batches("train", cfg.batch_size, shuffle=True, seed=cfg.seed * 1000 + epoch):
        if len(b["event_id"]) < 2:
            continue  # BatchNorm needs two samples
        if cfg.schedule == "cosine":
            frac = clock.step / clock.total_steps
            if cfg.max_seconds:
                frac = max(frac, (time.perf_counter() - clock.t_start) / cfg.max_seconds)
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
        clock.step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{total / seen:.3f}", run_eta=_eta(clock.t_start, clock.step - clock.step0,
                                                                 clock.total_steps - clock.step, cfg.max_seconds))
        if cfg.max_batches and nb >= cfg.max_batches:
            break
    bar.close()
    return total, seen, nb


def _select(state: dict[str, Any], val: dict[str, float], cfg: TrainConfig, future_steps: int, mse: bool) -> bool:
    """Update the schedule state with an epoch's validation metrics; whether the epoch improved."""
    score = val.get(f"val_l2_step{future_steps}", math.nan) if cfg.select_by == "l2" else val["val_loss"]
    if not math.isfinite(score):
        score = val["val_loss"]
    improved = not mse and score < state["best_val"]
    if improved:
        state["best_val"] = score
        state["bad_epochs"] = 0
    elif not mse:
        state["bad_epochs"] += 1
    return improved


def _save_epoch(out_dir: Path, model: RotrModel, opt: torch.optim.Optimizer, cfg: TrainConfig, source: Source,
                history: list[dict[str, Any]], state: dict[str, Any], best: bool) -> None:
    """``last.pt``, ``best.pt`` (when ``best``, or none exists yet) and the epoch tables."""
    ck = {"format": CHECKPOINT_FORMAT, "model_config": json.dumps(model.cfg.to_json()),
          "train_config": json.dumps(cfg.to_json()), "state_dict": model.state_dict(),
          "optimizer": opt.state_dict(), "history": json.dumps(history),
          "dataset": json.dumps(dataset_record(source.info)), **state}
    atomic_save(ck, out_dir / "last.pt")
    if best or not (out_dir / "best.pt").exists():
        atomic_save(ck, out_dir / "best.pt")
    _write_history(out_dir, history)


def _prepare(cfg: TrainConfig, source: Source, dev: torch.device, log: Any) -> TrainConfig:
    """Check the settings and set up the process for them; the config the run uses (augment off for rasters
    it does not apply to)."""
    check_train_config(cfg)
    if cfg.augment != "none" and (getattr(source.info, "align", "map") != "map"
                                  or float(getattr(source.info, "grid_forward_offset_m", 0.0))):
        log(f"note: --augment {cfg.augment} needs map-aligned rasters with a centred grid; training without it")
        cfg = TrainConfig(**{**cfg.model_dump(), "augment": "none"})
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if dev.type == "cpu":
        reuse_large_allocations()
    return cfg


def _train(source: Source, model_cfg: ModelConfig, cfg: TrainConfig, out_dir: Path, *, device: str,
           resume: bool, progress: bool, log: Any, init: Path | None = None) -> dict[str, Any]:
    dev = resolve_device(device)
    cfg = _prepare(cfg, source, dev, log)
    out_dir = Path(out_dir)
    st = _start(source, model_cfg, cfg, out_dir, resume=resume, init=init, log=log)
    model, source, state, history = st.model, st.source, st.state, st.history
    model_cfg = model.cfg
    model.to(dev)
    opt = _make_optimizer(model, cfg, state["phase"])
    if st.opt_state is not None:
        opt.load_state_dict(st.opt_state)
    amp_ctx, scaler = _amp(cfg, dev)
    _write_run_config(out_dir, model_cfg, cfg, dev, source, st.init_rec)
    writer = _summary_writer(cfg, out_dir, log)
    val_split = _val_split(source, log)
    n_per_epoch = math.ceil(source.num_events("train") / cfg.batch_size)
    if cfg.max_batches:
        n_per_epoch = min(n_per_epoch, cfg.max_batches)
    step = sum(int(h.get("batches", n_per_epoch)) for h in history)
    clock = _Clock(step, max(1, n_per_epoch * cfg.epochs), time.perf_counter(), step)
    rng_aug = np.random.default_rng(cfg.seed + 7919 * (state["epoch"] + 1))
    record: dict[str, Any] = history[-1] if history else {}
    state_epoch0 = state["epoch"]
    longest = 0.0
    for epoch in range(state["epoch"], cfg.epochs):
        t0 = time.perf_counter()
        if cfg.max_seconds and epoch > state_epoch0 and t0 - clock.t_start + longest > cfg.max_seconds:
            log(f"stopping after epoch {epoch}: time budget {cfg.max_seconds:.0f} s")
            break
        mse = epoch < cfg.mse_pretrain_epochs and model_cfg.head != "grid"
        total, seen, nb = _train_epoch(model, source, opt, scaler, cfg, dev, epoch, mse, clock, rng_aug, amp_ctx,
                                       progress)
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
        improved = _select(state, val, cfg, model_cfg.future_steps, mse)
        state["epoch"] = epoch + 1
        if cfg.schedule == "plateau" and state["phase"] == "adam" and state["bad_epochs"] >= cfg.plateau_patience:
            state["phase"] = "sgd"
            state["bad_epochs"] = 0
            opt = _make_optimizer(model, cfg, "sgd")
            log(f"epoch {epoch + 1}: validation plateau, switching to SGD lr {cfg.sgd_lr:g}")
        _save_epoch(out_dir, model, opt, cfg, source, history, state, improved or val_split is None)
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

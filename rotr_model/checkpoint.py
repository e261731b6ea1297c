"""Checkpoints of ``rotr-model train``: loading (``weights_only``), saving, and what a checkpoint must agree on
with a dataset (its raster contract, :class:`rotr_data.raster.contract.RasterContract`) or with a fine-tune's
options (its architecture).

A checkpoint (``last.pt``, ``best.pt``) is a ``torch.save`` of a dict of tensors and plain values: ``format``
(:data:`CHECKPOINT_FORMAT`), ``model_config`` / ``train_config`` / ``history`` / ``dataset`` as JSON strings,
``state_dict``, ``optimizer`` and the schedule state (``epoch``, ``phase``, ``best_val``, ``bad_epochs``).
"""

from __future__ import annotations

import hashlib
import json
import pickle
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rotr_data import safepath
from rotr_data.raster.contract import RasterContract
from rotr_model.data import Source
from rotr_model.errors import UserError
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.models.model import RASTER_FIELDS

CHECKPOINT_FORMAT = "rotr_model.checkpoint/1"


def dataset_record(info: Any) -> dict[str, Any]:
    """What a checkpoint must know about the data it was trained on: the raster contract (checked when it is
    evaluated elsewhere) and the normalization scales (applied there instead of the other dataset's)."""
    return {"raster": RasterContract.of(info).to_record(), "scales": _scales_list(getattr(info, "scales", None))}


def _scales_list(scales: Any) -> list[float] | None:
    if scales is None or isinstance(scales, dict) or not np.size(scales):
        return None
    return [float(x) for x in np.asarray(scales, np.float64).reshape(-1)]


class RasterConfigMismatchError(UserError):
    """The evaluated dataset's rasters differ from those the checkpoint was trained on."""


def check_compatible(trained: dict[str, Any], info: Any, where: str) -> None:
    """Raise ``RasterConfigMismatchError`` naming every raster setting that differs."""
    diffs = RasterContract.of(info).mismatches(trained.get("raster") or {})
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


class InitMismatchError(UserError):
    """``--init``: the checkpoint's model cannot be fine-tuned as asked (another head, architecture or raster)."""


def fine_tune_config(init_cfg: dict[str, Any], requested: ModelConfig, explicit: set[str], where: str
                     ) -> ModelConfig:
    """The model config of a fine-tune from a checkpoint whose config is ``init_cfg``: the checkpoint's.

    ``requested`` is the config the options and the new dataset give; ``explicit`` the option names the user
    gave (keys of :data:`ARCH_OPTIONS`). An explicit option that asks for another architecture (another head,
    width, channel set, decoder, …) and a dataset whose rasters differ from the checkpoint's
    (:data:`rotr_model.models.model.RASTER_FIELDS`) raise :class:`InitMismatchError` naming each difference;
    options left at their defaults take the checkpoint's values."""
    ck = ModelConfig.from_json(init_cfg)
    want, have = requested.to_json(), ck.to_json()
    diffs = []
    for opt in sorted(explicit & set(ARCH_OPTIONS)):
        for f in ARCH_OPTIONS[opt]:
            if want.get(f) != have.get(f):
                diffs.append(f"--{opt.replace('_', '-')}: checkpoint {f} {have.get(f)!r}, asked {want.get(f)!r}")
    for f in RASTER_FIELDS:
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


_TORCH_ADVICE = ("weights_only", "Weights only load failed", "Please file an issue", "Check the documentation",
                 "arbitrary code execution", "trusted source")
"""Lines of torch's refusal text that advise rather than say what is wrong (among them, to load with
``weights_only=False``, which would execute whatever the file holds: never what rotr suggests)."""


def _load_failure(exc: BaseException) -> str:
    """The line of a ``torch.load`` failure that says what is wrong with the file (e.g. ``Unsupported operand
    250``, ``Trying to load unsupported GLOBAL posix.system``), without torch's advice around it."""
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


def atomic_save(obj: dict[str, Any], path: Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, then renamed over it (never through a link)."""
    tmp = safepath.check_inside(path.with_name(path.name + ".tmp"), path.parent)
    torch.save(obj, tmp)
    tmp.replace(path)


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


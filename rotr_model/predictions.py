"""The predictions file (Parquet, table ``predictions``, schema version 1).

One row per (event, mode, step):

| column | type | unit / frame | meaning |
|---|---|---|---|
| ``event_id`` | string | | the dataset's event id |
| ``mode`` | int32 | | 0-based mode index; 0 is the most probable |
| ``prob`` | float32 | | mode probability (the modes of an event sum to 1) |
| ``step`` | int32 | | 1-based future step (time = step · future_dt_s after t0) |
| ``x``, ``y`` | float64 | m, raster frame | predicted position (origin: the target at t0) |
| ``sigma_x``, ``sigma_y``, ``rho`` | float32 | m, raster frame | bivariate Gaussian; NaN when not probabilistic |
| ``x_map``, ``y_map`` | float64 | m, map frame | the same position in the log's map frame |
| ``sigma_x_map``, ``sigma_y_map``, ``rho_map`` | float32 | m, map frame | the covariance rotated to the map frame |

The key-value metadata holds ``rotr.table = predictions``, ``rotr.schema_version = 1`` and ``rotr.source``
(JSON: model or baseline description). ``rotr-model eval DATASET --predictions FILE`` scores any file in
this format; only ``event_id, mode, prob, step, x, y`` are required (missing sigma/map columns are NaN).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rotr_model.errors import UserError

TABLE = "predictions"
VERSION = 1
SCHEMA = pa.schema([
    ("event_id", pa.string()), ("mode", pa.int32()), ("prob", pa.float32()), ("step", pa.int32()),
    ("x", pa.float64()), ("y", pa.float64()), ("sigma_x", pa.float32()), ("sigma_y", pa.float32()),
    ("rho", pa.float32()), ("x_map", pa.float64()), ("y_map", pa.float64()), ("sigma_x_map", pa.float32()),
    ("sigma_y_map", pa.float32()), ("rho_map", pa.float32()),
])
REQUIRED = ("event_id", "mode", "prob", "step", "x", "y")


def to_map(xy: np.ndarray, map_from_raster: np.ndarray) -> np.ndarray:
    """Raster-frame points (E, ..., 2) -> map frame with per-event transforms (E, 3, 3)."""
    r = map_from_raster[:, :2, :2]
    t = map_from_raster[:, :2, 2]
    shape = xy.shape
    flat = xy.reshape(shape[0], -1, 2)
    return (np.einsum("eij,enj->eni", r, flat) + t[:, None]).reshape(shape)


def cov_to_map(sigma: np.ndarray, rho: np.ndarray, map_from_raster: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Rotate (σx, σy, ρ) (E, ..., 2)/(E, ...) by the rotation of map_from_raster: Σ_map = R Σ Rᵀ."""
    sx, sy = sigma[..., 0], sigma[..., 1]
    cov = np.stack([np.stack([sx * sx, rho * sx * sy], -1), np.stack([rho * sx * sy, sy * sy], -1)], -2)
    r = map_from_raster[:, :2, :2].reshape((len(sigma),) + (1,) * (sigma.ndim - 2) + (2, 2))
    cm = r @ cov @ np.swapaxes(r, -1, -2)
    smx, smy = np.sqrt(cm[..., 0, 0]), np.sqrt(cm[..., 1, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        rm = cm[..., 0, 1] / (smx * smy)
    return np.stack([smx, smy], -1), rm


def build_table(event_ids: list[str], pred: np.ndarray, prob: np.ndarray, map_from_raster: np.ndarray, *,
                sigma: np.ndarray | None = None, rho: np.ndarray | None = None) -> pa.Table:
    """Arrays -> predictions table. pred (E, K, F, 2) raster m (NaN rows = missing modes, dropped), prob (E, K),
    sigma (E, K, F, 2), rho (E, K, F), map_from_raster (E, 3, 3)."""
    e, _, f, _ = pred.shape
    order = np.argsort(-np.nan_to_num(prob, nan=-1), 1, kind="stable")
    ei = np.arange(e)[:, None]
    pred, prob = pred[ei, order], prob[ei, order]
    if sigma is None:
        sigma = np.full(pred.shape, np.nan)
        rho = np.full(pred.shape[:-1], np.nan)
    else:
        sigma, rho = sigma[ei, order], rho[ei, order]
    xy_map = to_map(pred, map_from_raster)
    s_map, r_map = cov_to_map(sigma, rho, map_from_raster)
    keep = np.isfinite(pred).all((-1, -2))  # (E, K)
    psum = np.where(keep, prob, 0).sum(1, keepdims=True)
    prob = np.where(keep, prob, 0) / np.where(psum > 0, psum, 1)
    ee, kk = np.nonzero(keep)
    n = len(ee)
    rep = np.repeat
    cols = {
        "event_id": pa.array(rep(np.asarray(event_ids, dtype=object)[ee], f), pa.string()),
        "mode": pa.array(rep(kk, f).astype(np.int32)),
        "prob": pa.array(rep(prob[ee, kk], f).astype(np.float32)),
        "step": pa.array(np.tile(np.arange(1, f + 1, dtype=np.int32), n)),
    }
    for name, arr, dt in (("x", pred[..., 0], np.float64), ("y", pred[..., 1], np.float64),
                          ("sigma_x", sigma[..., 0], np.float32), ("sigma_y", sigma[..., 1], np.float32),
                          ("rho", rho, np.float32), ("x_map", xy_map[..., 0], np.float64),
                          ("y_map", xy_map[..., 1], np.float64), ("sigma_x_map", s_map[..., 0], np.float32),
                          ("sigma_y_map", s_map[..., 1], np.float32), ("rho_map", r_map, np.float32)):
        cols[name] = pa.array(arr[ee, kk].reshape(-1).astype(dt))
    return pa.table(cols, schema=SCHEMA)


def write_predictions(path: str | Path, table: pa.Table, source: dict[str, Any]) -> Path:
    """Atomic write with the table name, version and source description in the metadata."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {b"rotr.table": TABLE.encode(), b"rotr.schema_version": str(VERSION).encode(),
            b"rotr.source": json.dumps(source, sort_keys=True).encode()}
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table.replace_schema_metadata(meta), tmp, compression="zstd")
    tmp.replace(path)
    return path


def read_predictions(path: str | Path) -> pa.Table:
    """Read and check a predictions file (missing optional columns become NaN)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such predictions file")
    try:
        tab = pq.read_table(path)
    except Exception as exc:
        raise UserError(f"{path}: not a Parquet file ({exc})") from exc
    meta = tab.schema.metadata or {}
    ver = meta.get(b"rotr.schema_version")
    if ver is not None and int(ver) > VERSION:
        raise UserError(f"{path}: predictions schema version {int(ver)} is newer than this rotr_model ({VERSION})")
    missing = [c for c in REQUIRED if c not in tab.column_names]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing}; see rotr_model.predictions for the format")
    cols = {}
    for fld in SCHEMA:
        if fld.name in tab.column_names:
            try:
                cols[fld.name] = tab.column(fld.name).cast(fld.type)
            except pa.ArrowInvalid as exc:
                raise UserError(f"{path}: column {fld.name}: {exc}") from exc
        else:
            cols[fld.name] = pa.array(np.full(tab.num_rows, np.nan), fld.type)
    return pa.table(cols, schema=SCHEMA)


def table_to_arrays(tab: pa.Table, event_ids: list[str], future_steps: int) -> dict[str, Any]:
    """Predictions table -> arrays aligned with ``event_ids`` (dataset order): pred (E, K, F, 2), prob (E, K),
    sigma (E, K, F, 2), rho (E, K, F) (NaN where absent) and ``present`` (E,) bool. K = the largest mode count."""
    ev = np.asarray(tab.column("event_id").to_pylist(), dtype=object)
    index = {e: i for i, e in enumerate(event_ids)}
    unknown = sorted({e for e in ev.tolist() if e not in index})
    if unknown:
        raise UserError(f"predictions name {len(unknown)} event(s) not in this split, e.g. {unknown[0]!r}")
    ei = np.array([index[e] for e in ev.tolist()], dtype=np.int64)
    mode = tab.column("mode").to_numpy().astype(np.int64)
    step = tab.column("step").to_numpy().astype(np.int64)
    if len(step) and (step.min() < 1 or step.max() > future_steps):
        raise UserError(f"predictions: step must be in 1..{future_steps}, found {step.min()}..{step.max()}")
    if len(mode) and mode.min() < 0:
        raise UserError("predictions: mode must be >= 0")
    k = int(mode.max()) + 1 if len(mode) else 1
    e = len(event_ids)
    pred = np.full((e, k, future_steps, 2), np.nan)
    sigma = np.full((e, k, future_steps, 2), np.nan)
    rho = np.full((e, k, future_steps), np.nan)
    prob = np.zeros((e, k))
    g = lambda c: tab.column(c).to_numpy(zero_copy_only=False).astype(np.float64)  # noqa: E731
    s = step - 1
    pred[ei, mode, s, 0], pred[ei, mode, s, 1] = g("x"), g("y")
    sigma[ei, mode, s, 0], sigma[ei, mode, s, 1] = g("sigma_x"), g("sigma_y")
    rho[ei, mode, s] = g("rho")
    prob[ei, mode] = g("prob")
    present = np.zeros(e, bool)
    present[ei] = True
    return {"pred": pred, "prob": prob, "sigma": sigma, "rho": rho, "present": present}

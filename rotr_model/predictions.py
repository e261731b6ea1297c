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
``x_map, y_map`` are ``map_from_raster @ (x, y, 1)`` with the event's 3x3 transform (the shards'
``map_from_raster``); when a file gives them they must agree with ``x, y`` within ``MAP_FRAME_TOLERANCE_M``
(0.05 m per axis).

**Validation** (:func:`validate_predictions`, before anything is scored). Each defect class has its own
error (all subclasses of :class:`PredictionsError`, itself a ``UserError``: one ``error:`` line naming the
file, the first offending row and the reason):

| error | refused |
|---|---|
| :class:`NullValueError` | a null in a required column |
| :class:`NegativeProbabilityError` | ``prob < 0`` (the reference, av2-api, raises on these too) |
| :class:`InvalidProbabilityError` | ``prob`` NaN, infinite or > 1 |
| :class:`ModeProbabilityMismatchError` | the steps of one (event, mode) carry different ``prob`` values |
| :class:`ProbabilitySumError` | the modes of an event do not sum to 1 (± 1e-3) |
| :class:`ConflictingDuplicateError` | two rows with one (event, mode, step) and different values |
| :class:`NonFiniteCoordinateError` | ``x`` or ``y`` NaN or infinite |
| :class:`ImplausibleCoordinateError` | ``(x, y)`` further than ``MAX_DISTANCE_FROM_T0_M`` (1 km) from t0 |
| :class:`MapFrameMismatchError` | a given ``x_map``/``y_map`` not finite, or off ``(x, y)`` in the map frame |
| :class:`InvalidCovarianceError` | ``sigma`` ≤ 0 or infinite, ``|rho|`` ≥ 1, or only part of (σx, σy, ρ) given |
| :class:`IndexRangeError` | ``step`` outside 1..F, ``mode`` outside 0..MAX_MODES-1 |
| :class:`IncompleteModeError` | an (event, mode) without all F steps |
| :class:`UnknownEventError` | an event that is not in the evaluated split |
| :class:`MissingEventsError` | events of the split without predictions (unless ``--allow-missing``) |

With ``--allow-missing`` the events without predictions are left out of the scores and counted in
``metrics.json`` (``extra.events_without_predictions``).

Identical duplicate rows are tolerated and counted (``duplicate_rows``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rotr_data import safepath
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
MAX_MODES = 64
"""Largest mode count accepted (the arrays are events x modes x steps)."""
PROB_SUM_TOL = 1e-3
MAX_DISTANCE_FROM_T0_M = 1000.0
"""Farthest a predicted position may lie from the target's t0 position (the raster-frame origin): 5 s at
200 m/s. Anything beyond is a unit or frame error, and would overflow the squared errors of the metrics."""
MAP_FRAME_TOLERANCE_M = 0.05
"""Largest difference (per axis, m) between a given ``x_map``/``y_map`` and ``(x, y)`` mapped to the map frame by
the event's ``map_from_raster``: float32 rounding of the raster position at 1 km, well below any real error."""
ABSENT_META = b"rotr.absent_columns"
"""Schema metadata :func:`read_predictions` adds: the optional columns the file did not have (filled with NaN)."""


class PredictionsError(UserError):
    """A predictions file that must not be scored. The message names the file, the row and the reason."""


class NullValueError(PredictionsError):
    """A required column holds a null."""


class NegativeProbabilityError(PredictionsError):
    """A mode probability is negative."""


class InvalidProbabilityError(PredictionsError):
    """A mode probability is NaN, infinite or above 1."""


class ModeProbabilityMismatchError(PredictionsError):
    """The rows of one (event, mode) disagree on the mode's probability."""


class ProbabilitySumError(PredictionsError):
    """The mode probabilities of an event do not sum to 1."""


class ConflictingDuplicateError(PredictionsError):
    """Two rows for one (event, mode, step) with different values."""


class NonFiniteCoordinateError(PredictionsError):
    """A predicted position is NaN or infinite."""


class ImplausibleCoordinateError(PredictionsError):
    """A predicted position further than ``MAX_DISTANCE_FROM_T0_M`` from the target's t0 position."""


class MapFrameMismatchError(PredictionsError):
    """A map-frame position (``x_map``/``y_map``) that is not finite or is not ``(x, y)`` in the map frame."""


class InvalidCovarianceError(PredictionsError):
    """A sigma that is not positive and finite, a correlation outside (-1, 1), or a partial covariance."""


class IndexRangeError(PredictionsError):
    """A step or mode index outside its range."""


class IncompleteModeError(PredictionsError):
    """An (event, mode) lacks some future steps."""


class UnknownEventError(PredictionsError):
    """A prediction names an event that is not in the evaluated split."""


class MissingEventsError(PredictionsError):
    """Events of the split have no prediction (allowed with ``--allow-missing``)."""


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
    safepath.ensure_parent(path.with_name(path.name + ".tmp"))  # inside a locked run folder: never via a link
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
        tab.validate(full=True)  # e.g. strings that are not UTF-8 (Parquet does not check them on read)
    except Exception as exc:
        raise UserError(f"{path}: not a readable Parquet file ({exc})") from None
    meta = tab.schema.metadata or {}
    ver = meta.get(b"rotr.schema_version")
    if ver is not None:
        try:
            v = int(ver)
        except ValueError:
            raise UserError(f"{path}: unreadable predictions schema version {ver!r}") from None
        if v > VERSION:
            raise UserError(f"{path}: predictions schema version {v} is newer than this rotr_model ({VERSION})")
    missing = [c for c in REQUIRED if c not in tab.column_names]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing}; see rotr_model.predictions for the format")
    cols = {}
    for fld in SCHEMA:
        if fld.name in tab.column_names:
            try:
                cols[fld.name] = tab.column(fld.name).cast(fld.type)
            except (pa.ArrowException, ValueError, TypeError) as exc:
                raise UserError(f"{path}: column {fld.name} of type {tab.column(fld.name).type} cannot be read as "
                                f"{fld.type}: {exc}") from None
        else:
            cols[fld.name] = pa.array(np.full(tab.num_rows, np.nan), fld.type)
    absent = [fld.name for fld in SCHEMA if fld.name not in tab.column_names]
    return pa.table(cols, schema=SCHEMA.with_metadata({ABSENT_META: json.dumps(absent).encode()}))


def _row_text(ev: np.ndarray, mode: np.ndarray, step: np.ndarray, i: int) -> str:
    return f"row {i} (event {ev[i]!r}, mode {int(mode[i])}, step {int(step[i])})"


def _given_map_columns(tab: pa.Table) -> list[str]:
    """The map-frame position columns the file gave: all but those :func:`read_predictions` recorded as absent;
    for a table from elsewhere, those with any non-NaN value."""
    meta = tab.schema.metadata or {}
    if ABSENT_META in meta:
        absent = set(json.loads(meta[ABSENT_META]))
        return [c for c in ("x_map", "y_map") if c not in absent]
    return [c for c in ("x_map", "y_map") if c in tab.column_names
            and not np.isnan(tab.column(c).to_numpy(zero_copy_only=False).astype(np.float64)).all()]


@dataclass
class _Rows:
    """The columns of a predictions table as numpy arrays, one entry per row."""

    ev: np.ndarray
    mode: np.ndarray
    step: np.ndarray
    prob: np.ndarray
    x: np.ndarray
    y: np.ndarray
    sx: np.ndarray
    sy: np.ndarray
    rh: np.ndarray

    def text(self, i: int) -> str:
        return _row_text(self.ev, self.mode, self.step, i)


def _first(bad: np.ndarray) -> int:
    return int(np.flatnonzero(bad)[0])  # the first row with a defect


def _read_rows(tab: pa.Table, source: str) -> _Rows:
    for c in REQUIRED:
        nulls = tab.column(c).null_count
        if nulls:
            i = int(np.flatnonzero(np.asarray(tab.column(c).is_null()))[0])
            raise NullValueError(f"{source}: column {c} has {nulls} null(s), first at row {i}")
    return _Rows(np.asarray(tab.column("event_id").to_pylist(), dtype=object),
                 tab.column("mode").to_numpy().astype(np.int64), tab.column("step").to_numpy().astype(np.int64),
                 *(tab.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
                   for c in ("prob", "x", "y", "sigma_x", "sigma_y", "rho")))


def _check_values(r: _Rows, index: dict[str, int], future_steps: int, source: str) -> None:
    """Known events, indices in range, probabilities in [0, 1], finite and plausible positions."""
    known = np.array([e in index for e in r.ev.tolist()], dtype=bool)
    if not known.all():
        unknown = sorted({e for e in r.ev[~known].tolist()})
        raise UnknownEventError(f"{source}: predictions name {len(unknown)} event(s) not in this split, e.g. "
                                f"{unknown[0]!r} ({r.text(_first(~known))})")
    bad = (r.step < 1) | (r.step > future_steps)
    if bad.any():
        raise IndexRangeError(f"{source}: {r.text(_first(bad))}: step must be in 1..{future_steps}")
    bad = (r.mode < 0) | (r.mode >= MAX_MODES)
    if bad.any():
        raise IndexRangeError(f"{source}: {r.text(_first(bad))}: mode must be in 0..{MAX_MODES - 1}")
    bad = r.prob < 0
    if bad.any():
        i = _first(bad)
        raise NegativeProbabilityError(f"{source}: {r.text(i)}: negative probability {float(r.prob[i])!r}")
    bad = ~np.isfinite(r.prob) | (r.prob > 1 + 1e-6)
    if bad.any():
        i = _first(bad)
        raise InvalidProbabilityError(f"{source}: {r.text(i)}: probability {float(r.prob[i])!r} is not in [0, 1]")
    x, y = r.x, r.y
    bad = ~(np.isfinite(x) & np.isfinite(y))
    if bad.any():
        i = _first(bad)
        col = "x" if not np.isfinite(x[i]) else "y"
        raise NonFiniteCoordinateError(f"{source}: {r.text(i)}: column {col} = "
                                       f"{float((x if col == 'x' else y)[i])!r}: position "
                                       f"({float(x[i])!r}, {float(y[i])!r}) is not finite")
    dist_m = np.hypot(x, y)
    bad = ~(dist_m <= MAX_DISTANCE_FROM_T0_M)  # hypot overflows to inf, which is beyond too
    if bad.any():
        i = _first(bad)
        col = "x" if abs(x[i]) >= abs(y[i]) else "y"
        raise ImplausibleCoordinateError(
            f"{source}: {r.text(i)}: column {col} = {float((x if col == 'x' else y)[i])!r}: "
            f"position ({float(x[i])!r}, {float(y[i])!r}) is {float(dist_m[i]):.4g} m from the target's t0 "
            f"position (the raster-frame origin), beyond MAX_DISTANCE_FROM_T0_M = {MAX_DISTANCE_FROM_T0_M:g} m; "
            "x and y are metres in the raster frame")


def _check_map_columns(tab: pa.Table, r: _Rows, index: dict[str, int], map_from_raster: np.ndarray | None,
                       source: str) -> None:
    """Given ``x_map`` / ``y_map`` are finite and, with ``map_from_raster``, agree with x / y mapped by it."""
    given = _given_map_columns(tab)
    if not given:
        return
    ei_all = np.array([index[e] for e in r.ev.tolist()], dtype=np.int64)
    expect = None
    if map_from_raster is not None:
        mfr = np.asarray(map_from_raster, dtype=np.float64)[ei_all]
        expect = np.einsum("nij,nj->ni", mfr[:, :2, :2], np.stack([r.x, r.y], 1)) + mfr[:, :2, 2]
    for j, col in enumerate(("x_map", "y_map")):
        if col not in given:
            continue
        v = tab.column(col).to_numpy(zero_copy_only=False).astype(np.float64)
        bad = ~np.isfinite(v)
        if bad.any():
            i = _first(bad)
            raise MapFrameMismatchError(f"{source}: {r.text(i)}: column {col} = "
                                        f"{float(v[i])!r} is not finite (leave the column out, or give every row)")
        if expect is None:
            continue
        off = np.abs(v - expect[:, j])
        bad = ~(off <= MAP_FRAME_TOLERANCE_M)
        if bad.any():
            i = _first(bad)
            raise MapFrameMismatchError(
                f"{source}: {r.text(i)}: column {col} = {float(v[i])!r} is "
                f"{float(off[i]):.4g} m from {col[0]} = {float((r.x if j == 0 else r.y)[i])!r} mapped by the event's "
                f"map_from_raster ({float(expect[i, j])!r}); tolerance MAP_FRAME_TOLERANCE_M = "
                f"{MAP_FRAME_TOLERANCE_M:g} m")


def _check_covariance(r: _Rows, source: str) -> None:
    sx, sy, rh = r.sx, r.sy, r.rh
    given = ~np.isnan(np.stack([sx, sy, rh], 1))
    bad = given.any(1) & ~given.all(1)
    bad |= given.all(1) & ~((sx > 0) & (sy > 0) & np.isfinite(sx) & np.isfinite(sy) & (np.abs(rh) < 1))
    if bad.any():
        i = _first(bad)
        raise InvalidCovarianceError(f"{source}: {r.text(i)}: (sigma_x, sigma_y, rho) = "
                                     f"({float(sx[i])!r}, {float(sy[i])!r}, {float(rh[i])!r}); need sigmas > 0 and "
                                     "finite, |rho| < 1, or all three NaN")


def _dedupe(r: _Rows, ei: np.ndarray, source: str) -> tuple[np.ndarray, int]:
    """Rows kept, one per (event, mode, step) in key order, and the number of duplicate rows dropped (equal
    duplicates only: :class:`ConflictingDuplicateError` otherwise)."""
    n = len(ei)
    # Duplicates: sort by (event, mode, step) and compare neighbours; NaN equals NaN here.
    order = np.lexsort((r.step, r.mode, ei))
    key = np.stack([ei, r.mode, r.step], 1)[order]
    same = np.zeros(n, dtype=bool)
    if n > 1:
        same[1:] = (key[1:] == key[:-1]).all(1)
    n_dup = int(same.sum())
    if n_dup:
        vals = np.stack([r.prob, r.x, r.y, r.sx, r.sy, r.rh], 1)[order]
        eq = (vals[1:] == vals[:-1]) | (np.isnan(vals[1:]) & np.isnan(vals[:-1]))
        conflict = same[1:] & ~eq.all(1)
        if conflict.any():
            j = int(np.flatnonzero(conflict)[0]) + 1
            a, b = int(order[j - 1]), int(order[j])
            raise ConflictingDuplicateError(f"{source}: rows {a} and {b} both give event {r.ev[a]!r}, mode "
                                            f"{int(r.mode[a])}, step {int(r.step[a])} with different values")
    return order[~same], n_dup


def _check_modes(r: _Rows, keep: np.ndarray, ke: np.ndarray, km: np.ndarray, future_steps: int, source: str
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per (event, mode) of the kept rows: all F steps and one probability. Returns the index in ``keep`` of
    each mode's first row and each mode's probability."""
    grp_start = np.ones(len(keep), dtype=bool)
    if len(keep) > 1:
        grp_start[1:] = (ke[1:] != ke[:-1]) | (km[1:] != km[:-1])
    starts = np.flatnonzero(grp_start)
    sizes = np.diff(np.r_[starts, len(keep)])
    bad = sizes != future_steps
    if bad.any():
        i = int(keep[starts[_first(bad)]])
        raise IncompleteModeError(f"{source}: event {r.ev[i]!r} mode {int(r.mode[i])} has "
                                  f"{int(sizes[_first(bad)])} of {future_steps} steps")
    gp = r.prob[keep]
    gid = np.cumsum(grp_start) - 1
    pmax = np.full(len(starts), -np.inf)
    pmin = np.full(len(starts), np.inf)
    np.maximum.at(pmax, gid, gp)
    np.minimum.at(pmin, gid, gp)
    bad = pmax - pmin > 1e-6
    if bad.any():
        j = _first(bad)
        rows = keep[gid == j]
        i = int(rows[0])
        raise ModeProbabilityMismatchError(
            f"{source}: event {r.ev[i]!r} mode {int(r.mode[i])}: its steps give different probabilities "
            f"({float(pmin[j])!r} .. {float(pmax[j])!r}, rows {sorted(int(row) for row in rows[:3])}…)")
    return starts, gp[starts]


def _check_events(event_ids: list[str], mode_event: np.ndarray, mode_prob: np.ndarray, allow_missing: bool,
                  source: str) -> tuple[np.ndarray, int]:
    """The modes of each event sum to 1; events without predictions only with ``allow_missing``. Returns
    ``present`` (E,) and the number missing."""
    psum = np.bincount(mode_event, weights=mode_prob, minlength=len(event_ids))
    present = np.zeros(len(event_ids), dtype=bool)
    present[mode_event] = True
    bad = present & (np.abs(psum - 1.0) > PROB_SUM_TOL)
    if bad.any():
        j = _first(bad)
        raise ProbabilitySumError(f"{source}: the modes of event {event_ids[j]!r} sum to probability "
                                  f"{float(psum[j]):.6g}, not 1")
    n_missing = int((~present).sum())
    if n_missing and not allow_missing:
        j = _first(~present)
        raise MissingEventsError(f"{source}: {n_missing} of {len(event_ids)} events of the split have no "
                                 f"prediction, e.g. {event_ids[j]!r}; pass --allow-missing to score the others")
    return present, n_missing


def validate_predictions(tab: pa.Table, event_ids: list[str], future_steps: int, *, source: str = "predictions",
                         allow_missing: bool = False, map_from_raster: np.ndarray | None = None) -> dict[str, Any]:
    """Check a predictions table (see the module docstring) and return arrays aligned with ``event_ids``
    (dataset order): pred (E, K, F, 2), prob (E, K), sigma (E, K, F, 2), rho (E, K, F) (NaN where absent),
    ``present`` (E,) bool and ``counts`` (duplicate rows, events without predictions). K = the largest mode
    count. ``map_from_raster`` (E, 3, 3), aligned with ``event_ids``: the transforms that given ``x_map``/``y_map``
    must agree with (without it they need only be finite). Raises the :class:`PredictionsError` subclass of the
    first defect found."""
    r = _read_rows(tab, source)
    index = {e: i for i, e in enumerate(event_ids)}
    _check_values(r, index, future_steps, source)
    _check_map_columns(tab, r, index, map_from_raster, source)
    _check_covariance(r, source)
    ei = np.array([index[e] for e in r.ev.tolist()], dtype=np.int64)
    keep, n_dup = _dedupe(r, ei, source)
    ke, km, ks = ei[keep], r.mode[keep], r.step[keep]
    starts, mode_prob = _check_modes(r, keep, ke, km, future_steps, source)
    present, n_missing = _check_events(event_ids, ke[starts], mode_prob, allow_missing, source)
    k = int(r.mode.max()) + 1 if tab.num_rows else 1
    e = len(event_ids)
    pred = np.full((e, k, future_steps, 2), np.nan)
    sigma = np.full((e, k, future_steps, 2), np.nan)
    rho = np.full((e, k, future_steps), np.nan)
    prob_ek = np.zeros((e, k))
    s_ = ks - 1
    pred[ke, km, s_, 0], pred[ke, km, s_, 1] = r.x[keep], r.y[keep]
    sigma[ke, km, s_, 0], sigma[ke, km, s_, 1] = r.sx[keep], r.sy[keep]
    rho[ke, km, s_] = r.rh[keep]
    prob_ek[ke, km] = r.prob[keep]
    return {"pred": pred, "prob": prob_ek, "sigma": sigma, "rho": rho, "present": present,
            "counts": {"duplicate_rows": n_dup, "events_without_predictions": n_missing}}


def table_to_arrays(tab: pa.Table, event_ids: list[str], future_steps: int, *, source: str = "predictions",
                    allow_missing: bool = True) -> dict[str, Any]:
    """:func:`validate_predictions` without the counts (kept for callers of the old name)."""
    out = validate_predictions(tab, event_ids, future_steps, source=source, allow_missing=allow_missing)
    out.pop("counts")
    return out

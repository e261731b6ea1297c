"""The entities of the raster kernel: the state columns of every track row (and of the ego, as one more track)
and the other entities' states summed per pixel."""

from __future__ import annotations

import numpy as np

from rotr_data.canonical.containers import full_object
from rotr_data.canonical.store import LogData
from rotr_data.raster.encode import _codes
from rotr_data.raster.spec import CLASS_CODES, RasterConfig

EGO_TRACK_ID = "__ego__"


def _nan_to_num(x: np.ndarray) -> np.ndarray:
    """``np.nan_to_num(x)`` of a float64 array (NaN -> 0, +-inf -> +-max), checked with one ``isfinite`` first:
    ``nan_to_num`` itself makes several passes even when every value is finite."""
    return x if bool(np.isfinite(x).all()) else np.nan_to_num(x)


def _frobenius(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    f = np.sqrt(xx.astype(np.float64) ** 2 + 2.0 * xy.astype(np.float64) ** 2 + yy.astype(np.float64) ** 2)
    return _nan_to_num(f)


_KINEMATICS = ("vx", "vy", "ax", "ay")
"""Columns read with NaN as 0."""
_COVARIANCES = {"pos_f": "pos_cov", "vel_f": "vel_cov", "acc_f": "acc_cov"}
"""Columns that are the Frobenius norm of a stored covariance (its ``_xx``, ``_xy``, ``_yy`` columns)."""


class _Columns:
    """The state columns of every entity row: ``t``, ``x``, ``y``, ``yaw``, ``len``, ``wid`` as stored, and
    the derived ``vx``, ``vy``, ``ax``, ``ay`` (NaN as 0) and ``pos_f``, ``vel_f``, ``acc_f`` (Frobenius norms),
    computed by :meth:`at` only at the rows read (the values are elementwise, so the same as over all rows)."""

    def __init__(self, base: dict[str, np.ndarray]) -> None:
        self.base = base
        self._full: dict[str, np.ndarray] = {}

    def at(self, key: str, rows: np.ndarray) -> np.ndarray:
        """Column ``key`` at ``rows``."""
        if key in _KINEMATICS:
            return _nan_to_num(self.base[key][rows].astype(np.float64))
        cov = _COVARIANCES.get(key)
        if cov is not None:
            return _frobenius(*(self.base[f"{cov}_{c}"][rows] for c in ("xx", "xy", "yy")))
        return self.base[key][rows]

    def __getitem__(self, key: str) -> np.ndarray:
        """Column ``key`` over all rows."""
        if key in self.base:
            return self.base[key]
        if key not in self._full:
            self._full[key] = self.at(key, slice(None))  # type: ignore[arg-type]
        return self._full[key]


def _entity_columns(log: LogData, cfg: RasterConfig) -> tuple[np.ndarray, np.ndarray, _Columns]:
    """Track ids, class codes and state columns of every track row, then (``include_ego``) of every ego row as
    the pseudo track :data:`EGO_TRACK_ID` with the configured ego extent (zero acceleration and covariances)."""
    tr = log.tracks
    ids = tr.track_id
    cls = tr.object_class
    cols = {
        "t": tr.timestamp_ns, "x": tr.x_m, "y": tr.y_m, "yaw": tr.yaw_rad,
        "vx": tr.vx_mps, "vy": tr.vy_mps, "ax": tr.ax_mps2, "ay": tr.ay_mps2,
        "len": tr.length_m.astype(np.float64), "wid": tr.width_m.astype(np.float64),
        **{f"{cov}_{c}": getattr(tr, f"{cov}_{c}") for cov in _COVARIANCES.values() for c in ("xx", "xy", "yy")},
    }
    code_of = {c: k for k, c in enumerate(CLASS_CODES)}
    cls_code = _codes(cls, code_of, code_of["unknown"]).astype(np.uint8)
    if cfg.include_ego and len(log.ego):
        eg = log.ego
        m = len(eg)
        ids = np.concatenate([ids, full_object(m, EGO_TRACK_ID)])  # one str object: see _encode
        cls_code = np.concatenate([cls_code, np.full(m, code_of["vehicle"], np.uint8)])
        extra = {"t": eg.timestamp_ns, "x": eg.x_m, "y": eg.y_m, "yaw": eg.yaw_rad, "vx": eg.vx_mps, "vy": eg.vy_mps,
                 "len": np.full(m, cfg.ego_length_m), "wid": np.full(m, cfg.ego_width_m)}
        for k in cols:
            cols[k] = np.concatenate([cols[k], extra.get(k, np.zeros(m))])
    return ids, cls_code, _Columns(cols)


def _other_states(oi: np.ndarray, ev: np.ndarray, flat: np.ndarray, state: np.ndarray, ne: int, per_event: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The other entities' samples ``oi`` (inside the extent) summed per (event, pixel): flat pixel indices,
    summed states and each event's run offsets; ``per_event`` bounds the flat index (T * H * W)."""
    if not len(oi):
        return np.zeros(0, np.int32), np.zeros((0, 7), np.float32), np.zeros(ne + 1, dtype=np.int64)
    # Per event, the stable order of its pixels: one stable sort of (event, pixel) keys.
    order = oi[np.argsort(ev[oi] * per_event + flat[oi], kind="stable")]
    fo, eo = flat[order], ev[order]
    starts = np.flatnonzero(np.r_[True, (fo[1:] != fo[:-1]) | (eo[1:] != eo[:-1])])
    o_index = fo[starts].astype(np.int32)
    o_state = np.add.reduceat(state[order].astype(np.float64), starts, axis=0).astype(np.float32)
    return o_index, o_state, np.searchsorted(eo[starts], np.arange(ne + 1))


def _code_time_order(codes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The order of rows by (code, time), ties in row order (``np.lexsort((t, codes))``). Rows come in time
    order per track, so a stable sort by code alone (a radix sort on small codes) gives it; checked."""
    if len(codes) and int(codes.max()) < 1 << 15:
        order = np.argsort(codes.astype(np.int16), kind="stable")
        c, ts = codes[order], t[order]
        if bool(((ts[1:] >= ts[:-1]) | (c[1:] != c[:-1])).all()):
            return order
    return np.lexsort((t, codes))

"""The entities of the raster kernel: the state columns of every track row (and of the ego, as one more track)
and the other entities' states summed per pixel."""

from __future__ import annotations

import numpy as np

from rotr_data.canonical.containers import full_object
from rotr_data.canonical.store import LogData
from rotr_data.raster.encode import _codes
from rotr_data.raster.spec import CLASS_CODES, RasterConfig

EGO_TRACK_ID = "__ego__"


def _frobenius(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    f = np.sqrt(xx.astype(np.float64) ** 2 + 2.0 * xy.astype(np.float64) ** 2 + yy.astype(np.float64) ** 2)
    return np.nan_to_num(f, nan=0.0)


def _entity_columns(log: LogData, cfg: RasterConfig) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Track ids, class codes and state columns of every track row, then (``include_ego``) of every ego row as
    the pseudo track :data:`EGO_TRACK_ID` with the configured ego extent; NaN kinematics as 0."""
    tr = log.tracks
    ids = tr.track_id
    cls = tr.object_class
    cols = {
        "t": tr.timestamp_ns, "x": tr.x_m, "y": tr.y_m, "yaw": tr.yaw_rad,
        "vx": np.nan_to_num(tr.vx_mps.astype(np.float64)), "vy": np.nan_to_num(tr.vy_mps.astype(np.float64)),
        "ax": np.nan_to_num(tr.ax_mps2.astype(np.float64)), "ay": np.nan_to_num(tr.ay_mps2.astype(np.float64)),
        "len": tr.length_m.astype(np.float64), "wid": tr.width_m.astype(np.float64),
        "pos_f": _frobenius(tr.pos_cov_xx, tr.pos_cov_xy, tr.pos_cov_yy),
        "vel_f": _frobenius(tr.vel_cov_xx, tr.vel_cov_xy, tr.vel_cov_yy),
        "acc_f": _frobenius(tr.acc_cov_xx, tr.acc_cov_xy, tr.acc_cov_yy),
    }
    code_of = {c: k for k, c in enumerate(CLASS_CODES)}
    cls_code = _codes(cls, code_of, code_of["unknown"]).astype(np.uint8)
    if cfg.include_ego and len(log.ego):
        eg = log.ego
        m = len(eg)
        ids = np.concatenate([ids, full_object(m, EGO_TRACK_ID)])  # one str object: see _encode
        cls_code = np.concatenate([cls_code, np.full(m, code_of["vehicle"], np.uint8)])
        extra = {"t": eg.timestamp_ns, "x": eg.x_m, "y": eg.y_m, "yaw": eg.yaw_rad,
                 "vx": np.nan_to_num(eg.vx_mps.astype(np.float64)),
                 "vy": np.nan_to_num(eg.vy_mps.astype(np.float64)),
                 "len": np.full(m, cfg.ego_length_m), "wid": np.full(m, cfg.ego_width_m)}
        for k in cols:
            cols[k] = np.concatenate([cols[k], extra.get(k, np.zeros(m))])
    return ids, cls_code, cols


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

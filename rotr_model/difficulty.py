"""Event difficulty: the error of a constant-velocity Kalman filter (UniTraj's "difficulty").

A constant-velocity (CV) Kalman filter runs over the target's history (the dataset's history frames, 2 Hz over
2.5 s in the default build), then predicts ``horizon_s`` (5 s) past t0 without further measurements; the
event's difficulty is the L2 distance (m) between that prediction and the true position at the horizon. Events
are binned by the terciles of that error over the evaluated events (:func:`tercile_bins`): ``easy`` / ``medium`` /
``hard``, equally many events in each.

The filter, per event and per axis-independent 2-D state (raster frame, metres, seconds):

* state ``[x, y, vx, vy]`` (m, m, m/s, m/s);
* motion: constant velocity over a step ``dt`` (s), ``x' = x + vx·dt``;
* process noise: continuous white acceleration with spectral density ``accel_psd`` (m²/s³) per axis, i.e.
  ``Q = q·[[dt³/3, dt²/2], [dt²/2, dt]]`` per axis (the standard discretisation);
* measurement: position only, ``z = [x, y] + v``, ``v ~ N(0, meas_std_m² I)``;
* initialisation at the second valid history frame from the first two (position = the second, velocity = their
  finite difference) with that estimator's exact covariance (``[[r, r/dt], [r/dt, 2r/dt²]]`` per axis,
  ``r = meas_std_m²``); this is the posterior of a diffuse prior after two measurements, so a track that is
  exactly constant-velocity is predicted exactly, and with ``accel_psd = 0`` the filter is the least-squares
  line through the history.

Missing history frames are predicted through (no update). An event with fewer than two valid history frames,
or whose future is unknown at the horizon, has no difficulty (NaN; bin ``unknown``).

The constants are chosen from principle, not fitted to any evaluation data: ``meas_std_m = 0.5`` (decimetre-level
noise of tracked / annotated positions) and ``accel_psd = 1.0`` m²/s³ (urban accelerations of the order of
1 m/s² over a second). The bins only rank events, so their edges move little with either constant.
"""

from __future__ import annotations

from typing import Any

import numpy as np

MEAS_STD_M = 0.5
"""Position measurement noise σ (m)."""
ACCEL_PSD = 1.0
"""Process noise: white-acceleration spectral density per axis (m²/s³)."""
HORIZON_S = 5.0
"""Prediction horizon after t0 (s)."""
BINS: tuple[str, ...] = ("easy", "medium", "hard")
UNKNOWN = "unknown"


def _transition(dt: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis (position, velocity) transition F (n, 2, 2) and process noise Q (n, 2, 2) for steps dt (n,) s."""
    one, zero = np.ones_like(dt), np.zeros_like(dt)
    f = np.stack([np.stack([one, dt], -1), np.stack([zero, one], -1)], -2)
    qm = q * np.stack([np.stack([dt ** 3 / 3, dt ** 2 / 2], -1), np.stack([dt ** 2 / 2, dt], -1)], -2)
    return f, qm


def cv_kalman(history_xy: Any, history_valid: Any, history_t_s: Any, *, meas_std_m: float = MEAS_STD_M,
              accel_psd: float = ACCEL_PSD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Filter E histories at once -> (position (E, 2) m, velocity (E, 2) m/s, ok (E,) bool) at the last history
    time. ``history_xy`` (E, T, 2) m, ``history_valid`` (E, T) bool, ``history_t_s`` (T,) increasing s. The two
    axes are independent (diagonal noise), so the filter runs on (E, 2 axes) states of (position, velocity)."""
    z = np.asarray(history_xy, np.float64)
    valid = np.asarray(history_valid, bool)
    t = np.asarray(history_t_s, np.float64)
    e, n_t = valid.shape
    r = float(meas_std_m) ** 2
    x = np.zeros((e, 2, 2))  # (E, axis, [pos, vel])
    p = np.zeros((e, 2, 2, 2))  # (E, axis, 2, 2)
    seen = np.zeros(e, np.int64)  # valid frames consumed
    t_state = np.full(e, np.nan)  # time of the current state
    first_z = np.zeros((e, 2))
    first_t = np.zeros(e)
    for j in range(n_t):
        v = valid[:, j]
        # the second valid frame: initialise from the first two (the diffuse-prior posterior)
        init = v & (seen == 1)
        if init.any():
            dt = t[j] - first_t[init]
            vel = (z[init, j] - first_z[init]) / dt[:, None]
            x[init, :, 0] = z[init, j]
            x[init, :, 1] = vel
            cov = np.stack([np.stack([np.full_like(dt, r), r / dt], -1),
                            np.stack([r / dt, 2 * r / dt ** 2], -1)], -2)  # (n, 2, 2)
            p[init] = cov[:, None]
            t_state[init] = t[j]
        upd = v & (seen >= 2)
        if upd.any():
            f, qm = _transition(t[j] - t_state[upd], accel_psd)  # (n, 2, 2): steps differ where frames are missing
            xi = np.einsum("nab,nkb->nka", f, x[upd])  # (n, axis, 2)
            pi = f[:, None] @ p[upd] @ np.swapaxes(f, -1, -2)[:, None] + qm[:, None]
            s = pi[..., 0, 0] + r  # innovation variance (n, axis)
            k = pi[..., :, 0] / s[..., None]  # gain (n, axis, 2)
            xi = xi + k * (z[upd, j] - xi[..., 0])[..., None]
            pi = pi - k[..., :, None] * pi[..., 0, None, :]
            x[upd], p[upd], t_state[upd] = xi, pi, t[j]
        first = v & (seen == 0)
        first_z[first] = z[first, j]
        first_t[first] = t[j]
        seen += v
    ok = seen >= 2
    # bring every state to the last history time (a missing last frame: predicted through)
    pos = x[:, :, 0] + x[:, :, 1] * np.where(ok, t[-1] - t_state, 0.0)[:, None]
    pos[~ok] = np.nan
    vel = np.where(ok[:, None], x[:, :, 1], np.nan)
    return pos, vel, ok


def kalman_difficulty(history_xy: Any, history_valid: Any, history_t_s: Any, future_xy: Any, future_valid: Any,
                      future_t_s: Any, *, horizon_s: float = HORIZON_S, meas_std_m: float = MEAS_STD_M,
                      accel_psd: float = ACCEL_PSD) -> np.ndarray:
    """Per-event difficulty (E,): L2 error (m) at ``horizon_s`` after the last history time (t0) of the CV
    Kalman filter's prediction. ``future_xy`` (E, F, 2) m in the history's frame, ``future_valid`` (E, F),
    ``future_t_s`` (F,) s after t0. NaN where the history has fewer than two valid frames or the future is
    unknown at the horizon; a ``ValueError`` when no future step lies at the horizon."""
    ft = np.asarray(future_t_s, np.float64)
    hit = np.flatnonzero(np.isclose(ft, horizon_s))
    if not len(hit):
        raise ValueError(f"no future step at {horizon_s:g} s (steps at {', '.join(f'{x:g}' for x in ft)} s)")
    j = int(hit[0])
    pos, vel, ok = cv_kalman(history_xy, history_valid, history_t_s, meas_std_m=meas_std_m, accel_psd=accel_psd)
    t0 = float(np.asarray(history_t_s, np.float64)[-1])
    pred = pos + vel * (t0 + horizon_s - t0)
    gt = np.asarray(future_xy, np.float64)[:, j]
    err = np.linalg.norm(pred - gt, axis=-1)
    return np.where(ok & np.asarray(future_valid, bool)[:, j], err, np.nan)


def tercile_bins(difficulty: Any) -> tuple[np.ndarray, list[float]]:
    """Bin events by the terciles of their difficulty -> (labels (E,) of ``BINS`` or ``unknown`` for NaN,
    the two edges (m)). Bins are by rank (ties broken by event order), so the known events split into three
    bins whose sizes differ by at most one; the edges are the largest difficulty of the easy and medium bins."""
    d = np.asarray(difficulty, np.float64)
    labels = np.full(len(d), UNKNOWN, dtype=object)
    known = np.flatnonzero(np.isfinite(d))
    order = known[np.argsort(d[known], kind="stable")]
    parts = np.array_split(order, 3)
    edges: list[float] = []
    for name, idx in zip(BINS, parts, strict=True):
        labels[idx] = name
        if name != BINS[-1]:
            edges.append(float(d[idx].max()) if len(idx) else float("nan"))
    return labels.astype(str), edges


def difficulty_record(difficulty: Any, labels: Any, edges: list[float]) -> dict[str, Any]:
    """A JSON summary of the binning: the filter's constants, the edges and each bin's size and mean error."""
    d = np.asarray(difficulty, np.float64)
    lab = np.asarray(labels).astype(str)
    return {"method": "constant-velocity Kalman filter over the history, L2 error at "
                      f"{HORIZON_S:g} s (rotr_model.difficulty)",
            "meas_std_m": MEAS_STD_M, "accel_psd_m2_s3": ACCEL_PSD, "horizon_s": HORIZON_S,
            "edges_m": edges,
            "bins": {b: {"n_events": int((lab == b).sum()),
                         "mean_kf_error_m": float(np.mean(d[lab == b])) if (lab == b).any() else None}
                     for b in (*BINS, UNKNOWN) if b != UNKNOWN or (lab == b).any()}}


DEFAULT_HISTORY_DT_S = 0.5
"""History frame spacing (s) assumed for a dataset that does not record its history offsets (2 Hz, the build's
default)."""


def history_times_s(info: Any) -> np.ndarray:
    """History frame times (T,) s relative to t0 (the last frame is 0) of a dataset's ``info``."""
    offs = getattr(info, "history_offsets_s", None)
    if offs:
        return np.asarray(offs, np.float64)
    t = int(info.history_frames)
    return (np.arange(t) - (t - 1)) * DEFAULT_HISTORY_DT_S


def future_times_s(info: Any) -> np.ndarray:
    """Future step times (F,) s after t0."""
    offs = getattr(info, "future_offsets_s", None)
    if offs:
        return np.asarray(offs, np.float64)
    return np.arange(1, int(info.future_steps) + 1) * float(info.future_dt_s)


def event_difficulty(truth: Any, info: Any) -> tuple[np.ndarray, np.ndarray, list[float]] | None:
    """(difficulty (E,) m, tercile labels (E,), edges) of a ``rotr_model.evaluate.Truth``; None when it carries no
    history or the dataset's future has no step at the horizon."""
    if getattr(truth, "history_xy", None) is None or getattr(truth, "history_valid", None) is None:
        return None
    ft = future_times_s(info)
    if not np.isclose(ft, HORIZON_S).any():
        return None
    d = kalman_difficulty(truth.history_xy, truth.history_valid, history_times_s(info), truth.future_xy,
                          truth.future_valid, ft)
    labels, edges = tercile_bins(d)
    return d, labels, edges

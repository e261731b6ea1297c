"""Perception-noise figures of canonical tracks, measured from their second differences.

Used to calibrate the sample world's perception model (:mod:`rotr_data.sampleworld.perception`) on real sensor
tracks and to check a built world against them (``bench/perception_noise.py``). Calibrating the simulator's
*sensor model* on real tracks is not model selection: no predictor or predictor constant is chosen here.

Method
    A track's reported position is ``z[t] = p[t] + n[t]``: the true path ``p`` plus the tracker's (or the
    annotator's) error ``n``. Per contiguous 10 Hz run of a track (a gap over 1.5 steps splits it), the
    second difference ``D[t] = z[t+1] - 2 z[t] + z[t-1]`` (per axis; on the actual timestamps, as the
    divided difference ``2 [(z2 - z1)/(t2 - t1) - (z1 - z0)/(t1 - t0)] / (t2 - t0)`` times the nominal
    step², so timestamp jitter does not read as noise) removes the position and the velocity of the path:
    what is left is ``a dt²`` (a few mm at 10 Hz for smooth driving) plus ``n[t+1] - 2 n[t] + n[t-1]``.

    * For AR(1) noise ``n[t] = rho n[t-1] + sqrt(1 - rho²) sigma e[t]`` (``e`` white, unit variance),
      ``var(D) = 2 sigma² (1 - rho) (3 - rho)`` (6 sigma² for white noise), and the lag-1 autocorrelation of
      ``D`` goes from -2/3 (white, rho = 0) to -1/2 (rho -> 1): :func:`ar1_d2_autocorr`.
    * ``sigma_white``: ``sqrt(var(D) / 6)`` with a robust variance (MAD · 1.4826, squared): the noise level
      if the noise were white; the figure most directly compared between datasets.
    * ``d2_r1``: the lag-1 autocorrelation of ``D`` (pooled over runs, after clipping ``D`` at 4 robust
      standard deviations so that a single bad box does not set it);
    * ``rho`` (per step) and ``sigma``: ``d2_r1`` inverted through :func:`ar1_d2_autocorr`, then
      ``sigma = sqrt(var(D) / (2 (1 - rho) (3 - rho)))``. ``rho`` is poorly determined near 1 (the
      autocorrelation only spans -2/3 … -1/2), so the stationary figures below cross-check it.
    * Stationary runs (the whole run within 1 m of its median position: parked or queued vehicles) have
      ``p`` constant, so their ``z`` is pure noise: ``stat_sigma`` is the robust standard deviation of
      ``z - median(z)`` and ``stat_r1`` the lag-1 autocorrelation of ``z - mean(z)`` (both biased low by the
      run's finite length in the same way for every dataset measured the same way).

    The same figures are taken for the heading (``yaw_rad``, unwrapped along the run; a second difference
    over 1 rad, a box flipped by the annotator, is dropped) and for the velocity (``vx_mps``, ``vy_mps``),
    which is only a *measurement* where the source reports one (the sample world's tracker, AV2 Motion
    Forecasting, Waymo). AV2 Sensor's velocity is the adapter's quadratic fit of the positions (its noise is
    the position noise, filtered), and nuScenes (ScenarioNet) positions are 2 Hz keyframes linearly
    interpolated to 10 Hz: their second difference is zero on four steps of five, so they carry no noise
    figure at all (``zero_share`` shows it).

    Samples are split by the range from the ego at the centre sample (``RANGE_BINS_M``) and by motion:
    ``stationary`` runs, and ``moving`` samples (1 s speed ≥ 0.5 m/s) slower / faster than 5 m/s.
    Vehicles only (``vehicle`` and ``bus_truck``).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

VEHICLE_CLASSES = ("vehicle", "bus_truck")
RANGE_BINS_M = (0.0, 20.0, 40.0, 70.0, float("inf"))
STATIONARY_SPAN_M = 1.0
"""A run whose every position is within this of its median position is stationary."""
MOVING_SPEED_MPS = 0.5
FAST_SPEED_MPS = 5.0
MIN_RUN = 7
"""Shortest run measured (samples)."""
_MAD = 1.4826


@dataclass
class Run:
    """One contiguous run of one track: times s, positions m, heading rad (unwrapped), velocity m/s, range m."""

    t_s: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    vxy: np.ndarray
    range_m: np.ndarray


def ar1_d2_autocorr(rho: float | np.ndarray, lag: int = 1) -> np.ndarray:
    """Autocorrelation at ``lag`` of the second difference of unit AR(1) noise with per-step coefficient ``rho``.

    ``cov(D[t], D[t+m]) = sum_ij h_i h_j rho^|m + i - j|`` with ``h = (1, -2, 1)``."""
    r = np.asarray(rho, dtype=float)
    h = (1.0, -2.0, 1.0)

    def cov(m: int) -> np.ndarray:
        return sum(h[i] * h[j] * r ** abs(m + i - j) for i in range(3) for j in range(3))

    return cov(lag) / cov(0)


def ar1_d2_var(rho: float | np.ndarray) -> np.ndarray:
    """``var(D) / sigma²`` for AR(1) noise of coefficient ``rho``: ``2 (1 - rho) (3 - rho)``."""
    r = np.asarray(rho, dtype=float)
    return 2.0 * (1.0 - r) * (3.0 - r)


_RHO_GRID = np.linspace(0.0, 0.999, 2000)
_R1_GRID = ar1_d2_autocorr(_RHO_GRID)


def rho_from_d2_r1(r1: float) -> float:
    """The AR(1) coefficient whose second difference has lag-1 autocorrelation ``r1`` (clipped to the model's
    range: -2/3 or below reads as white noise, -1/2 or above as ``rho = 0.999``)."""
    if not np.isfinite(r1):
        return float("nan")
    return float(np.interp(r1, _R1_GRID, _RHO_GRID))


def robust_sd(x: np.ndarray) -> float:
    """MAD-based standard deviation (NaN for no sample)."""
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan")
    return float(_MAD * np.median(np.abs(x - np.median(x))))


def second_difference(t_s: np.ndarray, z: np.ndarray, h_s: float) -> np.ndarray:
    """Second divided difference of ``z`` (N, ...) on times ``t_s`` (N,), in units of ``z`` per step ``h_s``²."""
    dt1 = (t_s[1:-1] - t_s[:-2]).reshape(-1, *([1] * (z.ndim - 1)))
    dt2 = (t_s[2:] - t_s[1:-1]).reshape(dt1.shape)
    dd = 2.0 * ((z[2:] - z[1:-1]) / dt2 - (z[1:-1] - z[:-2]) / dt1) / (dt1 + dt2)
    return dd * h_s**2


def split_runs(t_s: np.ndarray, h_s: float = 0.1) -> list[slice]:
    """Slices of ``t_s`` (sorted) without a gap over 1.5 steps, at least :data:`MIN_RUN` long."""
    cut = np.flatnonzero(np.diff(t_s) > 1.5 * h_s) + 1
    edges = np.concatenate([[0], cut, [len(t_s)]])
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b - a >= MIN_RUN]


def log_runs(log_dir: Path, classes: Iterable[str] = VEHICLE_CLASSES, h_s: float = 0.1) -> Iterator[Run]:
    """The vehicle runs of one canonical log folder (``tracks.parquet``; range from ``ego.parquet``)."""
    cols = ["timestamp_ns", "track_id", "object_class", "x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps"]
    tr = pq.read_table(log_dir / "tracks.parquet", columns=cols)
    cls = tr.column("object_class").to_numpy(zero_copy_only=False).astype(str)
    keep = np.isin(cls, list(classes))
    if not keep.any():
        return
    tid = tr.column("track_id").to_numpy(zero_copy_only=False).astype(str)[keep]
    ts = tr.column("timestamp_ns").to_numpy()[keep]
    a = {c: tr.column(c).to_numpy(zero_copy_only=False).astype(float)[keep]
         for c in ("x_m", "y_m", "yaw_rad", "vx_mps", "vy_mps")}
    ego_xy = None
    ep = log_dir / "ego.parquet"
    if ep.exists():
        eg = pq.read_table(ep, columns=["timestamp_ns", "x_m", "y_m"])
        ets = eg.column("timestamp_ns").to_numpy()
        order = np.argsort(ets)
        ets = ets[order]
        exy = np.stack([eg.column("x_m").to_numpy()[order], eg.column("y_m").to_numpy()[order]], axis=1)
        if len(ets):
            k = np.clip(np.searchsorted(ets, ts), 1, max(len(ets) - 1, 1))
            near = np.where(np.abs(ets[k - 1] - ts) <= np.abs(ets[np.minimum(k, len(ets) - 1)] - ts), k - 1, k)
            ego_xy = exy[np.minimum(near, len(ets) - 1)]
    order = np.lexsort((ts, tid))
    tid, ts = tid[order], ts[order]
    a = {c: v[order] for c, v in a.items()}
    if ego_xy is not None:
        ego_xy = ego_xy[order]
    bounds = np.flatnonzero(tid[1:] != tid[:-1]) + 1
    for s, e in zip(np.concatenate([[0], bounds]), np.concatenate([bounds, [len(tid)]])):
        t_s = (ts[s:e] - ts[s]) / 1e9
        for sl in split_runs(t_s, h_s):
            i = np.arange(s, e)[sl]
            xy = np.stack([a["x_m"][i], a["y_m"][i]], axis=1)
            rng = np.hypot(*(xy - ego_xy[i]).T) if ego_xy is not None else np.full(len(i), np.nan)
            yield Run(t_s=t_s[sl], xy=xy, yaw=np.unwrap(a["yaw_rad"][i]),
                      vxy=np.stack([a["vx_mps"][i], a["vy_mps"][i]], axis=1), range_m=rng)


def source_of(log_dir: Path) -> str:
    """The ``source_type`` of a canonical log (``log.json``; ``unknown`` when absent), with ScenarioNet's logs
    named by their dataset (``scenarionet_nuscenes``, ``scenarionet_waymo``): they differ in kind (nuScenes'
    are interpolated keyframes)."""
    p = log_dir / "log.json"
    if not p.exists():
        return "unknown"
    s = str(json.loads(p.read_text()).get("source_type", "unknown"))
    if s == "scenarionet":
        s += "_" + log_dir.name.split("_", 1)[0]
    return s


def _figures(parts: list[np.ndarray], prefix: str) -> dict[str, float]:
    """sigma_white, d2_r1, rho, sigma, zero_share, n of the second-difference series ``parts`` (1-D each)."""
    out: dict[str, float] = {f"{prefix}_n": float(sum(len(p) for p in parts))}
    if not parts:
        return out | {f"{prefix}_sigma_white": float("nan"), f"{prefix}_d2_r1": float("nan"),
                      f"{prefix}_rho": float("nan"), f"{prefix}_sigma": float("nan"),
                      f"{prefix}_zero_share": float("nan")}
    allv = np.concatenate(parts)
    sd = robust_sd(allv)
    out[f"{prefix}_zero_share"] = float(np.mean(np.abs(allv) < 1e-6))
    out[f"{prefix}_sigma_white"] = sd / np.sqrt(6.0)
    num = den = 0.0
    for p in parts:
        c = np.clip(p, -4 * sd, 4 * sd) if sd > 0 else p
        num += float(np.sum(c[1:] * c[:-1]))
        den += float(np.sum(c * c))
    r1 = num / den if den > 0 else float("nan")
    rho = rho_from_d2_r1(r1)
    out[f"{prefix}_d2_r1"] = r1
    out[f"{prefix}_rho"] = rho
    out[f"{prefix}_sigma"] = float(sd / np.sqrt(ar1_d2_var(rho))) if np.isfinite(rho) else float("nan")
    return out


def _stationary(parts: list[np.ndarray], prefix: str) -> dict[str, float]:
    """stat_sigma (robust sd about the run's median) and stat_r1 (lag-1 autocorrelation about the mean)."""
    if not parts:
        return {f"{prefix}_stat_sigma": float("nan"), f"{prefix}_stat_r1": float("nan")}
    dev = np.concatenate([p - np.median(p) for p in parts])
    num = den = 0.0
    for p in parts:
        c = p - p.mean()
        num += float(np.sum(c[1:] * c[:-1]))
        den += float(np.sum(c * c))
    return {f"{prefix}_stat_sigma": float(_MAD * np.median(np.abs(dev))),
            f"{prefix}_stat_r1": num / den if den > 0 else float("nan")}


def noise_figures(runs: Iterable[Run], h_s: float = 0.1) -> dict[str, dict[str, float]]:
    """Noise figures per group: ``all`` (every sample), ``stationary``, ``moving_slow``, ``moving_fast`` and
    ``range_A_B`` (A-B m from the ego, every motion); each a dict ``pos_*``, ``yaw_*``, ``vel_*`` (see the
    module docstring) plus ``runs``."""
    groups: dict[str, dict[str, list[np.ndarray]]] = {}
    stat: dict[str, list[np.ndarray]] = {"pos": [], "yaw": [], "vel": []}
    nruns: dict[str, int] = {}

    def put(g: str, q: str, d: np.ndarray) -> None:
        if len(d):
            groups.setdefault(g, {"pos": [], "yaw": [], "vel": []})[q].append(d)

    bins = RANGE_BINS_M
    for run in runs:
        span = np.max(np.hypot(*(run.xy - np.median(run.xy, axis=0)).T))
        dx = second_difference(run.t_s, run.xy, h_s)  # (N-2, 2)
        dv = second_difference(run.t_s, run.vxy, h_s)
        dy = second_difference(run.t_s, run.yaw, h_s)
        rng = run.range_m[1:-1]
        okyaw = np.abs(dy) < 1.0
        if span < STATIONARY_SPAN_M:
            motion = np.full(len(dx), "stationary", dtype=object)
            stat["pos"] += [run.xy[:, 0], run.xy[:, 1]]
            stat["yaw"].append(run.yaw)
            stat["vel"] += [run.vxy[:, 0], run.vxy[:, 1]]
        else:
            # 1 s speed (±5 steps, shorter at the ends): the motion class of each centre sample.
            n = len(run.t_s)
            i = np.arange(1, n - 1)
            lo, hi = np.maximum(i - 5, 0), np.minimum(i + 5, n - 1)
            sp = np.hypot(*(run.xy[hi] - run.xy[lo]).T) / np.maximum(run.t_s[hi] - run.t_s[lo], 1e-9)
            motion = np.where(sp < MOVING_SPEED_MPS, "slow_other",
                              np.where(sp < FAST_SPEED_MPS, "moving_slow", "moving_fast")).astype(object)
        keys = [np.array(["all"] * len(dx), dtype=object), motion]
        if np.isfinite(rng).any():
            b = np.clip(np.searchsorted(bins, rng, side="right") - 1, 0, len(bins) - 2)
            names = np.array([f"range_{bins[k]:g}_{bins[k + 1]:g}" for k in range(len(bins) - 1)], dtype=object)
            keys.append(np.where(np.isfinite(rng), names[b], "range_unknown"))
        for key in keys:
            for g in np.unique(key):
                m = key == g
                # Contiguous pieces only, so the pooled lag-1 product never joins two runs.
                for seg in _segments(m):
                    put(g, "pos", dx[seg, 0])
                    put(g, "pos", dx[seg, 1])
                    put(g, "vel", dv[seg, 0])
                    put(g, "vel", dv[seg, 1])
                    put(g, "yaw", dy[seg][okyaw[seg]])
                nruns[g] = nruns.get(g, 0) + 1
    out: dict[str, dict[str, float]] = {}
    for g, qs in groups.items():
        if g == "slow_other":
            continue
        f: dict[str, float] = {"runs": float(nruns.get(g, 0))}
        for q in ("pos", "yaw", "vel"):
            f |= _figures(qs[q], q)
        if g == "stationary":
            for q in ("pos", "yaw", "vel"):
                f |= _stationary(stat[q], q)
        out[g] = f
    return out


def _segments(mask: np.ndarray) -> list[slice]:
    """Slices of the True stretches of ``mask``, at least 2 long."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [slice(int(s), int(e)) for s, e in zip(starts, ends) if e - s >= 2]


def dataset_runs(out_dir: Path, sources: Iterable[str] | None = None) -> Iterator[Run]:
    """The vehicle runs of every canonical log of a build (``sources``: only logs of these ``source_type``)."""
    want = set(sources) if sources is not None else None
    for log in sorted((Path(out_dir) / "canonical" / "logs").iterdir()):
        if (log / "tracks.parquet").exists() and (want is None or source_of(log) in want):
            yield from log_runs(log)


def sources_in(out_dir: Path) -> dict[str, int]:
    """``source_type`` -> number of canonical logs of a build."""
    out: dict[str, int] = {}
    for log in sorted((Path(out_dir) / "canonical" / "logs").iterdir()):
        if (log / "tracks.parquet").exists():
            s = source_of(log)
            out[s] = out.get(s, 0) + 1
    return out


__all__ = ["RANGE_BINS_M", "Run", "ar1_d2_autocorr", "ar1_d2_var", "dataset_runs", "log_runs", "noise_figures",
           "rho_from_d2_r1", "robust_sd", "second_difference", "source_of", "sources_in", "split_runs"]

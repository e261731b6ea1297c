"""The perception-noise estimator (rotr_data.realism) on synthetic tracks, and the sample world's noise model."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rotr_data.realism import Run, ar1_d2_autocorr, ar1_d2_var, noise_figures, rho_from_d2_r1
from rotr_data.sampleworld.generate import SampleWorldConfig
from rotr_data.sampleworld.perception import AgentState, Perception, PerceptionParams


def _ar1(rng: np.random.Generator, n: int, sigma: float, rho: float) -> np.ndarray:
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0]
    for k in range(1, n):
        x[k] = rho * x[k - 1] + np.sqrt(1 - rho**2) * e[k]
    return sigma * x


def _runs(sigma: float, rho: float, speed: float = 0.0, n_runs: int = 300, steps: int = 150,
          jitter_s: float = 0.0) -> list[Run]:
    rng = np.random.default_rng(7)
    out = []
    for _ in range(n_runs):
        t = np.arange(steps) * 0.1 + rng.uniform(-jitter_s, jitter_s, steps)
        path = np.stack([10.0 + speed * t, np.full(steps, 5.0)], axis=1)
        xy = path + np.stack([_ar1(rng, steps, sigma, rho), _ar1(rng, steps, sigma, rho)], axis=1)
        yaw = _ar1(rng, steps, sigma / 10, rho)
        v = np.stack([speed + _ar1(rng, steps, sigma, rho), _ar1(rng, steps, sigma, rho)], axis=1)
        out.append(Run(t_s=t, xy=xy, yaw=yaw, vxy=v, range_m=np.full(steps, 30.0)))
    return out


def test_the_ar1_formulas() -> None:
    assert float(ar1_d2_autocorr(0.0)) == pytest.approx(-2 / 3)
    assert float(ar1_d2_var(0.0)) == pytest.approx(6.0)
    assert float(ar1_d2_autocorr(0.999)) == pytest.approx(-0.5, abs=1e-3)
    for rho in (0.2, 0.5, 0.8):
        assert rho_from_d2_r1(float(ar1_d2_autocorr(rho))) == pytest.approx(rho, abs=1e-3)


@pytest.mark.parametrize("rho", [0.0, 0.5])
def test_white_and_ar1_noise_are_recovered(rho: float) -> None:
    f = noise_figures(_runs(0.05, rho))["stationary"]
    assert f["pos_sigma"] == pytest.approx(0.05, rel=0.1)
    assert f["pos_rho"] == pytest.approx(rho, abs=0.1)
    assert f["pos_d2_r1"] == pytest.approx(float(ar1_d2_autocorr(rho)), abs=0.03)
    assert f["pos_stat_sigma"] == pytest.approx(0.05, rel=0.1)
    assert f["yaw_sigma"] == pytest.approx(0.005, rel=0.1)
    if rho == 0.0:
        assert f["pos_sigma_white"] == pytest.approx(0.05, rel=0.1)
        assert f["pos_stat_r1"] == pytest.approx(0.0, abs=0.05)


def test_moving_tracks_and_timestamp_jitter() -> None:
    # A constant-velocity path at 10 m/s with ±3 ms stamp jitter: the divided difference keeps it out of the
    # noise figure (a plain second difference would read 10 m/s × 3 ms = 3 cm of noise).
    f = noise_figures(_runs(0.01, 0.0, speed=10.0, jitter_s=0.003))
    assert "stationary" not in f
    assert f["moving_fast"]["pos_sigma"] == pytest.approx(0.01, rel=0.15)
    assert f["range_20_40"]["pos_n"] > 0


def _perceived_stationary(p: PerceptionParams, n: int = 100, steps: int = 156) -> list[Run]:
    per = Perception(replace(p, dropout_rate=0.0, id_churn_rate=0.0), seed=1, log_index=0)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    truth = 40.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)  # every target 40 m from the ego
    xs = np.zeros((steps, n, 2))
    yaws = np.zeros((steps, n))
    for k in range(steps):
        st = AgentState(slot=np.arange(1, n + 1), xy=truth,
                        yaw=np.zeros(n), speed=np.zeros(n), accel=np.zeros(n), yaw_rate=np.zeros(n),
                        lat_accel=np.zeros(n), label=np.ones(n, dtype=np.int64),
                        dims=np.tile([4.5, 1.9, 1.5], (n, 1)),
                        agent_id=np.arange(1, n + 1))
        f = per.observe(st, np.zeros(2), 0, k * 0.1, k * 10**8)
        xs[k] = f.position[:, :2]
        yaws[k] = 2 * np.arctan2(f.orientation[:, 2], f.orientation[:, 3])
    t = np.arange(steps) * 0.1
    return [Run(t_s=t, xy=xs[:, i] - truth[i], yaw=np.unwrap(yaws[:, i]), vxy=np.zeros((steps, 2)),
                range_m=np.full(steps, 40.0)) for i in range(n)]


def test_the_smoother_removes_the_step_jitter_but_keeps_the_drift() -> None:
    raw = noise_figures(_perceived_stationary(PerceptionParams(noise_smoothing_s=0.0)))["stationary"]
    smooth = noise_figures(_perceived_stationary(PerceptionParams()))["stationary"]
    # The raw AR(1) reads as AR(1) (second difference lag-1 near -1/2); the smoothed one has a positively
    # correlated second difference, as real tracks have, and far less jitter for the same spread.
    assert raw["pos_d2_r1"] == pytest.approx(-0.5, abs=0.05)
    assert smooth["pos_d2_r1"] > 0.5
    jitter = {k: f["pos_sigma_white"] / f["pos_stat_sigma"] for k, f in (("raw", raw), ("smooth", smooth))}
    assert jitter["smooth"] < 0.1 * jitter["raw"]
    # The reported spread is still the configured sigma (the smoother is normalised to unit variance).
    sigma = PerceptionParams().pos_sigma + PerceptionParams().pos_sigma_per_m * 40.0
    pos = np.concatenate([r.xy[:, 0] for r in _perceived_stationary(PerceptionParams())])
    assert np.std(pos) == pytest.approx(sigma, rel=0.2)


def test_config_defaults_are_the_perception_defaults() -> None:
    assert SampleWorldConfig().perception_params() == replace(PerceptionParams(), sensor_range_m=90.0)

"""The constant-velocity Kalman filter of ``rotr_model.difficulty`` on synthetic tracks with known answers, its
tercile bins, and the per-difficulty figures of the evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from rotr_model.difficulty import BINS, cv_kalman, kalman_difficulty, tercile_bins

HIST_T = np.arange(-2.5, 0.01, 0.5)  # 2 Hz over 2.5 s, t0 = 0
FUT_T = np.arange(1.0, 5.01, 1.0)


def _track(x_of_t, y_of_t=lambda t: 0.0 * t):
    h = np.stack([x_of_t(HIST_T), y_of_t(HIST_T)], -1)[None]
    f = np.stack([x_of_t(FUT_T), y_of_t(FUT_T)], -1)[None]
    return h, np.ones((1, len(HIST_T)), bool), f, np.ones((1, len(FUT_T)), bool)


def test_constant_velocity_track_has_no_error() -> None:
    h, hv, f, fv = _track(lambda t: 4.0 * t + 1.0, lambda t: -2.5 * t)
    d = kalman_difficulty(h, hv, HIST_T, f, fv, FUT_T)
    assert d.shape == (1,)
    assert d[0] == pytest.approx(0.0, abs=1e-9)
    pos, vel, ok = cv_kalman(h, hv, HIST_T)
    assert ok[0]
    np.testing.assert_allclose(vel[0], [4.0, -2.5], atol=1e-9)
    np.testing.assert_allclose(pos[0], [1.0, 0.0], atol=1e-9)


def test_accelerating_track_without_process_noise_is_the_least_squares_line() -> None:
    # x = a/2 (t + 2.5)^2: the least-squares line through the six history points has slope 1.25 a and value
    # 2.7083 a at t0, so the 5 s prediction is 8.9583 a against the truth 28.125 a: an error of 19.1667 a.
    a = 1.6
    h, hv, f, fv = _track(lambda t: 0.5 * a * (t + 2.5) ** 2)
    d = kalman_difficulty(h, hv, HIST_T, f, fv, FUT_T, accel_psd=0.0)
    assert d[0] == pytest.approx(19.1666667 * a, rel=1e-6)
    # the default process noise follows the recent motion more closely: a smaller error, still far from 0
    d_def = kalman_difficulty(h, hv, HIST_T, f, fv, FUT_T)
    assert 0.5 * d[0] < d_def[0] < d[0]


def test_missing_history_frame_is_predicted_through() -> None:
    a = 1.0
    h, hv, f, fv = _track(lambda t: 0.5 * a * (t + 2.5) ** 2)
    hv[0, 2] = False
    h[0, 2] = 1e6  # never read
    d = kalman_difficulty(h, hv, HIST_T, f, fv, FUT_T, accel_psd=0.0)
    keep = hv[0]
    slope, icpt = np.polyfit(HIST_T[keep], h[0, keep, 0], 1)
    assert d[0] == pytest.approx(abs(icpt + slope * 5.0 - f[0, -1, 0]), rel=1e-6)


def test_short_history_or_unknown_future_is_nan() -> None:
    h, hv, f, fv = _track(lambda t: 3.0 * t)
    hv2 = hv.copy()
    hv2[0, :-1] = False  # a single valid frame: no velocity
    assert np.isnan(kalman_difficulty(h, hv2, HIST_T, f, fv, FUT_T)[0])
    fv2 = fv.copy()
    fv2[0, -1] = False
    assert np.isnan(kalman_difficulty(h, hv, HIST_T, f, fv2, FUT_T)[0])
    with pytest.raises(ValueError, match="no future step at 5 s"):
        kalman_difficulty(h, hv, HIST_T, f[:, :3], fv[:, :3], FUT_T[:3])


def test_terciles_split_events_into_three_equal_bins() -> None:
    rng = np.random.default_rng(0)
    d = rng.exponential(2.0, 99)
    labels, edges = tercile_bins(d)
    assert [int((labels == b).sum()) for b in BINS] == [33, 33, 33]
    assert edges[0] < edges[1]
    assert d[labels == "easy"].max() <= d[labels == "medium"].min()
    assert d[labels == "medium"].max() <= d[labels == "hard"].min()
    d2 = np.append(d, [np.nan, np.nan])
    labels2, _ = tercile_bins(d2)
    assert list(labels2[-2:]) == ["unknown", "unknown"]
    assert [int((labels2 == b).sum()) for b in BINS] == [33, 33, 33]


def test_evaluation_reports_metrics_per_difficulty_bin() -> None:
    from rotr_model import evaluate as E
    from rotr_model.testing import FakeSource

    src = FakeSource({"test": 30})
    truth = E.collect_truth(src, "test")
    assert truth.history_xy is not None and truth.history_xy.shape[:2] == (30, 6)
    summ = E.score(E.baseline_predictions("cv", truth, src), truth, src.info, n_boot=20)
    # FakeSource's event 3 has no 5 s truth: no difficulty, its own bin; the other 29 split 10 / 10 / 9
    assert set(summ["by_difficulty"]) == {*BINS, "unknown"}
    assert [summ["by_difficulty"][b]["n_events"] for b in (*BINS, "unknown")] == [10, 10, 9, 1]
    assert summ["difficulty"]["bins"]["easy"]["n_events"] == 10
    text = E.difficulty_text({"name": "cv", **summ})
    assert "| easy |" in text and "| hard |" in text

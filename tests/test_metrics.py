"""Metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from rotr_model.metrics import bivariate_nll, components, summarize, table2

STEPS = np.array([1.0, 2.0, 3.0, 4.0, 5.0])


def _one_event() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    gt = np.zeros((1, 5, 2))
    # mode 0 (p = 0.7): errors 0.5, 1, 1, 1, 2 along x; mode 1 (p = 0.3): errors 0, 0, 0, 0, 3
    m0 = np.array([[0.5, 0], [1, 0], [1, 0], [1, 0], [2, 0]])
    m1 = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [0, 3]])
    pred = np.stack([m1, m0])[None].astype(float)  # deliberately unsorted: top-1 is the second one
    prob = np.array([[0.3, 0.7]])
    return pred, prob, gt, np.ones((1, 5), bool)


def _val(c: dict, name: str) -> float:
    num, den = c[name]
    return float(num.sum() / den.sum())


def test_hand_computed_values() -> None:
    pred, prob, gt, valid = _one_event()
    c = components(pred, prob, gt, valid, STEPS, top_k=2)
    assert np.sqrt(_val(c, "rmse")) == pytest.approx(np.sqrt((0.25 + 1 + 1 + 1 + 4) / 5))
    assert _val(c, "l2_1s") == pytest.approx(0.5)
    assert _val(c, "l2_2s") == pytest.approx(1.0)
    assert _val(c, "l2_5s") == pytest.approx(2.0)
    assert _val(c, "hit_1s") == 1.0 and _val(c, "hit_2s") == 0.0 and _val(c, "hit_5s") == 0.0
    # oracle: mean L2 mode0 = 5.5/5 = 1.1, mode1 = 3/5 = 0.6 -> mode 1
    assert _val(c, "oracle2_l2_5s") == pytest.approx(3.0)
    assert _val(c, "oracle2_l2_1s") == pytest.approx(0.0)
    assert _val(c, "oracle2_hit_2s") == 1.0
    # AV2: FDE mode0 = 2, mode1 = 3 -> mode 0; minADE = ADE of mode 0 = 1.1; brier = 2 + (1 - 0.7)^2
    assert _val(c, "min_fde2") == pytest.approx(2.0)
    assert _val(c, "min_ade2") == pytest.approx(1.1)
    assert _val(c, "miss_rate2") == 0.0
    assert _val(c, "brier_min_fde2") == pytest.approx(2.09)
    # top-1 only: FDE of the most probable mode
    c1 = components(pred, prob, gt, valid, STEPS, top_k=1)
    assert _val(c1, "min_fde1") == pytest.approx(2.0)
    assert _val(c1, "brier_min_fde1") == pytest.approx(2.0)


def test_invalid_steps_and_last_valid_step() -> None:
    pred, prob, gt, valid = _one_event()
    valid[0, 4] = False
    c = components(pred, prob, gt, valid, STEPS, top_k=2)
    assert _val(c, "rmse") == pytest.approx((0.25 + 3) / 4)
    assert c["l2_5s"][1].sum() == 0  # no valid 5 s step
    # FDE at step 4: mode0 1.0, mode1 0.0 -> mode1, minADE = 0, brier = 0 + 0.7^2
    assert _val(c, "min_fde2") == pytest.approx(0.0)
    assert _val(c, "brier_min_fde2") == pytest.approx(0.49)


def test_miss_rate_and_outside_share() -> None:
    gt = np.zeros((2, 5, 2))
    pred = np.zeros((2, 1, 5, 2))
    pred[1, 0, -1] = [3.0, 0.0]
    outside = np.zeros((2, 5), bool)
    outside[1, 3:] = True
    c = components(pred, np.ones((2, 1)), gt, np.ones((2, 5), bool), STEPS, outside=outside)
    assert _val(c, "miss_rate1") == pytest.approx(0.5)
    assert _val(c, "outside_share") == pytest.approx(2 / 10)


def test_nll_matches_closed_form() -> None:
    d = np.array([[0.5, -1.0]])
    s = np.array([[2.0, 0.5]])
    r = np.array([0.3])
    cov = np.array([[4.0, 0.3 * 2 * 0.5], [0.3 * 2 * 0.5, 0.25]])
    ref = 0.5 * d[0] @ np.linalg.inv(cov) @ d[0] + 0.5 * np.log(np.linalg.det(cov)) + np.log(2 * np.pi)
    assert bivariate_nll(d, s, r)[0] == pytest.approx(ref)
    # a single Gaussian mode: nll = mean per-step NLL
    gt = np.zeros((1, 5, 2))
    pred = np.zeros((1, 1, 5, 2))
    sig = np.ones((1, 1, 5, 2))
    c = components(pred, np.ones((1, 1)), gt, np.ones((1, 5), bool), STEPS, sigma=sig, rho=np.zeros((1, 1, 5)))
    assert _val(c, "nll") == pytest.approx(np.log(2 * np.pi))
    # two identical modes with weights 0.5/0.5 give the same likelihood
    c2 = components(np.zeros((1, 2, 5, 2)), np.array([[0.5, 0.5]]), gt, np.ones((1, 5), bool), STEPS,
                    sigma=np.ones((1, 2, 5, 2)), rho=np.zeros((1, 2, 5)))
    assert _val(c2, "nll") == pytest.approx(np.log(2 * np.pi))


def test_bootstrap_over_intersections() -> None:
    rng = np.random.default_rng(0)
    e = 60
    gt = np.zeros((e, 5, 2))
    pred = rng.normal(0, 1, (e, 1, 5, 2))
    inter = np.array([f"i{k % 6}" for k in range(e)])
    man = np.array(["left", "straight"] * (e // 2))
    c = components(pred, np.ones((e, 1)), gt, np.ones((e, 5), bool), STEPS)
    s = summarize(c, inter, maneuvers=man, n_boot=200, seed=1)
    m = s["metrics"]["l2_5s"]
    assert m["value"] == pytest.approx(np.linalg.norm(pred[:, 0, -1], axis=-1).mean())
    assert m["lo"] <= m["value"] <= m["hi"]
    assert s["n_intersections"] == 6
    assert set(s["by_maneuver"]) == {"left", "straight"}
    assert s["by_maneuver"]["left"]["n_events"] == 30
    # deterministic for a seed
    assert summarize(c, inter, n_boot=200, seed=1)["metrics"]["rmse"] == s["metrics"]["rmse"]
    assert "| m |" in table2([("m", s)])


def test_mode_usage_flags_collapse() -> None:
    from rotr_model.metrics import mode_usage

    ok = mode_usage(np.array([0.3, 0.3, 0.2, 0.1, 0.06, 0.04]))
    assert ok["modes_carrying"] == 5 and not ok["collapsed"]
    assert sum(ok["mean_prob"]) == pytest.approx(1.0)
    bad = mode_usage(np.array([0.9, 0.06, 0.01, 0.01, 0.01, 0.01]))
    assert bad["modes_carrying"] == 2 and bad["collapsed"]


def test_paired_bootstrap_uses_the_same_resamples() -> None:
    from rotr_model.metrics import paired_difference

    rng = np.random.default_rng(0)
    inter = np.repeat(np.arange(8), 10).astype(str)
    level = rng.normal(5, 2, 8)[np.repeat(np.arange(8), 10)]  # large between-intersection spread
    a = level + rng.normal(0, 0.05, 80)
    b = a + 0.3  # B is worse by exactly 0.3 m on every event
    den = np.ones(80)
    res = paired_difference((a, den), (b, den), inter, n_boot=400)
    assert res["diff"] == pytest.approx(-0.3)
    # paired: the interval is tight around -0.3 despite the spread; unpaired intervals would overlap
    assert res["diff_lo"] == pytest.approx(-0.3, abs=1e-9) and res["diff_hi"] == pytest.approx(-0.3, abs=1e-9)
    assert res["p_a_lower"] == 1.0
    ua = summarize({"m": (a, den)}, inter, n_boot=400)["metrics"]["m"]
    ub = summarize({"m": (b, den)}, inter, n_boot=400)["metrics"]["m"]
    assert ua["hi"] > ub["lo"]  # the separate intervals overlap

"""Model shapes, losses, Gumbel-softmax, encoder checks and baselines (synthetic data, CPU)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rotr_model import baselines as B
from rotr_model.errors import ModelConfigError
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.models.heads import categorical_kl, gumbel_softmax
from rotr_model.models.model import SIZES
from rotr_model.testing import FakeSource


def _cfg(head: str, decoder: str = "oneshot", **kw) -> ModelConfig:
    return ModelConfig(head=head, decoder=decoder, **{**SIZES["tiny"], **kw})


@pytest.mark.parametrize("head", ["gaussian", "gmm", "grid"])
@pytest.mark.parametrize("decoder", ["oneshot", "gru"])
def test_shapes(head: str, decoder: str) -> None:
    torch.manual_seed(0)
    m = RotrModel(_cfg(head, decoder, modes=3))
    x = torch.randn(2, 6, 20, 128, 128)
    y = torch.randn(2, 5, 2)
    v = torch.ones(2, 5, dtype=torch.bool)
    out = m(x, y, v)
    if head == "grid":
        assert out["logits"].shape == (2, 5, 64, 64)
    else:
        assert out["mu"].shape == (2, 5, 2) and out["log_sigma"].shape == (2, 5, 2) and out["rho"].shape == (2, 5)
    if head == "gmm":
        assert out["q_logits"].shape == (2, 3) and out["p_logits"].shape == (2, 3)
    loss, _ = m.loss(out, {"future_xy": y, "future_valid": v, "future_cell": torch.randint(-1, 4096, (2, 5))})
    assert torch.isfinite(loss)
    m.eval()
    p = m.predict(x)
    if head == "grid":
        assert p["log_probs"].shape == (2, 5, 64, 64)
        assert torch.allclose(p["log_probs"].exp().sum((-1, -2)), torch.ones(2, 5), atol=1e-4)
    else:
        k = 3 if head == "gmm" else 1
        assert p["mu"].shape == (2, k, 5, 2) and p["sigma"].shape == (2, k, 5, 2) and p["prob"].shape == (2, k)
        assert torch.allclose(p["prob"].sum(1), torch.ones(2))


def test_encoder_latent_and_temporal_check() -> None:
    cfg = ModelConfig(head="gaussian")  # paper size: 512-d latent, 6 -> 4 -> 1 frames
    assert cfg.latent == 512
    with pytest.raises(ModelConfigError, match="history_frames=5"):
        ModelConfig(head="gaussian", history_frames=5)
    ModelConfig(head="gaussian", history_frames=5, temporal_kernels=(3, 3))
    m = RotrModel(_cfg("gaussian"))
    with pytest.raises(ModelConfigError):
        m(torch.randn(1, 4, 20, 128, 128))


@pytest.mark.parametrize("head", ["gaussian", "gmm", "grid"])
def test_loss_decreases(head: str) -> None:
    torch.manual_seed(0)
    src = FakeSource({"train": 8})
    m = RotrModel(_cfg(head, modes=2))
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    b = next(src.batches("train", 8))
    x = src.densify(b)
    t = {k: b[k] for k in ("future_xy", "future_valid", "future_cell")}
    losses = []
    for _ in range(12):
        out = m(x, t["future_xy"], t["future_valid"])
        loss, _ = m.loss(out, t)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < losses[0]


def test_mse_pretraining_loss() -> None:
    m = RotrModel(_cfg("gaussian"))
    src = FakeSource({"train": 4})
    b = next(src.batches("train", 4))
    out = m(src.densify(b))
    loss, parts = m.loss(out, b, mse=True)
    assert "mse" in parts and torch.isfinite(loss)


def test_gumbel_softmax_in_expectation() -> None:
    g = torch.Generator().manual_seed(0)
    logits = torch.tensor([1.0, 0.0, -1.0, 2.0]).repeat(40000, 1)
    p = torch.softmax(logits[0], 0)
    hard = gumbel_softmax(logits, 0.5, hard=True, generator=g)
    assert torch.allclose(hard.sum(1), torch.ones(len(hard)))
    assert torch.allclose(hard.mean(0), p, atol=0.01)
    soft = gumbel_softmax(logits, 0.1, generator=g)
    assert torch.allclose(soft.mean(0), p, atol=0.02)  # low temperature: close to the categorical
    assert torch.allclose(categorical_kl(logits[:2], logits[:2]), torch.zeros(2), atol=1e-6)


def test_linear_and_cv_baselines() -> None:
    v = np.array([[1.0, 2.0]])
    a = np.array([[0.0, -2.0]])
    ts = np.array([1.0, 2.0])
    assert B.constant_velocity(v, ts)[0].tolist() == [[1, 2], [2, 4]]
    assert B.linear(v, a, ts)[0].tolist() == [[1, 1], [2, 0]]


def _graph(tl_stop: bool) -> B.LaneGraph:
    import pyarrow as pa

    pts = lambda xs: [[float(x), 0.0, 0.0] for x in xs]  # noqa: E731
    lanes = pa.table({
        "lane_id": ["a", "b", "c"], "lane_type": ["vehicle"] * 3,
        "centerline": pa.array([pts(range(0, 21)), pts(range(20, 61)),
                                [[20.0, 0.0, 0.0], [30.0, 10.0, 0.0], [30.0, 40.0, 0.0]]],
                               pa.list_(pa.list_(pa.float64(), 3))),
        "successors": [["c", "b"], [], []],
    })
    road_lines = pa.table({"line_id": ["s"], "kind": ["stop"],
                           "polyline": pa.array([[[20.0, -2.0], [20.0, 2.0]]], pa.list_(pa.list_(pa.float64(), 2))),
                           "lane_ids": [["a"]], "regulatory_id": ["tl1" if tl_stop else None]})
    tll = pa.table({"signal_id": ["tl1"] if tl_stop else pa.array([], pa.string()),
                    "lane_id": ["a"] if tl_stop else pa.array([], pa.string()),
                    "stop_line_id": ["s"] if tl_stop else pa.array([], pa.string())})
    return B.lane_graph(lanes, road_lines, tll)


def test_rules_follows_lane_and_stops() -> None:
    ts = np.arange(1, 6, dtype=float)
    g = _graph(tl_stop=True)
    # green: constant speed 5 m/s along a then the straight successor b (not the turn c); on the centreline, so
    # the path is the lane's (an offset target joins it, tests/test_prior_t0.py)
    go = B.rules_one(g, np.array([2.0, 0.0]), np.array([5.0, 0.0]), "go", ts)
    assert go[:, 0] == pytest.approx(2.0 + 5 * ts)
    assert go[:, 1] == pytest.approx(0.0)
    # red: decelerates uniformly to stop 1 m before the stop line at x = 20 (9 m ahead: a = 25/18, 3.6 s)
    red = B.rules_one(g, np.array([10.0, 0.0]), np.array([5.0, 0.0]), "stop", ts)
    assert red[0, 0] == pytest.approx(10 + 5 - 0.5 * 25 / 18)
    assert red[-2:, 0] == pytest.approx([19.0, 19.0])
    assert np.all(np.diff(red[:, 0]) >= -1e-9)
    # stop sign (no light): stops whatever the light state
    sign = B.rules_one(_graph(tl_stop=False), np.array([10.0, 0.0]), np.array([5.0, 0.0]), "", ts)
    assert sign[-1, 0] == pytest.approx(19.0)
    # no lane nearby / stopped target: no rule (caller falls back to constant velocity)
    assert B.rules_one(g, np.array([0.0, 50.0]), np.array([5.0, 0.0]), "go", ts) is None
    assert B.rules_one(g, np.array([2.0, 0.0]), np.array([0.1, 0.0]), "go", ts) is None

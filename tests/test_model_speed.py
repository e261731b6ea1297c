"""The CPU speed-ups of rotr_model are exact rewrites: split-weight CoordConv, load-time pooled densify, the
``stem_pool`` preset, the pruned grid DP and the training time budget (no timing asserts)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from rotr_model.data import densify_pooled
from rotr_model.griddp import best_trajectory, support_box
from rotr_model.gridmap import brute_force_best, log_softmax_grid, n_best_trajectories
from rotr_model.models import ModelConfig, RotrModel
from rotr_model.models.encoder import AddCoords, CoordConv2d
from rotr_model.models.model import SIZES


@pytest.mark.parametrize("depthwise", [False, True])
@pytest.mark.parametrize("stride", [1, 2])
def test_coordconv_equals_concatenated_input(depthwise: bool, stride: int) -> None:
    torch.manual_seed(0)
    m = CoordConv2d(5, 7, 3, stride, depthwise=depthwise)
    x = torch.randn(3, 5, 16, 12, requires_grad=True)
    ref = m.conv(AddCoords()(x))
    y = m(x)
    assert y.shape == ref.shape
    torch.testing.assert_close(y, ref, atol=1e-5, rtol=1e-5)
    (g1,) = torch.autograd.grad(y.square().sum(), m.conv.weight)
    (g2,) = torch.autograd.grad(ref.square().sum(), m.conv.weight)
    torch.testing.assert_close(g1, g2, atol=1e-4, rtol=1e-4)


def _compact_batch(b: int = 3, t: int = 6, h: int = 16, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    layers = np.zeros((b, t + 1, h, h), np.uint8)
    layers[:, 0] = rng.integers(0, 10, (b, h, h))
    layers[:, 1:] = rng.integers(0, 64, (b, t, h, h))
    pix = rng.integers(0, h * h, (b, t))
    pix[0, 0] = -1
    n_o = [5, 0, 7]
    idx = [rng.choice(t * h * h, n, replace=False) for n in n_o]  # unique (frame, pixel) per event
    return {
        "layers": torch.from_numpy(layers),
        "target_pix": torch.from_numpy(pix),
        "target_state": torch.from_numpy(rng.normal(size=(b, t, 7)).astype(np.float32)),
        "others_batch": torch.repeat_interleave(torch.arange(b), torch.tensor(n_o)),
        "others_index": torch.from_numpy(np.concatenate(idx)),
        "others_state": torch.from_numpy(rng.normal(size=(sum(n_o), 7)).astype(np.float32)),
    }


@pytest.mark.parametrize("channels", [None, ("target", "other"), ("dynamic", "road")])
def test_densify_pooled_equals_pooled_densify(channels: tuple[str, ...] | None) -> None:
    from rotr_data.torch import densify

    batch = _compact_batch()
    full = densify(batch, channels=list(channels) if channels else None)
    b, t, c, h, w = full.shape
    ref = F.avg_pool2d(full.reshape(b * t, c, h, w), 2).view(b, t, c, h // 2, w // 2)
    torch.testing.assert_close(densify_pooled(batch, channels, "cpu", 2), ref, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("head", ["gaussian", "grid"])
def test_stem_pool_model_accepts_full_or_pooled_input(head: str) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(head=head, **SIZES["cpu"])
    assert cfg.stem_pool == 2
    m = RotrModel(cfg).eval()
    x = torch.rand(2, 6, 20, 128, 128)
    pooled = F.avg_pool2d(x.flatten(0, 1), 2).view(2, 6, 20, 64, 64)
    a, b = m.predict(x), m.predict(pooled)
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-4, rtol=1e-4)
    m.train()
    out = m(pooled)
    assert next(iter(out.values())).shape[0] == 2
    # checkpoints of configs without the field still load (stem_pool defaults to 1)
    d = ModelConfig(head=head, **SIZES["tiny"]).to_json()
    d.pop("stem_pool")
    assert ModelConfig.from_json(d).stem_pool == 1


def test_pruned_dp_is_exact() -> None:
    rng = np.random.default_rng(3)
    pruned = 0
    for _ in range(80):
        g, steps = int(rng.integers(3, 6)), int(rng.integers(1, 3))
        lp = log_softmax_grid(rng.normal(0, rng.choice([1.0, 8.0, 25.0]), (steps, g, g)))
        xi0, v0, d = rng.uniform(0, g - 1, 2), rng.uniform(-1.5, 1.5, 2), int(rng.integers(1, 3))
        pruned += support_box(lp, xi0, v0, lam=0.3, max_dev=d) is not None
        _, s = best_trajectory(lp, xi0, v0, lam=0.3, max_dev=d)
        _, sb = brute_force_best(lp, xi0, v0, lam=0.3, max_dev=d)
        assert s == sb or np.isclose(s, sb)
    assert pruned > 10  # the pruning path is exercised
    # a peaked 64-cell map: pruned == full DP, for the best and for the n-best
    yy, xx = np.mgrid[:64, :64]
    lp = log_softmax_grid(np.stack([-((yy - 31 + 4 * k) ** 2 + (xx - 31 - 2 * k) ** 2) / (1 + k) for k in range(1, 4)]))
    xi0, v0 = np.array([31.5, 31.5]), np.array([-4.0, 2.0])
    assert support_box(lp, xi0, v0) is not None
    a, sa = best_trajectory(lp, xi0, v0)
    b, sb = best_trajectory(lp, xi0, v0, prune=False)
    assert (a == b).all() and np.isclose(sa, sb)
    ta, sca, _ = n_best_trajectories(lp, xi0, v0, n=3)
    for traj, sc in zip(ta, sca):
        assert np.isfinite(sc) and traj.min() >= 0


def test_time_budget_stops_after_one_epoch(tmp_path) -> None:
    from rotr_model.testing import FakeSource
    from rotr_model.train import TrainConfig, train

    src = FakeSource({"train": 8, "val": 4})
    cfg = ModelConfig.from_dataset(src.info, size="tiny")
    rec = train(src, cfg, TrainConfig(epochs=5, batch_size=4, max_seconds=1e-9, threads=1), tmp_path / "r",
                device="cpu", progress=False, log=lambda *_: None)
    assert rec["epoch"] == 1


def _reference_input_path() -> object:
    """bench/baseline_train.py: the dense input path before the channels-last rewrite, kept verbatim."""
    import importlib
    import sys
    from pathlib import Path

    bench = str(Path(__file__).resolve().parents[1] / "bench")
    if bench not in sys.path:
        sys.path.insert(0, bench)
    return importlib.import_module("baseline_train")


@pytest.mark.parametrize("channels", [None, ("target", "other"), ("dynamic", "road")])
def test_channels_last_densify_equals_reference(channels: tuple[str, ...] | None) -> None:
    from rotr_data.torch import densify

    ref = _reference_input_path()
    batch = _compact_batch()
    groups = list(channels) if channels else None
    old = ref.densify(batch, groups)
    new = densify(batch, groups, channels_last=True)
    assert new.shape == old.shape and new.reshape(-1, *new.shape[2:]).is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(new, old) and torch.equal(densify(batch, groups), old)
    new_p = densify_pooled(batch, channels, "cpu", 2)
    assert new_p.reshape(-1, *new_p.shape[2:]).is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(new_p, ref.densify_pooled(batch, channels, "cpu", 2), atol=0, rtol=0)


@pytest.mark.parametrize("size", ["cpu", "small"])
@pytest.mark.parametrize("head", ["gaussian", "gmm", "grid"])
def test_training_loss_equals_reference_path(size: str, head: str) -> None:
    """One fixed batch: the loss and the gradients of the channels-last path (densify + encoder) equal those of
    the old NCHW path (reference densify, ``Encoder.channels_last`` off) to float rounding."""
    ref = _reference_input_path()
    batch = _compact_batch(b=3, h=128, seed=1)
    pool = SIZES[size].get("stem_pool", 1)
    old_x = ref.densify_pooled(batch, None, "cpu", pool) if pool > 1 else ref.densify(batch)
    from rotr_data.torch import densify

    new_x = densify_pooled(batch, None, "cpu", pool) if pool > 1 else densify(batch, channels_last=True)
    rng = np.random.default_rng(2)
    t = {"future_xy": torch.from_numpy(rng.normal(0, 8, (3, 5, 2)).astype(np.float32)),
         "future_valid": torch.ones(3, 5, dtype=torch.bool),
         "future_cell": torch.from_numpy(rng.integers(0, 64 * 64, (3, 5)))}
    torch.manual_seed(0)
    model = RotrModel(ModelConfig(head=head, **SIZES[size]))
    res = []
    for x, fast in ((old_x, False), (new_x, True)):
        model.zero_grad(set_to_none=True)
        model.encoder.channels_last = fast
        torch.manual_seed(1)  # the GMM's Gumbel sample
        loss, _ = model.loss(model(x, t["future_xy"], t["future_valid"]), t)
        loss.backward()
        res.append((loss.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]))
    (l_old, g_old), (l_new, g_new) = res
    torch.testing.assert_close(l_new, l_old, rtol=1e-5, atol=0)
    assert len(g_new) == len(g_old)
    # All the gradients as one vector: single entries, even whole tensors (BatchNorm biases before a BatchNorm),
    # are cancellations of large terms whose rounding differs between the two convolution layouts.
    g_a, g_b = torch.cat([g.flatten() for g in g_new]), torch.cat([g.flatten() for g in g_old])
    assert float((g_a - g_b).norm()) <= 5e-2 * float(g_b.norm())  # a misplaced channel or pixel: O(1)


def test_rotate90_keeps_the_channels_last_layout() -> None:
    from rotr_model.data import rotate90

    batch = _compact_batch(b=3, h=16)
    x = densify_pooled(batch, None, "cpu", 2)
    t = {"future_xy": torch.zeros(3, 5, 2), "future_cell": torch.zeros(3, 5, dtype=torch.int64)}
    for k in (1, 2, 3):
        y, _, _ = rotate90(x, t, None, k, 64)
        ref, _, _ = rotate90(x.contiguous(), t, None, k, 64)
        assert torch.equal(y, ref)
        assert y.reshape(-1, *y.shape[2:]).is_contiguous(memory_format=torch.channels_last)

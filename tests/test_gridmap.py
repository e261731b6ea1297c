"""Grid-map trajectory extraction: the DP equals brute force; N-best diversity; geometry round trips."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from rotr_model.gridmap import (
    GridGeometry,
    best_trajectory,
    brute_force_best,
    diversity_norm,
    log_softmax_grid,
    n_best_trajectories,
    pruned_best_trajectory,
    trajectory_score,
)


def _random_case(rng: np.random.Generator, t: int, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lp = log_softmax_grid(rng.normal(0, 2, (t, g, g)))
    return lp, rng.uniform(0, g - 1, 2), rng.uniform(-1.5, 1.5, 2)


def _check_against_brute_force(rng: np.random.Generator, t: int, g: int, solve: Callable[..., Any]) -> None:
    """Six random cases: ``solve(lp, xi0, v0, lam, max_dev)`` -> (trajectory, score) finds the brute-force
    optimum (or none where there is none), and the trajectory scores it."""
    for _ in range(6):
        lp, xi0, v0 = _random_case(rng, t, g)
        d = int(rng.integers(1, 3))
        lam = float(rng.uniform(0.05, 1.0))
        traj, s = solve(lp, xi0, v0, lam, d)
        _ref_traj, ref = brute_force_best(lp, xi0, v0, lam=lam, max_dev=d)
        if not np.isfinite(ref):
            assert not np.isfinite(s)
            continue
        assert s == pytest.approx(ref, rel=1e-9, abs=1e-9)
        assert trajectory_score(lp, traj, xi0, v0, lam=lam, max_dev=d) == pytest.approx(ref)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
@pytest.mark.parametrize(("t", "g"), [(1, 6), (2, 6), (3, 5), (4, 4)])
def test_dp_equals_brute_force(backend: str, t: int, g: int) -> None:
    _check_against_brute_force(np.random.default_rng(t * 10 + g), t, g,
                               lambda lp, xi0, v0, lam, d: best_trajectory(lp, xi0, v0, lam=lam, max_dev=d,
                                                                           backend=backend))


def test_dp_infeasible_and_masked_cells() -> None:
    lp = np.full((3, 5, 5), -np.inf)
    traj, s = best_trajectory(lp, np.array([2.0, 2.0]), np.zeros(2))
    assert s == -np.inf and (traj == -1).all()


def test_dp_follows_constant_velocity_when_uniform() -> None:
    g = 32
    lp = np.full((5, g, g), -np.log(g * g))
    traj, _ = best_trajectory(lp, np.array([10.0, 10.0]), np.array([2.0, 1.0]))
    assert traj.tolist() == [[12, 11], [14, 12], [16, 13], [18, 14], [20, 15]]


def test_dp_full_size_grid_numpy_equals_torch() -> None:
    rng = np.random.default_rng(0)
    lp = log_softmax_grid(rng.normal(0, 3, (5, 64, 64))).astype(np.float32)
    a, sa = best_trajectory(lp, np.array([31.5, 31.5]), np.array([-6.0, 3.0]))
    _b, sb = best_trajectory(lp, np.array([31.5, 31.5]), np.array([-6.0, 3.0]), backend="torch")
    assert sa == pytest.approx(sb, rel=1e-5)
    assert trajectory_score(lp, a, np.array([31.5, 31.5]), np.array([-6.0, 3.0])) == pytest.approx(sa, rel=1e-5)


def test_n_best_diversity_and_weights() -> None:
    rng = np.random.default_rng(1)
    g = 40
    lp = log_softmax_grid(rng.normal(0, 2, (5, g, g)))
    trajs, scores, w = n_best_trajectories(lp, np.array([20.0, 20.0]), np.array([1.0, 1.0]), n=5)
    assert 1 < len(trajs) <= 5
    assert np.all(np.diff(scores) <= 1e-9)
    assert w.sum() == pytest.approx(1.0)
    assert w == pytest.approx(np.exp(scores - scores.max()) / np.exp(scores - scores.max()).sum())
    for i in range(len(trajs)):
        for j in range(i):
            assert diversity_norm(trajs[i], trajs[j]) > 1.0
    # the first one is the unconstrained optimum
    _best, s = best_trajectory(lp, np.array([20.0, 20.0]), np.array([1.0, 1.0]))
    assert scores[0] == pytest.approx(s)


def test_n_best_second_equals_brute_force_on_masked_grid() -> None:
    rng = np.random.default_rng(2)
    lp = log_softmax_grid(rng.normal(0, 2, (3, 9, 9)))
    xi0, v0 = np.array([4.0, 4.0]), np.array([0.5, -0.5])
    trajs, scores, _ = n_best_trajectories(lp, xi0, v0, n=2, max_dev=2)
    masked = lp.copy()
    for t, r in ((1, 3), (2, 3)):
        r0, c0 = trajs[0][t]
        masked[t, max(0, r0 - r): r0 + r + 1, max(0, c0 - r): c0 + r + 1] = -np.inf
    _, ref = brute_force_best(masked, xi0, v0, max_dev=2)
    if len(trajs) > 1:
        assert scores[1] == pytest.approx(ref)
    else:
        assert not np.isfinite(ref)


def test_geometry_round_trip() -> None:
    geo = GridGeometry(64, 50.0)
    rc = np.array([[0, 0], [63, 63], [10, 20]])
    xy = geo.rc_to_xy(rc)
    assert geo.xy_to_rc(xy) == pytest.approx(rc.astype(float))
    assert geo.xy_to_cell(xy).tolist() == [0, 63 * 64 + 63, 10 * 64 + 20]
    assert geo.xy_to_cell(np.array([[30.0, 0.0]])).tolist() == [-1]
    # the origin lies on the corner of the four central cells: continuous (31.5, 31.5)
    assert geo.xy_to_rc(np.zeros(2)) == pytest.approx([31.5, 31.5])
    assert geo.vel_to_rc(np.array([50 / 64, 0.0]), 1.0) == pytest.approx([0.0, 1.0])


@pytest.mark.parametrize(("t", "g"), [(1, 6), (2, 6), (3, 5), (4, 4)])
def test_pruned_with_unbounded_beam_equals_brute_force(t: int, g: int) -> None:
    """Merging prefixes per DP state is exact; only the beam width prunes."""
    _check_against_brute_force(np.random.default_rng(100 + t * 10 + g), t, g,
                               lambda lp, xi0, v0, lam, d: pruned_best_trajectory(lp, xi0, v0, lam=lam, max_dev=d,
                                                                                  beam=10**6))


def _peaked(rng: np.random.Generator, g: int = 64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from bench_dp import synthetic

    return synthetic(1, int(rng.integers(1 << 30)))[0]


def test_pruned_top1_and_n_best_equal_exact_on_peaked_maps() -> None:
    """The default (pruned) decoder against the exact DP on maps shaped like a trained model's: the top-1
    trajectory and the whole 5-best list are equal (bench/bench_dp.py measures the same on a real model)."""
    rng = np.random.default_rng(5)
    same_top1 = same_list = 0
    n = 4
    for _ in range(n):
        lp, xi0, v0 = _peaked(rng)
        a, sa = pruned_best_trajectory(lp, xi0, v0)
        b, sb = best_trajectory(lp, xi0, v0)
        assert sa <= sb + 1e-6 * (1 + abs(sb))  # never better than the optimum
        same_top1 += int(np.array_equal(a, b))
        tp, scp, _ = n_best_trajectories(lp, xi0, v0, n=5)
        te, sce, _ = n_best_trajectories(lp, xi0, v0, n=5, method="exact")
        same_list += int(len(tp) == len(te) and np.array_equal(tp, te))
        assert scp[0] == pytest.approx(sce[0], rel=1e-6)
    assert same_top1 == n
    assert same_list >= n - 1


def test_n_best_exact_method_equals_brute_force_sequence() -> None:
    """N-best with the exact DP: each trajectory is the brute-force optimum of the grid masked by the earlier
    ones (pruned with an unbounded beam gives the same list)."""
    rng = np.random.default_rng(3)
    lp = log_softmax_grid(rng.normal(0, 2, (3, 9, 9)))
    xi0, v0 = np.array([4.0, 4.0]), np.array([0.5, -0.5])
    trajs, scores, _ = n_best_trajectories(lp, xi0, v0, n=3, max_dev=2, method="exact")
    masked = lp.copy()
    for k in range(len(trajs)):
        _, ref = brute_force_best(masked, xi0, v0, max_dev=2)
        assert scores[k] == pytest.approx(ref)
        for t, r in ((1, 3), (2, 3)):
            r0, c0 = trajs[k][t]
            masked[t, max(0, r0 - r): r0 + r + 1, max(0, c0 - r): c0 + r + 1] = -np.inf
    tp, sp, _ = n_best_trajectories(lp, xi0, v0, n=3, max_dev=2, beam=10**6)
    assert np.array_equal(tp, trajs) and sp == pytest.approx(scores)


def _previous() -> tuple:
    """The pruned decoder before the padded-window rewrite, kept in bench/bench_dp.py as the bench's baseline."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from bench_dp import previous_n_best_trajectories, previous_pruned_best_trajectory

    return previous_pruned_best_trajectory, previous_n_best_trajectories


def _same(a: tuple, b: tuple) -> None:
    assert a[0].shape == b[0].shape and np.array_equal(a[0], b[0])
    assert np.allclose(a[1], b[1], rtol=1e-12, atol=1e-12) or np.array_equal(a[1], b[1])


def _edge_case(rng: np.random.Generator, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random map with −inf holes, the target near a border and fast: trajectories run off the grid."""
    lp = log_softmax_grid(rng.normal(0, 2, (5, g, g)))
    lp[rng.random(lp.shape) < 0.2] = -np.inf
    xi0 = rng.choice([rng.uniform(0, 3), rng.uniform(g - 4, g - 1)], 2)
    return lp.astype(np.float32), xi0, rng.uniform(-6, 6, 2)


@pytest.mark.parametrize("beam", [8, 64, 512])
def test_pruned_equals_previous_implementation(beam: int) -> None:
    """Same trajectories and scores as the previous decoder, 1-best and 5-best, on peaked 64-cell maps, random
    maps with holes that run off the grid, other D and λ, small beams (where the pruning decides)."""
    prev_one, prev_n = _previous()
    rng = np.random.default_rng(beam)
    cases = [(*_peaked(rng), 0.1, 5) for _ in range(3)]
    cases += [(*_edge_case(rng, 24), float(rng.uniform(0.05, 0.5)), int(rng.integers(1, 6))) for _ in range(6)]
    cases += [(*_random_case(rng, 4, 12), 0.3, 2)]
    for lp, xi0, v0, lam, d in cases:
        _same(pruned_best_trajectory(lp, xi0, v0, lam=lam, max_dev=d, beam=beam),
              prev_one(lp, xi0, v0, lam=lam, max_dev=d, beam=beam))
        _same(n_best_trajectories(lp, xi0, v0, n=5, lam=lam, max_dev=d, beam=beam),
              prev_n(lp, xi0, v0, n=5, lam=lam, max_dev=d, beam=beam))


def test_pruned_torch_input_equals_numpy() -> None:
    import torch

    lp, xi0, v0 = _peaked(np.random.default_rng(9))
    a = n_best_trajectories(torch.as_tensor(lp), xi0, v0, n=3, backend="torch")
    _same(a, n_best_trajectories(lp, xi0, v0, n=3))


def test_pruned_decoder_resumes_from_unmasked_steps() -> None:
    """Masking step t keeps the beams of the steps before t (reused by the next N-best pass) and drops the later
    ones; the resumed decode equals a fresh decode of the masked map."""
    from rotr_model.gridmap import _PrunedDecoder

    lp, xi0, v0 = _peaked(np.random.default_rng(11))
    dec = _PrunedDecoder(lp, xi0, v0, lam=0.1, max_dev=5, beam=512)
    traj, _ = dec.best()
    assert len(dec.states) == 5
    kept = [s[0] for s in dec.states[:2]]
    masked = lp.copy()
    for t, r in ((2, 3), (3, 5), (4, 5)):
        dec.mask(t, int(traj[t, 0]), int(traj[t, 1]), r)
        r0, c0 = traj[t]
        masked[t, max(0, r0 - r): r0 + r + 1, max(0, c0 - r): c0 + r + 1] = -np.inf
    assert len(dec.states) == 2 and all(a is b[0] for a, b in zip(kept, dec.states))
    again = dec.best()
    _same(again, pruned_best_trajectory(masked, xi0, v0))
    assert not np.array_equal(again[0], traj)

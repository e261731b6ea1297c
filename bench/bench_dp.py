"""Grid-map trajectory decoding (rotr_model.gridmap), one core: the pruned solver (default) against the exact DP
in the same run, on the grid maps of a trained model (or synthetic ones).

    python bench/bench_dp.py --data DIR --checkpoint RUN/best.pt [--events 100] [--n-best 5]
    python bench/bench_dp.py                       # synthetic peaked 64 x 64 x 5 maps, no model needed
    python bench/bench_dp.py --device cuda ...     # model and log-softmax on the GPU, decoder input from there
    python bench/bench_dp.py --smoke               # seconds: 2 synthetic 32 x 32 x 5 maps, 2-best

Prints events/s of 1-best and N-best for both solvers and their ratio, and the share of events whose top-1
trajectory (and whole N-best list) equals the exact one.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import smoke


def synthetic(n: int, seed: int = 0, grid: int = 64) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Peaked maps like a trained model's: a blob per step around a noisy constant-velocity path, widening with
    the horizon, plus noise. ``grid`` cells per side (the models': 64)."""
    from rotr_model.gridmap import log_softmax_grid

    rng = np.random.default_rng(seed)
    g, r = grid, np.arange(grid)
    out = []
    for _ in range(n):
        xi0, v = np.array([g / 2 - 0.5, g / 2 - 0.5]), rng.uniform(-3, 3, 2) * g / 64
        logits = np.zeros((5, g, g))
        for k in range(5):
            c = xi0 + (k + 1) * v + rng.normal(0, 0.7, 2) * (k + 1)
            logits[k] = -((r[:, None] - c[0]) ** 2 + (r[None, :] - c[1]) ** 2) / (2 * (0.8 + 0.6 * k) ** 2)
            logits[k] += rng.normal(0, 0.5, (g, g))
        out.append((log_softmax_grid(logits).astype(np.float32), xi0, v))
    return out


def from_model(data: Path, checkpoint: Path, split: str, n: int, device: str) -> list[tuple]:
    import torch

    from rotr_model.context import context_inputs
    from rotr_model.data import dense_input, grid_geometry, kinematics, open_dataset, to_numpy
    from rotr_model.evaluate import for_checkpoint
    from rotr_model.train import load_checkpoint

    model, ck = load_checkpoint(checkpoint, map_location=device)
    model.to(device).eval()
    if model.cfg.head != "grid":
        raise SystemExit(f"{checkpoint}: not a grid model")
    src = for_checkpoint(open_dataset(data), ck, checkpoint)
    geo = grid_geometry(src.info)
    dt = float(src.info.future_dt_s)
    out = []
    with torch.inference_mode():
        for b in src.batches(split, 16):
            lp = model.predict(dense_input(src, b, model.cfg, device), kin=kinematics(b, device),
                               ctx=context_inputs(src, b, model.cfg, device))["log_probs"]
            vel = to_numpy(b["t0_vel"]).astype(np.float64)
            for i in range(lp.shape[0]):
                out.append((lp[i].float().cpu().numpy(), geo.xy_to_rc(np.zeros(2)), geo.vel_to_rc(vel[i], dt)))
            if len(out) >= n:
                break
    return out[:n]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path)
    ap.add_argument("--checkpoint", type=Path)
    ap.add_argument("--split", default="test")
    ap.add_argument("--events", type=int, default=60)
    ap.add_argument("--n-best", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--beam", type=int, default=512, help="Prefixes kept per step by the pruned solver.")
    ap.add_argument("--top1-only", action="store_true",
                    help="Compare 1-best only (the exact N-best is the slow part), e.g. on many events.")
    ap.add_argument("--grid", type=int, default=64, help="cells per side of the synthetic maps (default 64)")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.smoke:
        # No checkpoint is trained for a smoke run: the synthetic path, small maps (the exact DP is the slow part).
        a.checkpoint, a.events, a.n_best, a.grid, a.beam = None, 2, 2, 32, 64
    import torch

    torch.set_num_threads(1)
    from rotr_model import gridmap as G

    cases = (from_model(a.data, a.checkpoint, a.split, a.events, a.device) if a.checkpoint
             else synthetic(a.events, grid=a.grid))
    src = "model " + str(a.checkpoint) if a.checkpoint else f"synthetic peaked {a.grid} x {a.grid} maps"
    print(f"{len(cases)} events ({src}), {a.n_best}-best, one core", flush=True)
    res = {}
    for method in ("pruned", "exact"):
        t = time.perf_counter()
        one = [G.pruned_best_trajectory(lp, x, v, beam=a.beam) if method == "pruned" else G.best_trajectory(lp, x, v)
               for lp, x, v in cases]
        t1 = time.perf_counter() - t
        t = time.perf_counter()
        nb = ([] if a.top1_only and method == "exact" else
              [G.n_best_trajectories(lp, x, v, n=a.n_best, method=method, beam=a.beam) for lp, x, v in cases])
        tn = time.perf_counter() - t if nb else float("nan")
        res[method] = (one, nb, t1, tn)
        print(f"{method:7s} 1-best {len(cases) / t1:8.1f} events/s   {a.n_best}-best {len(cases) / tn:8.1f} events/s",
              flush=True)
    p1, pn, pt1, ptn = res["pruned"]
    e1, en, et1, etn = res["exact"]
    top1 = np.mean([np.array_equal(a_[0], b_[0]) for a_, b_ in zip(p1, e1)])
    score = np.mean([np.isclose(a_[1], b_[1], rtol=1e-6, atol=1e-6) or a_[1] == b_[1] for a_, b_ in zip(p1, e1)])
    full = (np.mean([len(a_[0]) == len(b_[0]) and np.array_equal(a_[0], b_[0]) for a_, b_ in zip(pn, en)])
            if en else float("nan"))
    print(f"speed-up over exact: 1-best {et1 / pt1:.1f}x, {a.n_best}-best {etn / ptn:.1f}x")
    print(f"top-1 trajectory equal to exact: {top1:.1%} (score equal: {score:.1%}); whole {a.n_best}-best list "
          f"equal: {full:.1%}")


if __name__ == "__main__":
    main()

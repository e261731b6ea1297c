"""Time the exact grid-map DP (rotr_model.gridmap) on the paper's 64 × 64 × 5 grid, numpy and torch.

    python bench/bench_dp.py [--repeat 3] [--n-best 5] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rotr_model.gridmap import best_trajectory, log_softmax_grid, n_best_trajectories


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--n-best", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    lp = log_softmax_grid(rng.normal(0, 3, (5, 64, 64))).astype(np.float32)
    xi0, v0 = np.array([31.5, 31.5]), np.array([-8.0, 3.0])  # ~10 m/s at 0.78 m cells
    import torch

    lpt = torch.as_tensor(lp, device=a.device)
    for name, src, be in (("numpy", lp, "numpy"), (f"torch[{a.device}]", lpt, "torch")):
        best_trajectory(src, xi0, v0, backend=be)  # warm-up
        ts = []
        for _ in range(a.repeat):
            if a.device == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            _, s = best_trajectory(src, xi0, v0, backend=be)
            if a.device == "cuda":
                torch.cuda.synchronize()
            ts.append(time.perf_counter() - t)
        t = time.perf_counter()
        trajs, _, _ = n_best_trajectories(src, xi0, v0, n=a.n_best, backend=be)
        tn = time.perf_counter() - t
        print(f"{name:12s} best: median {1000 * np.median(ts):8.1f} ms (score {s:.3f}); "
              f"{len(trajs)}-best: {1000 * tn:8.1f} ms")


if __name__ == "__main__":
    main()

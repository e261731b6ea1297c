"""Grid-map trajectory decoding (rotr_model.gridmap), one core: the pruned solver (default) against its previous
implementation (the baseline, kept here) and the exact DP in the same run, on the grid maps of a trained model (or
synthetic ones).

    python bench/bench_dp.py --data DIR --checkpoint RUN/best.pt [--events 100] [--n-best 5]
    python bench/bench_dp.py                       # synthetic peaked 64 x 64 x 5 maps, no model needed
    python bench/bench_dp.py --device cuda ...     # model and log-softmax on the GPU, decoder input from there
    python bench/bench_dp.py --smoke               # seconds: 2 synthetic 32 x 32 x 5 maps, 2-best

Prints events/s of 1-best and N-best for the three solvers, the pruned solver's speed-up over its previous
implementation and over the exact DP, the share of events whose top-1 trajectory (and whole N-best list) equals the
exact one, and the share whose pruned output equals the previous implementation's.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import smoke


# ------------------------------------------------------------------- the previous pruned decoder (the baseline)
def previous_pruned_best_trajectory(
    logp: Any, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5, beam: int = 512,
    backend: str = "numpy",
) -> tuple[np.ndarray, float]:
    """``rotr_model.gridmap.pruned_best_trajectory`` before the padded-window decoder (same arguments and
    results): the baseline of this bench and the reference of tests/test_gridmap.py."""
    if backend == "torch":
        import torch

        if isinstance(logp, torch.Tensor):
            logp = logp.detach().float().cpu().numpy()
    lp = np.asarray(logp)
    if lp.dtype not in (np.float32, np.float64):
        lp = lp.astype(np.float64)
    t_steps, g, _ = lp.shape
    xi0 = np.asarray(xi0, np.float64)
    v0 = np.asarray(v0, np.float64)
    d = int(max_dev)
    flat = lp.reshape(t_steps, -1)
    fail = (np.full((t_steps, 2), -1, np.int64), -math.inf)
    # step 1: every cell within D of ξ0 + v0
    c1 = xi0 + v0
    rr = np.arange(max(0, math.ceil(c1[0] - d)), min(g - 1, math.floor(c1[0] + d)) + 1)
    cc = np.arange(max(0, math.ceil(c1[1] - d)), min(g - 1, math.floor(c1[1] + d)) + 1)
    if not len(rr) or not len(cc):
        return fail
    cur = np.stack(np.meshgrid(rr, cc, indexing="ij"), -1).reshape(-1, 2)
    off = cur - c1
    score = flat[0][cur[:, 0] * g + cur[:, 1]].astype(np.float64) - lam * (off * off).sum(1)
    ok = np.isfinite(score)
    cur, score = cur[ok], score[ok]
    if not len(cur):
        return fail
    parents: list[np.ndarray] = []
    cells = [cur]
    ar, ac = (x.reshape(-1) for x in np.meshgrid(np.arange(-d, d + 1), np.arange(-d, d + 1), indexing="ij"))
    lut = (lam * (ar * ar + ac * ac)).astype(np.float64)  # penalty per integer acceleration
    prev_r = np.full(len(cur), xi0[0])
    prev_c = np.full(len(cur), xi0[1])
    cur_r, cur_c = cur[:, 0].astype(np.int64), cur[:, 1].astype(np.int64)
    for t in range(1, t_steps):
        pr, pc = 2.0 * cur_r - prev_r, 2.0 * cur_c - prev_c  # constant-velocity successor (continuous at t=1)
        if t == 1:
            # integer cells within D of a continuous point: floor + [-D, D+1], penalties computed directly
            e = np.arange(-d, d + 2)
            er, ec = (x.reshape(-1) for x in np.meshgrid(e, e, indexing="ij"))
            nr = np.floor(pr).astype(np.int64)[:, None] + er[None]
            nc = np.floor(pc).astype(np.int64)[:, None] + ec[None]
            orr, occ = nr - pr[:, None], nc - pc[:, None]
            pen = np.where(np.maximum(np.abs(orr), np.abs(occ)) <= d, lam * (orr * orr + occ * occ), np.inf)
        else:
            nr = pr.astype(np.int64)[:, None] + ar[None]
            nc = pc.astype(np.int64)[:, None] + ac[None]
            pen = lut[None]
        inside = (nr >= 0) & (nr < g) & (nc >= 0) & (nc < g)
        idx = np.where(inside, nr * g + nc, 0)
        cand = np.where(inside, score[:, None] - pen + flat[t][idx], -math.inf).reshape(-1)
        # the 2·beam best expansions, then one prefix per state (ξ_{t−1}, ξ_t): the best one
        m = min(len(cand), 2 * beam)
        top = np.argpartition(cand, len(cand) - m)[len(cand) - m:] if m < len(cand) else np.arange(len(cand))
        top = top[np.argsort(-cand[top], kind="stable")]
        top = top[np.isfinite(cand[top])]
        if not len(top):
            return fail
        par = top // nr.shape[1]
        nxt = idx.reshape(-1)[top]
        key = (cur_r[par] * g + cur_c[par]) * (g * g) + nxt
        _, first = np.unique(key, return_index=True)
        sel = np.sort(first)[:beam]
        top, par = top[sel], par[sel]
        prev_r, prev_c = cur_r[par].astype(np.float64), cur_c[par].astype(np.float64)
        cur_r, cur_c = nxt[sel] // g, nxt[sel] % g
        score = cand[top]
        parents.append(par)
        cells.append(np.stack([cur_r, cur_c], -1))
    k = int(np.argmax(score))
    best = float(score[k])
    traj = np.zeros((t_steps, 2), np.int64)
    for t in range(t_steps - 1, -1, -1):
        traj[t] = cells[t][k]
        if t > 0:
            k = int(parents[t - 1][k])
    return traj, best


def previous_n_best_trajectories(
    logp: Any, xi0: np.ndarray, v0: np.ndarray, *, n: int = 5, lam: float = 0.1, max_dev: int = 5,
    radii: tuple[int | None, ...] | None = None, beam: int = 512,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``rotr_model.gridmap.n_best_trajectories(method="pruned")`` before the padded-window decoder: every pass
    decodes the masked map from scratch."""
    from rotr_model.gridmap import DEFAULT_MASK_RADII, _radii

    lp = np.array(logp, dtype=np.float64 if np.asarray(logp).dtype not in (np.float32, np.float64) else None)
    rad = _radii(DEFAULT_MASK_RADII if radii is None else radii, lp.shape[0])
    trajs, scores = [], []
    for _ in range(n):
        traj, s = previous_pruned_best_trajectory(lp, xi0, v0, lam=lam, max_dev=max_dev, beam=beam)
        if not math.isfinite(s):
            break
        trajs.append(traj)
        scores.append(s)
        for t, r in enumerate(rad):
            if r is None:
                continue
            r0, c0 = int(traj[t, 0]), int(traj[t, 1])
            lp[t, max(0, r0 - r): r0 + r + 1, max(0, c0 - r): c0 + r + 1] = -math.inf
    if not trajs:
        return np.zeros((0, lp.shape[0], 2), np.int64), np.zeros(0), np.zeros(0)
    sc = np.array(scores, dtype=np.float64)
    w = np.exp(sc - sc.max())
    return np.stack(trajs), sc, w / w.sum()


# ------------------------------------------------------------------------------------------------- inputs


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
    one_fn = {"pruned": lambda lp, x, v: G.pruned_best_trajectory(lp, x, v, beam=a.beam),
              "previous": lambda lp, x, v: previous_pruned_best_trajectory(lp, x, v, beam=a.beam),
              "exact": G.best_trajectory}
    nb_fn = {"pruned": lambda lp, x, v: G.n_best_trajectories(lp, x, v, n=a.n_best, beam=a.beam),
             "previous": lambda lp, x, v: previous_n_best_trajectories(lp, x, v, n=a.n_best, beam=a.beam),
             "exact": lambda lp, x, v: G.n_best_trajectories(lp, x, v, n=a.n_best, method="exact")}
    # the pruned decoder and its previous implementation interleaved event by event (alternating which goes
    # first), so that both see the same machine load; one warm-up call of each first
    for fn in (*one_fn.values(), nb_fn["pruned"], nb_fn["previous"]):
        fn(*cases[0])
    out: dict[str, tuple[list, list]] = {"pruned": ([], []), "previous": ([], [])}
    secs = {(mth, kind): 0.0 for mth in out for kind in ("one", "nb")}
    for i, case in enumerate(cases):
        for mth in ("pruned", "previous") if i % 2 == 0 else ("previous", "pruned"):
            for kind, fns in (("one", one_fn), ("nb", nb_fn)):
                t = time.perf_counter()
                out[mth][kind == "nb"].append(fns[mth](*case))
                secs[mth, kind] += time.perf_counter() - t
    res = {mth: (one, nb, secs[mth, "one"], secs[mth, "nb"]) for mth, (one, nb) in out.items()}
    t = time.perf_counter()
    one = [one_fn["exact"](*case) for case in cases]
    t1 = time.perf_counter() - t
    t = time.perf_counter()
    nb = [] if a.top1_only else [nb_fn["exact"](*case) for case in cases]
    res["exact"] = (one, nb, t1, time.perf_counter() - t if nb else float("nan"))
    for method in ("pruned", "previous", "exact"):
        _, _, t1, tn = res[method]
        print(f"{method:8s} 1-best {len(cases) / t1:8.1f} events/s   {a.n_best}-best {len(cases) / tn:8.1f} events/s",
              flush=True)
    p1, pn, pt1, ptn = res["pruned"]
    q1, qn, qt1, qtn = res["previous"]
    e1, en, et1, etn = res["exact"]

    def same(x: tuple, y: tuple) -> bool:  # trajectories equal, scores equal to float tolerance
        return (len(x[0]) == len(y[0]) and np.array_equal(x[0], y[0])
                and bool(np.allclose(x[1], y[1], rtol=1e-9, atol=1e-9, equal_nan=False) or np.array_equal(x[1], y[1])))

    top1 = np.mean([np.array_equal(a_[0], b_[0]) for a_, b_ in zip(p1, e1)])
    score = np.mean([np.isclose(a_[1], b_[1], rtol=1e-6, atol=1e-6) or a_[1] == b_[1] for a_, b_ in zip(p1, e1)])
    full = (np.mean([len(a_[0]) == len(b_[0]) and np.array_equal(a_[0], b_[0]) for a_, b_ in zip(pn, en)])
            if en else float("nan"))
    as_prev1 = np.mean([same(x, y) for x, y in zip(p1, q1)])
    as_prevn = np.mean([same(x[:2], y[:2]) for x, y in zip(pn, qn)])
    print(f"speed-up over the previous pruned decoder: 1-best {qt1 / pt1:.2f}x, {a.n_best}-best {qtn / ptn:.2f}x")
    print(f"speed-up over exact: 1-best {et1 / pt1:.1f}x, {a.n_best}-best {etn / ptn:.1f}x")
    print(f"top-1 trajectory equal to exact: {top1:.1%} (score equal: {score:.1%}); whole {a.n_best}-best list "
          f"equal: {full:.1%}")
    print(f"output equal to the previous pruned decoder: 1-best {as_prev1:.1%}, {a.n_best}-best list {as_prevn:.1%}")

if __name__ == "__main__":
    main()

"""Grid-map trajectory decoding (rotr_model.gridmap), one core: the pruned solver (default) against its previous
implementation (the baseline: ``rotr_model/gridmap.py`` of commit ``PREVIOUS_REF``, taken from git history by
bench/gitref.py) and the exact DP in the same run, on the grid maps of a trained model (or synthetic ones).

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
import time
from pathlib import Path
from typing import Any

import gitref
import numpy as np
import smoke

from rotr_model import gridmap as G

# ------------------------------------------------------------------- the previous pruned decoder (the baseline)
PREVIOUS_REF = "75d337b1578aa18dd670f47cf0b752473bba3f64"
"""The commit before the padded-window decoder: its ``rotr_model/gridmap.py`` is the baseline, taken from git
history at run time (bench/gitref.py)."""
_PREVIOUS = {"previous_pruned_best_trajectory": "pruned_best_trajectory",
             "previous_n_best_trajectories": "n_best_trajectories"}
"""Names of this module -> the functions of the previous ``rotr_model.gridmap`` they are (``n_best_trajectories``
there decodes with ``method="pruned"`` by default, every pass from scratch): the baseline of this bench and the
reference of tests/test_gridmap.py; looked up on first use, :class:`gitref.HistoryUnavailableError` without
the history."""


def __getattr__(name: str) -> Any:
    if name in _PREVIOUS:
        return getattr(gitref.load(PREVIOUS_REF, "rotr_model.gridmap"), _PREVIOUS[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


def _previous() -> Any:
    """The previous ``rotr_model.gridmap`` module, or None (with a printed note) without the git history."""
    try:
        return gitref.load(PREVIOUS_REF, "rotr_model.gridmap")
    except gitref.HistoryUnavailableError as exc:
        print(f"note: the previous pruned decoder is left out: {exc}", flush=True)
        return None


def _same(x: tuple, y: tuple) -> bool:
    """Trajectories equal, scores equal to float tolerance."""
    return (len(x[0]) == len(y[0]) and np.array_equal(x[0], y[0])
            and bool(np.allclose(x[1], y[1], rtol=1e-9, atol=1e-9, equal_nan=False) or np.array_equal(x[1], y[1])))


def _run(cases: list, a: argparse.Namespace, prev: Any) -> dict[str, tuple[list, list, float, float]]:
    """(1-best outputs, N-best outputs, 1-best seconds, N-best seconds) of each solver."""
    one_fn = {"pruned": lambda lp, x, v: G.pruned_best_trajectory(lp, x, v, beam=a.beam), "exact": G.best_trajectory}
    nb_fn = {"pruned": lambda lp, x, v: G.n_best_trajectories(lp, x, v, n=a.n_best, beam=a.beam),
             "exact": lambda lp, x, v: G.n_best_trajectories(lp, x, v, n=a.n_best, method="exact")}
    if prev is not None:
        one_fn["previous"] = lambda lp, x, v: prev.pruned_best_trajectory(lp, x, v, beam=a.beam)
        nb_fn["previous"] = lambda lp, x, v: prev.n_best_trajectories(lp, x, v, n=a.n_best, beam=a.beam)
    paired = ("pruned", "previous") if prev is not None else ("pruned",)
    # the pruned decoder and its previous implementation interleaved event by event (alternating which goes
    # first), so that both see the same machine load; one warm-up call of each first
    for fn in (*one_fn.values(), *(nb_fn[m] for m in paired)):
        fn(*cases[0])
    out: dict[str, tuple[list, list]] = {m: ([], []) for m in paired}
    secs = {(mth, kind): 0.0 for mth in out for kind in ("one", "nb")}
    for i, case in enumerate(cases):
        for mth in paired if i % 2 == 0 else paired[::-1]:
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
    return res


def _report(res: dict[str, tuple[list, list, float, float]], n_cases: int, n_best: int) -> None:
    for method in ("pruned", "previous", "exact"):
        if method in res:
            _, _, t1, tn = res[method]
            print(f"{method:8s} 1-best {n_cases / t1:8.1f} events/s   {n_best}-best {n_cases / tn:8.1f} events/s",
                  flush=True)
    p1, pn, pt1, ptn = res["pruned"]
    e1, en, et1, etn = res["exact"]
    top1 = np.mean([np.array_equal(a_[0], b_[0]) for a_, b_ in zip(p1, e1)])
    score = np.mean([np.isclose(a_[1], b_[1], rtol=1e-6, atol=1e-6) or a_[1] == b_[1] for a_, b_ in zip(p1, e1)])
    full = (np.mean([len(a_[0]) == len(b_[0]) and np.array_equal(a_[0], b_[0]) for a_, b_ in zip(pn, en)])
            if en else float("nan"))
    if "previous" in res:
        q1, qn, qt1, qtn = res["previous"]
        print(f"speed-up over the previous pruned decoder: 1-best {qt1 / pt1:.2f}x, {n_best}-best {qtn / ptn:.2f}x")
    print(f"speed-up over exact: 1-best {et1 / pt1:.1f}x, {n_best}-best {etn / ptn:.1f}x")
    print(f"top-1 trajectory equal to exact: {top1:.1%} (score equal: {score:.1%}); whole {n_best}-best list "
          f"equal: {full:.1%}")
    if "previous" in res:
        as_prev1 = np.mean([_same(x, y) for x, y in zip(p1, q1)])
        as_prevn = np.mean([_same(x[:2], y[:2]) for x, y in zip(pn, qn)])
        print(f"output equal to the previous pruned decoder: 1-best {as_prev1:.1%}, {n_best}-best list "
              f"{as_prevn:.1%}")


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
    import torch  # local: torch is heavy

    torch.set_num_threads(1)
    prev = _previous()
    cases = (from_model(a.data, a.checkpoint, a.split, a.events, a.device) if a.checkpoint
             else synthetic(a.events, grid=a.grid))
    src = "model " + str(a.checkpoint) if a.checkpoint else f"synthetic peaked {a.grid} x {a.grid} maps"
    print(f"{len(cases)} events ({src}), {a.n_best}-best, one core", flush=True)
    _report(_run(cases, a, prev), len(cases), a.n_best)


if __name__ == "__main__":
    main()

"""Trajectory-prediction metrics (numpy, vectorized) with bootstrap intervals over intersections.

Inputs (all in one metric frame, the raster frame by default, metres):

* ``pred`` (E, K, F, 2) float: K predicted trajectories (modes) per event, F future steps.
* ``prob`` (E, K) float: mode probabilities (any non-negative weights; renormalised). Missing modes: prob 0 and
  NaN positions (an event may have fewer modes than another).
* ``gt`` (E, F, 2) float and ``valid`` (E, F) bool: ground truth; invalid steps are ignored everywhere.
* ``steps_s`` (F,) float: time of each step after t0 (s), used to find the 1 s / 2 s / 5 s horizons.
* optional ``sigma`` (E, K, F, 2) (σx, σy, m) and ``rho`` (E, K, F) for the NLL; ``outside`` (E, F) bool: the
  step's ground truth lies outside the occupancy grid.

Definitions (each metric is a ratio ``Σ num / Σ den`` of per-event terms, so that bootstrap resamples and
subsets are exact; RMSE takes the square root at the end):

* top-1 = the mode with the highest probability.
* ``rmse``: sqrt of the mean squared L2 error of top-1 over all valid (event, step) pairs.
* ``l2_{h}s`` / ``hit_{h}s``: mean top-1 L2 error at horizon h ∈ {1, 2, 5} s / share with L2 < ``hit_m`` (1 m).
* ``oracle{k}_l2_{h}s`` / ``oracle{k}_hit_{h}s``: the same for the *closest* of the k most probable modes, where
  closest = the minimum over those modes of the mean L2 error over all valid steps (one mode per event, used at
  every horizon).
* Argoverse 2 (k most probable modes, probabilities renormalised over them): ``min_fde{k}`` = min over modes of
  the L2 error at the last valid step; ``min_ade{k}`` = the mean L2 error over valid steps *of the mode with the
  minimum FDE* (AV2's definition); ``miss_rate{k}`` = share of events with minFDE > ``miss_m`` (2 m);
  ``brier_min_fde{k}`` = minFDE + (1 − p)² with p the probability of that min-FDE mode.
* ``nll``: −log Σ_k p_k Π_t N(gt_t | μ_kt, Σ_kt) over all modes and valid steps, divided by the number of valid
  steps (nats per step; bivariate Gaussian with σx, σy, ρ). Only when ``sigma`` is given.
* ``outside_share``: share of valid future steps whose ground truth lies outside the grid.
"""

from __future__ import annotations

from typing import Any

import numpy as np

HORIZONS_S: tuple[float, ...] = (1.0, 2.0, 5.0)
LOG_2PI = float(np.log(2 * np.pi))


def _sort_modes(pred: np.ndarray, prob: np.ndarray, *extra: np.ndarray | None) -> tuple[Any, ...]:
    """Order modes by descending probability (stable), so mode 0 is top-1 and [:k] are the k most probable."""
    order = np.argsort(-prob, axis=1, kind="stable")
    e = np.arange(len(prob))[:, None]
    out = [pred[e, order], prob[e, order]]
    for x in extra:
        out.append(None if x is None else x[e, order])
    return tuple(out)


def bivariate_nll(d: np.ndarray, sigma: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """−log N(d | 0, Σ) for residuals d (..., 2), σ (..., 2) > 0, ρ (...) in (−1, 1). Nats."""
    zx = d[..., 0] / sigma[..., 0]
    zy = d[..., 1] / sigma[..., 1]
    one_m = 1.0 - rho ** 2
    q = (zx ** 2 + zy ** 2 - 2 * rho * zx * zy) / one_m
    return LOG_2PI + np.log(sigma[..., 0]) + np.log(sigma[..., 1]) + 0.5 * np.log(one_m) + 0.5 * q


def components(
    pred: np.ndarray, prob: np.ndarray, gt: np.ndarray, valid: np.ndarray, steps_s: np.ndarray, *,
    sigma: np.ndarray | None = None, rho: np.ndarray | None = None, outside: np.ndarray | None = None,
    top_k: int = 5, hit_m: float = 1.0, miss_m: float = 2.0, horizons_s: tuple[float, ...] = HORIZONS_S,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-event ``(num (E,), den (E,))`` float64 terms of every metric (module docstring)."""
    pred = np.asarray(pred, np.float64)
    prob = np.nan_to_num(np.asarray(prob, np.float64), nan=0.0)
    gt = np.asarray(gt, np.float64)
    valid = np.asarray(valid, bool)
    e, k_all, f, _ = pred.shape
    pred, prob, sigma, rho = _sort_modes(pred, prob, sigma, rho)
    vf = valid.astype(np.float64)
    nvalid = vf.sum(1)
    err = np.linalg.norm(pred - gt[:, None], axis=-1)  # (E, K, F); NaN for missing modes
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    top1 = np.where(valid, err[:, 0], 0.0)
    out["rmse"] = ((top1 ** 2).sum(1), nvalid)
    steps_s = np.asarray(steps_s, np.float64)
    hsteps = {h: int(np.flatnonzero(np.isclose(steps_s, h))[0]) for h in horizons_s if np.isclose(steps_s, h).any()}
    for h, j in hsteps.items():
        tag = f"{h:g}s"
        out[f"l2_{tag}"] = (top1[:, j], vf[:, j])
        out[f"hit_{tag}"] = (((err[:, 0, j] < hit_m) & valid[:, j]).astype(np.float64), vf[:, j])
    k = max(1, min(top_k, k_all))
    exists = np.isfinite(pred[:, :k]).all((-1, -2)) & (np.arange(k)[None] < k_all)  # (E, k)
    errk = np.where(valid[:, None], err[:, :k], 0.0)
    mean_l2 = np.where(exists, errk.sum(-1) / np.maximum(nvalid, 1)[:, None], np.inf)
    best = np.argmin(mean_l2, 1)
    eidx = np.arange(e)
    for h, j in hsteps.items():
        tag = f"{h:g}s"
        be = err[eidx, best, j]
        out[f"oracle{k}_l2_{tag}"] = (np.where(valid[:, j], be, 0.0), vf[:, j])
        out[f"oracle{k}_hit_{tag}"] = (((be < hit_m) & valid[:, j]).astype(np.float64), vf[:, j])
    # AV2: last valid step per event
    has = nvalid > 0
    last = np.where(has, f - 1 - np.argmax(valid[:, ::-1], 1), 0)
    fde = err[eidx[:, None], np.arange(k)[None], last[:, None]]  # (E, k)
    fde = np.where(exists, fde, np.inf)
    jb = np.argmin(fde, 1)
    min_fde = np.where(has, fde[eidx, jb], 0.0)
    ade = np.where(has, errk[eidx, jb].sum(-1) / np.maximum(nvalid, 1), 0.0)
    pk = np.where(exists, prob[:, :k], 0.0)
    psum = pk.sum(1, keepdims=True)
    pk = np.where(psum > 0, pk / np.where(psum > 0, psum, 1), 1.0 / k)
    den = has.astype(np.float64)
    out[f"min_ade{k}"] = (ade, den)
    out[f"min_fde{k}"] = (min_fde, den)
    out[f"miss_rate{k}"] = (((min_fde > miss_m) & has).astype(np.float64), den)
    out[f"brier_min_fde{k}"] = (np.where(has, min_fde + (1.0 - pk[eidx, jb]) ** 2, 0.0), den)
    if sigma is not None and rho is not None and np.isfinite(np.asarray(sigma)[:, 0]).any():
        sig = np.asarray(sigma, np.float64)
        r = np.asarray(rho, np.float64)
        ok_m = np.isfinite(sig).all((-1, -2)) & np.isfinite(pred).all((-1, -2))  # (E, K)
        pm = np.where(ok_m, prob, 0.0)
        pm = pm / np.where(pm.sum(1, keepdims=True) > 0, pm.sum(1, keepdims=True), 1.0)
        d = np.nan_to_num(gt[:, None] - pred)
        nll = bivariate_nll(d, np.where(np.isfinite(sig), sig, 1.0), np.nan_to_num(r))  # (E, K, F)
        ll_mode = -(np.where(valid[:, None], nll, 0.0)).sum(-1)  # (E, K)
        with np.errstate(divide="ignore"):
            logw = np.where(pm > 0, np.log(pm), -np.inf) + ll_mode
        mx = logw.max(1)
        lse = mx + np.log(np.exp(logw - mx[:, None]).sum(1))
        ok_e = ok_m.any(1) & has
        out["nll"] = (np.where(ok_e, -lse, 0.0), np.where(ok_e, nvalid, 0.0))
    if outside is not None:
        o = np.asarray(outside, bool) & valid
        out["outside_share"] = (o.sum(1).astype(np.float64), nvalid)
    return out


def _finish(name: str, num: Any, den: Any) -> Any:
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.asarray(num, np.float64) / np.asarray(den, np.float64)
    return np.sqrt(v) if name == "rmse" else v


def summarize(
    comps: dict[str, tuple[np.ndarray, np.ndarray]], intersections: np.ndarray, *, maneuvers: np.ndarray | None = None,
    n_boot: int = 1000, seed: int = 0, level: float = 0.95, groups: dict[str, np.ndarray] | None = None,
) -> dict[str, Any]:
    """Point values and bootstrap intervals.

    The bootstrap resamples *intersections* with replacement (``n_boot`` times, seeded); each replicate's metric is
    the ratio of the summed per-event terms of the drawn intersections, with their multiplicity. Returns
    ``{"n_events", "n_intersections", "metrics": {name: {"value", "lo", "hi"}}, "by_maneuver": {m: {...}}}``;
    each entry ``name: labels (E,)`` of ``groups`` adds ``"by_<name>": {label: {...}}`` the same way (e.g.
    ``difficulty``: the bins of ``rotr_model.difficulty``).
    """
    intersections = np.asarray(intersections).astype(str)

    def one(mask: np.ndarray) -> dict[str, Any]:
        codes, inv = np.unique(intersections[mask], return_inverse=True)
        n_i = len(codes)
        res: dict[str, Any] = {"n_events": int(mask.sum()), "n_intersections": int(n_i), "metrics": {}}
        if n_i == 0:
            return res
        rng = np.random.default_rng(seed)
        w = rng.multinomial(n_i, np.full(n_i, 1.0 / n_i), size=n_boot).astype(np.float64)  # (B, I)
        for name, (num, den) in comps.items():
            sn = np.bincount(inv, weights=num[mask], minlength=n_i)
            sd = np.bincount(inv, weights=den[mask], minlength=n_i)
            value = _finish(name, sn.sum(), sd.sum())
            boot = _finish(name, w @ sn, w @ sd)
            boot = boot[np.isfinite(boot)]
            a = (1 - level) / 2
            lo, hi = (np.quantile(boot, [a, 1 - a]) if len(boot) else (np.nan, np.nan))
            res["metrics"][name] = {"value": float(value), "lo": float(lo), "hi": float(hi)}
        return res

    out = one(np.ones(len(intersections), bool))
    if maneuvers is not None:
        man = np.asarray(maneuvers).astype(str)
        out["by_maneuver"] = {m: one(man == m) for m in sorted(set(man.tolist()))}
    for gname, labels in (groups or {}).items():
        lab = np.asarray(labels).astype(str)
        out[f"by_{gname}"] = {g: one(lab == g) for g in sorted(set(lab.tolist()))}
    return out


def resampling_units(intersections: Any, fallback: Any) -> np.ndarray:
    """The bootstrap's resampling unit per event: its intersection id, or where it has none (empty / None) the
    ``fallback`` id (the scene: its log id), so events without an intersection are resampled by scene (events of
    one scene are correlated as those of one intersection are). Fallback ids are prefixed ``scene:``."""
    inter = np.asarray([("" if x is None else str(x)) for x in intersections], dtype=object)
    fb = np.asarray([f"scene:{x}" for x in fallback], dtype=object)
    return np.where(inter == "", fb, inter).astype(str)


def format_value(m: dict[str, float], digits: int = 2) -> str:
    """``value [lo, hi]`` of one summarised metric."""
    if not np.isfinite(m.get("value", np.nan)):
        return "–"
    return f"{m['value']:.{digits}f} [{m['lo']:.{digits}f}, {m['hi']:.{digits}f}]"


TABLE2_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("l2_1s", "L2 1s (m)", 2), ("l2_2s", "L2 2s (m)", 2), ("l2_5s", "L2 5s (m)", 2),
    ("hit_1s", "HR 1s", 2), ("hit_2s", "HR 2s", 2), ("hit_5s", "HR 5s", 2), ("rmse", "RMSE (m)", 2),
    ("outside_share", "outside grid", 3),
)


def table2(rows: list[tuple[str, dict[str, Any]]], *, oracle_k: int | None = None) -> str:
    """The paper's Table 2 layout (L2 and hit rate at 1/2/5 s) as Markdown, one row per method, with 95 %
    bootstrap intervals. ``rows`` = [(method name, summarize() output)]. With ``oracle_k`` the method's oracle
    top-k columns are used where present (the paper's "top-k" rows)."""
    head = "| method | " + " | ".join(c[1] for c in TABLE2_COLUMNS) + " | events |"
    sep = "|---|" + "---|" * (len(TABLE2_COLUMNS) + 1)
    lines = [head, sep]
    for name, summ in rows:
        mets = summ.get("metrics", {})
        cells = []
        for key, _, dg in TABLE2_COLUMNS:
            k2 = key
            if oracle_k and key.startswith(("l2_", "hit_")) and f"oracle{oracle_k}_{key}" in mets:
                k2 = f"oracle{oracle_k}_{key}"
            cells.append(format_value(mets[k2], dg) if k2 in mets else "–")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {summ.get('n_events', 0)} |")
    return "\n".join(lines)


def mode_usage(mean_prob: Any, *, carry: float = 0.05, need: int = 3) -> dict[str, Any]:
    """Mode usage of a multi-modal model: ``mean_prob`` (K,) = mean over events of each mode's probability
    (the GMM-CVAE's prior p(z|X)). Returns the shares, how many modes carry at least ``carry`` (5 %), and
    ``collapsed`` when fewer than ``need`` (3) do."""
    p = np.asarray(mean_prob, np.float64)
    p = p / p.sum() if p.sum() > 0 else p
    n = int((p >= carry).sum())
    return {"mean_prob": [float(x) for x in p], "modes_carrying": n, "carry_threshold": carry,
            "collapsed": bool(n < need)}


def paired_difference(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray], intersections: np.ndarray, *,
    n_boot: int = 1000, seed: int = 0, level: float = 0.95,
) -> dict[str, float]:
    """Paired bootstrap over intersections of one metric of two methods on the *same* events.

    ``a`` and ``b`` are the ``(num, den)`` per-event terms of the metric (``components``) for methods A and B,
    in the same event order. Every replicate draws intersections with replacement once and evaluates both
    methods on that draw, so the interval of the difference ``A − B`` (and of the ratio ``A / B``) accounts for
    their correlation. Returns value, lo, hi of the difference and of the ratio, and the share of replicates
    with A < B."""
    inter = np.asarray(intersections).astype(str)
    codes, inv = np.unique(inter, return_inverse=True)
    n_i = len(codes)
    rng = np.random.default_rng(seed)
    w = rng.multinomial(n_i, np.full(n_i, 1.0 / n_i), size=n_boot).astype(np.float64)
    na, da = (np.bincount(inv, weights=np.asarray(x, np.float64), minlength=n_i) for x in a)
    nb, db = (np.bincount(inv, weights=np.asarray(x, np.float64), minlength=n_i) for x in b)
    with np.errstate(invalid="ignore", divide="ignore"):
        va, vb = na.sum() / da.sum(), nb.sum() / db.sum()
        ba, bb = (w @ na) / (w @ da), (w @ nb) / (w @ db)
    ok = np.isfinite(ba) & np.isfinite(bb) & (bb != 0)
    diff, ratio = (ba - bb)[ok], (ba / np.where(bb == 0, np.nan, bb))[ok]
    q = [(1 - level) / 2, 1 - (1 - level) / 2]
    dlo, dhi = np.quantile(diff, q) if len(diff) else (np.nan, np.nan)
    rlo, rhi = np.quantile(ratio, q) if len(ratio) else (np.nan, np.nan)
    return {"value_a": float(va), "value_b": float(vb), "diff": float(va - vb), "diff_lo": float(dlo),
            "diff_hi": float(dhi),
            "ratio": float(va / vb) if vb else float("nan"), "ratio_lo": float(rlo), "ratio_hi": float(rhi),
            "p_a_lower": float(np.mean(diff < 0)) if len(diff) else float("nan"), "n_boot": int(n_boot)}

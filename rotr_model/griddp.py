"""The exact DP of :mod:`rotr_model.gridmap` (its module docstring gives the score and the method): the numpy
and torch array backends, the feasible greedy bound, the exact pruning box and :func:`best_trajectory`."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

NEG_INF = float("-inf")


# ------------------------------------------------------------------------------------------- backends
class _Numpy:
    name = "numpy"

    def __init__(self, dtype: Any) -> None:
        self.dtype = dtype

    def full(self, shape: tuple[int, ...], value: float) -> np.ndarray:
        return np.full(shape, value, dtype=self.dtype)

    def arange(self, lo: int, hi: int) -> np.ndarray:
        return np.arange(lo, hi, dtype=self.dtype)

    def asarray(self, x: Any) -> np.ndarray:
        return np.asarray(x, dtype=self.dtype)

    def where(self, cond: Any, a: Any, b: Any) -> np.ndarray:
        return np.where(cond, a, b)

    def argmax_flat(self, x: np.ndarray) -> tuple[int, float]:
        k = int(np.argmax(x))
        return k, float(x.reshape(-1)[k])

    def item(self, x: Any) -> Any:
        return x.item() if hasattr(x, "item") else x

    def copy(self, x: np.ndarray) -> np.ndarray:
        return x.copy()

    def abs_max_le(self, a: Any, b: Any, d: float) -> Any:
        return np.maximum(np.abs(a), np.abs(b)) <= d

    def max_into(self, dst: np.ndarray, src: np.ndarray, pen: float) -> None:
        """dst = max(dst, src − pen), in place (dst may be a view); one scratch buffer, no temporaries."""
        if pen:
            scratch = self._scratch(src.shape)
            np.subtract(src, self.dtype.type(pen), out=scratch)
            src = scratch
        np.maximum(dst, src, out=dst)

    def _scratch(self, shape: tuple[int, ...]) -> np.ndarray:
        n = int(np.prod(shape))
        buf = getattr(self, "_buf", None)
        if buf is None or buf.size < n:
            buf = self._buf = np.empty(n, dtype=self.dtype)
        return buf[:n].reshape(shape)

    def to_numpy(self, x: Any) -> np.ndarray:
        return np.asarray(x, dtype=np.float64)


class _Torch:
    name = "torch"

    def __init__(self, dtype: Any, device: Any) -> None:
        import torch  # local: torch is optional here (the numpy backend runs without it)

        self.torch = torch
        self.dtype = dtype
        self.device = device

    def full(self, shape: tuple[int, ...], value: float) -> Any:
        return self.torch.full(shape, value, dtype=self.dtype, device=self.device)

    def arange(self, lo: int, hi: int) -> Any:
        return self.torch.arange(lo, hi, dtype=self.dtype, device=self.device)

    def asarray(self, x: Any) -> Any:
        return self.torch.as_tensor(x, dtype=self.dtype, device=self.device)

    def where(self, cond: Any, a: Any, b: Any) -> Any:
        t = self.torch
        return t.where(cond, t.as_tensor(a, dtype=self.dtype, device=self.device),
                       t.as_tensor(b, dtype=self.dtype, device=self.device))

    def argmax_flat(self, x: Any) -> tuple[int, float]:
        k = int(self.torch.argmax(x.reshape(-1)).item())
        return k, float(x.reshape(-1)[k].item())

    def item(self, x: Any) -> Any:
        return x.item() if hasattr(x, "item") else x

    def copy(self, x: Any) -> Any:
        return x.clone()

    def abs_max_le(self, a: Any, b: Any, d: float) -> Any:
        return self.torch.maximum(a.abs(), b.abs()) <= d

    def max_into(self, dst: Any, src: Any, pen: float) -> None:
        """dst = max(dst, src − pen), in place (dst may be a view)."""
        self.torch.maximum(dst, src - pen if pen else src, out=dst)

    def to_numpy(self, x: Any) -> np.ndarray:
        return x.detach().double().cpu().numpy()


def backend_for(logp: Any, backend: str) -> tuple[Any, Any]:
    """The array backend (``numpy`` / ``torch``) for ``logp``, and ``logp`` as that backend's array."""
    if backend == "numpy":
        arr = np.asarray(logp)
        if arr.dtype not in (np.float32, np.float64):
            arr = arr.astype(np.float64)
        return _Numpy(np.dtype(arr.dtype)), arr
    if backend == "torch":
        import torch  # local: torch is optional here (the numpy backend runs without it)

        t = logp if isinstance(logp, torch.Tensor) else torch.as_tensor(np.asarray(logp))
        if not t.is_floating_point():
            t = t.double()
        return _Torch(t.dtype, t.device), t
    raise ValueError(f"unknown backend {backend!r}: use 'numpy' or 'torch'")


# ------------------------------------------------------------------------------------------- the DP
def _shift_rows(dst: Any, src: Any, shifts: list[int], axis_u: int, g: int, neg: float) -> None:
    """dst[..., u_i, ..., q, ...] = src[..., u_i, ..., q − shift_i, ...] along the position axis paired with
    velocity axis ``axis_u`` (0 → rows, 1 → cols); −inf where q − shift_i leaves the grid."""
    for i, s in enumerate(shifts):
        if axis_u == 0:
            d, sv = dst[i], src[i]  # (Uc, G, G): rows are axis 1
            if s >= g or s <= -g:
                d[...] = neg
            elif s >= 0:
                d[:, s:, :] = sv[:, : g - s, :]
                d[:, :s, :] = neg
            else:
                d[:, : g + s, :] = sv[:, -s:, :]
                d[:, g + s:, :] = neg
        else:
            d, sv = dst[:, i], src[:, i]  # (Ur, G, G): cols are axis 2
            if s >= g or s <= -g:
                d[...] = neg
            elif s >= 0:
                d[:, :, s:] = sv[:, :, : g - s]
                d[:, :, :s] = neg
            else:
                d[:, :, : g + s] = sv[:, :, -s:]
                d[:, :, g + s:] = neg


def _window(v0: float, t: int, d: int, g: int) -> tuple[int, int]:
    """Integer velocity range [lo, hi] (inclusive) that can hold u_t = ξ_t − ξ_{t−1}, per axis."""
    lo = max(math.floor(v0 - t * d) - 1, -(g - 1))
    hi = min(math.ceil(v0 + t * d) + 1, g - 1)
    return lo, max(hi, lo)


def greedy_trajectory(logp: np.ndarray, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5
                      ) -> tuple[np.ndarray, float]:
    """A feasible (not optimal) trajectory: each step takes the best cell of its allowed box given the previous
    steps. Its score is a lower bound on the optimum (−inf if the greedy path runs out of the grid)."""
    logp = np.asarray(logp, dtype=np.float64)
    t_steps, g, _ = logp.shape
    prev2 = np.asarray(xi0, np.float64) - np.asarray(v0, np.float64)
    prev = np.asarray(xi0, np.float64)
    traj = np.full((t_steps, 2), -1, np.int64)
    s = 0.0
    for t in range(t_steps):
        v = 2 * prev - prev2
        r0, r1 = max(0, math.ceil(v[0] - max_dev)), min(g - 1, math.floor(v[0] + max_dev))
        c0, c1 = max(0, math.ceil(v[1] - max_dev)), min(g - 1, math.floor(v[1] + max_dev))
        if r1 < r0 or c1 < c0:
            return traj, NEG_INF
        rr = np.arange(r0, r1 + 1)[:, None] - v[0]
        cc = np.arange(c0, c1 + 1)[None, :] - v[1]
        val = logp[t, r0: r1 + 1, c0: c1 + 1] - lam * (rr * rr + cc * cc)
        k = int(np.argmax(val))
        if not np.isfinite(val.reshape(-1)[k]):
            return traj, NEG_INF
        traj[t] = (r0 + k // val.shape[1], c0 + k % val.shape[1])
        s += float(val.reshape(-1)[k])
        prev2, prev = prev, traj[t].astype(np.float64)
    return traj, s


def support_box(logp: np.ndarray, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5
                ) -> tuple[int, int, int, int] | None:
    """Exact pruning box (r0, r1, c0, c1) (inclusive) holding every cell that can lie on an optimal trajectory,
    or None when nothing can be pruned.

    With L the score of any feasible trajectory (``greedy_trajectory``) and m_t = max log P_t, an optimal ξ has
    s(ξ) ≥ L and penalties ≥ 0, so log P_t(ξ_t) ≥ L − Σ_{t'≠t} m_{t'} for every t: cells below that threshold at
    their step are never used. The box is the bounding box of the remaining cells over all steps."""
    lpn = np.asarray(logp, dtype=np.float64)
    t_steps, g, _ = lpn.shape
    mx = lpn.reshape(t_steps, -1).max(1)
    if not np.isfinite(mx).all():
        return None
    _, low = greedy_trajectory(lpn, xi0, v0, lam=lam, max_dev=max_dev)
    if not math.isfinite(low):
        return None
    thr = low - (mx.sum() - mx)  # (T,)
    keep = (lpn >= thr[:, None, None] - 1e-6 * (1.0 + abs(low))).any(0)  # tolerance for float32 round-off
    rows, cols = np.flatnonzero(keep.any(1)), np.flatnonzero(keep.any(0))
    if not len(rows):
        return None
    box = (int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1]))
    if box == (0, g - 1, 0, g - 1):
        return None
    return box


def best_trajectory(
    logp: Any, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5, backend: str = "numpy",
    prune: bool = True,
) -> tuple[np.ndarray, float]:
    """Exact max-sum DP. ``logp`` (T, G, G) per-step log-probabilities (−inf allowed), ``xi0`` (2,) and ``v0``
    (2,) the t0 position and per-step displacement in continuous (row, col) cell coordinates.

    ``prune`` (default): run the DP on the ``support_box`` crop of the grid — still exact (cells outside the box
    cannot be on an optimal trajectory), and much cheaper for peaked grid maps of a trained model.

    Returns ``(trajectory (T, 2) int64 (row, col), score)``; score is −inf (and the trajectory all −1) when no
    trajectory is feasible.
    """
    if prune:
        cropped = _best_in_support_box(logp, xi0, v0, lam=lam, max_dev=max_dev, backend=backend)
        if cropped is not None:
            return cropped
    xp, lp = backend_for(logp, backend)
    t_steps, g, g2 = lp.shape
    assert g == g2, "grid must be square"
    xi0 = np.asarray(xi0, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    d = int(max_dev)
    neg = NEG_INF
    pos = xp.arange(0, g)
    # Step 1: ξ_1 within D of ξ_0 + v0.
    dr = pos[:, None] - float(xi0[0] + v0[0])
    dc = pos[None, :] - float(xi0[1] + v0[1])
    ok1 = xp.abs_max_le(dr, dc, d)
    m1 = xp.where(ok1, lp[0] - lam * (dr * dr + dc * dc), neg)
    if t_steps == 1:
        k, best = xp.argmax_flat(m1)
        if best == neg:
            return np.full((1, 2), -1, np.int64), neg
        return np.array([[k // g, k % g]], np.int64), best
    m, lo_r, lo_c = _second_step(xp, lp, m1, xi0, v0, d, lam)
    windows = [(lo_r, lo_c)]  # velocity-window origins of the states of steps 2.., for backtracking
    states = [m]  # kept for backtracking, which re-derives the arg-max of one state per step (cheap)
    for t in range(2, t_steps):
        m, lo_r, lo_c = _next_step(xp, m, lp[t], lo_r, lo_c, v0, t, d, lam)
        states.append(m)
        windows.append((lo_r, lo_c))
    k, best = xp.argmax_flat(m)
    if best == neg:
        return np.full((t_steps, 2), -1, np.int64), neg
    return _backtrack(xp, states, windows, k, d, lam), best


def _best_in_support_box(logp: Any, xi0: np.ndarray, v0: np.ndarray, *, lam: float, max_dev: int, backend: str
                         ) -> tuple[np.ndarray, float] | None:
    """:func:`best_trajectory` on the :func:`support_box` crop of the grid (grown to a square); None when there
    is nothing to crop."""
    xp0, lp0 = backend_for(logp, backend)
    box = support_box(xp0.to_numpy(lp0), xi0, v0, lam=lam, max_dev=max_dev)
    if box is None:
        return None
    r0, r1, c0, c1 = box
    if r1 - r0 != c1 - c0:  # the DP wants a square grid: grow the shorter side (within the grid)
        g = lp0.shape[1]
        side = max(r1 - r0, c1 - c0) + 1
        r0, c0 = min(r0, g - side), min(c0, g - side)
        r1, c1 = r0 + side - 1, c0 + side - 1
    off = np.array([r0, c0], np.float64)
    traj, sc = best_trajectory(lp0[:, r0: r1 + 1, c0: c1 + 1], np.asarray(xi0, np.float64) - off, v0,
                               lam=lam, max_dev=max_dev, backend=backend, prune=False)
    if math.isfinite(sc):
        return traj + off.astype(np.int64), sc
    return traj, sc


def _second_step(xp: Any, lp: Any, m1: Any, xi0: np.ndarray, v0: np.ndarray, d: int, lam: float
                 ) -> tuple[Any, int, int]:
    """The DP state of step 2, (u = ξ_2 − ξ_1, q = ξ_2), and its velocity-window origin; a_2 = u − (ξ_1 − ξ_0)
    is continuous because ξ_0 is."""
    g = lp.shape[1]
    neg = NEG_INF
    pos = xp.arange(0, g)
    lo_r, hi_r = _window(v0[0], 2, d, g)
    lo_c, hi_c = _window(v0[1], 2, d, g)
    ur = xp.arange(lo_r, hi_r + 1)
    uc = xp.arange(lo_c, hi_c + 1)
    # A(u, p) for p = ξ_1: a = u − (p − ξ_0)
    ar = ur[:, None, None, None] - (pos[None, None, :, None] - float(xi0[0]))
    ac = uc[None, :, None, None] - (pos[None, None, None, :] - float(xi0[1]))
    ok2 = xp.abs_max_le(ar, ac, d)
    a_up = xp.where(ok2, m1[None, None] - lam * (ar * ar + ac * ac), neg)
    tmp = xp.full(a_up.shape, neg)
    _shift_rows(tmp, a_up, list(range(lo_r, hi_r + 1)), 0, g, neg)
    m = xp.full(a_up.shape, neg)
    _shift_rows(m, tmp, list(range(lo_c, hi_c + 1)), 1, g, neg)
    return m + lp[1][None, None], lo_r, lo_c


def _next_step(xp: Any, m: Any, lp_t: Any, plo_r: int, plo_c: int, v0: np.ndarray, t: int, d: int, lam: float
               ) -> tuple[Any, int, int]:
    """The DP state of 0-based step ``t`` (>= 2) from the previous one ``m`` (window origin ``plo_r, plo_c``):
    the two axis-wise max-convolutions over the accelerations, the shift by each velocity, plus log P_t."""
    neg = NEG_INF
    g = lp_t.shape[0]
    lo_r, hi_r = _window(v0[0], t + 1, d, g)
    lo_c, hi_c = _window(v0[1], t + 1, d, g)
    nr, nc = hi_r - lo_r + 1, hi_c - lo_c + 1
    pr, pc = m.shape[0], m.shape[1]
    # pass 1 (row velocity): n1[u_r, u_c_prev, p] = max_a m[u_r − a, u_c_prev, p] − λa²
    n1 = xp.full((nr, pc, g, g), neg)
    for a in range(-d, d + 1):
        # destination index i (u = lo_r + i) reads source index i + off, off = (lo_r − plo_r) − a
        off = lo_r - plo_r - a
        i0, i1 = max(0, -off), min(nr, pr - off)
        if i1 > i0:
            xp.max_into(n1[i0:i1], m[i0 + off: i1 + off], lam * a * a)
    # pass 2 (col velocity): n2[u_r, u_c, p] = max_a n1[u_r, u_c − a, p] − λa²
    n2 = xp.full((nr, nc, g, g), neg)
    for a in range(-d, d + 1):
        off = lo_c - plo_c - a
        i0, i1 = max(0, -off), min(nc, pc - off)
        if i1 > i0:
            xp.max_into(n2[:, i0:i1], n1[:, i0 + off: i1 + off], lam * a * a)
    del n1
    tmp = xp.full(n2.shape, neg)
    _shift_rows(tmp, n2, list(range(lo_r, hi_r + 1)), 0, g, neg)
    m = n2  # reuse the buffer
    _shift_rows(m, tmp, list(range(lo_c, hi_c + 1)), 1, g, neg)
    del tmp
    m += lp_t[None, None]
    return m, lo_r, lo_c


def _backtrack(xp: Any, states: list[Any], windows: list[tuple[int, int]], k: int, d: int, lam: float
               ) -> np.ndarray:
    """The trajectory (T, 2) int64 ending in flat index ``k`` of the last state, by re-deriving the arg-max of
    one state per step over its (2D+1)² predecessors."""
    t_steps = len(states) + 1
    m = states[-1]
    nc, g = m.shape[1], m.shape[2]
    iu_r, rem = divmod(k, nc * g * g)
    iu_c, rem = divmod(rem, g * g)
    qr, qc = divmod(rem, g)
    traj = np.zeros((t_steps, 2), np.int64)
    traj[t_steps - 1] = (qr, qc)
    acc = np.arange(-d, d + 1)
    pen2 = lam * (acc[:, None] ** 2 + acc[None, :] ** 2)
    for t in range(t_steps - 1, 1, -1):  # 0-based step t, state (u_t, q_t) in window windows[t − 1]
        wr, wc = windows[t - 1]
        ur_v, uc_v = wr + iu_r, wc + iu_c
        p_r, p_c = qr - ur_v, qc - uc_v  # ξ_{t−1}
        pwr, pwc = windows[t - 2]
        prev = states[t - 2]
        # candidates u_prev = u − a for the (2D+1)² accelerations; outside the previous window → −inf
        ir = ur_v - acc - pwr
        ic = uc_v - acc - pwc
        okr = (ir >= 0) & (ir < prev.shape[0])
        okc = (ic >= 0) & (ic < prev.shape[1])
        vals = np.full((len(acc), len(acc)), NEG_INF)
        sub = xp.to_numpy(prev[:, :, p_r, p_c])
        vals[np.ix_(okr, okc)] = sub[np.ix_(ir[okr], ic[okc])] - pen2[np.ix_(okr, okc)]
        j = int(np.argmax(vals))
        iu_r, iu_c = int(ir[j // len(acc)]), int(ic[j % len(acc)])
        qr, qc = p_r, p_c
        traj[t - 1] = (qr, qc)
    wr, wc = windows[0]
    traj[0] = (qr - (wr + iu_r), qc - (wc + iu_c))
    return traj

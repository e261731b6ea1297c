"""Occupancy-grid geometry and trajectory extraction from grid maps (Hong et al. 2019, §3.3.3).

Score of a trajectory ξ = (ξ_1 … ξ_T) of cells, given per-step log-probabilities ``log P_t`` (T, G, G):

    s(ξ) = Σ_t log P_t(ξ_t) − λ · Σ_t φ(ξ_t, ξ_{t−1}),
    φ(ξ_t, ξ_{t−1}) = ‖ξ_t − v(ξ_{t−1})‖²  if ‖ξ_t − v(ξ_{t−1})‖_∞ ≤ D (default 5 cells), else +∞,
    v(ξ_{t−1}) = ξ_{t−1} + (ξ_{t−1} − ξ_{t−2})   (the constant-velocity successor),

with ξ_0 the target's observed position at t0 and ξ_0 − ξ_{−1} its observed velocity at t0 (both continuous,
in cell units, so step 1's successor is ξ_0 + v0 and step 2's is 2ξ_1 − ξ_0). Default λ = 0.1.

Because v depends on the two previous states the chain is second order. The DP state at step t is the pair
(ξ_{t−1}, ξ_t), written as (position q = ξ_t, velocity u = ξ_t − ξ_{t−1}); the transition to step t+1 is an
acceleration a = u' − u with ‖a‖_∞ ≤ D, whose penalty λ‖a‖² and box constraint are *separable* in the two
axes. One DP step is therefore

1. a max-convolution of M_t over the velocity axes with the kernel −λa² on [−D, D] — done axis by axis, 2(2D+1)
   vectorized in-place passes instead of (2D+1)² (the state tensors are kept, and backtracking re-derives the
   arg-max of the one chosen state per step over its (2D+1)² predecessors), and
2. a shift of every velocity slice by its own velocity (q' = p + u'), plus ``log P_{t+1}``.

Only reachable velocities are stored: u_t lies in [v0 − tD, v0 + tD] per axis, so the state tensor at step t is
(10t+1)² × G × G (at most 51² × 64² ≈ 10.6 M entries at T = 5, D = 5). The solution is exact (tested against
brute-force enumeration). There is no Python loop over cells: the loops run over the 2D+1 accelerations and the
≤ 10T+1 velocity values of one axis.

N-best diverse trajectories (iterative masking): after each trajectory is found, the cells within ∞-norm
distance 3 of its steps 2–3 and within 5 of its steps 4–5 are masked (log P = −∞) at those steps; step 1 is
unconstrained. Every later trajectory therefore differs from every earlier one by more than 3 cells at step 2
(and 3) and by more than 5 cells at steps 4–5, which implies the paper's diversity rule
‖diag([0, 1/3, 1/3, 1/5, 1/5]) (ξ − ξ')‖_∞ > 1 over per-step cell differences (the masking is stricter: it
requires the separation at *every* masked step, the norm at *one*). Trajectory weights are the softmax of the
scores of the returned set. Fewer than N trajectories come back when the masks leave no feasible path. With the
pruned decoder the N passes share one decoder state: the padded map (masked in place) and the beams of the steps
before the first masked one, which the masks cannot change (with the default radii, step 1's).

Two backends share one implementation: numpy (``backend="numpy"``) and torch (``backend="torch"``, any
device).

Cell convention: the same as the raster pixels (``rotr_data.raster.spec``), with ``grid_cells`` cells over
``extent_m`` and the grid centre shifted ``forward_offset_m`` along raster +x. Cell (r, c) — row r grows
downwards (−y), column c to the right (+x) — has its centre at continuous cell coordinates exactly (r, c).
A flat cell index is ``r * G + c`` (as in ``future_cell``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rotr_data.raster.spec import pixel_to_world, world_to_pixel
from rotr_model.griddp import NEG_INF, backend_for, best_trajectory


# ------------------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class GridGeometry:
    """The occupancy grid: ``cells`` × ``cells`` over ``extent_m``, centre at raster (forward_offset_m, 0)."""

    cells: int = 64
    extent_m: float = 50.0
    forward_offset_m: float = 0.0

    @property
    def cell_m(self) -> float:
        return self.extent_m / self.cells

    def _centred(self, xy: np.ndarray) -> np.ndarray:
        """Raster-frame points (..., 2) m -> the frame whose origin is the grid's centre (float64)."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([xy[..., 0] - self.forward_offset_m, xy[..., 1]], -1)

    def xy_to_rc(self, xy: np.ndarray) -> np.ndarray:
        """Raster-frame points (..., 2) m -> continuous cell coordinates (..., 2) (row, col); centres at integers.

        The continuous form of the pixel convention (:func:`rotr_data.raster.spec.world_to_pixel` is its floor
        with the cell's corner at integers): the same offsets, less the half cell to the centre."""
        xy = np.asarray(xy, dtype=np.float64)
        c = (xy[..., 0] - self.forward_offset_m + self.extent_m / 2) / self.cell_m - 0.5
        r = (self.extent_m / 2 - xy[..., 1]) / self.cell_m - 0.5
        return np.stack([r, c], -1)

    def vel_to_rc(self, vxy: np.ndarray, dt_s: float) -> np.ndarray:
        """Raster-frame velocity (..., 2) m/s -> displacement per step (..., 2) in (row, col) cells."""
        vxy = np.asarray(vxy, dtype=np.float64)
        return np.stack([-vxy[..., 1] * dt_s / self.cell_m, vxy[..., 0] * dt_s / self.cell_m], -1)

    def rc_to_xy(self, rc: np.ndarray) -> np.ndarray:
        """(row, col) cell coordinates (..., 2) -> raster-frame points (..., 2) m (cell centres for integers):
        :func:`rotr_data.raster.spec.pixel_to_world` with ``cells`` pixels, shifted by the forward offset."""
        rc = np.asarray(rc, dtype=np.float64)
        xy = pixel_to_world(rc[..., 0], rc[..., 1], self.extent_m, self.cells)
        xy[..., 0] = xy[..., 0] + self.forward_offset_m
        return xy

    def xy_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Raster-frame points (..., 2) m -> flat cell index int64 (...), −1 outside the grid: the containing
        pixel (:func:`rotr_data.raster.spec.world_to_pixel`) of a ``cells`` px raster centred on the grid."""
        row, col = world_to_pixel(self._centred(xy), self.extent_m, self.cells)
        rc = np.stack([row, col], -1)
        inside = ((rc >= 0) & (rc < self.cells)).all(-1)
        return np.where(inside, rc[..., 0] * self.cells + rc[..., 1], -1)


# ------------------------------------------------------------------------------ pruned (default) solver
class _PrunedDecoder:
    """The prefix-pruned forward search of :func:`pruned_best_trajectory` on one map, reusable across the passes of
    :func:`n_best_trajectories`.

    ``log P`` is kept in a copy padded by ``2D + 2`` cells of −inf on every side, so the candidate cells of one
    prefix are one contiguous window of it whatever the position (a window that would leave the padding lies
    wholly outside the grid: it is clamped to a window of the padding, all −inf) — no bounds tests per candidate.
    The beam after every step is kept; :meth:`mask` removes cells of one step and drops the beams of that step and
    later ones only, so a later pass resumes from the last beam the masks did not touch (with the default radii,
    step 1's).
    """

    def __init__(self, logp: Any, xi0: np.ndarray, v0: np.ndarray, *, lam: float, max_dev: int, beam: int,
                 backend: str = "numpy") -> None:
        if backend == "torch":
            import torch  # local: torch is optional here (the numpy backend runs without it)

            if isinstance(logp, torch.Tensor):
                logp = logp.detach().float().cpu().numpy()
        lp = np.asarray(logp)
        if lp.dtype not in (np.float32, np.float64):
            lp = lp.astype(np.float64)
        self.t_steps, self.g, _ = lp.shape
        self.xi0 = np.asarray(xi0, np.float64)
        self.v0 = np.asarray(v0, np.float64)
        self.lam, self.d, self.beam = float(lam), int(max_dev), int(beam)
        d, g = self.d, self.g
        self.pad = p = 2 * d + 2
        self.width = w = g + 2 * p
        self.padded = np.full((self.t_steps, w, w), NEG_INF, dtype=lp.dtype)
        self.padded[:, p: p + g, p: p + g] = lp
        self.flat = self.padded.reshape(self.t_steps, -1)
        # (T, W − s + 1, W − s + 1, s, s) views: the s × s window at each corner, for s = 2D+2 (step 2) and 2D+1
        self.windows = {s: np.lib.stride_tricks.sliding_window_view(self.padded, (s, s), axis=(1, 2))
                        for s in (2 * d + 1, 2 * d + 2)}
        ar, ac = (x.reshape(-1) for x in np.meshgrid(np.arange(-d, d + 1), np.arange(-d, d + 1), indexing="ij"))
        self.lut = (lam * (ar * ar + ac * ac)).astype(np.float64)  # penalty per integer acceleration
        self.states: list[tuple[np.ndarray, ...]] = []  # per step: (cells (B, 2), parents (B,), score (B,), prev)
        self._exp: dict[int, tuple[int, np.ndarray, np.ndarray, np.ndarray]] = {}  # by step: _expansion
        # candidate scores (B, s²) by window side s, reused every step: a fresh array of that size per step costs
        # page faults
        self._cand_buf: dict[int, np.ndarray] = {}

    def mask(self, t: int, r0: int, c0: int, radius: int) -> None:
        """log P_t = −inf on the cells within ∞-norm ``radius`` of (r0, c0); forget the beams of steps ≥ t."""
        p = self.pad
        self.padded[t, max(0, r0 - radius + p): max(0, r0 + radius + 1 + p),
                    max(0, c0 - radius + p): max(0, c0 + radius + 1 + p)] = NEG_INF
        del self.states[t:]
        for k in [k for k in self._exp if k > t]:  # their source states are gone
            del self._exp[k]

    def _first(self) -> tuple[np.ndarray, ...] | None:
        """Step 1: every cell within D of ξ0 + v0."""
        g, d = self.g, self.d
        c1 = self.xi0 + self.v0
        rr = np.arange(max(0, math.ceil(c1[0] - d)), min(g - 1, math.floor(c1[0] + d)) + 1)
        cc = np.arange(max(0, math.ceil(c1[1] - d)), min(g - 1, math.floor(c1[1] + d)) + 1)
        if not len(rr) or not len(cc):
            return None
        cur = np.stack(np.meshgrid(rr, cc, indexing="ij"), -1).reshape(-1, 2)
        off = cur - c1
        p = self.pad
        score = self.flat[0][(cur[:, 0] + p) * self.width + cur[:, 1] + p].astype(np.float64) \
            - self.lam * (off * off).sum(1)
        ok = np.isfinite(score)
        cur, score = cur[ok], score[ok]
        if not len(cur):
            return None
        return cur, np.zeros(len(cur), np.int64), score, np.broadcast_to(self.xi0, (len(cur), 2))

    def _expansion(self, t: int, state: tuple[np.ndarray, ...]) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """Where the prefixes of ``state`` (step t − 1, 0-based) go at step t: the window side s, the windows'
        corners (B,) rows and columns, and the penalties of the window cells ((B, s²), or (1, s²) when the same
        for all). It does not depend on log P, so it is kept as long as the state is (across the N-best passes)."""
        if t in self._exp:
            return self._exp[t]
        g, d, p = self.g, self.d, self.pad
        cells, _, _, prev = state
        pr, pc = 2.0 * cells[:, 0] - prev[:, 0], 2.0 * cells[:, 1] - prev[:, 1]  # constant-velocity successor
        if t == 1:
            # ξ_0 is continuous: integer cells within D of a continuous point are floor + [-D, D+1], with their
            # penalties computed directly (the same arithmetic as the lookup's, +inf outside the box)
            side = 2 * d + 2
            r_lo, c_lo = np.floor(pr).astype(np.int64) - d, np.floor(pc).astype(np.int64) - d
            e = np.arange(side)
            orr = (r_lo[:, None] + e[None]) - pr[:, None]  # (B, side)
            occ = (c_lo[:, None] + e[None]) - pc[:, None]
            orr3, occ3 = orr[:, :, None], occ[:, None, :]
            pen = np.where(np.maximum(np.abs(orr3), np.abs(occ3)) <= d, self.lam * (orr3 * orr3 + occ3 * occ3),
                           np.inf).reshape(len(pr), -1)
        else:
            side = 2 * d + 1
            r_lo, c_lo = pr.astype(np.int64) - d, pc.astype(np.int64) - d
            pen = self.lut[None]
        # a window wholly off the grid is clamped into the padding (all −inf, like the cells it stands for)
        r_lo = np.clip(r_lo, -p, g + p - side)
        c_lo = np.clip(c_lo, -p, g + p - side)
        self._exp[t] = side, r_lo, c_lo, pen
        return self._exp[t]

    def _step(self, t: int, state: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...] | None:
        """Expand the beam of step t − 1 (0-based) by one step: the ``beam`` best prefixes, one per DP state."""
        g, p, beam = self.g, self.pad, self.beam
        cells = state[0]
        cur_r, cur_c = cells[:, 0], cells[:, 1]
        score = state[2]
        b = len(score)
        side, r_lo, c_lo, pen = self._expansion(t, state)
        buf = self._cand_buf.get(side)
        if buf is None or buf.shape[0] < b:
            buf = self._cand_buf[side] = np.empty((max(b, beam), side * side))
        cand = np.subtract(score[:, None], pen, out=buf[:b])  # (score − penalty) + log P, in that order
        cand += self.windows[side][t, r_lo + p, c_lo + p].reshape(b, -1)
        top = self._top(cand, min(cand.size, 2 * beam), side)
        if not len(top):
            return None
        k = cand.shape[1]
        par, j = np.divmod(top, k)
        nr, nc = r_lo[par] + j // side, c_lo[par] + j % side
        nxt = nr * g + nc
        # one prefix per state (ξ_{t−1}, ξ_t): the best one (the first, in the score order)
        key = (cur_r[par] * g + cur_c[par]) * (g * g) + nxt
        order = np.argsort(key, kind="stable")
        sk = key[order]
        is_first = np.empty(len(sk), bool)
        is_first[0] = True
        np.not_equal(sk[1:], sk[:-1], out=is_first[1:])
        sel = np.sort(order[is_first])[:beam]
        par = par[sel]
        return np.stack([nr[sel], nc[sel]], -1), par, cand.reshape(-1)[top[sel]], cells[par]

    @staticmethod
    def _top(cand: np.ndarray, m: int, side: int) -> np.ndarray:
        """Flat indices of the m best finite candidates of ``cand`` (B, side²), best first; ties by index.

        A full selection over B·side² values is the costly part, so a threshold first: the m-th best value of a
        subset (the central block of every window, where the successors that keep the velocity lie) is a lower
        bound of the m-th best of all, and only the candidates at or above it are ranked."""
        flat = cand.reshape(-1)
        sel = None
        if m < flat.size:
            b = cand.shape[0]
            # a c × c block (at least 3 × 3) with about 2m values in all: a tighter bound than m values give,
            # at a small cost
            c = min(side, max(3, math.ceil(math.sqrt(2 * m / b))))
            c += (side - c) % 2  # centred
            lo = (side - c) // 2
            sub = cand.reshape(b, side, side)[:, lo: lo + c, lo: lo + c].reshape(-1)
            if sub.size >= m:
                thr = np.partition(sub, sub.size - m)[sub.size - m]
                if thr > NEG_INF:
                    sel = np.flatnonzero(flat >= thr)
        if sel is None:
            sel = np.flatnonzero(flat > NEG_INF)
        vals = flat[sel]
        if len(sel) > m:
            kth = np.partition(vals, len(vals) - m)[len(vals) - m]
            keep = vals >= kth
            if keep.sum() > m:  # ties at the m-th value: the first ones by index
                above = vals > kth
                keep = above | ((vals == kth) & (np.cumsum(vals == kth) <= m - int(above.sum())))
            sel, vals = sel[keep], vals[keep]
        return sel[np.argsort(-vals, kind="stable")]

    def best(self) -> tuple[np.ndarray, float]:
        """The best trajectory on the current (masked) map, resuming from the beams the masks left."""
        fail = (np.full((self.t_steps, 2), -1, np.int64), NEG_INF)
        if not self.states:
            first = self._first()
            if first is None:
                return fail
            self.states.append(first)
        for t in range(len(self.states), self.t_steps):
            nxt = self._step(t, self.states[-1])
            if nxt is None:
                return fail
            self.states.append(nxt)
        score = self.states[-1][2]
        k = int(np.argmax(score))
        best = float(score[k])
        traj = np.zeros((self.t_steps, 2), np.int64)
        for t in range(self.t_steps - 1, -1, -1):
            traj[t] = self.states[t][0][k]
            k = int(self.states[t][1][k])
        return traj, best


def pruned_best_trajectory(
    logp: Any, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5, beam: int = 512,
    backend: str = "numpy",
) -> tuple[np.ndarray, float]:
    """Best trajectory by prefix pruning with lookup tables (the default decoder; ``best_trajectory`` is exact).

    As in the paper: the DP runs forward over partial trajectories (prefixes), and after each step only the
    ``beam`` best prefixes, by their score so far, are kept, one per DP state (ξ_{t−1}, ξ_t) (the best prefix
    into a state dominates every other one into it, so merging is exact; only the pruning can lose the
    optimum). Expanding a prefix tries the (2D+1)² accelerations a; from step 3 on every position is an
    integer cell, so the penalties λ‖a‖² come from one lookup table and each step is a gather of
    ``beam × (2D+1)²`` log-probabilities (one window of a −inf-padded copy of the map per prefix). Of those the
    2·``beam`` best are ranked (ties by candidate order), then merged per state. Steps 1–2 use the continuous
    ξ_0 and v_0 directly. Cost O(T · beam · (2D+1)²) instead of the exact DP's O(T · G² · (10T+1)²);
    ``bench/bench_dp.py`` measures speed and agreement with the exact solver on a trained model's maps.

    With ``backend="torch"`` a tensor ``logp`` (any device) is decoded on the CPU in float32.

    Returns ``(trajectory (T, 2) int64 (row, col), score)``; −inf (all −1) if no prefix survives.
    """
    return _PrunedDecoder(logp, xi0, v0, lam=lam, max_dev=max_dev, beam=beam, backend=backend).best()


def trajectory_score(
    logp: np.ndarray, traj: np.ndarray, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5,
) -> float:
    """Reference score s(ξ) of one trajectory (T, 2) (row, col) int; −inf if infeasible. Plain numpy."""
    logp = np.asarray(logp, dtype=np.float64)
    traj = np.asarray(traj, dtype=np.float64)
    prev2 = np.asarray(xi0, np.float64) - np.asarray(v0, np.float64)
    prev = np.asarray(xi0, np.float64)
    s = 0.0
    for t in range(len(traj)):
        off = traj[t] - (2 * prev - prev2)
        if np.abs(off).max() > max_dev:
            return NEG_INF
        s += logp[t, int(traj[t, 0]), int(traj[t, 1])] - lam * float(off @ off)
        prev2, prev = prev, traj[t]
    return s


def brute_force_best(
    logp: np.ndarray, xi0: np.ndarray, v0: np.ndarray, *, lam: float = 0.1, max_dev: int = 5,
) -> tuple[np.ndarray, float]:
    """Exhaustive search over all G^(2T) trajectories (small grids only); same scoring as the DP."""
    logp = np.asarray(logp, dtype=np.float64)
    t_steps, g, _ = logp.shape
    n = g * g
    idx = np.indices((n,) * t_steps).reshape(t_steps, -1).T  # (n^T, T) flat cells
    rc = np.stack([idx // g, idx % g], -1).astype(np.float64)  # (N, T, 2)
    prev2 = np.broadcast_to(np.asarray(xi0, np.float64) - np.asarray(v0, np.float64), (len(rc), 2))
    prev = np.broadcast_to(np.asarray(xi0, np.float64), (len(rc), 2))
    score = np.zeros(len(rc))
    for t in range(t_steps):
        off = rc[:, t] - (2 * prev - prev2)
        pen = np.where(np.abs(off).max(-1) > max_dev, np.inf, lam * (off ** 2).sum(-1))
        score += logp[t].reshape(-1)[idx[:, t]] - pen
        prev2, prev = prev, rc[:, t]
    k = int(np.argmax(score))
    if not np.isfinite(score[k]):
        return np.full((t_steps, 2), -1, np.int64), NEG_INF
    return rc[k].astype(np.int64), float(score[k])


DEFAULT_MASK_RADII: tuple[int | None, ...] = (None, 3, 3, 5, 5)
"""Masking radius (∞-norm, cells) per step after each trajectory; None = step unconstrained."""


def diversity_norm(a: np.ndarray, b: np.ndarray, radii: tuple[int | None, ...] = DEFAULT_MASK_RADII) -> float:
    """The paper's ‖diag([0, 1/3, 1/3, 1/5, 1/5]) (a − b)‖_∞ over per-step cell differences (T, 2)."""
    w = np.array([0.0 if r is None else 1.0 / r for r in _radii(radii, len(a))])
    return float(np.abs((np.asarray(a, float) - np.asarray(b, float)) * w[:, None]).max())


def _radii(radii: tuple[int | None, ...], t_steps: int) -> list[int | None]:
    """Per-step radii for T steps: the last radius repeats beyond the given ones."""
    out = list(radii[:t_steps])
    while len(out) < t_steps:
        out.append(radii[-1])
    return out


def n_best_trajectories(
    logp: Any, xi0: np.ndarray, v0: np.ndarray, *, n: int = 5, lam: float = 0.1, max_dev: int = 5,
    radii: tuple[int | None, ...] = DEFAULT_MASK_RADII, backend: str = "numpy", method: str = "pruned",
    beam: int = 512,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """N diverse trajectories by iterative masking (module docstring). ``method``: ``pruned`` (default,
    :func:`pruned_best_trajectory` with ``beam`` prefixes) or ``exact`` (:func:`best_trajectory`).

    Returns ``(trajectories (K, T, 2) int64 (row, col), scores (K,) float64, weights (K,) float64)`` with
    K ≤ n, best first; weights = softmax(scores).
    """
    if method not in ("pruned", "exact"):
        raise ValueError(f"unknown method {method!r}: use 'pruned' or 'exact'")
    if method == "pruned":
        # one decoder for all passes: it keeps the padded map and the beams of the steps no mask has touched
        dec = _PrunedDecoder(logp, xi0, v0, lam=lam, max_dev=max_dev, beam=beam, backend=backend)
        t_steps = dec.t_steps
    else:
        xp, lp = backend_for(logp, backend)
        lp = xp.copy(lp)
        t_steps = lp.shape[0]
    rad = _radii(radii, t_steps)
    trajs, scores = [], []
    for _ in range(n):
        if method == "pruned":
            traj, s = dec.best()
        else:
            traj, s = best_trajectory(lp, xi0, v0, lam=lam, max_dev=max_dev, backend=backend)
        if not math.isfinite(s):
            break
        trajs.append(traj)
        scores.append(s)
        for t, r in enumerate(rad):
            if r is None:
                continue
            r0, c0 = int(traj[t, 0]), int(traj[t, 1])
            if method == "pruned":
                dec.mask(t, r0, c0, r)
            else:
                lp[t, max(0, r0 - r): r0 + r + 1, max(0, c0 - r): c0 + r + 1] = NEG_INF
    if not trajs:
        return np.zeros((0, t_steps, 2), np.int64), np.zeros(0), np.zeros(0)
    sc = np.array(scores, dtype=np.float64)
    w = np.exp(sc - sc.max())
    return np.stack(trajs), sc, w / w.sum()


def log_softmax_grid(logits: np.ndarray) -> np.ndarray:
    """Per-step log-softmax over the G×G cells of logits (T, G, G) (numpy, float64)."""
    x = np.asarray(logits, dtype=np.float64)
    flat = x.reshape(x.shape[0], -1)
    mx = flat.max(1, keepdims=True)
    lse = mx + np.log(np.exp(flat - mx).sum(1, keepdims=True))
    return (flat - lse).reshape(x.shape)

"""The raster's traffic-light masks: per frame, the junction lane connections each nearby signal governs,
filled (``light_mask: polygon``) or drawn as centre strips (``strip``) in the signal's light code, in the
painter's order of ``RasterConfig.light_order`` (:mod:`rotr_data.raster.spec`, "Light masks")."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from rotr_data.canonical.containers import TrafficLightStates
from rotr_data.geometry.polyline import clip_polyline
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.sampling import sample_states
from rotr_data.raster.encode import _codes, _encode, _Encoded
from rotr_data.raster.maptiles import SHIFT
from rotr_data.raster.spec import LIGHT_CODES, RasterConfig

_LIGHT_ORDER = {"restrictive_on_top": (1, 2, 3), "permissive_on_top": (3, 2, 1), "entry_on_top": (1, 2, 3)}
"""Painter's order of the light codes (go = 1, yield = 2, stop = 3) by ``RasterConfig.light_order``."""


def _pieces(p: np.ndarray, step: float) -> list[tuple[float, np.ndarray]]:
    """Polyline p (N, 2) int32 (fixed-point pixels) cut into pieces of about ``step``: (arc length at the
    piece's start, piece (M, 2) int32)."""
    if len(p) < 2:
        return [(0.0, p)]
    pf = p.astype(np.float64)
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pf, axis=0).T))]
    marks = np.arange(0.0, cum[-1], step)
    ends = np.r_[marks[1:], cum[-1]]
    out = []
    for a, b in zip(marks, ends):
        inner = np.flatnonzero((cum > a) & (cum < b))
        pa = np.array([np.interp(a, cum, pf[:, 0]), np.interp(a, cum, pf[:, 1])])
        pb = np.array([np.interp(b, cum, pf[:, 0]), np.interp(b, cum, pf[:, 1])])
        out.append((float(a), np.round(np.vstack([pa, pf[inner], pb])).astype(np.int32)))
    return out


def _clip_fixed(p: np.ndarray, length_px: float) -> np.ndarray:
    """:func:`~rotr_data.geometry.polyline.clip_polyline` of a fixed-point pixel polyline (int32, ``SHIFT``
    fractional bits)."""
    return np.round(clip_polyline(p.astype(np.float64), length_px * (1 << SHIFT))).astype(np.int32)


def draw_light_masks(cfg: RasterConfig, codes: np.ndarray, geoms_px: list[list[np.ndarray]], nt: int) -> np.ndarray:
    """Light masks uint8 (nt, H, W) of the signals near an event: ``codes`` (S', T) their light codes per
    frame, ``geoms_px`` their connections' fixed-point pixel geometry; frames with the same codes share one
    drawing."""
    n, res = cfg.size_px, cfg.resolution_m
    lights = np.zeros((nt, n, n), dtype=np.uint8)
    cache: dict[bytes, int] = {}
    strip = cfg.light_mask == "strip"
    thick = max(1, round(cfg.light_strip_m / res))
    piece_px = (1 << SHIFT) * 1.0 / res  # 1 m pieces, in fixed-point pixels
    for t in range(nt):
        key = codes[:, t].tobytes()
        if key in cache:
            lights[t] = lights[cache[key]]
            continue
        cache[key] = t
        if strip and cfg.light_order == "entry_on_top":
            # Every connection in pieces, drawn farthest-from-entry first: where connections overlap,
            # the one whose entry is nearer owns the pixel (spec.py, "Light masks").
            pieces = sorted(((a, j, q) for j, s in enumerate(codes[:, t]) if s
                             for p in geoms_px[j] for a, q in _pieces(p, piece_px)),
                            key=lambda x: (-x[0], x[1]))
            for _, j, q in pieces:
                cv2.polylines(lights[t], [q], False, int(codes[j, t]), thickness=thick,
                              lineType=cv2.LINE_8, shift=SHIFT)
            continue
        for k in _LIGHT_ORDER[cfg.light_order]:
            sel = [p for j, s in enumerate(codes[:, t]) if s == k for p in geoms_px[j]]
            if not sel:
                continue
            if strip:
                # Centre strips: a connection's own state covers its own path; conflicting
                # connections meet only where their centrelines cross (spec.py, "Light masks").
                cv2.polylines(lights[t], sel, False, k, thickness=thick, lineType=cv2.LINE_8,
                              shift=SHIFT)
            else:
                # One polygon per call: junction lanes overlap, and a multi-polygon fillPoly would
                # leave even-odd holes where they do.
                for p in sel:
                    cv2.fillPoly(lights[t], [p], k, lineType=cv2.LINE_8, shift=SHIFT)
        if strip and cfg.light_entry_m > 0:
            # Entry stubs on top: the first metres after each stop line show that connection's
            # own state, whatever crosses it later (spec.py, "Light masks").
            for k in _LIGHT_ORDER[cfg.light_order]:
                sel = [_clip_fixed(p, cfg.light_entry_m / res) for j, s in enumerate(codes[:, t])
                       if s == k for p in geoms_px[j]]
                if sel:
                    cv2.polylines(lights[t], sel, False, k, thickness=thick, lineType=cv2.LINE_8,
                                  shift=SHIFT)
    return lights


@functools.lru_cache(maxsize=8)
def _lookup_config(tolerance_s: float) -> EventsConfig:
    """The nearest-observation lookup of :func:`light_states` (built once per tolerance: config objects are
    validated on construction)."""
    return EventsConfig(tolerance_s=tolerance_s, interpolate=False)


def light_states(tl: TrafficLightStates, sig_ids: list[str], u_t0: np.ndarray, hist: np.ndarray, cfg: RasterConfig,
                 sig_enc: _Encoded | None = None) -> np.ndarray:
    """Light codes uint8 (U, S, T) (0 = unknown/none) of signal ``sig_ids[s]`` at frame t of window u (frame
    times ``u_t0[u] + hist[t]``): its observation nearest that time within ``rasterize.light_tolerance_s``;
    ``sig_enc``: the :func:`~rotr_data.raster.encode._encode` of ``tl.signal_id``, when the caller has it."""
    u, t = len(u_t0), len(hist)
    light = np.zeros((u, len(sig_ids), t), dtype=np.uint8)
    if not len(tl) or not sig_ids or not u:
        return light
    lcfg = _lookup_config(max(cfg.light_tolerance_s, 1e-9))
    tol = round(lcfg.tolerance_s * NS)  # sample_states's
    # Only observations within the tolerance of some frame time can be sampled (nearest within tolerance):
    # the others are dropped first, so the sort and the lookup see a few rows per frame, not the whole log.
    times = tl.timestamp_ns
    if sig_enc is not None:
        grid = _grid_light_states(tl, sig_enc, sig_ids, u_t0, hist, tol)
        if grid is not None:
            return grid
    qt = np.unique(u_t0[:, None] + hist[None, :])
    in_order = len(times) < 2 or bool((times[1:] >= times[:-1]).all())
    if in_order:  # the rows within tolerance of each frame time: a run of rows each, in order
        b = np.searchsorted(times, qt + tol, side="right")
        a = np.maximum(np.searchsorted(times, qt - tol, side="left"), np.r_[0, b[:-1]])  # runs overlap: trim
        lens = np.maximum(b - a, 0)
        src = np.arange(int(lens.sum()), dtype=np.int64) + np.repeat(a - (np.cumsum(lens) - lens), lens)
    else:
        k = np.searchsorted(qt, times)
        near = np.minimum(np.abs(times - qt[np.maximum(k - 1, 0)]), np.abs(qt[np.minimum(k, len(qt) - 1)] - times))
        src = np.flatnonzero(near <= tol)  # row of each kept observation in ``tl``
    if not len(src):
        return light
    enc = sig_enc if sig_enc is not None else _encode(tl.signal_id)
    index = {s: k for k, s in enumerate(sig_ids)}
    lut = np.array([index.get(nm, -1) if nm is not None else -1 for nm in enc.names], dtype=np.int64)
    code = lut[enc.codes[src]]
    times = times[src]
    if not bool((code >= 0).all()):  # signals without geometry are not drawn
        keep = code >= 0
        src, times, code = src[keep], times[keep], code[keep]
    # Sort by (signal, time). Observations are stored in time order, so a stable sort by signal alone
    # gives the same order (a radix sort on small codes); the full sort is kept for any other input.
    if in_order:
        order = np.argsort(code.astype(np.int32 if len(sig_ids) >= 1 << 15 else np.int16), kind="stable")
    else:
        order = np.lexsort((times, code))
    code, times, src = code[order], times[order], src[order]
    ns = len(sig_ids)
    q = np.repeat(u_t0[:, None] + hist[None, :], ns, axis=0)
    qc = np.tile(np.arange(ns), u)
    zeros = np.zeros(len(times))
    st = sample_states(code, times, zeros, zeros, qc, q, lcfg)
    # State codes of the sampled observations only (a few per window and signal, not every row).
    hit = np.flatnonzero(st.valid)
    state_code = {n: k for k, n in enumerate(LIGHT_CODES)}
    vals = np.zeros(st.valid.size, dtype=np.uint8)
    vals[hit] = _codes(tl.state[src[st.row.ravel()[hit]]], state_code, 0)
    return vals.reshape(u, ns, t)


def _grid_light_states(tl: TrafficLightStates, enc: _Encoded, sig_ids: list[str], u_t0: np.ndarray,
                       hist: np.ndarray, tol: int) -> np.ndarray | None:
    """:func:`light_states` of a table that is a grid -- every tick lists the same ``P`` distinct signals in the
    same order, at one time per tick, ticks strictly increasing -- or None for any other table. The nearest
    observation of a signal is then its row at the nearest tick (the earlier of two equally near), so the
    lookup is one search over the tick times instead of one per (signal, frame)."""
    n_sig = len(enc.names)
    n = len(tl)
    # Rows repeating their first P rows, which hold P distinct names: codes 0..P-1 at every tick.
    if not n_sig or enc.period != n_sig or n % n_sig or None in enc.names:
        return None
    tm = tl.timestamp_ns.reshape(-1, n_sig)
    ticks = tm[:, 0]
    if not (bool((tm == ticks[:, None]).all()) and bool((ticks[1:] > ticks[:-1]).all())):
        return None
    index = {s: k for k, s in enumerate(sig_ids)}
    col_sig = np.array([index.get(nm, -1) for nm in enc.names], dtype=np.int64)
    cols = np.flatnonzero(col_sig >= 0)  # the grid's columns of the signals drawn
    light = np.zeros((len(u_t0), len(sig_ids), len(hist)), dtype=np.uint8)
    q = u_t0[:, None] + hist[None, :]
    idx = np.searchsorted(ticks, q)
    lo, hi = np.clip(idx - 1, 0, len(ticks) - 1), np.clip(idx, 0, len(ticks) - 1)
    big = np.iinfo(np.int64).max
    d_lo = np.where(idx > 0, np.abs(q - ticks[lo]), big)
    d_hi = np.where(idx < len(ticks), np.abs(ticks[hi] - q), big)
    tick = np.where(d_lo <= d_hi, lo, hi)
    wu, wt = np.nonzero(np.minimum(d_lo, d_hi) <= tol)
    if not len(wu) or not len(cols):
        return light
    rows = (tick[wu, wt][:, None] * n_sig + cols[None, :]).ravel()
    state_code = {nm: k for k, nm in enumerate(LIGHT_CODES)}
    vals = _codes(tl.state[rows], state_code, 0).astype(np.uint8).reshape(len(wu), len(cols))
    light[wu[:, None], col_sig[cols][None, :], wt[:, None]] = vals
    return light

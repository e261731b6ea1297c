"""The raster kernel: canonical log + map + events -> one compact :class:`EventRaster` per event.

Per log, once:

* every track (and the ego, as the pseudo track ``__ego__``) is sampled at each event's history frame
  times with the events stage's rule (:func:`rotr_data.mining.sampling.sample_states`: nearest row within
  ``events.tolerance_s``) -- all events of one window share these samples;
* every signal is sampled at the same times (nearest observation within ``rasterize.light_tolerance_s``);
* the map is rendered lazily into palette-index tiles (:class:`~rotr_data.raster.maptiles.MapTiles`),
  cropped per event with one ``cv2.warpAffine`` (nearest neighbour, so palette indices stay exact;
  unrotated, a slice of the tile);
* string ids (tracks, classes, signals) are encoded through the identity of their Python objects
  (:func:`~rotr_data.raster.encode._encode`), never converted row by row.

Per run of events (:data:`_CHUNK_EVENTS`, one numpy pass for all of them): entities are culled to the extent,
their states, box corners and pixels computed, the others' states summed per pixel, the signals near each
event found and their light geometry transformed. Per event: one ``cv2.fillConvexPoly`` per box, light masks
drawn per distinct light configuration of the window, the road crop.

Unknown values: NaN velocities, accelerations and covariance entries are written as 0 (``unknown`` and
``zero`` cannot be told apart in the tensor, as in the paper's input); the stored validity masks only cover
positions (``history_valid``, ``future_valid``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pyarrow as pa

from rotr_data.canonical.containers import TrafficLightStates
from rotr_data.canonical.store import LogData, VectorMap
from rotr_data.errors import InputError
from rotr_data.geometry.ragged import split_rows as _split
from rotr_data.geometry.ragged import take_rows as _ragged
from rotr_data.geometry.se2 import box_corners, map_from_raster_matrices, rotate_vec, to_raster
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.sampling import SampledStates, sample_states
from rotr_data.raster.encode import _encode, _Encoded
from rotr_data.raster.entities import EGO_TRACK_ID, _code_time_order, _entity_columns, _other_states  # noqa: F401  (EGO_TRACK_ID: public name)
from rotr_data.raster.geometry import grid_cell
from rotr_data.raster.lights import draw_light_masks, light_states
from rotr_data.raster.maptiles import SHIFT, MapTiles, SignalLanes, _fix, map_tiles, signal_lanes
from rotr_data.raster.spec import (
    DYN_OTHER_SHIFT,
    DYN_TARGET_SHIFT,
    RasterConfig,
)


@dataclass
class EventRaster:
    """The compact tensor of one event, physical (unscaled) values, raster frame.

    ``T`` history frames (oldest first, last = t0), ``F`` future steps, ``H = W = size_px``.
    """

    layers: np.ndarray
    """uint8 (1 + T, H, W): layer 0 = road palette index (:data:`~rotr_data.raster.spec.ROAD_PALETTE`),
    layers 1..T = dynamic bit fields per history frame (light code | other class << 2 | target << 5)."""
    target_state: np.ndarray
    """float32 (T, 7): the target's 7 state values per frame (vx, vy, ax, ay m/s, m/s^2; Frobenius norms)."""
    target_pix: np.ndarray
    """int32 (T,): flat pixel ``r * W + c`` of the target's centre per frame, -1 if unknown/outside."""
    others_index: np.ndarray
    """int32 (N,): flat ``t * H * W + r * W + c`` of the centre pixels of the other entities, unique, sorted."""
    others_state: np.ndarray
    """float32 (N, 7): state values summed over the other entities whose centre falls in that pixel."""
    future_xy: np.ndarray
    """float32 (F, 2) m, raster frame: target centre at t0 + future offsets."""
    future_valid: np.ndarray
    """bool (F,)."""
    future_cell: np.ndarray
    """int32 (F,): flat occupancy-grid cell, -1 outside the grid or invalid."""
    history_xy: np.ndarray
    """float32 (T, 2) m, raster frame."""
    history_valid: np.ndarray
    """bool (T,)."""
    t0_vel: np.ndarray
    """float32 (2,) m/s, raster frame (NaN -> 0)."""
    t0_acc: np.ndarray
    """float32 (2,) m/s^2, raster frame (NaN -> 0)."""
    map_from_raster: np.ndarray
    """float64 (3, 3)."""
    light_counts: np.ndarray
    """int64 (4,): (frame, signal) pairs near the event drawn go / yield / stop, and unknown (not drawn)."""



_CHUNK_EVENTS = 256
"""Events whose numpy work :meth:`LogRasterizer.render` does in one pass (bounds the memory of a pass)."""


@dataclass
class _Chunk:
    """Per-event values of a run of events (``lo`` onwards), computed together; see :meth:`LogRasterizer._chunk`.

    Entity samples kept (culled) are rows of ``tt``/``pts``, event ``e``'s being ``e_off[e]:e_off[e + 1]``;
    ``tgt`` indexes the target's rows, ``oth_*`` list the other entities' (in the order of their rows);
    ``tgt_off``/``oth_off`` give their per-event runs.
    """

    lo: int
    l_counts: np.ndarray
    l_sig: list[np.ndarray]
    l_geom: list[list[list[np.ndarray]]]
    x0: list[float]
    y0: list[float]
    heading: list[float]
    e_off: list[int]
    tt: np.ndarray
    pts: np.ndarray
    tgt: np.ndarray
    tgt_off: list[int]
    oth_pts: list[np.ndarray]
    """The other entities' box corners (4, 2) fixed point, one per other entity sample."""
    oth_val: list[int]
    """Their drawn values (class code << DYN_OTHER_SHIFT)."""
    oth_t: list[int]
    """Their frames."""
    oth_off: list[int]
    t_state: np.ndarray
    t_pix: np.ndarray
    o_index: np.ndarray
    o_state: np.ndarray
    o_off: list[int]
    history_xy: np.ndarray
    h_valid: np.ndarray
    future_xy: np.ndarray
    f_valid: np.ndarray
    f_cell: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    mfr: np.ndarray


class LogRasterizer:
    """Rasterize the events of one log. ``events`` is the log's slice of ``events.parquet``."""

    def __init__(self, log: LogData, vmap: VectorMap, events: pa.Table, ecfg: EventsConfig,
                 cfg: RasterConfig, *, tiles: MapTiles | None = None, signals: SignalLanes | None = None) -> None:
        self.cfg, self.ecfg = cfg, ecfg
        self.n = cfg.size_px
        self.res = cfg.resolution_m
        self.half = cfg.extent_m / 2
        ids, cls_code, cols = _entity_columns(log, cfg)
        # Track codes in first-appearance order (pyarrow dictionary encoding; no string sort). Outputs do not
        # depend on the code order: entities are addressed by code only within this log.
        enc = _encode(ids)
        self.track_ids = np.asarray(enc.names, dtype=object)
        # The lookups (sample_states) need the rows sorted by (code, time): only the code, time and position
        # columns are reordered; the sampled rows are mapped back to rows of the unsorted ``cols``, so the
        # other columns are only read at the rows drawn.
        self._order = _code_time_order(enc.codes, cols["t"])
        self.codes = enc.codes[self._order]
        self._sorted_t, self._sorted_x, self._sorted_y = (cols[k][self._order] for k in ("t", "x", "y"))
        self.cols = cols
        self.cls_code = cls_code
        self.code_of_track = {t: k for k, t in enumerate(self.track_ids)}

        ev = events
        self.events = ev
        self.ev_t0 = ev.column("t0_ns").to_numpy()
        self.ev_track = np.asarray(ev.column("track_id").to_pylist(), dtype=object)
        self.hist = ecfg.history_offsets_ns
        self.fut = ecfg.future_offsets_ns
        # One sampling per window (unique t0) for the entities present in it: each track is sampled only in the
        # windows its time span overlaps (a per-window CSR of track codes), so memory is linear in log length
        # (a dense windows x tracks x frames table grows with its square).
        self.u_t0, self.ev_u = np.unique(self.ev_t0, return_inverse=True)
        self._sample_windows(ecfg)
        ev_codes = np.array([self.code_of_track.get(str(t), -1) for t in self.ev_track], dtype=np.int64)
        if (ev_codes < 0).any():
            bad = int(np.flatnonzero(ev_codes < 0)[0])
            raise InputError(f"log {log.meta.log_id}: event {ev.column('event_id')[bad]} names track "
                             f"{self.ev_track[bad]!r}, which the canonical tracks do not contain")
        self.ev_code = ev_codes
        if len(ev_codes):
            # The target's own history and future, sampled per event in one lookup (the window's, for one
            # track; every sample time is looked up on its own, so one call gives what two would).
            nt = len(self.hist)
            st = self._sample(ev_codes, self.ev_t0[:, None] + np.concatenate([self.hist, self.fut])[None, :], ecfg)
            self.th_row, self.th_x, self.th_y = st.row[:, :nt], st.x[:, :nt], st.y[:, :nt]
            self.f_valid, self.f_x, self.f_y = st.valid[:, nt:], st.x[:, nt:], st.y[:, nt:]
        self.tiles = tiles if tiles is not None else map_tiles(vmap, cfg)
        tl = log.traffic_lights
        sig_enc = _encode(tl.signal_id) if len(tl) else None  # shared by both uses below
        self.signals = signals if signals is not None else signal_lanes(vmap, tl.signal_id, tl.lane_ids, sig_enc)
        self._light_states(tl, sig_enc)
        self._win_u: int = -1
        self._win: tuple[np.ndarray, ...] = ()
        self._all: tuple[np.ndarray, ...] | None = None
        self._chunk_k: int = -1
        self._chunk_v: _Chunk | None = None
        self._target_buf: np.ndarray | None = None  # see _target_planes

    def _sample_windows(self, ecfg: EventsConfig) -> None:
        """Sample every entity present in each window (unique t0) at its history frame times: ``p_code``,
        ``p_row``, ``p_x``, ``p_y`` per (window, track) pair, windows contiguous (``w_off``)."""
        n_u, n_t = len(self.u_t0), len(self.hist)
        if len(self.codes) and n_u:
            tol = round(ecfg.tolerance_s * NS)
            first = np.flatnonzero(np.r_[True, self.codes[1:] != self.codes[:-1]])  # codes 0..K-1, in order
            t_first = self._sorted_t[first]
            t_last = self._sorted_t[np.r_[first[1:], len(self.codes)] - 1]
            lo_u = self.u_t0 + int(self.hist.min()) - tol
            hi_u = self.u_t0 + int(self.hist.max()) + tol
            u_start = np.searchsorted(hi_u, t_first, side="left")
            cnt = np.maximum(np.searchsorted(lo_u, t_last, side="right") - u_start, 0)
            p_code = np.repeat(np.arange(len(first), dtype=np.int64), cnt)
            p_u = np.repeat(u_start, cnt) + (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt))
            order = np.lexsort((p_code, p_u))
            p_code, p_u = p_code[order], p_u[order]
            st = self._sample(p_code, self.u_t0[p_u][:, None] + self.hist[None, :], ecfg)
            self.p_code, self.p_row, self.p_x, self.p_y = p_code, st.row, st.x, st.y
            self.w_off = np.searchsorted(p_u, np.arange(n_u + 1))
        else:
            self.p_code = np.zeros(0, dtype=np.int64)
            self.p_row = np.full((0, n_t), -1, dtype=np.int64)
            self.p_x = self.p_y = np.zeros((0, n_t))
            self.w_off = np.zeros(n_u + 1, dtype=np.int64)

    def _sample(self, q_codes: np.ndarray, q_ns: np.ndarray, ecfg: EventsConfig) -> SampledStates:
        """:func:`sample_states` of tracks ``q_codes`` at times ``q_ns`` (C, S), its rows those of ``cols``."""
        st = sample_states(self.codes, self._sorted_t, self._sorted_x, self._sorted_y, q_codes, q_ns, ecfg)
        st.row = np.where(st.row >= 0, self._order[st.row], -1)
        return st

    def _light_states(self, tl: TrafficLightStates, sig_enc: _Encoded | None = None) -> None:
        """``self.light[u, s, t]``: light code (0 = unknown/none) of signal s at frame t of window u."""
        self.light = light_states(tl, self.signals.signal_ids, self.u_t0, self.hist, self.cfg, sig_enc)

    def __len__(self) -> int:
        return len(self.ev_t0)

    def _window(self, u: int) -> tuple[np.ndarray, ...]:
        """Valid entity samples of window ``u`` (shared by all its events): code, frame, row, map x/y and the
        half-diagonal of the box. Cached for the last window, since events come sorted by t0."""
        if self._win_u != u:
            a, b = self.w_off[u], self.w_off[u + 1]
            rows = self.p_row[a:b]
            jj, tt = np.nonzero(rows >= 0)
            rr = rows[jj, tt]
            c = self.cols
            hd = 0.5 * np.hypot(c["len"][rr], c["wid"][rr])
            self._win = (self.p_code[a + jj], tt, rr, self.p_x[a + jj, tt], self.p_y[a + jj, tt], hd)
            self._win_u = u
        return self._win

    def _samples(self) -> tuple[np.ndarray, ...]:
        """Valid entity samples of every window, windows contiguous: code, frame, row, map x/y, the box's
        half-diagonal, and the offset of each window's first sample (the :meth:`_window` rows of all windows)."""
        if self._all is None:
            jj, tt = np.nonzero(self.p_row >= 0)
            rr = self.p_row[jj, tt]
            c = self.cols
            hd = 0.5 * np.hypot(c["len"][rr], c["wid"][rr])
            s_off = np.searchsorted(jj, self.w_off)
            self._all = (self.p_code[jj], tt, rr, self.p_x[jj, tt], self.p_y[jj, tt], hd, s_off)
        return self._all

    def _chunk(self, i: int) -> _Chunk:
        """Everything of the events of ``i``'s chunk that numpy computes (culling, states, box corners, target
        metadata), in one vector pass over all their entity samples: :meth:`render` only draws and slices."""
        k = i // _CHUNK_EVENTS
        if self._chunk_k == k and self._chunk_v is not None:
            return self._chunk_v
        lo, hi = k * _CHUNK_EVENTS, min((k + 1) * _CHUNK_EVENTS, len(self.ev_t0))
        ne = hi - lo
        u = self.ev_u[lo:hi]
        nt = self.th_row.shape[1]
        x0, y0, heading = self._frames(lo, hi)
        ch, sh = np.cos(heading), np.sin(heading)
        ev, ex, ey, kk, tt, rr = self._cull(u, x0, y0, ch, sh)
        c = self.cols
        ech, esh = ch[ev], sh[ev]
        vx, vy = rotate_vec(c.at("vx", rr), c.at("vy", rr), ech, esh)
        ax, ay = rotate_vec(c.at("ax", rr), c.at("ay", rr), ech, esh)
        cov = [c.at(k, rr) for k in ("pos_f", "vel_f", "acc_f")]
        state = np.stack([vx, vy, ax, ay, *cov], -1).astype(np.float32)
        n, res, half = self.n, self.res, self.half
        col = np.floor((ex + half) / res).astype(np.int64)
        row = np.floor((half - ey) / res).astype(np.int64)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        flat = tt * (n * n) + row * n + col
        is_tgt = kk == self.ev_code[lo:hi][ev]
        # --- box corners (sub-pixel cv2 coordinates; pixel centres are integers in cv2)
        corners = box_corners(ex, ey, c["yaw"][rr] - heading[ev], c["len"][rr], c["wid"][rr], ccw=False)
        pts = _fix(np.stack([(corners[..., 0] + half) / res - 0.5, (half - corners[..., 1]) / res - 0.5], -1))
        e_off = np.searchsorted(ev, np.arange(ne + 1))
        tgt = np.flatnonzero(is_tgt)
        oth = np.flatnonzero(~is_tgt)
        oth_val = (self.cls_code[rr[oth]].astype(np.int64) << DYN_OTHER_SHIFT)
        # --- states: target scalars per frame; others summed per pixel (collisions add)
        t_state = np.zeros((ne, nt, 7), dtype=np.float32)
        t_pix = np.full((ne, nt), -1, dtype=np.int32)
        t_state[ev[tgt], tt[tgt]] = state[tgt]
        ok = tgt[inside[tgt]]
        t_pix[ev[ok], tt[ok]] = (row[ok] * n + col[ok]).astype(np.int32)
        o_index, o_state, o_off = _other_states(np.flatnonzero(~is_tgt & inside), ev, flat, state, ne, nt * n * n)
        targets = self._targets(lo, hi, x0, y0, ch, sh)
        l_counts, l_sig, l_geom = self._chunk_lights(u, x0, y0, ch, sh)
        self._chunk_v = _Chunk(
            lo=lo, l_counts=l_counts, l_sig=l_sig, l_geom=l_geom, x0=x0.tolist(), y0=y0.tolist(),
            heading=heading.tolist(),
            e_off=e_off.tolist(), tt=tt, pts=pts, tgt=tgt, tgt_off=np.searchsorted(tgt, e_off).tolist(),
            oth_pts=list(pts[oth]), oth_val=oth_val.tolist(), oth_t=tt[oth].tolist(),
            oth_off=np.searchsorted(oth, e_off).tolist(),
            t_state=t_state, t_pix=t_pix, o_index=o_index, o_state=o_state, o_off=o_off.tolist(), **targets)
        self._chunk_k = k
        return self._chunk_v

    def _frames(self, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raster frames of events ``lo:hi``: the target's t0 position (m) and the heading (rad; 0 under
        ``align: map``; under ``align: heading`` the direction of its last history displacement when over
        0.5 m, else its t0 yaw)."""
        hx, hy = self.th_x[lo:hi], self.th_y[lo:hi]
        x0, y0 = hx[:, -1].copy(), hy[:, -1].copy()
        if self.cfg.align != "heading":
            return x0, y0, np.zeros(hi - lo)
        j = max(0, self.th_row.shape[1] - 3)
        mx, my = x0 - hx[:, j], y0 - hy[:, j]
        return x0, y0, np.where(np.hypot(mx, my) > 0.5, np.arctan2(my, mx), self.cols["yaw"][self.th_row[lo:hi, -1]])

    def _cull(self, u: np.ndarray, x0: np.ndarray, y0: np.ndarray, ch: np.ndarray, sh: np.ndarray
              ) -> tuple[np.ndarray, ...]:
        """The entity samples of every event (its window's) whose box can reach into its extent: event, raster
        x/y (m), track code, frame and row of each."""
        half = self.half
        s_code, s_t, s_row, s_x, s_y, s_hd, s_off = self._samples()
        a, b = s_off[u], s_off[u + 1]
        lens = b - a
        ev = np.repeat(np.arange(len(u)), lens)
        idx = np.arange(int(lens.sum()), dtype=np.int64) + np.repeat(a - (np.cumsum(lens) - lens), lens)
        wx, wy, half_diag = s_x[idx], s_y[idx], s_hd[idx]
        # Cheap axis-aligned pre-cull in the map frame: a point within `reach` of the centre along both raster
        # axes is within reach * sqrt(2) along both map axes, whatever the rotation.
        lim = (half + half_diag) * 1.4143
        pre = np.flatnonzero((np.abs(wx - x0[ev]) <= lim) & (np.abs(wy - y0[ev]) <= lim))
        idx, ev, half_diag = idx[pre], ev[pre], half_diag[pre]
        ex, ey = to_raster(wx[pre], wy[pre], x0[ev], y0[ev], ch[ev], sh[ev])
        reach = half + half_diag
        keep = np.flatnonzero((np.abs(ex) <= reach) & (np.abs(ey) <= reach))
        idx, ev, ex, ey = idx[keep], ev[keep], ex[keep], ey[keep]
        return ev, ex, ey, s_code[idx], s_t[idx], s_row[idx]

    def _targets(self, lo: int, hi: int, x0: np.ndarray, y0: np.ndarray, ch: np.ndarray, sh: np.ndarray
                 ) -> dict[str, np.ndarray]:
        """The targets' raster-frame history, future, occupancy cells, t0 velocity and acceleration, and the
        map_from_raster matrices of events ``lo:hi`` (fields of :class:`_Chunk`)."""
        cfg, c = self.cfg, self.cols
        t_rows = self.th_row[lo:hi]
        r0 = t_rows[:, -1]
        hxr, hyr = to_raster(self.th_x[lo:hi], self.th_y[lo:hi], x0[:, None], y0[:, None], ch[:, None], sh[:, None])
        h_valid = t_rows >= 0
        history_xy = np.where(h_valid[..., None], np.stack([hxr, hyr], -1), 0.0).astype(np.float32)
        f_valid = self.f_valid[lo:hi]
        fxr, fyr = to_raster(self.f_x[lo:hi], self.f_y[lo:hi], x0[:, None], y0[:, None], ch[:, None], sh[:, None])
        future_xy = np.where(f_valid[..., None], np.stack([fxr, fyr], -1), 0.0).astype(np.float32)
        f_cell = grid_cell(future_xy.astype(np.float64), cfg.extent_m, cfg.grid_cells, cfg.grid_forward_offset_m,
                           valid=f_valid).astype(np.int32)
        v0 = np.stack(rotate_vec(c.at("vx", r0), c.at("vy", r0), ch, sh), -1).astype(np.float32)
        a0 = np.stack(rotate_vec(c.at("ax", r0), c.at("ay", r0), ch, sh), -1).astype(np.float32)
        return {"history_xy": history_xy, "h_valid": h_valid, "future_xy": future_xy, "f_valid": f_valid,
                "f_cell": f_cell, "v0": v0, "a0": a0, "mfr": map_from_raster_matrices(x0, y0, ch, sh)}

    def _chunk_lights(self, u: np.ndarray, x0: np.ndarray, y0: np.ndarray, ch: np.ndarray, sh: np.ndarray
                      ) -> tuple[np.ndarray, list[np.ndarray], list[list[list[np.ndarray]]]]:
        """Traffic lights of a chunk's events: the signals near each event (their bounding boxes), their counts
        by light code, and the fixed-point raster geometry of those drawn at some frame, all transformed in one
        pass."""
        ne, half, res = len(u), self.half, self.res
        l_counts = np.zeros((ne, 4), dtype=np.int64)
        l_sig: list[np.ndarray] = [np.zeros(0, np.int64)] * ne
        l_geom: list[list[list[np.ndarray]]] = [[] for _ in range(ne)]
        sigs = self.signals
        if not len(sigs.signal_ids):
            return l_counts, l_sig, l_geom
        lim = half * np.sqrt(2) + 1.0
        near = ((sigs.hi[None, :, 0] >= (x0 - lim)[:, None]) & (sigs.lo[None, :, 0] <= (x0 + lim)[:, None])
                & (sigs.hi[None, :, 1] >= (y0 - lim)[:, None]) & (sigs.lo[None, :, 1] <= (y0 + lim)[:, None]))
        lc = self.light[u]  # (E, S, T)
        for code in range(4):
            l_counts[:, code - 1 if code else 3] = ((lc == code) & near[:, :, None]).sum(axis=(1, 2))
        pe, ps = np.nonzero(near & lc.any(axis=2))  # per event, its signals in order
        if not len(pe):
            return l_counts, l_sig, l_geom
        strip = self.cfg.light_mask == "strip"
        g_pts, g_off, g_first = sigs.flat_centres if strip else sigs.flat_polys
        n_conn = g_first[ps + 1] - g_first[ps]
        conn = (np.arange(int(n_conn.sum()), dtype=np.int64)
                + np.repeat(g_first[ps] - (np.cumsum(n_conn) - n_conn), n_conn))
        sp, so = _ragged(g_pts, g_off, conn)
        pt_e = np.repeat(np.repeat(pe, n_conn), np.diff(so))
        rx, ry = to_raster(sp[:, 0], sp[:, 1], x0[pt_e], y0[pt_e], ch[pt_e], sh[pt_e])
        px = _split(_fix(np.stack([(rx + half) / res - 0.5, (half - ry) / res - 0.5], -1)), so)
        p_off = np.searchsorted(pe, np.arange(ne + 1)).tolist()
        c_end = np.cumsum(n_conn).tolist()
        c_beg = [b - m for b, m in zip(c_end, n_conn.tolist())]
        for ee in np.unique(pe).tolist():
            a_, b_ = p_off[ee], p_off[ee + 1]
            l_sig[ee] = ps[a_:b_]
            l_geom[ee] = [px[c_beg[q]:c_end[q]] for q in range(a_, b_)]
        return l_counts, l_sig, l_geom

    def render(self, i: int) -> EventRaster:
        """The compact raster of event ``i`` (row ``i`` of the log's events)."""
        cfg, n = self.cfg, self.n
        ck = self._chunk(i)
        e = i - ck.lo
        u = self.ev_u[i]
        nt = ck.t_pix.shape[1]
        x0, y0, heading = ck.x0[e], ck.y0[e], ck.heading[e]

        # --- boxes: the target's with fillPoly, the others' with one fillConvexPoly each (a multi-polygon
        # fillPoly fills overlaps even-odd, leaving holes where two boxes overlap; boxes are convex). The
        # others are drawn straight into the dynamic layers, the target's bit ORed on top.
        layers = np.zeros((1 + nt, n, n), dtype=np.uint8)
        other = layers[1:]
        planes = list(other)
        pts, tt = ck.pts, ck.tt
        a, b = ck.oth_off[e], ck.oth_off[e + 1]
        fill, line8 = cv2.fillConvexPoly, cv2.LINE_8  # positional arguments: ~23 calls per event
        for p, v, t_ in zip(ck.oth_pts[a:b], ck.oth_val[a:b], ck.oth_t[a:b]):
            fill(planes[t_], p, v, line8, SHIFT)
        tgt = ck.tgt[ck.tgt_off[e]:ck.tgt_off[e + 1]].tolist()
        if tgt:
            target = self._target_planes(nt)
            for j in tgt:
                cv2.fillPoly(target[tt[j]], pts[j:j + 1], 1 << DYN_TARGET_SHIFT, line8, SHIFT)
            other |= target
            target.fill(0)  # all zero again for the next event

        # --- traffic-light masks: per distinct light configuration of the window
        near = ck.l_sig[e]  # the signals near the event drawn at some frame
        if len(near):
            other |= draw_light_masks(cfg, self.light[u][near], ck.l_geom[e], nt)
        self.tiles.crop(x0, y0, heading, out=layers[0])

        # --- states and metadata: slices of the chunk's
        o0, o1 = ck.o_off[e], ck.o_off[e + 1]
        # (views of the chunk's arrays: each event's rows are its own, contiguous, and never written again)
        return EventRaster(
            layers=layers, target_state=ck.t_state[e], target_pix=ck.t_pix[e],
            others_index=ck.o_index[o0:o1], others_state=ck.o_state[o0:o1],
            future_xy=ck.future_xy[e], future_valid=ck.f_valid[e], future_cell=ck.f_cell[e],
            history_xy=ck.history_xy[e], history_valid=ck.h_valid[e], t0_vel=ck.v0[e],
            t0_acc=ck.a0[e], map_from_raster=ck.mfr[e], light_counts=ck.l_counts[e],
        )

    def _target_planes(self, nt: int) -> np.ndarray:
        """An all-zero uint8 (nt, H, W) scratch for the target's boxes, kept between events (:meth:`render`
        clears it after use): a fresh array per event costs an allocation and its page faults."""
        buf = self._target_buf
        if buf is None or buf.shape[0] != nt:
            buf = self._target_buf = np.zeros((nt, self.n, self.n), dtype=np.uint8)
        return buf

    def entity_states(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """State samples of event ``i`` for the normalize stage, without drawing.

        Returns (target (T', 7), others (N, 7)) float64: the target's per-frame values and every other
        entity's values at frames where its centre lies inside the extent (raster frame).
        """
        cfg, half = self.cfg, self.half
        u = self.ev_u[i]
        k_tgt = self.ev_code[i]
        hx, hy = self.th_x[i], self.th_y[i]
        x0, y0 = float(hx[-1]), float(hy[-1])
        c = self.cols
        heading = 0.0
        if cfg.align == "heading":
            j = max(0, len(hx) - 3)
            mx, my = x0 - hx[j], y0 - hy[j]
            heading = float(np.arctan2(my, mx)) if np.hypot(mx, my) > 0.5 else float(c["yaw"][self.th_row[i, -1]])
        ch, sh = np.cos(heading), np.sin(heading)
        kk, _tt, rr, wx, wy, _hd = self._window(u)
        ex, ey = to_raster(wx, wy, x0, y0, ch, sh)
        inside = (np.abs(ex) < half) & (np.abs(ey) < half)
        vx, vy = rotate_vec(c.at("vx", rr), c.at("vy", rr), ch, sh)
        ax, ay = rotate_vec(c.at("ax", rr), c.at("ay", rr), ch, sh)
        state = np.stack([vx, vy, ax, ay, c.at("pos_f", rr), c.at("vel_f", rr), c.at("acc_f", rr)], -1)
        is_tgt = kk == k_tgt
        return state[is_tgt], state[~is_tgt & inside]

"""The previous raster kernel: ``rotr_data/raster/render.py`` as it was before the chunked render and the
pointer-hash string encoding, verbatim. bench/bench_raster.py times it beside the current kernel in the same run,
prints the ratio and checks that both give the same bytes.

Helper module, imported by bench/bench_raster.py: not a script (no ``__main__``, no ``--smoke``); its code runs
in ``python bench/bench_raster.py --smoke``.

The original module docstring follows.

The raster kernel: canonical log + map + events -> one compact :class:`EventRaster` per event.

Per log, once:

* every track (and the ego, as the pseudo track ``__ego__``) is sampled at each event's history frame
  times with the events stage's rule (:func:`rotr_data.mining.sampling.sample_states`: nearest row within
  ``events.tolerance_s``) -- all events of one window share these samples;
* every signal is sampled at the same times (nearest observation within ``rasterize.light_tolerance_s``);
* the map is rendered lazily into palette-index tiles (:class:`MapTiles`), cropped per event with one
  ``cv2.warpAffine`` (nearest neighbour, so palette indices stay exact).

Per event: entities are culled to the extent, boxes drawn with one ``cv2.fillPoly`` per (frame, class),
states scattered with numpy, light masks drawn per distinct light configuration of the window.

Unknown values: NaN velocities, accelerations and covariance entries are written as 0 (``unknown`` and
``zero`` cannot be told apart in the tensor, as in the paper's input); the stored validity masks only cover
positions (``history_valid``, ``future_valid``).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.store import LogData, VectorMap, polylines_to_numpy
from rotr_data.geometry.se2 import map_from_raster_matrix, rotate_vec, to_raster
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.sampling import sample_states
from rotr_data.raster.geometry import grid_cell
from rotr_data.raster.spec import (
    CLASS_CODES,
    DYN_OTHER_SHIFT,
    DYN_TARGET_SHIFT,
    LIGHT_CODES,
    ROAD_PALETTE,
    RasterConfig,
)

EGO_TRACK_ID = "__ego__"
SHIFT = 4
"""Fractional bits of the cv2 drawing coordinates (1/16 px), so boxes are placed with sub-pixel accuracy."""
_SOLID = {"solid", "double_solid", "solid_dashed", "dashed_solid"}
_LIGHT_ORDER = {"restrictive_on_top": (1, 2, 3), "permissive_on_top": (3, 2, 1), "entry_on_top": (1, 2, 3)}
"""Painter's order of the light codes (go = 1, yield = 2, stop = 3) by ``RasterConfig.light_order``."""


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


def _fix(pts: np.ndarray) -> np.ndarray:
    return np.round(pts * (1 << SHIFT)).astype(np.int32)


def _polys(col: pa.ChunkedArray, dim: int) -> list[np.ndarray]:
    pts, off = polylines_to_numpy(col, dim)
    return [pts[off[i]:off[i + 1], :2] for i in range(len(off) - 1)]


def _ragged(pts: np.ndarray, off: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``keep`` (indices) of the ragged array (pts, off), as a new (points, offsets) pair."""
    lens = off[keep + 1] - off[keep]
    new_off = np.zeros(len(keep) + 1, dtype=np.int64)
    np.cumsum(lens, out=new_off[1:])
    idx = np.arange(int(new_off[-1]), dtype=np.int64) + np.repeat(off[keep] - new_off[:-1], lens)
    return pts[idx], new_off



class MapTiles:
    """Palette-index rendering of one map, in square tiles of ``tile_m`` with a margin covering any crop.

    Tile ``(i, j)`` covers map x in ``[i * tile_m - margin, (i + 1) * tile_m + margin)`` (same for y), so
    the crop of an event centred in that tile's core, at any rotation, lies inside it. Geometry is held
    columnar per layer (all points of a layer in one array, plus row offsets), so a tile's points are
    transformed in one numpy pass.
    """

    def __init__(self, vmap: VectorMap, cfg: RasterConfig) -> None:
        self.cfg = cfg
        self.res = cfg.resolution_m
        self.margin = cfg.extent_m * np.sqrt(2) / 2 + 2 * self.res
        self.tiles: dict[tuple[int, int], tuple[np.ndarray, float, float]] = {}
        # (palette code, polygons or polylines, filled?) in painter's order.
        lanes = vmap.lanes
        lane_types = np.asarray(lanes.column("lane_type").to_pylist(), dtype=object)
        lp, lo_ = polylines_to_numpy(lanes.column("left_boundary"), 3)
        rp, ro = polylines_to_numpy(lanes.column("right_boundary"), 3)
        lp, rp = lp[:, :2], rp[:, :2]
        nl, nr = np.diff(lo_), np.diff(ro)
        # Lane surface: left boundary, then the right one reversed (lanes with both boundaries, no crosswalks).
        k = np.flatnonzero((lane_types != "crosswalk") & (nl > 0) & (nr > 0))
        la, lb = nl[k], nr[k]
        s_off = np.zeros(len(k) + 1, dtype=np.int64)
        np.cumsum(la + lb, out=s_off[1:])
        pos = np.arange(int(s_off[-1]), dtype=np.int64) - np.repeat(s_off[:-1], la + lb)
        ra, rb = np.repeat(la, la + lb), np.repeat(k, la + lb)
        idx = np.where(pos < ra, lo_[rb] + pos, len(lp) + ro[rb + 1] - 1 - (pos - ra))
        lane_surface = (np.concatenate([lp, rp])[idx], s_off)
        # Boundaries: every left boundary, then every right one, by marking.
        mk = pa.array(lanes.column("left_marking").to_pylist() + lanes.column("right_marking").to_pylist(),
                      pa.string())
        both = (np.concatenate([lp, rp]), np.concatenate([lo_[:-1], len(lp) + ro]))
        both_len = np.diff(both[1])

        def marking(values: list[str]) -> np.ndarray:
            hit = pc.is_in(mk, value_set=pa.array(values, pa.string()))
            return hit.fill_null(False).to_numpy(zero_copy_only=False).astype(bool)
        kinds = np.asarray(vmap.road_lines.column("kind").to_pylist(), dtype=object)
        lines = polylines_to_numpy(vmap.road_lines.column("polyline"), 2)
        code = {n: k for k, n in enumerate(ROAD_PALETTE)}
        layers = [
            ("drivable_area", polylines_to_numpy(vmap.drivable_areas.column("polygon"), 2), None, True),
            ("lane_surface", lane_surface, None, True),
            ("intersection", polylines_to_numpy(vmap.intersections.column("polygon"), 2), None, True),
            ("crosswalk", polylines_to_numpy(vmap.crosswalks.column("polygon"), 2), None, True),
            ("boundary_solid", both, marking(sorted(_SOLID)) & (both_len > 1), False),
            ("boundary_dashed", both, marking(["dashed"]) & (both_len > 1), False),
            ("boundary_curb", both, marking(["curb"]) & (both_len > 1), False),
            ("stop_line", lines, kinds == "stop", False),
            ("yield_line", lines, kinds == "yield", False),
        ]
        self.layers: list[tuple[int, np.ndarray, np.ndarray, bool, np.ndarray, np.ndarray]] = []
        for name, (pts, off), mask, filled in layers:
            ok = np.diff(off) >= (3 if filled else 2)
            if mask is not None:
                ok &= mask
            pts, off = _ragged(pts[:, :2], off, np.flatnonzero(ok))
            if len(off) < 2:
                continue
            lo, hi = np.minimum.reduceat(pts, off[:-1], axis=0), np.maximum.reduceat(pts, off[:-1], axis=0)
            self.layers.append((code[name], pts, off, filled, lo, hi))

    def _tile(self, i: int, j: int) -> tuple[np.ndarray, float, float]:
        key = (i, j)
        if key not in self.tiles:
            if len(self.tiles) >= 64:  # bound memory on city-scale maps: drop the oldest tile
                self.tiles.pop(next(iter(self.tiles)))
            tm = self.cfg.tile_m
            x0, y1 = i * tm - self.margin, (j + 1) * tm + self.margin
            n = int(np.ceil((tm + 2 * self.margin) / self.res))
            img = np.zeros((n, n), dtype=np.uint8)
            x1, y0 = x0 + n * self.res, y1 - n * self.res
            for code, gpts, goff, filled, lo, hi in self.layers:
                sel = np.flatnonzero((hi[:, 0] >= x0) & (lo[:, 0] <= x1) & (hi[:, 1] >= y0) & (lo[:, 1] <= y1))
                if not len(sel):
                    continue
                sp, so = _ragged(gpts, goff, sel)
                # cv2 puts pixel centres on integer coordinates, hence the -0.5.
                fx = _fix(np.stack([(sp[:, 0] - x0) / self.res - 0.5, (y1 - sp[:, 1]) / self.res - 0.5], -1))
                pts = np.split(fx, so[1:-1])
                if filled:
                    cv2.fillPoly(img, pts, int(code), lineType=cv2.LINE_8, shift=SHIFT)
                else:
                    cv2.polylines(img, pts, False, int(code), thickness=1, lineType=cv2.LINE_8, shift=SHIFT)
            self.tiles[key] = (img, x0, y1)
        return self.tiles[key]

    def crop(self, x0: float, y0: float, heading: float) -> np.ndarray:
        """Road palette indices uint8 (H, W) of the raster centred at map point (x0, y0), rotated by heading."""
        tm = self.cfg.tile_m
        img, tx0, ty1 = self._tile(int(np.floor(x0 / tm)), int(np.floor(y0 / tm)))
        n = self.cfg.size_px
        res = self.res
        c, s = np.cos(heading), np.sin(heading)
        a = 0.5 - n / 2
        # dst pixel (col, row) -> src pixel (u, v); derivation in the module docstring of geometry.
        m = np.array([[c, s, (x0 - tx0) / res - 0.5 + a * (c + s)],
                      [-s, c, (ty1 - y0) / res - 0.5 + a * (c - s)]], dtype=np.float64)
        return cv2.warpAffine(img, m, (n, n), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)


class _SignalMap:
    """The map's part of :class:`SignalLanes` (lane graph, boundaries, the map's signal association)."""

    def __init__(self, vmap: VectorMap) -> None:
        lanes = vmap.lanes
        self.index = {lid: k for k, lid in enumerate(lanes.column("lane_id").to_pylist())}
        self.succ = lanes.column("successors").to_pylist()
        self.inter = lanes.column("is_intersection").to_pylist()
        self.left, self.right = _polys(lanes.column("left_boundary"), 3), _polys(lanes.column("right_boundary"), 3)
        self.centre = _polys(lanes.column("centerline"), 3)
        self.approach: dict[str, list[str]] = {}
        tll = vmap.traffic_light_lanes
        for sig, lid in zip(tll.column("signal_id").to_pylist(), tll.column("lane_id").to_pylist()):
            self.approach.setdefault(str(sig), []).append(lid)


def _extra_signals(base: _SignalMap, obs_signals: np.ndarray, obs_lanes: np.ndarray,
                   enc: pa.DictionaryArray | None = None) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """Signals observed in the log but absent from the map's association, each with the lane ids of its first
    observation, sorted: one pass over the distinct ids (pyarrow dictionary encoding), not over every row."""
    if not len(obs_signals):
        return ()
    enc = _encode(obs_signals) if enc is None else enc
    if enc.null_count:  # a missing id is the signal "None", as str() names it: the row-wise rule
        extra: dict[str, tuple[str, ...]] = {}
        for sig, lids in zip(obs_signals, obs_lanes):
            if str(sig) not in base.approach and str(sig) not in extra:
                extra[str(sig)] = tuple(lids or [])
        return tuple(sorted(extra.items()))
    codes, first = np.unique(enc.indices.to_numpy(zero_copy_only=False), return_index=True)
    names = enc.dictionary.to_pylist()
    return tuple(sorted((names[c], tuple(obs_lanes[f] or [])) for c, f in zip(codes.tolist(), first.tolist())
                        if names[c] not in base.approach))


class SignalLanes:
    """Per signal, the junction lane connections it governs (map frame): their polygons and centrelines.

    ``traffic_light_lanes`` gives signal -> approach lane; the junction lane connections are that lane's
    successors with ``is_intersection``; an approach lane that is itself inside the junction is drawn
    itself. Signals seen in the log but absent from the map association use the lane ids of their first
    observation. ``lo``/``hi`` bound the polygons (which contain the centrelines). :func:`signal_lanes`
    gives the same object, shared by the logs of one map that add the same signals.
    """

    def __init__(self, vmap: VectorMap, obs_signals: np.ndarray, obs_lanes: np.ndarray) -> None:
        base = _signal_map(vmap)
        self._build(base, _extra_signals(base, obs_signals, obs_lanes))

    def _build(self, base: _SignalMap, extra: tuple[tuple[str, tuple[str, ...]], ...]) -> None:
        approach = {**base.approach, **{sig: list(lids) for sig, lids in extra}}
        index, succ, inter, left, right, centre = base.index, base.succ, base.inter, base.left, base.right, base.centre
        self.signal_ids = sorted(approach)
        self.polys: list[list[np.ndarray]] = []
        self.centres: list[list[np.ndarray]] = []
        self.lo = np.full((len(self.signal_ids), 2), np.inf)
        self.hi = np.full((len(self.signal_ids), 2), -np.inf)
        for si, sig in enumerate(self.signal_ids):
            junction: list[int] = []
            for lid in approach[sig]:
                k = index.get(lid)
                if k is None:
                    continue
                if inter[k]:
                    junction.append(k)
                junction += [index[s] for s in succ[k] if s in index and inter[index[s]]]
            ks = [k for k in dict.fromkeys(junction) if len(left[k]) and len(right[k])]
            polys = [np.concatenate([left[k], right[k][::-1]]) for k in ks]
            self.polys.append(polys)
            self.centres.append([centre[k] if len(centre[k]) > 1 else _mid_line(left[k], right[k]) for k in ks])
            if polys:
                allp = np.concatenate(polys)
                self.lo[si], self.hi[si] = allp.min(0), allp.max(0)
        self.flat_polys, self.flat_centres = _flatten(self.polys), _flatten(self.centres)

    def geometry_px(self, near: np.ndarray, strip: bool, x0: float, y0: float, ch: float, sh: float, half: float,
                    res: float) -> list[list[np.ndarray]]:
        """Per signal of ``near``, its connections (centrelines if ``strip``, else polygons) in fixed-point
        raster pixels: all points transformed in one pass."""
        pts, off, first = self.flat_centres if strip else self.flat_polys
        conn = np.concatenate([np.arange(first[s], first[s + 1]) for s in near.tolist()]).astype(np.int64)
        sp, so = _ragged(pts, off, conn)
        rx, ry = to_raster(sp[:, 0], sp[:, 1], x0, y0, ch, sh)
        px = np.split(_fix(np.stack([(rx + half) / res - 0.5, (half - ry) / res - 0.5], -1)), so[1:-1])
        n_conn = (first[near + 1] - first[near]).tolist()
        out, a = [], 0
        for m in n_conn:
            out.append(px[a:a + m] if len(conn) else [])
            a += m
        return out


def _flatten(geoms: list[list[np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-signal lists of (N, 2) arrays as (points, offsets per array, first array of each signal)."""
    flat = [g for gs in geoms for g in gs]
    off = np.zeros(len(flat) + 1, dtype=np.int64)
    np.cumsum([len(g) for g in flat], out=off[1:])
    first = np.zeros(len(geoms) + 1, dtype=np.int64)
    np.cumsum([len(gs) for gs in geoms], out=first[1:])
    pts = np.concatenate(flat).astype(np.float64) if flat else np.zeros((0, 2))
    return pts, off, first


_MAP_MEMO: dict[int, tuple[weakref.ref[VectorMap], dict[object, object]]] = {}


def _map_memo(vmap: VectorMap) -> dict[object, object]:
    """Geometry derived from one map object (road tiles, signal lanes), shared by every log drawn on it and
    dropped with the map. Maps are read-only once loaded, so what is derived from them stays valid."""
    key = id(vmap)
    hit = _MAP_MEMO.get(key)
    if hit is not None and hit[0]() is vmap:
        return hit[1]
    memo: dict[object, object] = {}

    def drop(ref: weakref.ref[VectorMap], key: int = key) -> None:
        if _MAP_MEMO.get(key, (None,))[0] is ref:
            del _MAP_MEMO[key]

    _MAP_MEMO[key] = (weakref.ref(vmap, drop), memo)
    return memo


def _signal_map(vmap: VectorMap) -> _SignalMap:
    memo = _map_memo(vmap)
    base = memo.get("signal_map")
    if not isinstance(base, _SignalMap):
        base = memo["signal_map"] = _SignalMap(vmap)
    return base


def signal_lanes(vmap: VectorMap, obs_signals: np.ndarray, obs_lanes: np.ndarray,
                 enc: pa.DictionaryArray | None = None) -> SignalLanes:
    """:class:`SignalLanes` of a log on ``vmap``, shared with earlier logs of the same map object; ``enc``: the
    :func:`_encode` of ``obs_signals``, when the caller has it."""
    base = _signal_map(vmap)
    extra = _extra_signals(base, obs_signals, obs_lanes, enc)
    memo = _map_memo(vmap)
    key = ("signals", extra)
    sl = memo.get(key)
    if not isinstance(sl, SignalLanes):
        sl = SignalLanes.__new__(SignalLanes)
        sl._build(base, extra)
        memo[key] = sl
    return sl


def map_tiles(vmap: VectorMap, cfg: RasterConfig) -> MapTiles:
    """:class:`MapTiles` of ``vmap`` for ``cfg``, shared by every log of the same map object (the tiles it has
    rendered are kept, up to its bound)."""
    memo = _map_memo(vmap)
    key = ("tiles", cfg)
    mt = memo.get(key)
    if not isinstance(mt, MapTiles):
        mt = memo[key] = MapTiles(vmap, cfg)
    return mt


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
    """:func:`_clip_polyline` of a fixed-point pixel polyline (int32, ``SHIFT`` fractional bits)."""
    return np.round(_clip_polyline(p.astype(np.float64), length_px * (1 << SHIFT))).astype(np.int32)


def _clip_polyline(p: np.ndarray, length_m: float) -> np.ndarray:
    """The first ``length_m`` of polyline p (N, 2) (all of it when ``length_m`` <= 0 or longer than p)."""
    if length_m <= 0 or len(p) < 2:
        return p
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    if cum[-1] <= length_m:
        return p
    k = int(np.searchsorted(cum, length_m))  # cum[k-1] < length_m <= cum[k]
    f = (length_m - cum[k - 1]) / max(cum[k] - cum[k - 1], 1e-12)
    return np.concatenate([p[:k], (p[k - 1] + f * (p[k] - p[k - 1]))[None]])


def _mid_line(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """A centreline for a lane stored without one: the mean of the boundaries' first and last points."""
    return 0.5 * (np.stack([left[0], left[-1]]) + np.stack([right[0], right[-1]]))


def _encode(values: np.ndarray) -> pa.DictionaryArray:
    """Dictionary encoding of string values (pyarrow: much cheaper than sorting Python strings with np.unique)."""
    return pa.array(np.asarray(values, dtype=object), pa.string()).dictionary_encode()


def _codes(values: np.ndarray, table: dict[str, int], default: int, enc: pa.DictionaryArray | None = None
           ) -> np.ndarray:
    """Map string values to int codes through their distinct values (one dict lookup per distinct value);
    ``enc``: their :func:`_encode`, when the caller has it already."""
    if not len(values):
        return np.zeros(0, np.int64)
    enc = _encode(values) if enc is None else enc
    lut = np.array([table.get(u, default) for u in enc.dictionary.to_pylist()], dtype=np.int64)
    return lut[enc.indices.to_numpy(zero_copy_only=False)]


def _frobenius(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    f = np.sqrt(xx.astype(np.float64) ** 2 + 2.0 * xy.astype(np.float64) ** 2 + yy.astype(np.float64) ** 2)
    return np.nan_to_num(f, nan=0.0)


class LogRasterizer:
    """Rasterize the events of one log. ``events`` is the log's slice of ``events.parquet``."""

    def __init__(self, log: LogData, vmap: VectorMap, events: pa.Table, ecfg: EventsConfig,
                 cfg: RasterConfig, *, tiles: MapTiles | None = None, signals: SignalLanes | None = None) -> None:
        self.cfg, self.ecfg = cfg, ecfg
        self.n = cfg.size_px
        self.res = cfg.resolution_m
        self.half = cfg.extent_m / 2
        tr = log.tracks
        ids = tr.track_id
        cls = tr.object_class
        cols = {
            "t": tr.timestamp_ns, "x": tr.x_m, "y": tr.y_m, "yaw": tr.yaw_rad,
            "vx": np.nan_to_num(tr.vx_mps.astype(np.float64)), "vy": np.nan_to_num(tr.vy_mps.astype(np.float64)),
            "ax": np.nan_to_num(tr.ax_mps2.astype(np.float64)), "ay": np.nan_to_num(tr.ay_mps2.astype(np.float64)),
            "len": tr.length_m.astype(np.float64), "wid": tr.width_m.astype(np.float64),
            "pos_f": _frobenius(tr.pos_cov_xx, tr.pos_cov_xy, tr.pos_cov_yy),
            "vel_f": _frobenius(tr.vel_cov_xx, tr.vel_cov_xy, tr.vel_cov_yy),
            "acc_f": _frobenius(tr.acc_cov_xx, tr.acc_cov_xy, tr.acc_cov_yy),
        }
        code_of = {c: k for k, c in enumerate(CLASS_CODES)}
        cls_code = _codes(cls, code_of, code_of["unknown"]).astype(np.uint8)
        if cfg.include_ego and len(log.ego):
            eg = log.ego
            m = len(eg)
            ids = np.concatenate([ids, np.full(m, EGO_TRACK_ID, dtype=object)])
            cls_code = np.concatenate([cls_code, np.full(m, code_of["vehicle"], np.uint8)])
            extra = {"t": eg.timestamp_ns, "x": eg.x_m, "y": eg.y_m, "yaw": eg.yaw_rad,
                     "vx": np.nan_to_num(eg.vx_mps.astype(np.float64)),
                     "vy": np.nan_to_num(eg.vy_mps.astype(np.float64)),
                     "len": np.full(m, cfg.ego_length_m), "wid": np.full(m, cfg.ego_width_m)}
            for k in cols:
                cols[k] = np.concatenate([cols[k], extra.get(k, np.zeros(m))])
        # Track codes in first-appearance order (pyarrow dictionary encoding; no string sort). Outputs do not
        # depend on the code order: entities are addressed by code only within this log.
        enc = pa.array(ids, pa.string()).dictionary_encode() if len(ids) else None
        self.track_ids = (np.asarray(enc.dictionary.to_pylist(), dtype=object) if enc is not None
                          else np.zeros(0, dtype=object))
        codes = enc.indices.to_numpy(zero_copy_only=False).astype(np.int64) if enc is not None else np.zeros(0, int)
        order = np.lexsort((cols["t"], codes))
        self.codes = codes[order]
        self.cols = {k: v[order] for k, v in cols.items()}
        self.cls_code = cls_code[order]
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
        n_u, n_t = len(self.u_t0), len(self.hist)
        if len(self.codes) and n_u:
            tol = round(ecfg.tolerance_s * NS)
            first = np.flatnonzero(np.r_[True, self.codes[1:] != self.codes[:-1]])  # codes 0..K-1, in order
            t_first = self.cols["t"][first]
            t_last = self.cols["t"][np.r_[first[1:], len(self.codes)] - 1]
            lo_u = self.u_t0 + int(self.hist.min()) - tol
            hi_u = self.u_t0 + int(self.hist.max()) + tol
            u_start = np.searchsorted(hi_u, t_first, side="left")
            cnt = np.maximum(np.searchsorted(lo_u, t_last, side="right") - u_start, 0)
            p_code = np.repeat(np.arange(len(first), dtype=np.int64), cnt)
            p_u = np.repeat(u_start, cnt) + (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt))
            order = np.lexsort((p_code, p_u))
            p_code, p_u = p_code[order], p_u[order]
            st = sample_states(self.codes, self.cols["t"], self.cols["x"], self.cols["y"], p_code,
                               self.u_t0[p_u][:, None] + self.hist[None, :], ecfg)
            self.p_code, self.p_row, self.p_x, self.p_y = p_code, st.row.reshape(-1, n_t), st.x, st.y
            self.w_off = np.searchsorted(p_u, np.arange(n_u + 1))
        else:
            self.p_code = np.zeros(0, dtype=np.int64)
            self.p_row = np.full((0, n_t), -1, dtype=np.int64)
            self.p_x = self.p_y = np.zeros((0, n_t))
            self.w_off = np.zeros(n_u + 1, dtype=np.int64)
        ev_codes = np.array([self.code_of_track.get(str(t), -1) for t in self.ev_track], dtype=np.int64)
        if (ev_codes < 0).any():
            from rotr_data.errors import InputError

            bad = int(np.flatnonzero(ev_codes < 0)[0])
            raise InputError(f"log {log.meta.log_id}: event {ev.column('event_id')[bad]} names track "
                             f"{self.ev_track[bad]!r}, which the canonical tracks do not contain")
        self.ev_code = ev_codes
        if len(ev_codes):
            # The target's own history, sampled per event (the same lookup as the window's, for one track).
            hs = sample_states(self.codes, self.cols["t"], self.cols["x"], self.cols["y"], ev_codes,
                               self.ev_t0[:, None] + self.hist[None, :], ecfg)
            self.th_row, self.th_x, self.th_y = hs.row.reshape(len(ev_codes), -1), hs.x, hs.y
            fs = sample_states(self.codes, self.cols["t"], self.cols["x"], self.cols["y"], ev_codes,
                               self.ev_t0[:, None] + self.fut[None, :], ecfg)
            self.f_valid, self.f_x, self.f_y = fs.valid, fs.x, fs.y
        self.tiles = tiles if tiles is not None else map_tiles(vmap, cfg)
        tl = log.traffic_lights
        sig_enc = _encode(tl.signal_id) if len(tl) else None  # shared by both uses below
        self.signals = signals if signals is not None else signal_lanes(vmap, tl.signal_id, tl.lane_ids, sig_enc)
        self._light_states(tl, sig_enc)
        self._win_u: int = -1
        self._win: tuple[np.ndarray, ...] = ()

    def _light_states(self, tl: object, sig_enc: pa.DictionaryArray | None = None) -> None:
        """``self.light[u, s, t]``: light code (0 = unknown/none) of signal s at frame t of window u."""
        sig_ids = self.signals.signal_ids
        u, t = len(self.u_t0), len(self.hist)
        self.light = np.zeros((u, len(sig_ids), t), dtype=np.uint8)
        if not len(tl) or not sig_ids or not u:  # type: ignore[arg-type]
            return
        index = {s: k for k, s in enumerate(sig_ids)}
        code = _codes(tl.signal_id, index, -1, sig_enc)  # type: ignore[attr-defined]
        keep = code >= 0
        src = np.flatnonzero(keep)  # row of each kept observation in ``tl``
        times = tl.timestamp_ns[keep]  # type: ignore[attr-defined]
        code = code[keep]
        # Sort by (signal, time). Observations are stored in time order, so a stable sort by signal alone
        # gives the same order (a radix sort on small codes); the full sort is kept for any other input.
        if len(times) < 2 or bool((times[1:] >= times[:-1]).all()):
            order = np.argsort(code.astype(np.int32 if len(sig_ids) >= 1 << 15 else np.int16), kind="stable")
        else:
            order = np.lexsort((times, code))
        code, times, src = code[order], times[order], src[order]
        ns = len(sig_ids)
        q = np.repeat(self.u_t0[:, None] + self.hist[None, :], ns, axis=0)
        qc = np.tile(np.arange(ns), u)
        lcfg = EventsConfig(tolerance_s=max(self.cfg.light_tolerance_s, 1e-9), interpolate=False)
        zeros = np.zeros(len(times))
        st = sample_states(code, times, zeros, zeros, qc, q, lcfg)
        # State codes of the sampled observations only (a few per window and signal, not every row).
        hit = np.flatnonzero(st.valid)
        state_code = {n: k for k, n in enumerate(LIGHT_CODES)}
        vals = np.zeros(st.valid.size, dtype=np.uint8)
        vals[hit] = _codes(tl.state[src[st.row.ravel()[hit]]], state_code, 0)  # type: ignore[attr-defined]
        self.light = vals.reshape(u, ns, t)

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

    def render(self, i: int) -> EventRaster:
        """The compact raster of event ``i`` (row ``i`` of the log's events)."""
        cfg, n, res, half = self.cfg, self.n, self.res, self.half
        u = self.ev_u[i]
        k_tgt = self.ev_code[i]
        t_rows = self.th_row[i]  # (T,)
        nt = len(t_rows)
        hx, hy = self.th_x[i], self.th_y[i]
        x0, y0 = float(hx[-1]), float(hy[-1])
        c = self.cols
        r0 = t_rows[-1]
        if cfg.align == "heading":
            j = max(0, nt - 3)
            mx, my = x0 - hx[j], y0 - hy[j]
            heading = float(np.arctan2(my, mx)) if np.hypot(mx, my) > 0.5 else float(c["yaw"][r0])
        else:
            heading = 0.0
        ch, sh = np.cos(heading), np.sin(heading)

        # --- entities at all frames, culled to the extent (plus their half-diagonal)
        kk, tt, rr, wx, wy, half_diag = self._window(u)
        # Cheap axis-aligned pre-cull in the map frame: a point within `reach` of the centre along both raster
        # axes is within reach * sqrt(2) along both map axes, whatever the rotation.
        lim = (half + half_diag) * 1.4143
        pre = np.flatnonzero((np.abs(wx - x0) <= lim) & (np.abs(wy - y0) <= lim))
        kk, tt, rr, half_diag = kk[pre], tt[pre], rr[pre], half_diag[pre]
        ex, ey = to_raster(wx[pre], wy[pre], x0, y0, ch, sh)
        reach = half + half_diag
        keep = (np.abs(ex) <= reach) & (np.abs(ey) <= reach)
        kk, tt, rr, ex, ey, half_diag = kk[keep], tt[keep], rr[keep], ex[keep], ey[keep], half_diag[keep]
        yaw = c["yaw"][rr] - heading
        vx, vy = rotate_vec(c["vx"][rr], c["vy"][rr], ch, sh)
        ax, ay = rotate_vec(c["ax"][rr], c["ay"][rr], ch, sh)
        state = np.stack([vx, vy, ax, ay, c["pos_f"][rr], c["vel_f"][rr], c["acc_f"][rr]], -1).astype(np.float32)
        col = np.floor((ex + half) / res).astype(np.int64)
        row = np.floor((half - ey) / res).astype(np.int64)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        flat = tt * (n * n) + row * n + col
        is_tgt = kk == k_tgt

        # --- boxes (sub-pixel cv2 coordinates; pixel centres are integers in cv2)
        cy, sy = np.cos(yaw), np.sin(yaw)
        hl, hw = 0.5 * c["len"][rr], 0.5 * c["wid"][rr]
        corner_l = np.array([1, 1, -1, -1])[None, :]
        corner_w = np.array([1, -1, -1, 1])[None, :]
        px = ex[:, None] + corner_l * (hl * cy)[:, None] - corner_w * (hw * sy)[:, None]
        py = ey[:, None] + corner_l * (hl * sy)[:, None] + corner_w * (hw * cy)[:, None]
        pts = _fix(np.stack([(px + half) / res - 0.5, (half - py) / res - 0.5], -1))  # (E, 4, 2)
        other = np.zeros((nt, n, n), dtype=np.uint8)
        target = np.zeros((nt, n, n), dtype=np.uint8)
        ccode = self.cls_code[rr]
        tgt = np.flatnonzero(is_tgt)
        for j in tgt:
            cv2.fillPoly(target[tt[j]], pts[j:j + 1], 1 << DYN_TARGET_SHIFT, lineType=cv2.LINE_8, shift=SHIFT)
        # One fillPoly per (frame, class): group the other entities once instead of per frame.
        oth = np.flatnonzero(~is_tgt)
        if len(oth):
            # One fillConvexPoly per box: a multi-polygon fillPoly fills overlaps even-odd (holes where two
            # boxes overlap); boxes are convex, and per-box calls are as cheap as detecting the overlaps.
            vals = (ccode[oth].astype(np.int64) << DYN_OTHER_SHIFT).tolist()
            for j, v, t_ in zip(oth.tolist(), vals, tt[oth].tolist()):
                cv2.fillConvexPoly(other[t_], pts[j], v, lineType=cv2.LINE_8, shift=SHIFT)

        # --- traffic-light masks: per distinct light configuration of the window
        lights = np.zeros((nt, n, n), dtype=np.uint8)
        counts = np.zeros(4, dtype=np.int64)
        sigs = self.signals
        if len(sigs.signal_ids):
            lim = half * np.sqrt(2) + 1.0
            near = np.flatnonzero((sigs.hi[:, 0] >= x0 - lim) & (sigs.lo[:, 0] <= x0 + lim)
                                  & (sigs.hi[:, 1] >= y0 - lim) & (sigs.lo[:, 1] <= y0 + lim))
            if len(near):
                codes = self.light[u][near]  # (S', T)
                for k in range(1, 4):
                    counts[k - 1] = int((codes == k).sum())
                counts[3] = int((codes == 0).sum())
                cache: dict[bytes, int] = {}
                geoms_px = None
                strip = cfg.light_mask == "strip"
                thick = max(1, round(cfg.light_strip_m / res))
                piece_px = (1 << SHIFT) * 1.0 / res  # 1 m pieces, in fixed-point pixels
                for t in range(nt):
                    key = codes[:, t].tobytes()
                    if key in cache:
                        lights[t] = lights[cache[key]]
                        continue
                    cache[key] = t
                    if geoms_px is None:
                        geoms_px = sigs.geometry_px(near, strip, x0, y0, ch, sh, half, res)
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

        layers = np.empty((1 + nt, n, n), dtype=np.uint8)
        layers[0] = self.tiles.crop(x0, y0, heading)
        np.bitwise_or(lights, other, out=layers[1:])
        layers[1:] |= target

        # --- states: target scalars per frame; others summed per pixel (collisions add)
        t_state = np.zeros((nt, 7), dtype=np.float32)
        t_pix = np.full(nt, -1, dtype=np.int32)
        ti = np.flatnonzero(is_tgt)
        t_state[tt[ti]] = state[ti]
        ok = ti[inside[ti]]
        t_pix[tt[ok]] = (row[ok] * n + col[ok]).astype(np.int32)
        oi = np.flatnonzero(~is_tgt & inside)
        if len(oi):
            order = np.argsort(flat[oi], kind="stable")
            fo = flat[oi][order]
            starts = np.flatnonzero(np.r_[True, fo[1:] != fo[:-1]])
            o_index = fo[starts].astype(np.int32)
            o_state = np.add.reduceat(state[oi][order].astype(np.float64), starts, axis=0).astype(np.float32)
        else:
            o_index = np.zeros(0, np.int32)
            o_state = np.zeros((0, 7), np.float32)

        # --- targets and metadata
        hxr, hyr = to_raster(hx, hy, x0, y0, ch, sh)
        h_valid = t_rows >= 0
        history_xy = np.where(h_valid[:, None], np.stack([hxr, hyr], -1), 0.0).astype(np.float32)
        f_valid = self.f_valid[i]
        fxr, fyr = to_raster(self.f_x[i], self.f_y[i], x0, y0, ch, sh)
        future_xy = np.where(f_valid[:, None], np.stack([fxr, fyr], -1), 0.0).astype(np.float32)
        f_cell = grid_cell(future_xy.astype(np.float64), cfg.extent_m, cfg.grid_cells, cfg.grid_forward_offset_m,
                           valid=f_valid).astype(np.int32)
        v0 = rotate_vec(c["vx"][r0], c["vy"][r0], ch, sh)
        a0 = rotate_vec(c["ax"][r0], c["ay"][r0], ch, sh)
        return EventRaster(
            layers=layers, target_state=t_state, target_pix=t_pix, others_index=o_index, others_state=o_state,
            future_xy=future_xy, future_valid=f_valid, future_cell=f_cell, history_xy=history_xy,
            history_valid=h_valid, t0_vel=np.array(v0, np.float32), t0_acc=np.array(a0, np.float32),
            map_from_raster=map_from_raster_matrix(x0, y0, heading), light_counts=counts,
        )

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
        vx, vy = rotate_vec(c["vx"][rr], c["vy"][rr], ch, sh)
        ax, ay = rotate_vec(c["ax"][rr], c["ay"][rr], ch, sh)
        state = np.stack([vx, vy, ax, ay, c["pos_f"][rr], c["vel_f"][rr], c["acc_f"][rr]], -1)
        is_tgt = kk == k_tgt
        return state[is_tgt], state[~is_tgt & inside]

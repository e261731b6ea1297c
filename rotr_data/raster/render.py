"""The raster kernel: canonical log + map + events -> one compact :class:`EventRaster` per event.

Per log, once:

* every track (and the ego, as the pseudo track ``__ego__``) is sampled at each event's history frame
  times with the events stage's rule (:func:`rotr_data.mining.sampling.sample_states`: nearest row within
  ``events.tolerance_s``) -- all events of one window share these samples;
* every signal is sampled at the same times (nearest observation within ``rasterize.light_tolerance_s``);
* the map is rendered lazily into palette-index tiles (:class:`MapTiles`), cropped per event with one
  ``cv2.warpAffine`` (nearest neighbour, so palette indices stay exact; unrotated, a slice of the tile);
* string ids (tracks, classes, signals) are encoded through the identity of their Python objects
  (:func:`_encode`), never converted row by row.

Per run of events (:data:`_CHUNK_EVENTS`, one numpy pass for all of them): entities are culled to the extent,
their states, box corners and pixels computed, the others' states summed per pixel, the signals near each
event found and their light geometry transformed. Per event: one ``cv2.fillConvexPoly`` per box, light masks
drawn per distinct light configuration of the window, the road crop.

Unknown values: NaN velocities, accelerations and covariance entries are written as 0 (``unknown`` and
``zero`` cannot be told apart in the tensor, as in the paper's input); the stored validity masks only cover
positions (``history_valid``, ``future_valid``).
"""

from __future__ import annotations

import ctypes
import weakref
from dataclasses import dataclass
from itertools import pairwise

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.containers import full_object
from rotr_data.canonical.store import LogData, VectorMap, polylines_to_numpy
from rotr_data.mining.config import NS, EventsConfig
from rotr_data.mining.sampling import sample_states
from rotr_data.raster.geometry import grid_cell, rotate_vec, to_raster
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
    return _split(pts[:, :2], off)


def _split(pts: np.ndarray, off: np.ndarray) -> list[np.ndarray]:
    """The rows of the ragged array (pts, off) as views (``np.split`` makes the same views, several times slower)."""
    return [pts[a:b] for a, b in pairwise(off.tolist())]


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
        # All layers' geometries in one ragged table, layer by layer, so a tile selects and transforms its
        # points in one pass (``_g_layer``: the index in ``self.layers`` of each geometry).
        if self.layers:
            counts = [len(lo) for _, _, _, _, lo, _ in self.layers]
            self._g_layer = np.repeat(np.arange(len(self.layers)), counts)
            self._g_pts = np.concatenate([pts for _, pts, _, _, _, _ in self.layers])
            starts = np.cumsum([0] + [len(pts) for _, pts, _, _, _, _ in self.layers])
            self._g_off = np.concatenate([[0]] + [off[1:] + a for (_, _, off, _, _, _), a in zip(self.layers, starts)])
            self._g_lo = np.concatenate([lo for _, _, _, _, lo, _ in self.layers])
            self._g_hi = np.concatenate([hi for _, _, _, _, _, hi in self.layers])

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
            lo, hi = self._g_lo, self._g_hi
            sel = (np.flatnonzero((hi[:, 0] >= x0) & (lo[:, 0] <= x1) & (hi[:, 1] >= y0) & (lo[:, 1] <= y1))
                   if self.layers else np.zeros(0, dtype=np.int64))
            if len(sel):
                sp, so = _ragged(self._g_pts, self._g_off, sel)
                # cv2 puts pixel centres on integer coordinates, hence the -0.5.
                fx = _fix(np.stack([(sp[:, 0] - x0) / self.res - 0.5, (y1 - sp[:, 1]) / self.res - 0.5], -1))
                geoms = _split(fx, so)
                bounds = np.searchsorted(self._g_layer[sel], np.arange(len(self.layers) + 1)).tolist()
                for k, (code, _, _, filled, _, _) in enumerate(self.layers):  # painter's order
                    pts = geoms[bounds[k]:bounds[k + 1]]
                    if not pts:
                        continue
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
        if c == 1.0 and s == 0.0:
            # No rotation: the nearest-neighbour warp is a shift by the rounded offset, i.e. a slice -- except
            # where an offset is (nearly) half a pixel, where the warp's own rounding decides (kept below).
            tx, ty = float(m[0, 2]), float(m[1, 2])
            if abs(tx - np.floor(tx) - 0.5) > 1e-3 and abs(ty - np.floor(ty) - 0.5) > 1e-3:
                c0, r0 = int(np.floor(tx + 0.5)), int(np.floor(ty + 0.5))
                if 0 <= c0 <= img.shape[1] - n and 0 <= r0 <= img.shape[0] - n:
                    return img[r0:r0 + n, c0:c0 + n].copy()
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
                   enc: _Encoded | None = None) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """Signals observed in the log but absent from the map's association, each with the lane ids of its first
    observation, sorted: one pass over the distinct ids (pyarrow dictionary encoding), not over every row."""
    if not len(obs_signals):
        return ()
    enc = _encode(obs_signals) if enc is None else enc
    if enc.has_null:  # a missing id is the signal "None", as str() names it: the row-wise rule
        extra: dict[str, tuple[str, ...]] = {}
        for sig, lids in zip(obs_signals, obs_lanes):
            if str(sig) not in base.approach and str(sig) not in extra:
                extra[str(sig)] = tuple(lids or [])
        return tuple(sorted(extra.items()))
    return tuple(sorted((name, tuple(obs_lanes[f] or [])) for name, f in zip(enc.names, enc.first.tolist())
                        if name not in base.approach))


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
                 enc: _Encoded | None = None) -> SignalLanes:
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


@dataclass
class _Encoded:
    """Distinct values of an object array and the code of every row (codes in first-appearance order, as
    pyarrow's ``dictionary_encode`` numbers them)."""

    codes: np.ndarray
    """int64 per row."""
    names: list[str | None]
    """The distinct values, by code."""
    first: np.ndarray
    """int64 per code: the first row holding it."""

    @property
    def has_null(self) -> bool:
        return None in self.names


def _encode(values: np.ndarray) -> _Encoded:
    """Dictionary encoding of an object array of ``str`` (``None`` allowed).

    The canonical containers hold one Python object per distinct string (:mod:`rotr_data.canonical.containers`),
    so rows are first grouped by object identity -- a hash of the object pointers, no string conversion -- and
    only the distinct objects are compared as strings (equal strings held by different objects share a code).
    """
    v = np.ascontiguousarray(np.asarray(values, dtype=object))
    if not len(v):
        return _Encoded(np.zeros(0, np.int64), [], np.zeros(0, np.int64))
    # The pointers of the row objects, copied out of the array's own buffer (the array keeps them alive).
    buf = (ctypes.c_char * (v.size * v.itemsize)).from_address(v.ctypes.data)
    ptr = np.frombuffer(buf, dtype=np.uintp).copy()
    obj_code, obj_first = _group_pointers(ptr)
    objs = v[obj_first]
    if not all(o is None or type(o) is str for o in objs.tolist()):  # anything else: as pyarrow reads it
        return _encode(np.asarray(pa.array(v, pa.string()).to_pylist(), dtype=object))
    lut = np.empty(len(objs), dtype=np.int64)
    code_of: dict[str | None, int] = {}
    names: list[str | None] = []
    first: list[int] = []
    for k in np.argsort(obj_first, kind="stable").tolist():  # objects in first-appearance order
        name = objs[k]
        c = code_of.get(name)
        if c is None:
            c = code_of[name] = len(names)
            names.append(name)
            first.append(int(obj_first[k]))
        lut[k] = c
    return _Encoded(lut[obj_code], names, np.asarray(first, dtype=np.int64))


_FIB = np.uint64(0x9E3779B97F4A7C15)
"""2^64 / golden ratio: the multiplier of the Fibonacci hashing of :func:`_group_pointers`."""


def _group_pointers(ptr: np.ndarray, bits: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Group equal values of ``ptr`` (uintp, non-zero): (group of every row, first row of every group).

    A direct-mapped hash table (Fibonacci hashing into ``2^bits`` slots; small, so it stays in cache), a handful
    of vector passes instead of a sort of every row: each slot keeps one of the pointers hashed to it, and the
    rows of the other pointers of a slot (few: an id column holds few distinct objects) are grouped by sorting
    just those rows; when they are many, the grouping starts again with a table of 2^16 slots."""
    n = len(ptr)
    slot = (((ptr >> np.uintp(4)).astype(np.uint64) * _FIB) >> np.uint64(64 - bits)).astype(np.intp)
    table = np.zeros(1 << bits, dtype=np.uintp)
    table[slot] = ptr
    used = np.flatnonzero(table)
    lut = np.empty(1 << bits, dtype=np.intp)
    lut[used] = np.arange(len(used))
    code = lut[slot]
    n_groups = len(used)
    miss = np.flatnonzero(table[slot] != ptr)
    if len(miss) > n // 8 and bits < 16:
        return _group_pointers(ptr, 16)
    if len(miss):  # pointers not kept in their slot: never equal to a kept one
        _, inv = np.unique(ptr[miss], return_inverse=True)
        code[miss] = n_groups + inv.ravel()
        n_groups += int(inv.max()) + 1
    first = np.full(n_groups, n, dtype=np.int64)
    np.minimum.at(first, code, np.arange(n, dtype=np.int64))
    return code, first


def _codes(values: np.ndarray, table: dict[str, int], default: int, enc: _Encoded | None = None) -> np.ndarray:
    """Map string values to int codes through their distinct values (one dict lookup per distinct value);
    ``enc``: their :func:`_encode`, when the caller has it already."""
    if not len(values):
        return np.zeros(0, np.int64)
    enc = _encode(values) if enc is None else enc
    lut = np.array([table.get(u, default) if u is not None else default for u in enc.names], dtype=np.int64)
    return lut[enc.codes]


def _frobenius(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    f = np.sqrt(xx.astype(np.float64) ** 2 + 2.0 * xy.astype(np.float64) ** 2 + yy.astype(np.float64) ** 2)
    return np.nan_to_num(f, nan=0.0)


_CHUNK_EVENTS = 256
"""Events whose numpy work :meth:`LogRasterizer.render` does in one pass (bounds the memory of a pass)."""


@dataclass
class _Chunk:
    """Per-event values of a run of events (``lo`` onwards), computed together; see :meth:`LogRasterizer._chunk`.

    Entity samples kept (culled) are rows of ``tt``/``pts``, event ``e``'s being ``e_off[e]:e_off[e + 1]``;
    ``tgt``/``oth`` index the target's and the other entities' rows, ``tgt_off``/``oth_off`` their per-event runs.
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
    oth: np.ndarray
    oth_val: np.ndarray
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
            ids = np.concatenate([ids, full_object(m, EGO_TRACK_ID)])  # one str object: see _encode
            cls_code = np.concatenate([cls_code, np.full(m, code_of["vehicle"], np.uint8)])
            extra = {"t": eg.timestamp_ns, "x": eg.x_m, "y": eg.y_m, "yaw": eg.yaw_rad,
                     "vx": np.nan_to_num(eg.vx_mps.astype(np.float64)),
                     "vy": np.nan_to_num(eg.vy_mps.astype(np.float64)),
                     "len": np.full(m, cfg.ego_length_m), "wid": np.full(m, cfg.ego_width_m)}
            for k in cols:
                cols[k] = np.concatenate([cols[k], extra.get(k, np.zeros(m))])
        # Track codes in first-appearance order (pyarrow dictionary encoding; no string sort). Outputs do not
        # depend on the code order: entities are addressed by code only within this log.
        enc = _encode(ids)
        self.track_ids = np.asarray(enc.names, dtype=object)
        codes = enc.codes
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
        self._all: tuple[np.ndarray, ...] | None = None
        self._chunk_k: int = -1
        self._chunk_v: _Chunk | None = None

    def _light_states(self, tl: object, sig_enc: _Encoded | None = None) -> None:
        """``self.light[u, s, t]``: light code (0 = unknown/none) of signal s at frame t of window u."""
        sig_ids = self.signals.signal_ids
        u, t = len(self.u_t0), len(self.hist)
        self.light = np.zeros((u, len(sig_ids), t), dtype=np.uint8)
        if not len(tl) or not sig_ids or not u:  # type: ignore[arg-type]
            return
        lcfg = EventsConfig(tolerance_s=max(self.cfg.light_tolerance_s, 1e-9), interpolate=False)
        tol = round(lcfg.tolerance_s * NS)  # sample_states's
        # Only observations within the tolerance of some frame time can be sampled (nearest within tolerance):
        # the others are dropped first, so the sort and the lookup see a few rows per frame, not the whole log.
        times = tl.timestamp_ns  # type: ignore[attr-defined]
        qt = np.unique(self.u_t0[:, None] + self.hist[None, :])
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
            return
        enc = sig_enc if sig_enc is not None else _encode(tl.signal_id)  # type: ignore[attr-defined]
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
        q = np.repeat(self.u_t0[:, None] + self.hist[None, :], ns, axis=0)
        qc = np.tile(np.arange(ns), u)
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
        cfg, n, res, half = self.cfg, self.n, self.res, self.half
        lo, hi = k * _CHUNK_EVENTS, min((k + 1) * _CHUNK_EVENTS, len(self.ev_t0))
        ne = hi - lo
        c = self.cols
        u = self.ev_u[lo:hi]
        t_rows = self.th_row[lo:hi]  # (E, T)
        nt = t_rows.shape[1]
        hx, hy = self.th_x[lo:hi], self.th_y[lo:hi]
        x0, y0 = hx[:, -1].copy(), hy[:, -1].copy()
        r0 = t_rows[:, -1]
        if cfg.align == "heading":
            j = max(0, nt - 3)
            mx, my = x0 - hx[:, j], y0 - hy[:, j]
            heading = np.where(np.hypot(mx, my) > 0.5, np.arctan2(my, mx), c["yaw"][r0])
        else:
            heading = np.zeros(ne)
        ch, sh = np.cos(heading), np.sin(heading)

        # --- entity samples of every event (its window's), culled to the extent (plus their half-diagonal)
        s_code, s_t, s_row, s_x, s_y, s_hd, s_off = self._samples()
        a, b = s_off[u], s_off[u + 1]
        lens = b - a
        ev = np.repeat(np.arange(ne), lens)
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
        kk, tt, rr = s_code[idx], s_t[idx], s_row[idx]
        ech, esh = ch[ev], sh[ev]
        yaw = c["yaw"][rr] - heading[ev]
        vx, vy = rotate_vec(c["vx"][rr], c["vy"][rr], ech, esh)
        ax, ay = rotate_vec(c["ax"][rr], c["ay"][rr], ech, esh)
        state = np.stack([vx, vy, ax, ay, c["pos_f"][rr], c["vel_f"][rr], c["acc_f"][rr]], -1).astype(np.float32)
        col = np.floor((ex + half) / res).astype(np.int64)
        row = np.floor((half - ey) / res).astype(np.int64)
        inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
        flat = tt * (n * n) + row * n + col
        is_tgt = kk == self.ev_code[lo:hi][ev]

        # --- box corners (sub-pixel cv2 coordinates; pixel centres are integers in cv2)
        cy, sy = np.cos(yaw), np.sin(yaw)
        hl, hw = 0.5 * c["len"][rr], 0.5 * c["wid"][rr]
        corner_l = np.array([1, 1, -1, -1])[None, :]
        corner_w = np.array([1, -1, -1, 1])[None, :]
        px = ex[:, None] + corner_l * (hl * cy)[:, None] - corner_w * (hw * sy)[:, None]
        py = ey[:, None] + corner_l * (hl * sy)[:, None] + corner_w * (hw * cy)[:, None]
        pts = _fix(np.stack([(px + half) / res - 0.5, (half - py) / res - 0.5], -1))  # (P, 4, 2)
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
        oi = np.flatnonzero(~is_tgt & inside)
        if len(oi):
            # Per event, the stable order of its pixels: one stable sort of (event, pixel) keys.
            order = oi[np.argsort(ev[oi] * (nt * n * n) + flat[oi], kind="stable")]
            fo, eo = flat[order], ev[order]
            starts = np.flatnonzero(np.r_[True, (fo[1:] != fo[:-1]) | (eo[1:] != eo[:-1])])
            o_index = fo[starts].astype(np.int32)
            o_state = np.add.reduceat(state[order].astype(np.float64), starts, axis=0).astype(np.float32)
            o_off = np.searchsorted(eo[starts], np.arange(ne + 1))
        else:
            o_index, o_state = np.zeros(0, np.int32), np.zeros((0, 7), np.float32)
            o_off = np.zeros(ne + 1, dtype=np.int64)

        # --- targets and metadata
        hxr, hyr = to_raster(hx, hy, x0[:, None], y0[:, None], ch[:, None], sh[:, None])
        h_valid = t_rows >= 0
        history_xy = np.where(h_valid[..., None], np.stack([hxr, hyr], -1), 0.0).astype(np.float32)
        f_valid = self.f_valid[lo:hi]
        fxr, fyr = to_raster(self.f_x[lo:hi], self.f_y[lo:hi], x0[:, None], y0[:, None], ch[:, None], sh[:, None])
        future_xy = np.where(f_valid[..., None], np.stack([fxr, fyr], -1), 0.0).astype(np.float32)
        f_cell = grid_cell(future_xy.astype(np.float64), cfg.extent_m, cfg.grid_cells, cfg.grid_forward_offset_m,
                           valid=f_valid).astype(np.int32)
        v0 = np.stack(rotate_vec(c["vx"][r0], c["vy"][r0], ch, sh), -1).astype(np.float32)
        a0 = np.stack(rotate_vec(c["ax"][r0], c["ay"][r0], ch, sh), -1).astype(np.float32)
        mfr = np.zeros((ne, 3, 3))
        mfr[:, 0, 0], mfr[:, 0, 1], mfr[:, 0, 2] = ch, -sh, x0
        mfr[:, 1, 0], mfr[:, 1, 1], mfr[:, 1, 2] = sh, ch, y0
        mfr[:, 2, 2] = 1.0
        # --- traffic lights: the signals near each event (their bounding boxes), their counts by light code,
        # and the fixed-point raster geometry of those drawn at some frame, all transformed in one pass
        l_counts = np.zeros((ne, 4), dtype=np.int64)
        l_sig: list[np.ndarray] = [np.zeros(0, np.int64)] * ne
        l_geom: list[list[list[np.ndarray]]] = [[] for _ in range(ne)]
        sigs = self.signals
        if len(sigs.signal_ids):
            lim = half * np.sqrt(2) + 1.0
            near = ((sigs.hi[None, :, 0] >= (x0 - lim)[:, None]) & (sigs.lo[None, :, 0] <= (x0 + lim)[:, None])
                    & (sigs.hi[None, :, 1] >= (y0 - lim)[:, None]) & (sigs.lo[None, :, 1] <= (y0 + lim)[:, None]))
            lc = self.light[u]  # (E, S, T)
            for code in range(4):
                l_counts[:, code - 1 if code else 3] = ((lc == code) & near[:, :, None]).sum(axis=(1, 2))
            pe, ps = np.nonzero(near & lc.any(axis=2))  # per event, its signals in order
            if len(pe):
                strip = cfg.light_mask == "strip"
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
        self._chunk_v = _Chunk(
            lo=lo, l_counts=l_counts, l_sig=l_sig, l_geom=l_geom, x0=x0.tolist(), y0=y0.tolist(),
            heading=heading.tolist(),
            e_off=e_off.tolist(), tt=tt, pts=pts, tgt=tgt, tgt_off=np.searchsorted(tgt, e_off).tolist(),
            oth=oth, oth_val=oth_val, oth_off=np.searchsorted(oth, e_off).tolist(),
            t_state=t_state, t_pix=t_pix, o_index=o_index, o_state=o_state, o_off=o_off.tolist(),
            history_xy=history_xy, h_valid=h_valid, future_xy=future_xy, f_valid=f_valid, f_cell=f_cell,
            v0=v0, a0=a0, mfr=mfr)
        self._chunk_k = k
        return self._chunk_v

    def render(self, i: int) -> EventRaster:
        """The compact raster of event ``i`` (row ``i`` of the log's events)."""
        cfg, n, res = self.cfg, self.n, self.res
        ck = self._chunk(i)
        e = i - ck.lo
        u = self.ev_u[i]
        nt = ck.t_pix.shape[1]
        x0, y0, heading = ck.x0[e], ck.y0[e], ck.heading[e]

        # --- boxes: the target's with fillPoly, the others' with one fillConvexPoly each (a multi-polygon
        # fillPoly fills overlaps even-odd, leaving holes where two boxes overlap; boxes are convex)
        other = np.zeros((nt, n, n), dtype=np.uint8)
        target = np.zeros((nt, n, n), dtype=np.uint8)
        pts, tt = ck.pts, ck.tt
        for j in ck.tgt[ck.tgt_off[e]:ck.tgt_off[e + 1]].tolist():
            cv2.fillPoly(target[tt[j]], pts[j:j + 1], 1 << DYN_TARGET_SHIFT, lineType=cv2.LINE_8, shift=SHIFT)
        a, b = ck.oth_off[e], ck.oth_off[e + 1]
        if b > a:
            oth = ck.oth[a:b]
            for p, v, t_ in zip(pts[oth], ck.oth_val[a:b].tolist(), tt[oth].tolist()):
                cv2.fillConvexPoly(other[t_], p, v, lineType=cv2.LINE_8, shift=SHIFT)

        # --- traffic-light masks: per distinct light configuration of the window
        lights = None
        counts = ck.l_counts[e].copy()
        near = ck.l_sig[e]  # the signals near the event drawn at some frame
        if len(near):
            lights = np.zeros((nt, n, n), dtype=np.uint8)
            codes = self.light[u][near]  # (S', T)
            geoms_px = ck.l_geom[e]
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

        layers = np.empty((1 + nt, n, n), dtype=np.uint8)
        layers[0] = self.tiles.crop(x0, y0, heading)
        np.bitwise_or(other, target, out=layers[1:])
        if lights is not None:
            layers[1:] |= lights

        # --- states and metadata: slices of the chunk's
        o0, o1 = ck.o_off[e], ck.o_off[e + 1]
        return EventRaster(
            layers=layers, target_state=ck.t_state[e].copy(), target_pix=ck.t_pix[e].copy(),
            others_index=ck.o_index[o0:o1].copy(), others_state=ck.o_state[o0:o1].copy(),
            future_xy=ck.future_xy[e].copy(), future_valid=ck.f_valid[e].copy(), future_cell=ck.f_cell[e].copy(),
            history_xy=ck.history_xy[e].copy(), history_valid=ck.h_valid[e].copy(), t0_vel=ck.v0[e].copy(),
            t0_acc=ck.a0[e].copy(), map_from_raster=ck.mfr[e].copy(), light_counts=counts,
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

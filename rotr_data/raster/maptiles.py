"""The map's part of the raster kernel: palette-index road tiles (:class:`MapTiles`) and the junction lane
connections each signal governs (:class:`SignalLanes`), both derived once per map object and shared by every
log drawn on it (:func:`map_tiles`, :func:`signal_lanes`)."""

from __future__ import annotations

import weakref
from itertools import pairwise

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from rotr_data.canonical.store import VectorMap, polylines_to_numpy
from rotr_data.geometry.ragged import split_rows as _split
from rotr_data.geometry.ragged import take_rows as _ragged
from rotr_data.raster.encode import _encode, _Encoded
from rotr_data.raster.spec import ROAD_PALETTE, RasterConfig

SHIFT = 4
"""Fractional bits of the cv2 drawing coordinates (1/16 px), so boxes are placed with sub-pixel accuracy."""
_SOLID = {"solid", "double_solid", "solid_dashed", "dashed_solid"}


def _fix(pts: np.ndarray) -> np.ndarray:
    return np.round(pts * (1 << SHIFT)).astype(np.int32)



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

    def crop(self, x0: float, y0: float, heading: float, out: np.ndarray | None = None) -> np.ndarray:
        """Road palette indices uint8 (H, W) of the raster centred at map point (x0, y0), rotated by heading;
        written into ``out`` (a C-contiguous uint8 (H, W) array) when given."""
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
                    if out is None:
                        return img[r0:r0 + n, c0:c0 + n].copy()
                    out[...] = img[r0:r0 + n, c0:c0 + n]
                    return out
        return cv2.warpAffine(img, m, (n, n), dst=out, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)


class _SignalMap:
    """The map's part of :class:`SignalLanes` (lane graph, boundaries, the map's signal association)."""

    def __init__(self, vmap: VectorMap) -> None:
        lanes = vmap.lanes
        self.index = {lid: k for k, lid in enumerate(lanes.column("lane_id").to_pylist())}
        self.succ = lanes.column("successors").to_pylist()
        self.inter = lanes.column("is_intersection").to_pylist()
        # Boundaries and centrelines as ragged arrays (planar points, row offsets): only the junction lanes a
        # signal governs are read (:meth:`SignalLanes._build`).
        self.left, self.right, self.centre = (_planar(lanes.column(c)) for c in
                                              ("left_boundary", "right_boundary", "centerline"))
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
        index, succ, inter = base.index, base.succ, base.inter
        (lp, lo_), (rp, ro), (cp, co) = base.left, base.right, base.centre
        self.signal_ids = sorted(approach)
        lanes: list[int] = []  # the junction lanes of every signal, signal after signal
        first = [0]
        for sig in self.signal_ids:
            junction: list[int] = []
            for lid in approach[sig]:
                k = index.get(lid)
                if k is None:
                    continue
                if inter[k]:
                    junction.append(k)
                junction += [index[s] for s in succ[k] if s in index and inter[index[s]]]
            lanes += [k for k in dict.fromkeys(junction) if lo_[k + 1] > lo_[k] and ro[k + 1] > ro[k]]
            first.append(len(lanes))
        ks = np.asarray(lanes, dtype=np.int64)
        g_first = np.asarray(first, dtype=np.int64)
        # Polygons: each lane's ring, its left boundary then its right one reversed (lane_ring), all at once.
        nl, nr = lo_[ks + 1] - lo_[ks], ro[ks + 1] - ro[ks]
        p_off = np.zeros(len(ks) + 1, dtype=np.int64)
        np.cumsum(nl + nr, out=p_off[1:])
        pos = np.arange(int(p_off[-1]), dtype=np.int64) - np.repeat(p_off[:-1], nl + nr)
        ra, rb = np.repeat(nl, nl + nr), np.repeat(ks, nl + nr)
        idx = np.where(pos < ra, lo_[rb] + pos, len(lp) + ro[rb + 1] - 1 - (pos - ra))
        p_pts = np.concatenate([lp, rp])[idx].astype(np.float64)
        # Centrelines: the stored one where it has two points or more, else _mid_line of the boundaries.
        nc = co[ks + 1] - co[ks]
        mid = nc <= 1
        km = ks[mid]
        ends = 0.5 * (np.stack([lp[lo_[km]], lp[lo_[km + 1] - 1]], 1) + np.stack([rp[ro[km]], rp[ro[km + 1] - 1]], 1))
        c_len = np.where(mid, 2, nc)
        c_off = np.zeros(len(ks) + 1, dtype=np.int64)
        np.cumsum(c_len, out=c_off[1:])
        pos = np.arange(int(c_off[-1]), dtype=np.int64) - np.repeat(c_off[:-1], c_len)
        m_row = np.cumsum(mid) - 1  # each lane's row in ``ends`` (where it has one)
        idx = np.where(np.repeat(mid, c_len), len(cp) + 2 * np.repeat(m_row, c_len) + pos,
                       np.repeat(co[ks], c_len) + pos)
        c_pts = np.concatenate([cp, ends.reshape(-1, 2)])[idx].astype(np.float64)
        self.flat_polys, self.flat_centres = (p_pts, p_off, g_first), (c_pts, c_off, g_first)
        # Bounds of each signal's polygons (which contain the centrelines); none: inf / -inf.
        self.lo = np.full((len(self.signal_ids), 2), np.inf)
        self.hi = np.full((len(self.signal_ids), 2), -np.inf)
        has = np.flatnonzero(g_first[1:] > g_first[:-1])
        if len(has):
            starts = p_off[g_first[has]]
            self.lo[has] = np.minimum.reduceat(p_pts, starts, axis=0)
            self.hi[has] = np.maximum.reduceat(p_pts, starts, axis=0)

    @property
    def polys(self) -> list[list[np.ndarray]]:
        """Per signal, the polygons (N, 2) of its junction lane connections."""
        return _unflatten(self.flat_polys)

    @property
    def centres(self) -> list[list[np.ndarray]]:
        """Per signal, the centrelines (N, 2) of its junction lane connections."""
        return _unflatten(self.flat_centres)


def _planar(col: pa.ChunkedArray) -> tuple[np.ndarray, np.ndarray]:
    """A polyline column as a ragged array of planar points: (points (P, 2), offsets (N + 1,))."""
    pts, off = polylines_to_numpy(col, 3)
    return pts[:, :2], off


def _unflatten(flat: tuple[np.ndarray, np.ndarray, np.ndarray]) -> list[list[np.ndarray]]:
    """The per-signal lists of arrays of a (points, offsets, first array of each signal) triple."""
    rows = _split(*flat[:2])
    first = flat[2].tolist()
    return [rows[a:b] for a, b in pairwise(first)]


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

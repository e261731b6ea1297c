"""Straightforward baseline: per event and per frame, re-render everything into a dense float32
(T, 20, H, W) tensor (map polygons re-drawn each frame, one fillPoly per entity, no caches), then write
dense zstd-3 Arrow IPC shards. Used by bench/bench_raster.py as the reference of every figure.

Helper module, imported by bench/bench_raster.py: not a script (no ``__main__``, no ``--smoke``); its code runs
in ``python bench/bench_raster.py --smoke``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pyarrow as pa

from rotr_data.raster.maptiles import SHIFT, _fix
from rotr_data.raster.render import LogRasterizer
from rotr_data.raster.spec import (
    CLASS_CODES,
    CLASS_COLORS,
    LIGHT_CODES,
    LIGHT_COLORS,
    ROAD_COLORS,
    ROAD_PALETTE,
    TARGET_BOX_COLOR,
)


def render_dense(ras: LogRasterizer, i: int) -> np.ndarray:
    """Dense float32 (T, 20, H, W) of event ``i``, rendered naively (reuses only the sampled states)."""
    n, res, half = ras.n, ras.res, ras.half
    u, k_tgt = ras.ev_u[i], ras.ev_code[i]
    # The window's entity samples (the rasterizer's per-window CSR: the tracks present in window u).
    a, b = ras.w_off[u], ras.w_off[u + 1]
    codes, rows, wx, wy = ras.p_code[a:b], ras.p_row[a:b], ras.p_x[a:b], ras.p_y[a:b]
    nt = rows.shape[1]
    x0, y0 = float(ras.th_x[i, -1]), float(ras.th_y[i, -1])
    out = np.zeros((nt, 20, n, n), dtype=np.float32)
    c = ras.cols

    def px(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return _fix(np.stack([(x - x0 + half) / res - 0.5, (half - (y - y0)) / res - 0.5], -1))

    for t in range(nt):
        road = np.zeros((n, n, 3), np.uint8)
        for code, gpts, goff, filled, _lo, _hi in ras.tiles.layers:
            col = ROAD_COLORS[ROAD_PALETTE[code]]
            for g in np.split(gpts, goff[1:-1]):  # the layer's geometries (stored columnar: points + offsets)
                p = px(g[:, 0], g[:, 1])
                if filled:
                    cv2.fillPoly(road, [p], col, shift=SHIFT)
                else:
                    cv2.polylines(road, [p], False, col, shift=SHIFT)
        dyn = np.zeros((n, n, 3), np.uint8)
        sigs = ras.signals
        for k in (1, 2, 3):
            for s in range(len(sigs.signal_ids)):
                if ras.light[u, s, t] == k:
                    for p in sigs.polys[s]:
                        cv2.fillPoly(dyn, [px(p[:, 0], p[:, 1])], LIGHT_COLORS[LIGHT_CODES[k]], shift=SHIFT)
        for j in list(np.flatnonzero(rows[:, t] >= 0)):
            r, kk = rows[j, t], codes[j]
            ex, ey = wx[j, t], wy[j, t]
            cy, sy = np.cos(c["yaw"][r]), np.sin(c["yaw"][r])
            hl, hw = c["len"][r] / 2, c["wid"][r] / 2
            cx = ex + np.array([1, 1, -1, -1]) * hl * cy - np.array([1, -1, -1, 1]) * hw * sy
            cyy = ey + np.array([1, 1, -1, -1]) * hl * sy + np.array([1, -1, -1, 1]) * hw * cy
            color = TARGET_BOX_COLOR if kk == k_tgt else CLASS_COLORS[CLASS_CODES[ras.cls_code[r]]]
            cv2.fillPoly(dyn, [px(cx, cyy)], color, shift=SHIFT)
            cc = int(np.floor((ex - x0 + half) / res))
            rr = int(np.floor((half - (ey - y0)) / res))
            if 0 <= cc < n and 0 <= rr < n:
                vals = [c["vx"][r], c["vy"][r], c["ax"][r], c["ay"][r], c["pos_f"][r], c["vel_f"][r], c["acc_f"][r]]
                base = 0 if kk == k_tgt else 7
                out[t, base:base + 7, rr, cc] += np.asarray(vals, np.float32)
        out[t, 14:17] = np.moveaxis(dyn, -1, 0) / 255.0
        out[t, 17:20] = np.moveaxis(road, -1, 0) / 255.0
    return out


def write_dense_shard(path: str, tensors: list[np.ndarray], event_ids: list[str]) -> int:
    """Dense float32 tensors in a zstd-3 Arrow IPC file (fixed-size binary column); returns bytes."""
    width = tensors[0].nbytes
    schema = pa.schema([("event_id", pa.string()), ("tensor", pa.binary(width))])
    opts = pa.ipc.IpcWriteOptions(compression=pa.Codec("zstd", 3))
    with pa.OSFile(path, "wb") as f, pa.ipc.new_file(f, schema, options=opts) as w:
        for s in range(0, len(tensors), 16):
            w.write_batch(pa.record_batch([pa.array(event_ids[s:s + 16]),
                                           pa.array([t.tobytes() for t in tensors[s:s + 16]], pa.binary(width))],
                                          schema=schema))
    import os

    return os.path.getsize(path)

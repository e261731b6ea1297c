"""Frames and grids of the raster (see :mod:`rotr_data.raster.spec` for the pixel convention; the frame
transforms themselves are :mod:`rotr_data.geometry.se2`).

* ``raster_from_map``: a map point ``p`` (m) maps to ``R(heading)^T (p - p0)`` where ``p0`` is the target's
  t0 position and ``heading`` is 0 under ``align: map`` and the target's t0 heading under ``align: heading``.
* ``map_from_raster`` is the inverse, stored per event as a 3x3 homogeneous matrix (float64).
* Occupancy grid: ``grid_cells`` x ``grid_cells`` cells over the same extent, centred on raster point
  ``(grid_forward_offset_m, 0)``; cell ``(r, c)`` has flat index ``r * grid_cells + c``; points outside are -1.
"""

from __future__ import annotations

import numpy as np


def grid_cell(xy: np.ndarray, extent_m: float, cells: int, forward_offset_m: float = 0.0,
              valid: np.ndarray | None = None) -> np.ndarray:
    """Raster-frame points (..., 2) m -> flat occupancy-grid cell index int64 (...), -1 outside/invalid."""
    cell = extent_m / cells
    col = np.floor((xy[..., 0] - forward_offset_m + extent_m / 2) / cell)
    row = np.floor((extent_m / 2 - xy[..., 1]) / cell)
    inside = (col >= 0) & (col < cells) & (row >= 0) & (row < cells)
    if valid is not None:
        inside &= valid
    out = np.where(inside, row * cells + col, -1)
    return np.nan_to_num(out, nan=-1).astype(np.int64)


def grid_cell_center(index: np.ndarray, extent_m: float, cells: int, forward_offset_m: float = 0.0) -> np.ndarray:
    """Flat cell index -> raster-frame centre (..., 2) m (NaN for -1)."""
    index = np.asarray(index)
    cell = extent_m / cells
    row, col = np.divmod(np.maximum(index, 0), cells)
    out = np.stack([forward_offset_m - extent_m / 2 + (col + 0.5) * cell, extent_m / 2 - (row + 0.5) * cell], -1)
    out[index < 0] = np.nan
    return out

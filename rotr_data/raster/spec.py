"""The paper's input tensor (Hong et al. 2019, Method §3.1): geometry, pixel convention and channels.

Grid: ``T`` history frames x 20 channels x ``H`` x ``W`` pixels, channel-first ``(T, C, H, W)``, covering
``extent_m`` x ``extent_m`` centred on the target's position at t0.

Pixel convention (written once here, tested in ``tests/test_raster_geometry.py``):

* The raster frame has its origin at the target's t0 position, axes parallel to the map axes
  (``align: map``, the paper's choice) or rotated so the target's t0 heading is +x (``align: heading``).
* Row ``r`` grows downwards, column ``c`` to the right. The top-left *corner* of pixel (0, 0) is at raster
  coordinates ``(-extent/2, +extent/2)``; +x points right (increasing column), +y points up (decreasing
  row). Pixel ``(r, c)`` covers ``x in [-extent/2 + c*res, -extent/2 + (c+1)*res)`` and
  ``y in (extent/2 - (r+1)*res, extent/2 - r*res]``; its centre is at
  ``x = -extent/2 + (c + 0.5) * res``, ``y = extent/2 - (r + 0.5) * res``, with ``res = extent / W``.
* So the target's t0 position (0, 0) lies on the corner shared by pixels (63, 63), (63, 64), (64, 63)
  and (64, 64) of a 128 px grid; a point is drawn in the pixel that contains it:
  ``c = floor((x + extent/2) / res)``, ``r = floor((extent/2 - y) / res)``.

The same convention, with ``grid_cells`` cells over the same extent (plus an optional forward offset under
``align: heading``), defines the occupancy-grid targets.

Light masks (the traffic-light part of D). A signal governs the junction lane *connections* that leave its
approach lanes. Connections of different signals overlap across a junction (a left turn crosses the opposing
straight lanes, and every straight crosses the perpendicular ones), so one pixel can lie on connections of
different states. The rule (``rasterize.light_mask: strip``, ``light_order: permissive_on_top``, defaults):

* each connection is drawn as its *centre strip*, ``light_strip_m`` (2 m) wide, not as its full lane polygon,
  so connections overlap only where their centrelines cross, not along their whole length;
* where strips of different states overlap, the more permissive state is on top (go over yield over stop).
  A stop connection is therefore visible everywhere except where a green path crosses it, and the state met
  first along a target's own path, from its stop line on, is its own connection's state;
* the target's own and the other entities' boxes are drawn over the masks in D (they are separate bit fields
  of the stored layer, so the ``dynamic`` group alone shows the masks unoccluded).

Reading it back (``light_probe_path`` + ``light_along_path``, used by ``tests/test_light_encoding.py`` and
``bench/bench_light.py``): follow the target's true path from t0 (extended to 25 m along its direction for
a target that stops or waits) and take the first colour that holds for 0.6 m. Measured on the default 1 h build
(every split, events with a tl_state at their own signalized intersection ahead): 97.1 % read tl_state; the lane
polygons painted most-restrictive-on-top (the previous encoding) read 92.7 % (go only 85.7 %), and lane polygons
most-permissive-on-top 97.6 %. ``light_mask: lane``, ``light_order`` (``restrictive_on_top``, ``entry_on_top``)
and ``light_entry_m`` (entry stubs redrawn on top) keep the alternatives selectable for such comparisons.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from rotr_data.configmodel import NonNegativeFloat, PositiveFloat, PositiveInt, StrictConfig
from rotr_data.errors import ConfigError

STATE_FEATURES: tuple[tuple[str, str], ...] = (
    ("vx", "m/s"),
    ("vy", "m/s"),
    ("ax", "m/s^2"),
    ("ay", "m/s^2"),
    ("pos_cov_frobenius", "m^2"),
    ("vel_cov_frobenius", "m^2/s^2"),
    ("acc_cov_frobenius", "m^2/s^4"),
)
"""The 7 state values E of an entity, in the raster frame; covariance terms are Frobenius norms."""


@dataclass(frozen=True)
class ChannelInfo:
    """One of the 20 channels."""

    index: int
    name: str
    group: str
    """Load-time ablation group: target, other, dynamic or road."""
    unit: str
    description: str


def channel_table() -> list[ChannelInfo]:
    out: list[ChannelInfo] = []
    for k, (name, unit) in enumerate(STATE_FEATURES):
        out.append(ChannelInfo(k, f"target_{name}", "target", unit,
                               f"Target {name} at the target's centre pixel (E_i); scaled by the 99th percentile"))
    for k, (name, unit) in enumerate(STATE_FEATURES):
        out.append(ChannelInfo(7 + k, f"others_{name}", "other", unit,
                               f"Sum over all other entities of {name} at their centre pixels (E_-i)"))
    for k, col in enumerate("RGB"):
        out.append(ChannelInfo(14 + k, f"dynamic_{col}", "dynamic", "[0,1]",
                               f"Dynamic context D, {col}: oriented boxes by class + traffic-light lane masks"))
    for k, col in enumerate("RGB"):
        out.append(ChannelInfo(17 + k, f"road_{col}", "road", "[0,1]",
                               f"Road map R, {col}: one colour per element type"))
    return out


CLASS_COLORS: dict[str, tuple[int, int, int]] = {
    "vehicle": (0, 0, 255),
    "bus_truck": (0, 0, 255),
    "motorcyclist": (0, 0, 255),
    "pedestrian": (255, 0, 255),
    "cyclist": (255, 128, 0),
    "unknown": (128, 128, 128),
}
"""RGB of entity boxes in D, by canonical class (vehicles blue, pedestrians magenta, cyclists orange)."""
TARGET_BOX_COLOR: tuple[int, int, int] = (255, 0, 0)
"""RGB of the target's own box in D (red)."""

LIGHT_COLORS: dict[str, tuple[int, int, int]] = {
    "go": (0, 255, 0),
    "yield": (255, 255, 0),
    "stop": (255, 0, 0),
}
"""RGB of traffic-light permissibility masks over the junction lane connections a light governs (module
docstring, "Light masks"). UNKNOWN is not drawn."""

ROAD_COLORS: dict[str, tuple[int, int, int]] = {
    "drivable_area": (40, 40, 40),
    "lane_surface": (80, 80, 80),
    "intersection": (60, 60, 110),
    "crosswalk": (200, 200, 200),
    "boundary_solid": (255, 255, 255),
    "boundary_dashed": (150, 150, 150),
    "boundary_curb": (255, 140, 0),
    "stop_line": (255, 40, 40),
    "yield_line": (255, 220, 40),
}
"""RGB of road-map elements in R, drawn in this order (later ones on top)."""


ROAD_PALETTE: tuple[str, ...] = ("none", *ROAD_COLORS)
"""Stored road layer: uint8 (H, W), value ``k`` = element ``ROAD_PALETTE[k]`` (0: nothing), painter's order."""

CLASS_CODES: tuple[str, ...] = ("none", "vehicle", "bus_truck", "motorcyclist", "pedestrian", "cyclist", "unknown")
"""Class code of the other entities' box layer (0: no box)."""
LIGHT_CODES: tuple[str, ...] = ("none", "go", "yield", "stop")
"""Code of the traffic-light layer (0: no governed junction lane, or its light is unknown)."""

# The stored dynamic layer is one uint8 per (frame, pixel) holding three separate layers as bit fields, so
# that D is composed at load time and each group can be switched off independently:
DYN_LIGHT_SHIFT, DYN_LIGHT_MASK = 0, 0b11
"""Bits 0-1: traffic-light code (:data:`LIGHT_CODES`)."""
DYN_OTHER_SHIFT, DYN_OTHER_MASK = 2, 0b111
"""Bits 2-4: class code of other entities' boxes (:data:`CLASS_CODES`)."""
DYN_TARGET_SHIFT, DYN_TARGET_MASK = 5, 0b1
"""Bit 5: the target's own box."""

GROUPS: tuple[str, ...] = ("target", "other", "dynamic", "road")
"""Load-time channel groups. ``target``: channels 0-6 + the target's box in D; ``other``: 7-13 + other
entities' boxes in D; ``dynamic``: the traffic-light masks in D; ``road``: R (17-19)."""


def dynamic_lut(groups: tuple[str, ...] | list[str] | None = None) -> np.ndarray:
    """RGB uint8 (64, 3) lookup table from a stored dynamic byte to D, for the enabled ``groups``.

    Composition order (later on top): light masks, other entities' boxes, the target's box.
    """
    groups = GROUPS if groups is None else tuple(groups)
    lut = np.zeros((64, 3), dtype=np.uint8)
    codes = np.arange(64)
    light = (codes >> DYN_LIGHT_SHIFT) & DYN_LIGHT_MASK
    other = (codes >> DYN_OTHER_SHIFT) & DYN_OTHER_MASK
    target = (codes >> DYN_TARGET_SHIFT) & DYN_TARGET_MASK
    if "dynamic" in groups:
        for k, name in enumerate(LIGHT_CODES[1:], 1):
            lut[light == k] = LIGHT_COLORS[name]
    if "other" in groups:
        for k, name in enumerate(CLASS_CODES[1:], 1):
            lut[other == k] = CLASS_COLORS[name]
    if "target" in groups:
        lut[target == 1] = TARGET_BOX_COLOR
    return lut


def road_lut(groups: tuple[str, ...] | list[str] | None = None) -> np.ndarray:
    """RGB uint8 (len(ROAD_PALETTE), 3) lookup table from the stored road index to R (zeros if disabled)."""
    groups = GROUPS if groups is None else tuple(groups)
    lut = np.zeros((len(ROAD_PALETTE), 3), dtype=np.uint8)
    if "road" in groups:
        for k, name in enumerate(ROAD_PALETTE[1:], 1):
            lut[k] = ROAD_COLORS[name]
    return lut


def check_groups(channels: tuple[str, ...] | list[str] | None) -> tuple[str, ...]:
    """Validate a channel-group selection (None: all groups)."""
    if channels is None:
        return GROUPS
    if isinstance(channels, str):
        channels = (channels,)
    bad = sorted(set(channels) - set(GROUPS))
    if bad:
        raise ConfigError(f"channels: unknown group(s) {bad}; groups: {list(GROUPS)}")
    return tuple(g for g in GROUPS if g in channels)


class RasterConfig(StrictConfig):
    """Rasterization settings (``rasterize:`` in a recipe); a strict model (:mod:`rotr_data.configmodel`)."""

    section: ClassVar[str] = "rasterize"

    size_px: PositiveInt = 128
    extent_m: PositiveFloat = 50.0
    align: Literal["map", "heading"] = "map"
    """``map``: axes parallel to the map frame (the paper); ``heading``: the target's t0 heading is +x."""
    grid_cells: PositiveInt = 64
    """Occupancy-grid output cells per side, over the same extent (0.78 m per cell by default)."""
    grid_forward_offset_m: float = 0.0
    """With ``align: heading``: shift the output grid's centre this far ahead of the target (m)."""
    shard_target_mb: PositiveFloat = 64.0
    """Approximate shard size on disk."""
    include_ego: bool = True
    """Draw the ego vehicle (canonical ``ego`` table) as one of the other entities: class ``vehicle``, a
    box of ``ego_length_m`` x ``ego_width_m``, its velocity, zero acceleration and zero covariances."""
    ego_length_m: PositiveFloat = 4.8
    ego_width_m: PositiveFloat = 1.9
    light_tolerance_s: NonNegativeFloat = 0.15
    """A history frame takes, per signal, the nearest traffic-light observation within this many seconds;
    none (or state ``unknown``) means the signal is not drawn in that frame and is counted as unknown."""
    light_mask: Literal["strip", "lane"] = "strip"
    """How a light's permissibility is drawn over the junction lane connections it governs: ``strip`` (default)
    draws each connection's centreline ``light_strip_m`` wide, so a connection's own state is what lies along
    its own path; ``lane`` fills the connections' full lane polygons (they overlap across the junction, and
    the painter's order then decides most of it). See "Light masks" in the module docstring."""
    light_strip_m: PositiveFloat = 2.0
    """Width of the centre strips of ``light_mask: strip`` (m)."""
    light_entry_m: NonNegativeFloat = 0.0
    """With ``light_mask: strip``: the first ``light_entry_m`` of every connection (from its entry, the stop
    line) are drawn again on top of all strips, so each connection's own state is what lies just past its stop
    line even where a conflicting connection crosses there (0: no entry stubs)."""
    light_order: Literal["permissive_on_top", "restrictive_on_top", "entry_on_top"] = "permissive_on_top"
    """Painter's order where connections of different states overlap: ``permissive_on_top`` (default: go over
    yield over stop), ``restrictive_on_top`` (stop over yield over go, the encoding before rasterize v2) or
    ``entry_on_top`` (each connection in 1 m pieces, the piece nearer its connection's entry on top)."""
    tile_m: PositiveFloat = 200.0
    """Side of the cached map tiles (m) that the road layer is cropped from."""
    zstd_level: Annotated[int, Field(ge=1, le=19)] = 3
    """zstd level of the per-event layer payload in the shards."""

    @model_validator(mode="after")
    def _consistent(self) -> RasterConfig:
        if self.size_px % 2:
            raise ConfigError(f"rasterize.size_px: must be a positive even number, got {self.size_px!r}")
        if self.grid_forward_offset_m and self.align != "heading":
            raise ConfigError(f"rasterize.grid_forward_offset_m: only valid with align: heading, got "
                              f"{self.grid_forward_offset_m!r} with align {self.align!r}")
        if not self.tile_m >= self.extent_m:
            raise ConfigError(f"rasterize.tile_m: must be at least extent_m ({self.extent_m}), got {self.tile_m!r}")
        return self

    @property
    def resolution_m(self) -> float:
        return self.extent_m / self.size_px

    @property
    def cell_m(self) -> float:
        return self.extent_m / self.grid_cells


# The contract between the normalize scales and the shards: the scales apply to shards of the same frame.
SCALE_FRAME_FIELDS = ("align", "extent_m", "size_px", "include_ego")
"""Raster settings the scales depend on: the frame the velocities and accelerations are expressed in
(``align``), which entities fall inside the extent, and whether the ego is one of them."""


def frame_mismatch(scales_config: dict[str, Any], raster_config: dict[str, Any]) -> list[str]:
    """The :data:`SCALE_FRAME_FIELDS` on which the normalize entry's config and a rasterize config differ,
    as ``"align: map != heading"`` strings (empty: the scales apply to those shards)."""
    defaults = RasterConfig().to_json()
    out = []
    for k in SCALE_FRAME_FIELDS:
        a, b = scales_config.get(k, defaults[k]), raster_config.get(k, defaults[k])
        if a != b:
            out.append(f"{k}: {a!r} != {b!r}")
    return out


def world_to_pixel(xy: np.ndarray, extent_m: float, size_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Raster-frame points (N, 2) m -> (row, col) int64 arrays of the containing pixel (may be outside)."""
    res = extent_m / size_px
    col = np.floor((xy[..., 0] + extent_m / 2) / res).astype(np.int64)
    row = np.floor((extent_m / 2 - xy[..., 1]) / res).astype(np.int64)
    return row, col


def pixel_to_world(row: np.ndarray, col: np.ndarray, extent_m: float, size_px: int) -> np.ndarray:
    """Pixel centres -> raster-frame points (N, 2) m."""
    res = extent_m / size_px
    return np.stack([-extent_m / 2 + (np.asarray(col) + 0.5) * res, extent_m / 2 - (np.asarray(row) + 0.5) * res], -1)


def light_probe_path(future_xy: np.ndarray, future_valid: np.ndarray, t0_vel: np.ndarray,
                     fallback_dir: np.ndarray | None = None, *, reach_m: float = 25.0, still_m: float = 2.0
                     ) -> np.ndarray:
    """The target's true path through the junction as a raster-frame polyline (N, 2) m, for reading D.

    From the target's t0 position (the origin) through its valid future positions; when that path is shorter
    than ``reach_m`` (a target that stops, or waits, before the junction) it is extended by the missing length
    along its last direction. A target whose last valid position is within ``still_m`` of the origin is
    stationary (what remains is track noise): its path is the origin only, extended along its t0 velocity (if
    >= 1 m/s), else along ``fallback_dir`` (e.g. the box's long axis), else not at all.
    """
    pts = [np.zeros(2)] + [np.asarray(p, np.float64) for p, v in zip(future_xy, future_valid) if v]
    path = np.stack(pts)
    d = None
    if np.hypot(*path[-1]) < still_m:
        path = path[:1]
        if np.hypot(*t0_vel) >= 1.0:
            d = np.asarray(t0_vel, np.float64)
        elif fallback_dir is not None:
            d = np.asarray(fallback_dir, np.float64)
    length = float(np.hypot(*np.diff(path, axis=0).T).sum()) if len(path) > 1 else 0.0
    if length >= reach_m:
        return path
    if len(path) > 1:
        # the last segment of at least 1 m (shorter ones are noise of a target that has stopped)
        seg = path[-1] - path[:-1]
        far = np.flatnonzero(np.hypot(*seg.T) >= 1.0)
        d = seg[far[-1]] if len(far) else path[-1]
    if d is None or not np.hypot(*d) > 0:
        return path
    d = d / np.hypot(*d)
    return np.concatenate([path, path[-1:] + (reach_m - length) * d[None]])


def light_along_path(light_codes: np.ndarray, path_xy: np.ndarray, extent_m: float, *, step_m: float = 0.2,
                     rule: str = "first", run_m: float = 0.6) -> int:
    """The light code (:data:`LIGHT_CODES` index; 0 = none) read along a raster-frame polyline.

    ``light_codes`` (H, W) uint8: the light bits of one frame's dynamic layer. The polyline is sampled every
    ``step_m`` (samples outside the raster are skipped). ``rule``: ``first`` (default) = the first non-zero code
    that holds for at least ``run_m`` along the path (the state met on entering the junction), else the first
    non-zero code; ``majority`` = the most frequent non-zero code (ties to the one met first). 0 when the path
    crosses no light mask.
    """
    h, w = light_codes.shape
    path = np.asarray(path_xy, np.float64)
    if len(path) < 2:
        samples = path
    else:
        seg = np.diff(path, axis=0)
        ln = np.hypot(*seg.T)
        parts = [path[i] + np.outer(np.arange(0, max(ln[i], 1e-9), step_m) / max(ln[i], 1e-9), seg[i])
                 for i in range(len(seg)) if ln[i] > 0]
        samples = np.concatenate([*parts, path[-1:]]) if parts else path
    r, c = world_to_pixel(samples, extent_m, w)
    ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    codes = light_codes[r[ok], c[ok]].astype(np.int64)
    if rule == "first":
        need = max(1, round(run_m / step_m))
        nz = np.flatnonzero(codes > 0)
        if not len(nz):
            return 0
        # run lengths of equal codes
        change = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
        lens = np.diff(np.r_[change, len(codes)])
        good = np.flatnonzero((codes[change] > 0) & (lens >= need))
        return int(codes[change[good[0]]]) if len(good) else int(codes[nz[0]])
    codes = codes[codes > 0]
    if not len(codes):
        return 0
    counts = np.bincount(codes, minlength=len(LIGHT_CODES))
    best = np.flatnonzero(counts == counts.max())
    return int(min(best, key=lambda k: int(np.argmax(codes == k))))


def box_axis(target_bits: np.ndarray) -> np.ndarray | None:
    """Unit long axis (2,) of the target's box in raster x/y, from its pixels (H, W) bool; None if empty."""
    rows, cols = np.nonzero(target_bits)
    if len(rows) < 3:
        return None
    xy = np.stack([cols - cols.mean(), -(rows - rows.mean())], -1).astype(np.float64)
    _, vec = np.linalg.eigh(xy.T @ xy)
    return vec[:, -1]

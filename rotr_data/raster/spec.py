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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, ClassVar, Literal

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
"""RGB of traffic-light permissibility masks over the junction lanes a light governs. UNKNOWN is not drawn."""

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

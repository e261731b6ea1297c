"""Fixed-time traffic-light plans of the signalized junctions.

Each signalized junction runs a two-phase cycle over its two axes (axis 0 = N/S arms, axis 1 = E/W arms):
``[axis-0 green g0, amber, all-red, axis-1 green g1, amber, all-red]`` shifted by a per-junction offset.
Left turns are permissive (they yield to oncoming traffic). Axes never show green/amber together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .town import KIND_SIGNAL, Town

RED, AMBER, GREEN = 1, 2, 3
"""Indices into :data:`rotr_data.ros2.frames.TL_COLORS`."""
AMBER_S = 4.0
ALL_RED_S = 2.0


@dataclass
class SignalPlan:
    """Plans of all traffic-light groups.

    ``group_id`` (G,) int64: traffic_light regulatory element ids (= ``traffic_light_group_id``).
    ``group_junction`` (G,) int64 junction index; ``group_arm`` (G,) approach side; ``group_axis`` (G,) 0/1.
    ``g0``/``g1``/``offset`` (J,) float64 s, per junction index (NaN for unsignalized junctions).
    """

    group_id: np.ndarray
    group_junction: np.ndarray
    group_arm: np.ndarray
    group_axis: np.ndarray
    g0: np.ndarray
    g1: np.ndarray
    offset: np.ndarray

    @property
    def cycle(self) -> np.ndarray:
        return self.g0 + self.g1 + 2 * (AMBER_S + ALL_RED_S)

    def colors(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Colour (G,) uint8 of every group at time ``t`` and remaining green time (G,) s (0 unless green)."""
        j = self.group_junction
        cyc = self.cycle[j]
        tc = np.mod(t + self.offset[j], cyc)
        g0, g1 = self.g0[j], self.g1[j]
        start1 = g0 + AMBER_S + ALL_RED_S
        # Position within this group's own green window.
        start = np.where(self.group_axis == 0, 0.0, start1)
        g = np.where(self.group_axis == 0, g0, g1)
        rel = tc - start
        col = np.full(len(j), RED, dtype=np.uint8)
        col[(rel >= 0) & (rel < g)] = GREEN
        col[(rel >= g) & (rel < g + AMBER_S)] = AMBER
        remaining = np.where(col == GREEN, g - rel, 0.0)
        return col, remaining


def build_signal_plan(town: Town, seed: int) -> SignalPlan:
    """Deterministic plan: arterial axes get longer greens; offsets are random per junction."""
    rng = np.random.default_rng([seed, 0x516])
    nj = len(town.junctions)
    g0 = np.full(nj, np.nan)
    g1 = np.full(nj, np.nan)
    off = np.full(nj, np.nan)
    gid, gj, ga, gx = [], [], [], []
    for jn in town.junctions:
        if jn.kind != KIND_SIGNAL:
            continue
        g0[jn.index] = rng.uniform(22.0, 34.0)
        g1[jn.index] = rng.uniform(18.0, 30.0)
        off[jn.index] = rng.uniform(0.0, 120.0)
        for arm in sorted(jn.signal_groups):
            gid.append(jn.signal_groups[arm])
            gj.append(jn.index)
            ga.append(arm)
            gx.append(0 if arm in (0, 2) else 1)
    return SignalPlan(np.array(gid, dtype=np.int64), np.array(gj, dtype=np.int64), np.array(ga, dtype=np.int64),
                      np.array(gx, dtype=np.int64), g0, g1, off)

"""Simulated perception: turns ground truth into Autoware-like tracked objects seen from the ego.

Per object within ``sensor_range_m`` of the ego (the ego itself excluded):

* position/yaw/velocity/acceleration noise: AR(1) (temporally correlated, like a tracker's output) with
  standard deviations growing linearly with distance; the reported covariances are those variances;
* occlusion dropouts: a visible track is lost with a per-step probability that grows with distance, stays
  lost 0.5-3 s and comes back under a *new* UUID (track-id churn); ids also churn at a small random rate;
* class confusion: each track incarnation draws its classifications once (1-3 labels, probabilities summing
  to 1), with the top label wrong at ``class_confusion`` rate.

Twist and acceleration are in the object frame (x longitudinal), as Autoware publishes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ros2.frames import ObjectsFrame
from .traffic import BICYCLE, BUS, CAR, MOTORCYCLE, PEDESTRIAN, TRUCK, AgentState

# Plausible confusions per true label (Autoware label indices; 0 = UNKNOWN).
_CONFUSE = {CAR: (TRUCK, 0), TRUCK: (BUS, CAR), BUS: (TRUCK, 0), MOTORCYCLE: (BICYCLE, CAR),
            BICYCLE: (MOTORCYCLE, PEDESTRIAN), PEDESTRIAN: (BICYCLE, 0)}
_M64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _splitmix(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser, vectorized over uint64 (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


@dataclass(frozen=True)
class PerceptionParams:
    """Noise model. Standard deviations are ``base + per_m * distance`` (m, m/s, m/s², rad)."""

    sensor_range_m: float = 90.0
    pos_sigma: float = 0.08
    pos_sigma_per_m: float = 0.004
    vel_sigma: float = 0.15
    vel_sigma_per_m: float = 0.006
    acc_sigma: float = 0.3
    acc_sigma_per_m: float = 0.008
    yaw_sigma: float = 0.02
    yaw_sigma_per_m: float = 0.0006
    dropout_rate: float = 0.002
    """Per-step probability of losing a track at the sensor range (scales with distance / range)."""
    id_churn_rate: float = 0.0005
    """Per-step probability that a visible track gets a new UUID anyway."""
    class_confusion: float = 0.03


class Perception:
    """Stateful perception of one log (noise memory, dropouts, track incarnations)."""

    def __init__(self, n_agents: int, params: PerceptionParams, *, seed: int, log_index: int) -> None:
        self.p = params
        self.rng = np.random.default_rng([seed, log_index, 0x9E7])
        self.salt = np.uint64((seed * 1_000_003 + log_index * 7919 + 1) & 0xFFFFFFFFFFFF)
        self.noise = np.zeros((n_agents, 7))  # x, y, yaw, v, vlat, a, yaw_rate (unit variance AR(1))
        self.hidden_until = np.zeros(n_agents)
        self.gen = np.zeros(n_agents, dtype=np.int64)
        self.seen = np.zeros(n_agents, dtype=bool)
        self.last_inc = np.zeros(n_agents, dtype=np.int64)
        self.cls_label = np.zeros((n_agents, 3), dtype=np.uint8)
        self.cls_prob = np.zeros((n_agents, 3), dtype=np.float32)
        self.cls_n = np.ones(n_agents, dtype=np.int64)
        self.dim_scale = np.ones((n_agents, 3))
        self.rho = 0.9

    def _draw_classes(self, idx: np.ndarray, label: np.ndarray) -> None:
        """New classification set for the new incarnations ``idx`` (true labels ``label``)."""
        n = len(idx)
        r = self.rng.random((n, 4))
        alt = np.array([_CONFUSE.get(int(c), (0, 0)) for c in label], dtype=np.uint8).reshape(n, 2)
        confused = r[:, 0] < self.p.class_confusion
        top = np.where(confused, alt[:, 0], label)
        second = np.where(confused, label, alt[:, 0])
        p1 = 0.55 + 0.43 * r[:, 1]
        ncls = np.where(r[:, 2] < 0.5, 1, np.where(r[:, 2] < 0.85, 2, 3))
        p2 = np.where(ncls >= 2, (1 - p1) * np.where(ncls == 3, 0.7, 1.0), 0.0)
        p3 = np.where(ncls == 3, 1 - p1 - p2, 0.0)
        p1 = np.where(ncls == 1, 1.0, p1)
        self.cls_label[idx] = np.stack([top, second, alt[:, 1]], axis=1)
        self.cls_prob[idx] = np.stack([p1, p2, p3], axis=1).astype(np.float32)
        self.cls_n[idx] = ncls
        self.dim_scale[idx] = 1.0 + 0.04 * (self.rng.random((n, 3)) - 0.5)

    def observe(self, st: AgentState, ego: int, t: float, stamp_ns: int) -> ObjectsFrame:
        """The ObjectsFrame perceived by the ego (agent index ``ego``) at time ``t`` s."""
        p = self.p
        n = len(st.speed)
        d = np.linalg.norm(st.xy - st.xy[ego], axis=1)
        in_range = d < p.sensor_range_m
        in_range[ego] = False
        # Noise memory advances for everybody (keeps the draw count independent of who is visible).
        eps = self.rng.standard_normal((n, 7))
        self.noise = self.rho * self.noise + np.sqrt(1 - self.rho**2) * eps
        u = self.rng.random((n, 3))
        visible = in_range & (t >= self.hidden_until)
        drop = visible & self.seen & (u[:, 0] < p.dropout_rate * d / p.sensor_range_m)
        self.hidden_until = np.where(drop, t + 0.5 + 2.5 * u[:, 1], self.hidden_until)
        visible &= ~drop
        # A new incarnation when a track (re)appears, when the simulator re-placed the agent, or at random.
        new = visible & (~self.seen | (st.incarnation != self.last_inc) | (u[:, 2] < p.id_churn_rate))
        self.gen += new
        self.last_inc = st.incarnation.copy()
        if new.any():
            idx = np.flatnonzero(new)
            self._draw_classes(idx, st.label[idx])
        self.seen = visible
        idx = np.flatnonzero(visible)
        k = len(idx)
        dk = d[idx]
        nz = self.noise[idx]
        sp = p.pos_sigma + p.pos_sigma_per_m * dk
        sv = p.vel_sigma + p.vel_sigma_per_m * dk
        sa = p.acc_sigma + p.acc_sigma_per_m * dk
        sy = p.yaw_sigma + p.yaw_sigma_per_m * dk
        lab = st.label[idx]
        dims = st.dims[idx] * self.dim_scale[idx]
        pos = np.zeros((k, 3))
        pos[:, :2] = st.xy[idx] + nz[:, :2] * sp[:, None]
        pos[:, 2] = 0.5 * dims[:, 2]
        yaw = st.yaw[idx] + nz[:, 2] * sy
        orient = np.zeros((k, 4))
        orient[:, 2] = np.sin(0.5 * yaw)
        orient[:, 3] = np.cos(0.5 * yaw)
        pose_cov = np.zeros((k, 6, 6))
        pose_cov[:, 0, 0] = pose_cov[:, 1, 1] = sp**2
        pose_cov[:, 2, 2] = 0.01
        pose_cov[:, 3, 3] = pose_cov[:, 4, 4] = 1e-4
        pose_cov[:, 5, 5] = sy**2
        tw = np.zeros((k, 3))
        tw[:, 0] = st.speed[idx] + nz[:, 3] * sv
        tw[:, 1] = nz[:, 4] * sv * 0.3
        twa = np.zeros((k, 3))
        twa[:, 2] = st.yaw_rate[idx] + nz[:, 6] * sy
        twist_cov = np.zeros((k, 6, 6))
        twist_cov[:, 0, 0] = sv**2
        twist_cov[:, 1, 1] = (0.3 * sv) ** 2
        twist_cov[:, 2, 2] = 0.01
        twist_cov[:, 3, 3] = twist_cov[:, 4, 4] = 1e-4
        twist_cov[:, 5, 5] = sy**2
        acc = np.zeros((k, 3))
        acc[:, 0] = st.accel[idx] + nz[:, 5] * sa
        acc[:, 1] = st.lat_accel[idx]
        acc_cov = np.zeros((k, 6, 6))
        acc_cov[:, 0, 0] = acc_cov[:, 1, 1] = sa**2
        acc_cov[:, 2, 2] = 0.01
        acc_cov[:, 3, 3] = acc_cov[:, 4, 4] = acc_cov[:, 5, 5] = 1e-3
        # UUID: hash of (log salt, agent id, incarnation), RFC 4122 version-4 / variant bits set.
        base = (self.salt << np.uint64(20)) ^ (st.agent_id[idx].astype(np.uint64) << np.uint64(24)) ^ \
            self.gen[idx].astype(np.uint64)
        h1 = _splitmix(base)
        h2 = _splitmix(h1 ^ np.uint64(0x5851F42D4C957F2D))
        uu = np.stack([h1, h2], axis=1).astype("<u8").view(np.uint8).reshape(k, 16).copy()
        uu[:, 6] = (uu[:, 6] & 0x0F) | 0x40
        uu[:, 8] = (uu[:, 8] & 0x3F) | 0x80
        ncls = self.cls_n[idx]
        offs = np.zeros(k + 1, dtype=np.int64)
        np.cumsum(ncls, out=offs[1:])
        sel = np.arange(3)[None, :] < ncls[:, None]
        is_ped = lab == PEDESTRIAN
        # Buses and trucks report polygon footprints; pedestrians are cylinders; the rest boxes.
        poly = (lab == BUS) | (lab == TRUCK)
        shape = np.where(is_ped, 1, np.where(poly, 2, 0)).astype(np.uint8)
        fo = np.zeros(k + 1, dtype=np.int64)
        np.cumsum(np.where(poly, 4, 0), out=fo[1:])
        hl, hw = 0.5 * dims[poly, 0], 0.5 * dims[poly, 1]
        fp = np.stack([np.stack([hl, hw], 1), np.stack([-hl, hw], 1), np.stack([-hl, -hw], 1),
                       np.stack([hl, -hw], 1)], axis=1).reshape(-1, 2)
        footprint = np.zeros((len(fp), 3), dtype=np.float32)
        footprint[:, :2] = fp
        exist = np.clip(0.97 - 0.25 * dk / p.sensor_range_m - 0.05 * nz[:, 0] ** 2, 0.3, 1.0).astype(np.float32)
        return ObjectsFrame(
            stamp_ns=stamp_ns, frame_id="map", uuid=uu, existence_prob=exist, class_offsets=offs,
            class_label=self.cls_label[idx][sel], class_prob=self.cls_prob[idx][sel], position=pos,
            orientation=orient, pose_cov=pose_cov,
            orientation_availability=np.where(is_ped, 1, 2).astype(np.uint8),
            twist_linear=tw, twist_angular=twa, twist_cov=twist_cov, accel_linear=acc,
            accel_angular=np.zeros((k, 3)), accel_cov=acc_cov, is_stationary=st.speed[idx] < 0.1,
            shape_type=shape, footprint_offsets=fo, footprint=footprint, dimensions=dims,
        )


__all__ = ["CAR", "Perception", "PerceptionParams"]

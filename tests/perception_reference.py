"""Reference for ``rotr_data.sampleworld.perception.PerceptionGroup``: the perception of one ego, one agent
row after another, as the sample city's single-ego perception was written before it was batched over egos.
The batched group must give these bytes for every ego (``tests/test_sample_world.py``)."""

from __future__ import annotations

import numpy as np

from rotr_data.ros2.frames import ObjectsFrame
from rotr_data.sampleworld.perception import (
    _CONFUSE,
    BUS,
    PEDESTRIAN,
    TRUCK,
    AgentState,
    PerceptionParams,
    _smoothed_sd,
    _splitmix,
)


class ReferencePerception:
    """Stateful perception of one ego's log (noise memory, dropouts, track incarnations), kept per agent slot.

    ``dt_s`` is the step between calls to :meth:`observe`. Arrays grow as new agent slots appear.
    """

    def __init__(self, params: PerceptionParams, *, seed: int, log_index: int, dt_s: float = 0.1,
                 capacity: int = 256) -> None:
        self.p = params
        self.dt_s = dt_s
        self.rng = np.random.default_rng([seed, log_index, 0x9E7])
        self.salt = np.uint64((seed * 1_000_003 + log_index * 7919 + 1) & 0xFFFFFFFFFFFF)
        self.cap = 0
        self.noise = np.zeros((0, 7))  # x, y, yaw, v, vlat, a, yaw_rate (unit variance AR(1))
        self.smooth = np.zeros((0, 2, 7))  # the drift after the first and the second low-pass (unnormalised)
        self.hidden_until = np.zeros(0)
        self.gen = np.zeros(0, dtype=np.int64)
        self.seen = np.zeros(0, dtype=bool)
        self.acc_f = np.zeros((0, 2))
        self.cls_label = np.zeros((0, 3), dtype=np.uint8)
        self.cls_prob = np.zeros((0, 3), dtype=np.float32)
        self.cls_n = np.ones(0, dtype=np.int64)
        self.dim_scale = np.ones((0, 3))
        # Per-step AR(1) memory of the errors: a tracker's estimate drifts slowly rather than jittering, so a
        # standing object does not appear to move; the low-pass after it removes the drift's step-to-step
        # innovation, as a smoothing tracker does (real tracks' second differences are positively correlated,
        # which no AR(1) alone gives).
        self.rho = float(params.noise_rho)
        self.b = float(np.exp(-dt_s / params.noise_smoothing_s)) if params.noise_smoothing_s > 0 else 0.0
        self.smooth_sd = _smoothed_sd(self.rho, self.b)
        self._grow(capacity)

    def _grow(self, n: int) -> None:
        if n <= self.cap:
            return
        new = max(n, 2 * self.cap)
        extra = new - self.cap

        def pad(a: np.ndarray, fill: float) -> np.ndarray:
            return np.concatenate([a, np.full((extra, *a.shape[1:]), fill, dtype=a.dtype)])

        self.noise, self.hidden_until, self.gen = pad(self.noise, 0), pad(self.hidden_until, 0), pad(self.gen, 0)
        self.smooth = pad(self.smooth, 0)
        self.seen, self.acc_f = pad(self.seen, False), pad(self.acc_f, 0)
        self.cls_label, self.cls_prob = pad(self.cls_label, 0), pad(self.cls_prob, 0)
        self.cls_n, self.dim_scale = pad(self.cls_n, 1), pad(self.dim_scale, 1)
        self.cap = new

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

    def observe(self, st: AgentState, ego_xy: np.ndarray, ego_slot: int, t: float, stamp_ns: int) -> ObjectsFrame:
        """The ObjectsFrame perceived at time ``t`` s by the ego at ``ego_xy`` (2,) m (agent slot ``ego_slot``)."""
        p = self.p
        if len(st.slot):
            self._grow(int(st.slot.max()) + 1)
        slot = st.slot
        n = len(slot)
        d = np.hypot(st.xy[:, 0] - ego_xy[0], st.xy[:, 1] - ego_xy[1])
        in_range = (d < p.sensor_range_m) & (slot != ego_slot)
        # Noise memory advances for every present agent (keeps the draw count independent of who is visible).
        eps = self.rng.standard_normal((n, 7))
        new_slot = ~self.seen[slot] & (self.gen[slot] == 0)
        self.noise[slot] = self.rho * self.noise[slot] + np.sqrt(1 - self.rho**2) * eps
        # A first sighting starts the low-pass at its stationary state (no warm-up ramp from zero).
        b = self.b
        s1 = b * self.smooth[slot, 0] + (1 - b) * self.noise[slot]
        s2 = b * self.smooth[slot, 1] + (1 - b) * s1
        # A first sighting starts the smoother at a stationary state (no warm-up ramp from zero).
        start = self.noise[slot] * self.smooth_sd
        self.smooth[slot, 0] = np.where(new_slot[:, None], start, s1)
        self.smooth[slot, 1] = np.where(new_slot[:, None], start, s2)
        a = min(self.dt_s / max(p.accel_smoothing_s, 1e-9), 1.0)
        self.acc_f[slot] = (1 - a) * self.acc_f[slot] + a * np.stack([st.accel, st.lat_accel], axis=1)
        u = self.rng.random((n, 3))
        visible = in_range & (t >= self.hidden_until[slot])
        drop = visible & self.seen[slot] & (u[:, 0] < p.dropout_rate * d / p.sensor_range_m)
        self.hidden_until[slot] = np.where(drop, t + 0.5 + 2.5 * u[:, 1], self.hidden_until[slot])
        visible &= ~drop
        # A new incarnation when a track (re)appears, or at random (tracker id churn).
        new = visible & (~self.seen[slot] | (u[:, 2] < p.id_churn_rate))
        self.gen[slot] += new
        if new.any():
            self._draw_classes(slot[new], st.label[new])
        self.seen[slot] = visible
        idx = np.flatnonzero(visible)
        k = len(idx)
        sl = slot[idx]
        dk = d[idx]
        nz = self.smooth[sl, 1] / self.smooth_sd
        sp = p.pos_sigma + p.pos_sigma_per_m * dk
        sv = p.vel_sigma + p.vel_sigma_per_m * dk
        sa = p.acc_sigma + p.acc_sigma_per_m * dk
        sy = p.yaw_sigma + p.yaw_sigma_per_m * dk
        lab = st.label[idx]
        dims = st.dims[idx] * self.dim_scale[sl]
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
        tw[:, 0] = np.maximum(st.speed[idx] + nz[:, 3] * sv, 0.0) * (st.speed[idx] > 0.05)
        tw[:, 1] = nz[:, 4] * sv * 0.3 * (st.speed[idx] > 0.05)
        twa = np.zeros((k, 3))
        twa[:, 2] = st.yaw_rate[idx] + nz[:, 6] * sy
        twist_cov = np.zeros((k, 6, 6))
        twist_cov[:, 0, 0] = sv**2
        twist_cov[:, 1, 1] = (0.3 * sv) ** 2
        twist_cov[:, 2, 2] = 0.01
        twist_cov[:, 3, 3] = twist_cov[:, 4, 4] = 1e-4
        twist_cov[:, 5, 5] = sy**2
        acc = np.zeros((k, 3))
        # A standing object's tracker reports no acceleration (speed and acceleration clamp together).
        moving = st.speed[idx] > 0.05
        acc[:, 0] = (self.acc_f[sl, 0] + nz[:, 5] * sa) * moving
        acc[:, 1] = self.acc_f[sl, 1] * moving
        acc_cov = np.zeros((k, 6, 6))
        acc_cov[:, 0, 0] = acc_cov[:, 1, 1] = sa**2
        acc_cov[:, 2, 2] = 0.01
        acc_cov[:, 3, 3] = acc_cov[:, 4, 4] = acc_cov[:, 5, 5] = 1e-3
        # UUID: hash of (log salt, agent id, incarnation), RFC 4122 version-4 / variant bits set.
        base = (self.salt << np.uint64(20)) ^ (st.agent_id[idx].astype(np.uint64) << np.uint64(24)) ^ \
            self.gen[sl].astype(np.uint64)
        h1 = _splitmix(base)
        h2 = _splitmix(h1 ^ np.uint64(0x5851F42D4C957F2D))
        uu = np.stack([h1, h2], axis=1).astype("<u8").view(np.uint8).reshape(k, 16).copy()
        uu[:, 6] = (uu[:, 6] & 0x0F) | 0x40
        uu[:, 8] = (uu[:, 8] & 0x3F) | 0x80
        ncls = self.cls_n[sl]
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
            class_label=self.cls_label[sl][sel], class_prob=self.cls_prob[sl][sel], position=pos,
            orientation=orient, pose_cov=pose_cov,
            orientation_availability=np.where(is_ped, 1, 2).astype(np.uint8),
            twist_linear=tw, twist_angular=twa, twist_cov=twist_cov, accel_linear=acc,
            accel_angular=np.zeros((k, 3)), accel_cov=acc_cov, is_stationary=st.speed[idx] < 0.1,
            shape_type=shape, footprint_offsets=fo, footprint=footprint, dimensions=dims,
        )

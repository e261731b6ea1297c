"""Simulated perception: turns ground truth into Autoware-like tracked objects seen from one ego.

Per object within ``sensor_range_m`` of the ego (the ego itself excluded):

* position/yaw/velocity/acceleration noise: an AR(1) drift (per-step coefficient ``noise_rho``) run through a
  critically damped second-order smoother (two first-order low-passes of ``noise_smoothing_s``) and rescaled
  to unit variance, times standard deviations growing linearly with distance; the reported covariances are
  those variances. The defaults are calibrated on the AV2 Sensor tracks (:mod:`rotr_data.realism`,
  ``bench/perception_noise.py``): their error drifts over seconds (a 7 cm spread on parked cars) with almost
  no step-to-step jitter (0.2 mm in the second difference), which a raw AR(1) cannot give. Calibrating the
  sensor model on real tracks selects no predictor. The
  acceleration is what a tracker reports: the true acceleration low-passed (time constant
  ``accel_smoothing_s``) plus a small correlated error, not raw differentiated noise;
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

# Autoware label indices (rotr_data.ros2.frames.AUTOWARE_LABELS).
CAR, TRUCK, BUS, MOTORCYCLE, BICYCLE, PEDESTRIAN = 1, 2, 3, 5, 6, 7


@dataclass
class AgentState:
    """Ground truth of the agents present at one step, map frame (N agents).

    ``slot`` (N,) int64: a stable index per agent over the whole simulation (perception state is kept per
    slot); ``xy`` (N, 2) m; ``yaw`` (N,) rad CCW from +x; ``speed`` (N,) m/s along yaw; ``accel`` (N,)
    longitudinal m/s²; ``yaw_rate`` (N,) rad/s; ``lat_accel`` (N,) m/s²; ``label`` (N,) Autoware label index;
    ``dims`` (N, 3) length, width, height m; ``agent_id`` (N,) int64 stable ids.
    """

    slot: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    lat_accel: np.ndarray
    label: np.ndarray
    dims: np.ndarray
    agent_id: np.ndarray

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


def _smoothed_sd(rho: float, b: float) -> float:
    """Standard deviation of a unit-variance AR(1) (``rho``) after two low-passes ``y = b y + (1 - b) u``:
    the root sum of squares of the whole chain's impulse response to the AR(1)'s innovation."""
    if b == 0.0:
        return 1.0
    n = int(60 / max(1 - rho, 1 - b, 1e-3)) + 10
    u = np.empty(n)
    y1 = y2 = 0.0
    x = np.sqrt(1 - rho**2)
    for k in range(n):
        y1 = b * y1 + (1 - b) * x
        y2 = b * y2 + (1 - b) * y1
        u[k] = y2
        x *= rho
    return float(np.sqrt(np.sum(u * u)))


@dataclass(frozen=True)
class PerceptionParams:
    """Noise model. Standard deviations are ``base + per_m * distance`` (m, m/s, m/s², rad)."""

    sensor_range_m: float = 90.0
    pos_sigma: float = 0.095
    pos_sigma_per_m: float = 0.0008
    vel_sigma: float = 0.05
    vel_sigma_per_m: float = 0.001
    acc_sigma: float = 0.04
    acc_sigma_per_m: float = 0.0015
    yaw_sigma: float = 0.004
    yaw_sigma_per_m: float = 0.0
    accel_smoothing_s: float = 3.0
    """Time constant of the tracker's acceleration low-pass, s."""
    noise_rho: float = 0.97
    """Per-0.1 s AR(1) coefficient of the error drift (0.97: ~0.74 correlation over 1 s)."""
    noise_smoothing_s: float = 1.2
    """Time constant of each of the two first-order low-passes (a critically damped second-order smoother) the
    drift goes through before it is reported, s (0: none, the drift is reported as is). A smoothing tracker
    (or an offline annotation) has almost no step-to-step jitter: see :mod:`rotr_data.realism`."""
    dropout_rate: float = 0.002
    """Per-step probability of losing a track at the sensor range (scales with distance / range)."""
    id_churn_rate: float = 0.0005
    """Per-step probability that a visible track gets a new UUID anyway."""
    class_confusion: float = 0.03


class PerceptionGroup:
    """The perceptions of the egos of one simulation, advanced together: ego ``e`` has its own random stream
    (``default_rng([seed, log_indices[e], 0x9E7])``), noise memory and track incarnations, and one
    :meth:`observe` call does every ego's step with array operations over (egos x agents). Ego ``e`` perceives
    exactly what a single-ego perception with that stream would, row for row (``tests/perception_reference.py``
    holds that single-ego code; the test compares the bytes).
    """

    def __init__(self, params: PerceptionParams, *, seed: int, log_indices: list[int], dt_s: float = 0.1,
                 capacity: int = 256) -> None:
        self.p = params
        self.dt_s = dt_s
        self.rngs = [np.random.default_rng([seed, k, 0x9E7]) for k in log_indices]
        self.salt = np.array([(seed * 1_000_003 + k * 7919 + 1) & 0xFFFFFFFFFFFF for k in log_indices],
                             dtype=np.uint64)
        e = len(log_indices)
        self.cap = 0
        self.noise = np.zeros((e, 0, 7))
        self.smooth = np.zeros((e, 0, 2, 7))
        self.hidden_until = np.zeros((e, 0))
        self.gen = np.zeros((e, 0), dtype=np.int64)
        self.seen = np.zeros((e, 0), dtype=bool)
        self.acc_f = np.zeros((e, 0, 2))
        self.cls_label = np.zeros((e, 0, 3), dtype=np.uint8)
        self.cls_prob = np.zeros((e, 0, 3), dtype=np.float32)
        self.cls_n = np.ones((e, 0), dtype=np.int64)
        self.dim_scale = np.ones((e, 0, 3))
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
            return np.concatenate([a, np.full((a.shape[0], extra, *a.shape[2:]), fill, dtype=a.dtype)], axis=1)

        self.noise, self.hidden_until, self.gen = pad(self.noise, 0), pad(self.hidden_until, 0), pad(self.gen, 0)
        self.smooth = pad(self.smooth, 0)
        self.seen, self.acc_f = pad(self.seen, False), pad(self.acc_f, 0)
        self.cls_label, self.cls_prob = pad(self.cls_label, 0), pad(self.cls_prob, 0)
        self.cls_n, self.dim_scale = pad(self.cls_n, 1), pad(self.dim_scale, 1)
        self.cap = new

    def _draw_classes(self, e: int, idx: np.ndarray, label: np.ndarray) -> None:
        """New classification sets for ego ``e``'s new incarnations ``idx`` (true labels ``label``), from its
        own random stream."""
        n = len(idx)
        rng = self.rngs[e]
        r = rng.random((n, 4))
        alt = np.array([_CONFUSE.get(int(c), (0, 0)) for c in label], dtype=np.uint8).reshape(n, 2)
        confused = r[:, 0] < self.p.class_confusion
        top = np.where(confused, alt[:, 0], label)
        second = np.where(confused, label, alt[:, 0])
        p1 = 0.55 + 0.43 * r[:, 1]
        ncls = np.where(r[:, 2] < 0.5, 1, np.where(r[:, 2] < 0.85, 2, 3))
        p2 = np.where(ncls >= 2, (1 - p1) * np.where(ncls == 3, 0.7, 1.0), 0.0)
        p3 = np.where(ncls == 3, 1 - p1 - p2, 0.0)
        p1 = np.where(ncls == 1, 1.0, p1)
        self.cls_label[e, idx] = np.stack([top, second, alt[:, 1]], axis=1)
        self.cls_prob[e, idx] = np.stack([p1, p2, p3], axis=1).astype(np.float32)
        self.cls_n[e, idx] = ncls
        self.dim_scale[e, idx] = 1.0 + 0.04 * (rng.random((n, 3)) - 0.5)

    def observe(self, st: AgentState, egos: np.ndarray, ego_xy: np.ndarray, ego_slot: np.ndarray, t: float,
                stamp_ns: int) -> list[ObjectsFrame]:
        """The ObjectsFrame of each ego in ``egos`` (A,) (indices into ``log_indices``; egos not listed do not
        advance), at ``ego_xy`` (A, 2) m with agent slots ``ego_slot`` (A,)
        (:class:`Perception` is the one-ego view)."""
        egos = np.asarray(egos, dtype=np.int64)
        if len(st.slot):
            self._grow(int(st.slot.max()) + 1)
        visible, d, sm, acc_f, gen = self._advance(st, egos, ego_xy, ego_slot, t)
        # Every visible (ego, object) pair, ego by ego, objects in agent order (a single ego's row order).
        ri, idx = np.nonzero(visible)
        er = egos[ri]
        dk = d[ri, idx]
        nz = sm[ri, idx, 1] / self.smooth_sd
        dims = st.dims[idx] * self.dim_scale[er, st.slot[idx]]
        rows = self._motion(st, idx, dk, nz, acc_f[ri, idx], dims)
        rows.update(self._appearance(st, er, idx, gen[ri, idx], dk, nz, dims))
        return _split_by_ego(rows, ri, len(egos), stamp_ns)

    def _advance(self, st: AgentState, egos: np.ndarray, ego_xy: np.ndarray, ego_slot: np.ndarray,
                 t: float) -> tuple[np.ndarray, ...]:
        """One step of every listed ego's perception state over the agents (noise, smoothing, acceleration
        low-pass, dropouts, new track incarnations and their classes); (visible (A, N), distance (A, N) m,
        smoothed noise (A, N, 2, 7), filtered acceleration (A, N, 2), incarnation (A, N))."""
        p = self.p
        slot = st.slot
        n = len(slot)
        na = len(egos)
        ix = np.ix_(egos, slot)
        d = np.hypot(st.xy[None, :, 0] - ego_xy[:, None, 0], st.xy[None, :, 1] - ego_xy[:, None, 1])
        in_range = (d < p.sensor_range_m) & (slot[None, :] != np.asarray(ego_slot)[:, None])
        # Each ego's stream gives its step's draws in the single-ego order (noise, then the uniforms;
        # new classes after both).
        eps = np.empty((na, n, 7))
        u = np.empty((na, n, 3))
        for r, e in enumerate(egos.tolist()):
            eps[r] = self.rngs[e].standard_normal((n, 7))
            u[r] = self.rngs[e].random((n, 3))
        seen = self.seen[ix]
        new_slot = ~seen & (self.gen[ix] == 0)
        noise = self.rho * self.noise[ix] + np.sqrt(1 - self.rho**2) * eps
        self.noise[ix] = noise
        b = self.b
        sm = self.smooth[ix]
        s1 = b * sm[:, :, 0] + (1 - b) * noise
        s2 = b * sm[:, :, 1] + (1 - b) * s1
        start = noise * self.smooth_sd
        sm[:, :, 0] = np.where(new_slot[:, :, None], start, s1)
        sm[:, :, 1] = np.where(new_slot[:, :, None], start, s2)
        self.smooth[ix] = sm
        a = min(self.dt_s / max(p.accel_smoothing_s, 1e-9), 1.0)
        acc_f = (1 - a) * self.acc_f[ix] + a * np.stack([st.accel, st.lat_accel], axis=1)
        self.acc_f[ix] = acc_f
        hidden = self.hidden_until[ix]
        visible = in_range & (t >= hidden)
        drop = visible & seen & (u[:, :, 0] < p.dropout_rate * d / p.sensor_range_m)
        self.hidden_until[ix] = np.where(drop, t + 0.5 + 2.5 * u[:, :, 1], hidden)
        visible &= ~drop
        new = visible & (~seen | (u[:, :, 2] < p.id_churn_rate))
        gen = self.gen[ix] + new
        self.gen[ix] = gen
        for r in np.flatnonzero(new.any(axis=1)).tolist():
            self._draw_classes(int(egos[r]), slot[new[r]], st.label[new[r]])
        self.seen[ix] = visible
        return visible, d, sm, acc_f, gen

    def _motion(self, st: AgentState, idx: np.ndarray, dk: np.ndarray, nz: np.ndarray, acc_rows: np.ndarray,
                dims: np.ndarray) -> dict[str, np.ndarray]:
        """The noisy pose, twist and acceleration (with their covariances) of the visible pairs (K,): agent
        rows ``idx``, distances ``dk`` m, unit noise ``nz`` (K, 7), filtered accelerations ``acc_rows``."""
        p = self.p
        k = len(idx)
        sp = p.pos_sigma + p.pos_sigma_per_m * dk
        sv = p.vel_sigma + p.vel_sigma_per_m * dk
        sa = p.acc_sigma + p.acc_sigma_per_m * dk
        sy = p.yaw_sigma + p.yaw_sigma_per_m * dk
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
        speed = st.speed[idx]
        tw = np.zeros((k, 3))
        tw[:, 0] = np.maximum(speed + nz[:, 3] * sv, 0.0) * (speed > 0.05)
        tw[:, 1] = nz[:, 4] * sv * 0.3 * (speed > 0.05)
        twa = np.zeros((k, 3))
        twa[:, 2] = st.yaw_rate[idx] + nz[:, 6] * sy
        twist_cov = np.zeros((k, 6, 6))
        twist_cov[:, 0, 0] = sv**2
        twist_cov[:, 1, 1] = (0.3 * sv) ** 2
        twist_cov[:, 2, 2] = 0.01
        twist_cov[:, 3, 3] = twist_cov[:, 4, 4] = 1e-4
        twist_cov[:, 5, 5] = sy**2
        acc = np.zeros((k, 3))
        moving = speed > 0.05
        acc[:, 0] = (acc_rows[:, 0] + nz[:, 5] * sa) * moving
        acc[:, 1] = acc_rows[:, 1] * moving
        acc_cov = np.zeros((k, 6, 6))
        acc_cov[:, 0, 0] = acc_cov[:, 1, 1] = sa**2
        acc_cov[:, 2, 2] = 0.01
        acc_cov[:, 3, 3] = acc_cov[:, 4, 4] = acc_cov[:, 5, 5] = 1e-3
        return {"position": pos, "orientation": orient, "pose_cov": pose_cov, "twist_linear": tw,
                "twist_angular": twa, "twist_cov": twist_cov, "accel_linear": acc,
                "accel_angular": np.zeros((k, 3)), "accel_cov": acc_cov, "is_stationary": speed < 0.1,
                "dimensions": dims}

    def _appearance(self, st: AgentState, er: np.ndarray, idx: np.ndarray, gen_rows: np.ndarray,
                    dk: np.ndarray, nz: np.ndarray, dims: np.ndarray) -> dict[str, np.ndarray]:
        """The track identity (UUID of the incarnation), classes, shape and existence of the visible pairs:
        egos ``er`` (K,), agent rows ``idx``, incarnations ``gen_rows``. Offsets arrays have K + 1 entries."""
        p = self.p
        k = len(idx)
        sl = st.slot[idx]
        lab = st.label[idx]
        base = (self.salt[er] << np.uint64(20)) ^ (st.agent_id[idx].astype(np.uint64) << np.uint64(24)) ^ \
            gen_rows.astype(np.uint64)
        h1 = _splitmix(base)
        h2 = _splitmix(h1 ^ np.uint64(0x5851F42D4C957F2D))
        uu = np.stack([h1, h2], axis=1).astype("<u8").view(np.uint8).reshape(k, 16).copy()
        uu[:, 6] = (uu[:, 6] & 0x0F) | 0x40
        uu[:, 8] = (uu[:, 8] & 0x3F) | 0x80
        ncls = self.cls_n[er, sl]
        offs = np.zeros(k + 1, dtype=np.int64)
        np.cumsum(ncls, out=offs[1:])
        sel = np.arange(3)[None, :] < ncls[:, None]
        is_ped = lab == PEDESTRIAN
        poly = (lab == BUS) | (lab == TRUCK)
        fo = np.zeros(k + 1, dtype=np.int64)
        np.cumsum(np.where(poly, 4, 0), out=fo[1:])
        hl, hw = 0.5 * dims[poly, 0], 0.5 * dims[poly, 1]
        fp = np.empty((len(hl), 4, 2))
        fp[:, 0, 0], fp[:, 0, 1], fp[:, 1, 0], fp[:, 1, 1] = hl, hw, -hl, hw
        fp[:, 2, 0], fp[:, 2, 1], fp[:, 3, 0], fp[:, 3, 1] = -hl, -hw, hl, -hw
        footprint = np.zeros((4 * len(hl), 3), dtype=np.float32)
        footprint[:, :2] = fp.reshape(-1, 2)
        exist = np.clip(0.97 - 0.25 * dk / p.sensor_range_m - 0.05 * nz[:, 0] ** 2, 0.3, 1.0).astype(np.float32)
        return {"uuid": uu, "existence_prob": exist, "class_offsets": offs,
                "class_label": self.cls_label[er, sl][sel], "class_prob": self.cls_prob[er, sl][sel],
                "orientation_availability": np.where(is_ped, 1, 2).astype(np.uint8),
                "shape_type": np.where(is_ped, 1, np.where(poly, 2, 0)).astype(np.uint8),
                "footprint_offsets": fo, "footprint": footprint}


_OFFSETS = {"class_offsets": ("class_label", "class_prob"), "footprint_offsets": ("footprint",)}
"""Offsets arrays (K + 1) of the visible pairs -> the flat arrays they index."""


def _split_by_ego(rows: dict[str, np.ndarray], ri: np.ndarray, na: int, stamp_ns: int) -> list[ObjectsFrame]:
    """One ObjectsFrame per ego from the arrays of the visible pairs (K rows, ego by ego; ego rows ``ri``)."""
    bounds = np.zeros(na + 1, dtype=np.int64)
    np.cumsum(np.bincount(ri, minlength=na), out=bounds[1:])
    flat = {name for names in _OFFSETS.values() for name in names}
    frames = []
    for r in range(na):
        i0, i1 = int(bounds[r]), int(bounds[r + 1])
        cols = {name: a[i0:i1] for name, a in rows.items() if name not in flat and name not in _OFFSETS}
        for off_name, names in _OFFSETS.items():
            off = rows[off_name]
            o0, o1 = int(off[i0]), int(off[i1])
            cols[off_name] = off[i0:i1 + 1] - o0
            for name in names:
                cols[name] = rows[name][o0:o1]
        frames.append(ObjectsFrame(stamp_ns=stamp_ns, frame_id="map", **cols))
    return frames


__all__ = ["CAR", "AgentState", "Perception", "PerceptionGroup", "PerceptionParams"]


class Perception:
    """Stateful perception of one ego's log (noise memory, dropouts, track incarnations), kept per agent slot: a
    :class:`PerceptionGroup` of that one ego.

    ``dt_s`` is the step between calls to :meth:`observe`. Arrays grow as new agent slots appear.
    """

    def __init__(self, params: PerceptionParams, *, seed: int, log_index: int, dt_s: float = 0.1,
                 capacity: int = 256) -> None:
        self.group = PerceptionGroup(params, seed=seed, log_indices=[log_index], dt_s=dt_s, capacity=capacity)

    def observe(self, st: AgentState, ego_xy: np.ndarray, ego_slot: int, t: float, stamp_ns: int) -> ObjectsFrame:
        """The ObjectsFrame perceived at time ``t`` s by the ego at ``ego_xy`` (2,) m (agent slot ``ego_slot``)."""
        return self.group.observe(st, np.zeros(1, dtype=np.int64), np.asarray(ego_xy, dtype=np.float64)[None],
                                  np.array([ego_slot], dtype=np.int64), t, stamp_ns)[0]

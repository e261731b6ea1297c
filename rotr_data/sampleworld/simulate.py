"""One SUMO simulation of one network, recorded as N ego logs (Autoware MCAP).

SUMO (in-process through ``libsumo``) drives every vehicle, bicycle and pedestrian. rotr adds the egos, the
perception each ego has of the others, the signal messages and the MCAP logs:

* N ego vehicles enter at the start; each drives to a random far destination and is given a new one before
  it arrives, so it never leaves the network. Each ego's recording is its own log.
* Ground truth per step (0.1 s): positions (SUMO reports the front bumper; rotr moves it to the box centre),
  heading (SUMO's compass angle to counter-clockwise from +x), speed and acceleration; the yaw rate is
  differenced per agent.
* Signal groups are published from SUMO's signal state strings on every step, with the map's
  ``traffic_light`` ids as group ids (see :mod:`.net2lanelet`).
* Teleports are disabled (``--time-to-teleport -1``); the run also counts any that SUMO reports.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..ros2.frames import OdometryFrame, TrafficSignalsFrame
from .net2lanelet import NetIndex
from .perception import BICYCLE, BUS, CAR, MOTORCYCLE, PEDESTRIAN, TRUCK, AgentState, PerceptionGroup, PerceptionParams
from .sumo import SumoError, tool_env

DT_S = 0.1
"""Simulation and recording step, s (10 Hz logs)."""

# SUMO vType id -> (Autoware label, length, width, height m).
_TYPES: dict[str, tuple[int, float, float, float]] = {
    "car": (CAR, 4.6, 1.85, 1.5), "truck": (TRUCK, 8.5, 2.5, 3.3), "bus": (BUS, 12.0, 2.55, 3.2),
    "motorcycle": (MOTORCYCLE, 2.2, 0.8, 1.4), "bike": (BICYCLE, 1.8, 0.6, 1.7), "ego": (CAR, 4.8, 1.9, 1.6),
    "parked_car": (CAR, 4.6, 1.85, 1.5),
}
_PED = (PEDESTRIAN, 0.5, 0.5, 1.75)
PERSON_SLOT_BASE = 1_000_000
PARKED_TYPE = "parked_car"
LANE_WIDTH_M = 3.2
"""Lane width the lateral offsets are bounded by (SUMO's default width, the generated networks' lanes)."""
WANDER_PERIOD_S = (15.0, 45.0)
"""Periods of the two slow sinusoids of a driver's lane-keeping wander (drawn per vehicle, s)."""


@dataclass(frozen=True)
class LateralParams:
    """Imperfect lane keeping: SUMO drives every vehicle on its lane's centre line; a driver keeps a
    constant offset of ``N(0, offset_sigma_m)`` and wanders about it by two slow sinusoids of amplitude
    ``wander_m`` each (periods in :data:`WANDER_PERIOD_S`). The offset is bounded so that the vehicle stays in
    its lane (0.1 m of margin to a :data:`LANE_WIDTH_M` lane; at most 0.6 m); parked cars and pedestrians keep
    SUMO's position. All 0: vehicles on the centre line."""

    offset_sigma_m: float = 0.0
    wander_m: float = 0.0

    def draw(self, rng: np.random.Generator, width_m: float) -> tuple[float, ...]:
        limit = min(max(0.5 * (LANE_WIDTH_M - width_m) - 0.1, 0.0), 0.6)
        u = rng.random(5)
        return (float(rng.standard_normal()) * self.offset_sigma_m, limit,
                self.wander_m, WANDER_PERIOD_S[0] + u[0] * (WANDER_PERIOD_S[1] - WANDER_PERIOD_S[0]),
                2 * math.pi * u[1], WANDER_PERIOD_S[0] + u[2] * (WANDER_PERIOD_S[1] - WANDER_PERIOD_S[0]),
                2 * math.pi * u[3])


def lateral_offsets(lat: np.ndarray, t_s: float) -> np.ndarray:
    """Offsets (N,) m to the left of the driving direction at time ``t_s`` for per-vehicle rows of
    :meth:`LateralParams.draw` (N, 7)."""
    if not len(lat):
        return np.zeros(0)
    bias, lim, amp, p1, f1, p2, f2 = lat.T
    off = bias + amp * (np.sin(2 * math.pi * t_s / np.maximum(p1, 1e-9) + f1)
                        + np.sin(2 * math.pi * t_s / np.maximum(p2, 1e-9) + f2))
    return np.clip(off, -lim, lim)
"""Agent ids of pedestrians start here (vehicles count from 0)."""


@dataclass
class EgoLog:
    """What one ego's recording needs: its writer and odometry noise (its perception is row ``index`` of the
    simulation's :class:`~.perception.PerceptionGroup`)."""

    index: int
    vehicle_id: str
    writer: Any
    odo_rng: np.random.Generator
    objects: int = 0
    messages: int = 0


@dataclass
class SimStats:
    """Counts of one simulation (totals over its ego logs)."""

    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    messages: int = 0
    objects: int = 0
    teleports: int = 0
    collisions: int = 0
    max_vehicles: int = 0
    logs_written: int = 0
    egos_lost: int = 0
    metered_trips: int = 0
    """Trips not admitted because the network was congested (insertion metering)."""
    parked_vehicles: int = 0
    """``parked_car`` vehicles simulated (kerbside parking, :func:`.demand.write_parking`)."""
    halted_share_mean: float = 0.0
    """Mean share of the network's vehicles standing (< 0.1 m/s) while recording."""
    warnings: list[str] = field(default_factory=list)


class _Agents:
    """Slot bookkeeping: SUMO id -> stable slot, label, dims (struct of arrays, grown as agents appear)."""

    def __init__(self) -> None:
        self.slot: dict[str, int] = {}
        self.label: list[int] = []
        self.dims: list[tuple[float, float, float]] = []
        self.agent_id: list[int] = []
        self.prev_yaw: dict[int, float] = {}
        self.prev_rate: dict[int, float] = {}
        self.n_veh = 0
        self.n_ped = 0
        self.parked: list[bool] = []
        """A ``parked_car`` (kerbside parking): no lane-keeping wander, not counted by insertion metering."""
        self.lat: list[tuple[float, float, float, float, float, float, float]] = []
        """Lateral offset in the lane per slot: (bias, limit, amp1, period1, phase1, amp2 period2... m, s)."""

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(parked (S,) bool, lateral parameters (S, 7)) per slot, rebuilt only when agents were added."""
        if getattr(self, "_cache_n", -1) != len(self.lat):
            self._cache = (np.asarray(self.parked, dtype=bool), np.asarray(self.lat, dtype=np.float64).reshape(-1, 7))
            self._cache_n = len(self.lat)
        return self._cache

    def add(self, sid: str, type_id: str, person: bool, lat: tuple[float, ...] = (0.0,) * 7) -> int:
        k = len(self.label)
        self.slot[sid] = k
        self.parked.append(type_id.split("@")[0] == PARKED_TYPE)
        self.lat.append(lat)  # type: ignore[arg-type]
        if person:
            lab, ln, wd, ht = _PED
            self.agent_id.append(PERSON_SLOT_BASE + self.n_ped)
            self.n_ped += 1
        else:
            lab, ln, wd, ht = _TYPES.get(type_id.split("@")[0], _TYPES["car"])
            self.agent_id.append(self.n_veh)
            self.n_veh += 1
        self.label.append(lab)
        self.dims.append((ln, wd, ht))
        return k


def _yaw_from_angle(angle_deg: np.ndarray) -> np.ndarray:
    """SUMO's angle (degrees clockwise from north) -> yaw (rad counter-clockwise from +x) in (-pi, pi]."""
    yaw = np.radians(90.0 - angle_deg)
    return np.arctan2(np.sin(yaw), np.cos(yaw))


def _odometry(xy: np.ndarray, yaw: float, speed: float, yaw_rate: float, rng: np.random.Generator,
              sigma: float, stamp_ns: int) -> OdometryFrame:
    n = rng.standard_normal(3)
    pos = np.array([xy[0] + sigma * n[0], xy[1] + sigma * n[1], 0.0])
    y = yaw + 0.002 * n[2]
    pc = np.diag([sigma**2, sigma**2, 0.01, 1e-4, 1e-4, 4e-6])
    tc = np.diag([0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4])
    return OdometryFrame(
        stamp_ns=stamp_ns, frame_id="map", child_frame_id="base_link", position=pos,
        orientation=np.array([0.0, 0.0, math.sin(0.5 * y), math.cos(0.5 * y)]), pose_cov=pc,
        twist_linear=np.array([speed, 0.0, 0.0]), twist_angular=np.array([0.0, 0.0, yaw_rate]), twist_cov=tc,
    )


def _signals_frame(index: NetIndex, states: dict[str, str], stamp_ns: int) -> TrafficSignalsFrame:
    g = len(index.signals.group_id)
    color, status = index.signals.colors(states)
    return TrafficSignalsFrame(
        stamp_ns=stamp_ns, group_id=index.signals.group_id.copy(), element_offsets=np.arange(g + 1, dtype=np.int64),
        color=color, shape=np.ones(g, dtype=np.uint8), status=status, confidence=np.ones(g, dtype=np.float32),
    )


def run_simulation(
    *, net: Path, routes: list[Path], index: NetIndex, seed: int, n_egos: int, warmup_s: float,
    record_s: float, start_stamp_ns: int, perception: PerceptionParams, ego_pos_sigma: float,
    make_writer: Any, progress_cb: Any = None, meter_halted_share: float = 1.0, ego_spread_m: float = 0.0,
    lateral: LateralParams | None = None,
) -> SimStats:
    """Simulate ``warmup_s + record_s`` seconds and record ``n_egos`` logs.

    Insertion metering: while more than ``meter_halted_share`` of the vehicles in the network stand, newly
    departing trips are not admitted (removed in the step they are inserted, before anyone records them, and
    counted in ``SimStats.metered_trips``). Fringe trips into a congested network are what turns queues into
    gridlock; a metered network keeps flowing over logs of any length. 1.0 disables it.

    Ego choice: with ``ego_spread_m`` > 0 the egos are the cars that are moving when recording starts, at
    least ``ego_spread_m`` apart where the network allows (:func:`_pick_egos`); else the ego vehicles
    inserted at the start.

    ``make_writer(k)`` returns the MCAP writer of ego ``k`` (or None to simulate without writing).
    ``lateral`` is the vehicles' imperfect lane keeping (:class:`LateralParams`; None: on the centre line).
    Parked cars (``parked_car`` vehicles of :func:`.demand.write_parking`) are recorded like any vehicle and
    not counted by insertion metering.
    """
    os.environ.update({k: v for k, v in tool_env().items() if k in ("SUMO_HOME", "PROJ_DATA", "PROJ_LIB")})
    with contextlib.redirect_stdout(io.StringIO()):
        # libsumo prints a warning when the installed pyarrow differs from the Arrow it was built with; that
        # Arrow serves only SUMO's own Parquet outputs, which rotr does not use.
        import libsumo as ls  # local: libsumo is heavy
    from libsumo import constants as tc  # local: libsumo is heavy

    stats = SimStats()
    t_wall = time.perf_counter()
    adds = [str(r) for r in routes if r.name.endswith(".add.xml")]
    cmd = ["sumo", "-n", str(net), "-a", ",".join(adds),
           "-r", ",".join(str(r) for r in routes if not r.name.endswith(".add.xml")),
           "--step-length", f"{DT_S}", "--time-to-teleport", "-1", "--time-to-teleport.highways", "-1",
           "--no-step-log", "--no-warnings", "--seed", str(seed), "--device.rerouting.probability", "0.5",
           "--device.rerouting.period", "60", "--collision.action", "warn", "--collision.check-junctions",
           "false", "--ignore-route-errors", "--max-depart-delay", "120", "--pedestrian.model", "nonInteracting",
           # Deadlock relief without jumps: a vehicle that has blocked a junction for 15 s is ignored by the
           # others, and drivers waiting long at a minor link accept smaller gaps.
           "--ignore-junction-blocker", "15", "--time-to-impatience", "30",
           # Lane changes take 3 s of lateral motion instead of one step: no sideways jump of 3 m.
           "--lanechange.duration", "3"]
    try:
        ls.start(cmd)
    except Exception as exc:
        raise SumoError(f"{net}: SUMO failed to start: {exc}") from exc
    try:
        return _run(ls, tc, stats, t_wall, index=index, seed=seed, n_egos=n_egos, warmup_s=warmup_s,
                    record_s=record_s, start_stamp_ns=start_stamp_ns, perception=perception,
                    ego_pos_sigma=ego_pos_sigma, make_writer=make_writer, progress_cb=progress_cb,
                    meter_halted_share=meter_halted_share, ego_spread_m=ego_spread_m,
                    lateral=lateral or LateralParams())
    finally:
        with contextlib.suppress(Exception):  # nothing to close after a failed start
            ls.close()


def _pick_egos(ls: Any, tc: Any, egos: list[str], n_egos: int, rng: np.random.Generator,
               spread_m: float) -> list[str]:
    """``n_egos`` cars that move (> 3 m/s) when recording starts, pairwise ``spread_m`` apart where possible.

    A survey fleet spread over the town sees more places than cars that started together, and an ego that
    starts in a queue records one queue for its whole log. The spacing is relaxed (halved) until enough
    cars qualify; the inserted ego vehicles are the fallback.
    """
    res = ls.vehicle.getAllSubscriptionResults()
    ids = sorted(v for v, d in res.items() if d[tc.VAR_SPEED] > 3.0 and ls.vehicle.getTypeID(v) in ("car", "ego"))
    if not ids:
        alive = set(ls.vehicle.getIDList())
        return [v for v in egos if v in alive][:n_egos]
    order = [ids[int(i)] for i in rng.permutation(len(ids))]
    xy = {v: np.asarray(res[v][tc.VAR_POSITION], dtype=np.float64) for v in order}
    chosen: list[str] = []
    sep = spread_m
    while len(chosen) < n_egos and sep >= 1.0:
        for v in order:
            if len(chosen) == n_egos:
                break
            if v not in chosen and all(np.hypot(*(xy[v] - xy[c])) >= sep for c in chosen):
                chosen.append(v)
        sep *= 0.5
    for v in order:
        if len(chosen) == n_egos:
            break
        if v not in chosen:
            chosen.append(v)
    return chosen


def _run(ls: Any, tc: Any, stats: SimStats, t_wall: float, *, index: NetIndex, seed: int, n_egos: int,
         warmup_s: float, record_s: float, start_stamp_ns: int, perception: PerceptionParams,
         ego_pos_sigma: float, make_writer: Any, progress_cb: Any, meter_halted_share: float,
         ego_spread_m: float, lateral: LateralParams) -> SimStats:
    rng = np.random.default_rng([seed, 0xE60])
    lat_rng = np.random.default_rng([seed, 0x1A7])
    edges = list(index.road_edges)
    egos = _insert_egos(ls, edges, n_egos, rng)
    agents = _Agents()
    veh_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION]
    ped_vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED]
    tls_ids = sorted(set(index.signals.tls_id))
    for t in tls_ids:
        ls.trafficlight.subscribe(t, [tc.TL_RED_YELLOW_GREEN_STATE])
    n_warm = round(warmup_s / DT_S)
    n_rec = round(record_s / DT_S)
    logs: list[EgoLog] = []
    seeing = PerceptionGroup(perception, seed=seed, log_indices=[], dt_s=DT_S)  # the egos' (chosen below)
    ego_set = set(egos)
    metering = False
    halted_sum = 0.0
    for step in range(n_warm + n_rec):
        ls.simulationStep()
        _admit_departed(ls, stats, agents, metering=metering, ego_set=ego_set, veh_vars=veh_vars,
                        ped_vars=ped_vars, lateral=lateral, lat_rng=lat_rng)
        stats.teleports += ls.simulation.getStartingTeleportNumber()
        stats.collisions += ls.simulation.getCollidingVehiclesNumber()
        if step % 10 == 0:
            _retarget(ls, egos, edges, rng)
        if step < n_warm:
            continue
        if step == n_warm:
            chosen = _pick_egos(ls, tc, egos, n_egos, rng, ego_spread_m) if ego_spread_m > 0 else \
                [v for v in egos if v in set(ls.vehicle.getIDList())][:n_egos]
            stats.egos_lost = n_egos - len(chosen)
            egos[:] = chosen
            _retarget(ls, egos, edges, rng)
            for k, vid in enumerate(chosen):
                logs.append(EgoLog(k, vid, make_writer(k), np.random.default_rng([seed, k, 0x0D0])))
            # Ego k has its own stream (log index k), all egos in one call.
            seeing = PerceptionGroup(perception, seed=seed, log_indices=list(range(len(chosen))), dt_s=DT_S)
        st, halted = _ground_truth(ls, tc, stats, agents, lateral, step)
        metering = halted > meter_halted_share
        halted_sum += halted
        k_rec = step - n_warm
        stamp = start_stamp_ns + k_rec * round(DT_S * 1e9)
        tstates = {t: r[tc.TL_RED_YELLOW_GREEN_STATE] for t, r in ls.trafficlight.getAllSubscriptionResults().items()}
        _record_step(logs, agents, seeing, st, _signals_frame(index, tstates, stamp), (step + 1) * DT_S, stamp,
                     ego_pos_sigma)
        if progress_cb is not None and k_rec % 100 == 99:
            progress_cb(100 * len(logs))
    stats.sim_seconds = (n_warm + n_rec) * DT_S
    stats.halted_share_mean = halted_sum / max(n_rec, 1)
    stats.wall_seconds = time.perf_counter() - t_wall
    stats.messages = sum(lg.messages for lg in logs)
    stats.objects = sum(lg.objects for lg in logs)
    stats.logs_written = len(logs)
    return stats


def _insert_egos(ls: Any, edges: list[str], n_egos: int, rng: np.random.Generator) -> list[str]:
    """Ego candidates: start on random edges, head for far ones; two spares in case an insertion fails."""
    egos: list[str] = []
    for k in range(n_egos + 2):
        for _ in range(50):
            a, b = (edges[int(i)] for i in rng.choice(len(edges), 2, replace=False))
            route = ls.simulation.findRoute(a, b, vType="ego")
            if len(route.edges) >= 4:
                rid = f"ego_route_{k}"
                ls.route.add(rid, list(route.edges))
                vid = f"ego{k}"
                ls.vehicle.add(vid, rid, typeID="ego", depart="0", departLane="best", departSpeed="0")
                egos.append(vid)
                break
    if not egos:
        raise SumoError("no route for an ego vehicle in the network")
    return egos


def _retarget(ls: Any, egos: list[str], edges: list[str], rng: np.random.Generator) -> None:
    """A new random destination for each ego close to the end of its route, so that it never arrives."""
    for vid in egos:
        try:
            ri = ls.vehicle.getRouteIndex(vid)
            route = ls.vehicle.getRoute(vid)
        except Exception:
            continue
        if ri >= 0 and len(route) - ri <= 3:
            for _ in range(20):
                dest = edges[int(rng.integers(len(edges)))]
                try:
                    ls.vehicle.changeTarget(vid, dest)
                except Exception:
                    continue
                if len(ls.vehicle.getRoute(vid)) - ls.vehicle.getRouteIndex(vid) > 4:
                    break


def _admit_departed(ls: Any, stats: SimStats, agents: _Agents, *, metering: bool, ego_set: set[str],
                    veh_vars: list[int], ped_vars: list[int], lateral: LateralParams,
                    lat_rng: np.random.Generator) -> None:
    """Subscribe to the agents that departed this step (a metered trip is removed instead)."""
    for v in ls.simulation.getDepartedIDList():
        if metering and v not in ego_set:
            ls.vehicle.remove(v)
            stats.metered_trips += 1
            continue
        ls.vehicle.subscribe(v, veh_vars)
        tid = ls.vehicle.getTypeID(v)
        width = _TYPES.get(tid.split("@")[0], _TYPES["car"])[2]
        stats.parked_vehicles += tid == PARKED_TYPE
        agents.add(v, tid, False, (0.0,) * 7 if tid == PARKED_TYPE else lateral.draw(lat_rng, width))
    for p in ls.simulation.getDepartedPersonIDList():
        ls.person.subscribe(p, ped_vars)
        agents.add(p, "", True)


def _ground_truth(ls: Any, tc: Any, stats: SimStats, agents: _Agents, lateral: LateralParams,
                  step: int) -> tuple[AgentState, float]:
    """The agents' state at this step (box centres, lateral offsets, low-passed yaw rates), and the share of
    the vehicles that stand."""
    vres = ls.vehicle.getAllSubscriptionResults()
    pres = ls.person.getAllSubscriptionResults()
    stats.max_vehicles = max(stats.max_vehicles, len(vres))
    ids = list(vres) + list(pres)
    n = len(ids)
    slot = np.fromiter((agents.slot[i] for i in ids), dtype=np.int64, count=n)
    pos = np.array([d[tc.VAR_POSITION] for d in vres.values()] + [d[tc.VAR_POSITION] for d in pres.values()],
                   dtype=np.float64).reshape(n, 2)
    ang = np.fromiter((d[tc.VAR_ANGLE] for d in (*vres.values(), *pres.values())), dtype=np.float64, count=n)
    spd = np.fromiter((d[tc.VAR_SPEED] for d in (*vres.values(), *pres.values())), dtype=np.float64, count=n)
    n_veh = len(vres)
    parked_all, lat_all = agents.arrays()
    parked = parked_all[slot[:n_veh]]
    halted = float((spd[:n_veh][~parked] < 0.1).mean()) if (~parked).any() else 0.0
    acc = np.zeros(n)
    acc[: len(vres)] = np.fromiter((d[tc.VAR_ACCELERATION] for d in vres.values()), dtype=np.float64,
                                   count=len(vres))
    yaw = _yaw_from_angle(ang)
    lab = np.asarray(agents.label, dtype=np.uint8)[slot]
    dims = np.asarray(agents.dims, dtype=np.float64)[slot]
    # SUMO positions a vehicle by its front bumper; perception reports box centres.
    is_veh = np.arange(n) < len(vres)
    pos[is_veh] -= 0.5 * dims[is_veh, :1] * np.stack([np.cos(yaw[is_veh]), np.sin(yaw[is_veh])], 1)
    if lateral.offset_sigma_m > 0 or lateral.wander_m > 0:
        off = lateral_offsets(lat_all[slot[:n_veh]], (step + 1) * DT_S)
        pos[:n_veh] += off[:, None] * np.stack([-np.sin(yaw[:n_veh]), np.cos(yaw[:n_veh])], 1)
    prev = np.array([agents.prev_yaw.get(int(s), np.nan) for s in slot])
    dyaw = np.arctan2(np.sin(yaw - prev), np.cos(yaw - prev))
    raw_rate = np.where(np.isfinite(dyaw), dyaw / DT_S, 0.0)
    # SUMO's heading turns in steps at the vertices of lane shapes; the yaw rate is low-passed (0.5 s) so
    # that a vertex is not a spike of lateral acceleration.
    prev_rate = np.array([agents.prev_rate.get(int(s), 0.0) for s in slot])
    yaw_rate = prev_rate + (DT_S / 0.5) * (raw_rate - prev_rate)
    agents.prev_yaw = dict(zip(slot.tolist(), yaw.tolist()))
    agents.prev_rate = dict(zip(slot.tolist(), yaw_rate.tolist()))
    st = AgentState(slot=slot, xy=pos, yaw=yaw, speed=spd, accel=acc, yaw_rate=yaw_rate,
                    lat_accel=spd * yaw_rate, label=lab, dims=dims,
                    agent_id=np.asarray(agents.agent_id, dtype=np.int64)[slot])
    return st, halted


def _record_step(logs: list[EgoLog], agents: _Agents, seeing: PerceptionGroup, st: AgentState,
                 sig: TrafficSignalsFrame, t_s: float, stamp: int, ego_pos_sigma: float) -> None:
    """Each present ego's objects (its perception), the signals and its odometry, into its log."""
    pos, yaw, spd, yaw_rate = st.xy, st.yaw, st.speed, st.yaw_rate
    row_of = {int(s): i for i, s in enumerate(st.slot.tolist())}
    here: list[tuple[EgoLog, int, int]] = []  # (log, its ego's row, its ego's slot)
    for lg in logs:
        es = agents.slot.get(lg.vehicle_id)
        i = row_of.get(es, -1) if es is not None else -1
        if i >= 0:  # else the ego has left (counted when the log closes short)
            here.append((lg, i, es))  # type: ignore[arg-type]
    rows = np.array([i for _, i, _ in here], dtype=np.int64)
    frames = seeing.observe(st, np.array([lg.index for lg, _, _ in here], dtype=np.int64), pos[rows],
                            np.array([es for _, _, es in here], dtype=np.int64), t_s, stamp) \
        if here else []
    for (lg, i, _), frame in zip(here, frames):
        odo = _odometry(pos[i], float(yaw[i]), float(spd[i]), float(yaw_rate[i]), lg.odo_rng, ego_pos_sigma,
                        stamp)
        lg.objects += len(frame)
        lg.messages += 3
        if lg.writer is not None:
            lg.writer.write_objects(frame)
            lg.writer.write_signals(sig)
            lg.writer.write_odometry(odo)

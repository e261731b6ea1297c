"""Vectorized 10 Hz traffic simulation on the town's lanelets.

Vehicles (cars, trucks, buses, motorcycles and cyclists) are points moving along lane centre lines by
arc length ``s``. Each vehicle knows its current lane and the next one (a random successor, chosen when it
enters a lane), so routes are random walks through the lane graph with left, right and straight turns. The
population is steady: the network is closed and strongly connected, nobody spawns or despawns.

Longitudinal control is the Intelligent Driver Model towards the nearest of: the leader on the same lane,
the first vehicle on the next (and next-but-one) lane, or a virtual stop obstacle at the stop line when the
junction does not admit the vehicle yet. Junction admission:

* signalized: green admits (left turns yield to oncoming non-left traffic), red stops, amber stops unless the
  vehicle cannot stop comfortably (decided once, when amber starts). A hard clamp keeps anyone from crossing
  a stop line on red.
* all-way stop: full stop at the line, then go in arrival order when nobody else is in the junction.
* priority T: the stem stops/yields until the through road is clear; through-road left turns yield to oncoming.
* everyone yields to pedestrians on the crosswalks they are about to cross.

A watchdog re-places a vehicle that has stood still for ``STUCK_S`` seconds at a free spot elsewhere (it
shows up as a vanished and a new object; this un-sticks rare gridlocks, e.g. mutual left-turn blocking).

Pedestrians walk along a sidewalk towards a crosswalk, wait at the curb, cross when permitted (parallel
green at signals, a gap in traffic elsewhere), walk away and re-appear at another crosswalk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .signals import AMBER, GREEN, RED, SignalPlan
from .town import (
    DIRS,
    KIND_BEND,
    KIND_PRIORITY,
    KIND_SIGNAL,
    KIND_STOP,
    TURN_LEFT,
    Town,
)

DT = 0.1
"""Simulation step, s."""
DS = 0.5
"""Centre-line resampling step, m."""
STUCK_S = 90.0
"""Watchdog: a vehicle standing still this long (s) is re-placed elsewhere."""

# Autoware label indices (rotr_data.ros2.frames.AUTOWARE_LABELS).
CAR, TRUCK, BUS, MOTORCYCLE, BICYCLE, PEDESTRIAN = 1, 2, 3, 5, 6, 7

# Per class: length, width, height (m), max accel (m/s²), time headway (s).
_DIMS = {CAR: (4.6, 1.85, 1.5, 1.6, 1.2), TRUCK: (8.5, 2.5, 3.3, 1.0, 1.6), BUS: (12.0, 2.55, 3.2, 1.0, 1.6),
         MOTORCYCLE: (2.2, 0.8, 1.4, 2.2, 1.0), BICYCLE: (1.8, 0.6, 1.7, 1.0, 1.2)}


@dataclass
class LaneArrays:
    """The town's lanes as flat arrays (L lanes, M resampled centre-line points).

    ``length`` (L,) m; ``off``/``npts`` (L,) index range of each lane in ``xy`` (M, 2) m, ``heading`` (M,) rad
    and ``curv`` (M,) 1/m; ``limit`` (L,) m/s; ``is_conn`` (L,) bool; ``junction``/``arm``/``to_arm``/``turn``
    (L,) int (see :class:`~.town.SimLane`); ``kind`` (L,) junction kind of ``junction``; ``stop_s`` (L,) m (NaN
    = none); ``group`` (L,) signal group index or -1; ``succ``/``succ_bike`` (L, 4) padded successors and
    ``n_succ``/``n_succ_bike`` (L,); ``src_junction``/``src_arm`` (L,) where a segment starts (-1 connectors).
    """

    length: np.ndarray
    off: np.ndarray
    npts: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    curv: np.ndarray
    limit: np.ndarray
    is_conn: np.ndarray
    junction: np.ndarray
    arm: np.ndarray
    to_arm: np.ndarray
    turn: np.ndarray
    kind: np.ndarray
    stop_s: np.ndarray
    group: np.ndarray
    succ: np.ndarray
    n_succ: np.ndarray
    succ_bike: np.ndarray
    n_succ_bike: np.ndarray
    src_junction: np.ndarray
    src_arm: np.ndarray
    lanelet_id: np.ndarray


def build_lane_arrays(town: Town, plan: SignalPlan) -> LaneArrays:
    """Resample every lane centre line by arc length and flatten the lane graph into arrays."""
    n = len(town.lanes)
    xs, hs, cs, offs, npts, lengths = [], [], [], [], [], []
    total = 0
    for lane in town.lanes:
        c = lane.center
        seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
        acc = np.concatenate([[0.0], np.cumsum(seg)])
        length = float(acc[-1])
        m = max(int(np.ceil(length / DS)) + 1, 2)
        s = np.linspace(0.0, length, m)
        x = np.interp(s, acc, c[:, 0])
        y = np.interp(s, acc, c[:, 1])
        xy = np.stack([x, y], axis=1)
        d = np.gradient(xy, axis=0)
        h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        k = np.gradient(h) / max(length / (m - 1), 1e-6)
        xs.append(xy)
        hs.append(h)
        cs.append(k)
        offs.append(total)
        npts.append(m)
        lengths.append(length)
        total += m
    group_of = {(int(j), int(a)): g for g, (j, a) in enumerate(zip(plan.group_junction, plan.group_arm))}
    succ = np.full((n, 4), -1, dtype=np.int64)
    succ_b = np.full((n, 4), -1, dtype=np.int64)
    n_succ = np.zeros(n, dtype=np.int64)
    n_succ_b = np.zeros(n, dtype=np.int64)
    src_j = np.full(n, -1, dtype=np.int64)
    src_a = np.full(n, -1, dtype=np.int64)
    for li, lane in enumerate(town.lanes):
        n_succ[li] = len(lane.successors)
        succ[li, : len(lane.successors)] = lane.successors
        # Cyclists keep right: only connectors that end in the outermost exit lane.
        exits = [town.lanes[town.lanes[c].successors[0]] for c in lane.successors]
        bike = [c for c, e in zip(lane.successors, exits) if e.lane_index == e.n_lanes - 1] \
            if lane.kind == "segment" else list(lane.successors)
        bike = bike or list(lane.successors)
        n_succ_b[li] = len(bike)
        succ_b[li, : len(bike)] = bike
        if lane.kind == "connector":
            nxt = lane.successors[0]
            src_j[nxt] = lane.junction
            src_a[nxt] = lane.to_arm
    kinds = np.array([town.junctions[lane.junction].kind for lane in town.lanes], dtype=np.int64)
    group = np.array([group_of.get((lane.junction, lane.arm), -1) if lane.kind == "segment" else -1
                      for lane in town.lanes], dtype=np.int64)
    return LaneArrays(
        length=np.array(lengths), off=np.array(offs, dtype=np.int64), npts=np.array(npts, dtype=np.int64),
        xy=np.concatenate(xs), heading=np.concatenate(hs), curv=np.concatenate(cs),
        limit=np.array([lane.speed_limit for lane in town.lanes]),
        is_conn=np.array([lane.kind == "connector" for lane in town.lanes]),
        junction=np.array([lane.junction for lane in town.lanes], dtype=np.int64),
        arm=np.array([lane.arm for lane in town.lanes], dtype=np.int64),
        to_arm=np.array([lane.to_arm for lane in town.lanes], dtype=np.int64),
        turn=np.array([lane.turn for lane in town.lanes], dtype=np.int64),
        kind=kinds, stop_s=np.array([lane.stop_s for lane in town.lanes]), group=group,
        succ=succ, n_succ=n_succ, succ_bike=succ_b, n_succ_bike=n_succ_b, src_junction=src_j, src_arm=src_a,
        lanelet_id=np.array([lane.lanelet_id for lane in town.lanes], dtype=np.int64),
    )


@dataclass
class AgentState:
    """Ground truth of all agents at one step, map frame. ``V`` vehicles (index 0 is the ego), ``P``
    pedestrians. Positions (n, 2) m, ``yaw`` rad, ``speed`` m/s along yaw, ``accel`` longitudinal m/s²,
    ``yaw_rate`` rad/s, ``lat_accel`` m/s²; ``label`` Autoware label index; ``dims`` (n, 3) l, w, h m;
    ``agent_id`` stable ids (vehicles 0.., pedestrians 100000..; bumped by the watchdog / respawns via
    ``incarnation``)."""

    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    lat_accel: np.ndarray
    label: np.ndarray
    dims: np.ndarray
    agent_id: np.ndarray
    incarnation: np.ndarray


class Simulation:
    """The traffic simulation of one log. Deterministic given (town, plan, seed, log index)."""

    def __init__(self, town: Town, plan: SignalPlan, lanes: LaneArrays, *, seed: int, log_index: int,
                 n_vehicles: int, n_pedestrians: int, n_cyclists: int, t0: float = 0.0) -> None:
        self.town, self.plan, self.la = town, plan, lanes
        self.rng = np.random.default_rng([seed, log_index, 0x7AF])
        self.t = t0
        self.step_index = 0
        self.red_violations = 0
        la = lanes
        nj = len(town.junctions)
        self.nj = nj
        self.jkind = np.array([jn.kind for jn in town.junctions], dtype=np.int64)
        self.major_mask = np.zeros(nj * 4, dtype=bool)
        self.stem = np.full(nj, -1, dtype=np.int64)
        for jn in town.junctions:
            for a in jn.major:
                self.major_mask[jn.index * 4 + a] = True
            if jn.major:
                self.stem[jn.index] = next(a for a in jn.arms if a not in jn.major)
        # ---- vehicles -------------------------------------------------------------------------------------
        nv = n_vehicles + n_cyclists + 1  # + ego
        r = self.rng.random(nv)
        label = np.where(r < 0.80, CAR, np.where(r < 0.87, TRUCK, np.where(r < 0.91, BUS, MOTORCYCLE)))
        label[0] = CAR
        label[nv - n_cyclists:] = BICYCLE
        self.label = label.astype(np.uint8)
        d = np.array([_DIMS[int(c)] for c in label])
        self.length, self.width, self.height = d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy()
        self.length *= self.rng.uniform(0.93, 1.07, nv)
        self.amax, self.T = d[:, 3], d[:, 4]
        self.is_bike = self.label == BICYCLE
        self.v0f = np.where(self.is_bike, 0.0, self.rng.uniform(0.88, 1.12, nv))
        self.bike_v0 = self.rng.uniform(4.0, 6.5, nv)
        self.lane = np.zeros(nv, dtype=np.int64)
        self.s = np.zeros(nv)
        self._place(np.arange(nv))
        self.v = np.minimum(la.limit[self.lane] * 0.5, 6.0)
        self.a = np.zeros(nv)
        self.next = self._choose_next(np.arange(nv))
        self.latch = np.zeros(nv, dtype=np.int8)  # amber decision: 0 none, 1 go, 2 stop
        self.arrival = np.full(nv, -1, dtype=np.int64)  # step of the full stop at an all-way-stop / yield line
        self.still = np.zeros(nv)
        self.incarnation = np.zeros(nv, dtype=np.int64)
        # ---- pedestrians ----------------------------------------------------------------------------------
        cw = town.crosswalks
        self.cw_a = np.array([c.a for c in cw])
        self.cw_b = np.array([c.b for c in cw])
        self.cw_len = np.linalg.norm(self.cw_b - self.cw_a, axis=1)
        self.cw_out = np.array([DIRS[c.arm] for c in cw])
        self.cw_j = np.array([c.junction for c in cw], dtype=np.int64)
        self.cw_arm = np.array([c.arm for c in cw], dtype=np.int64)
        self.cw_key = self.cw_j * 4 + self.cw_arm
        gid = {(int(j), int(a)): g for g, (j, a) in enumerate(zip(plan.group_junction, plan.group_arm))}
        # Pedestrians crossing arm a walk with the *other* axis' green: any group of that axis will do.
        self.cw_group = np.array([
            next((gid[(c.junction, b)] for b in ((1, 3) if c.arm in (0, 2) else (0, 2)) if (c.junction, b) in gid), -1)
            for c in cw], dtype=np.int64)
        npd = n_pedestrians
        self.p_cw = self.rng.integers(0, len(cw), npd)
        self.p_dir = self.rng.integers(0, 2, npd)  # 0: a -> b, 1: b -> a
        self.p_phase = self.rng.integers(0, 4, npd)
        self.p_speed = self.rng.uniform(1.1, 1.6, npd)
        self.p_rem = self.rng.uniform(0.0, 30.0, npd)  # phase 0: distance to curb; phase 3: walked so far
        self.p_u = self.rng.uniform(0.0, 1.0, npd) * self.cw_len[self.p_cw]
        self.p_wait = np.zeros(npd)
        self.p_inc = np.zeros(npd, dtype=np.int64)
        self.p_away = self.rng.uniform(15.0, 40.0, npd)
        self._prev_xy_p: np.ndarray | None = None
        self._prev_v_p = np.zeros(npd)

    # ---------------------------------------------------------------------------------------------------
    def _place(self, idx: np.ndarray) -> None:
        """Put vehicles ``idx`` on free slots of random segment lanes (upstream half, away from others)."""
        la = self.la
        seg = np.flatnonzero(~la.is_conn)
        slots_l, slots_s = [], []
        for li in seg:
            top = (la.stop_s[li] if np.isfinite(la.stop_s[li]) else la.length[li]) - 8.0
            ss = np.arange(8.0, top, 16.0)
            slots_l.append(np.full(len(ss), li))
            slots_s.append(ss)
        sl, ss = np.concatenate(slots_l), np.concatenate(slots_s)
        if hasattr(self, "s") and len(idx) < len(self.s):
            others = np.setdiff1d(np.arange(len(self.s)), idx)
            ok = np.ones(len(sl), dtype=bool)
            for o in others:  # rare path (watchdog), a loop is fine
                ok &= ~((sl == self.lane[o]) & (np.abs(ss - self.s[o]) < 20.0))
            sl, ss = sl[ok], ss[ok]
        pick = self.rng.choice(len(sl), size=min(len(idx), len(sl)), replace=False)
        pick.sort()
        self.lane[idx[: len(pick)]] = sl[pick]
        self.s[idx[: len(pick)]] = ss[pick]

    def _choose_next(self, idx: np.ndarray) -> np.ndarray:
        la = self.la
        lane = self.lane[idx]
        bike = self.is_bike[idx]
        n = np.where(bike, la.n_succ_bike[lane], la.n_succ[lane])
        k = np.minimum((self.rng.random(len(idx)) * n).astype(np.int64), n - 1)
        return np.where(bike, la.succ_bike[lane, k], la.succ[lane, k])

    # ---------------------------------------------------------------------------------------------------
    def step(self) -> None:
        """Advance the world by :data:`DT`."""
        la = self.la
        nv = len(self.s)
        colors, _ = self.plan.colors(self.t)
        self.colors = colors
        lane, s, v = self.lane, self.s, self.v
        half = 0.5 * self.length
        L = la.length[lane]
        conn = la.is_conn[lane]
        j = la.junction[lane]
        kind = la.kind[lane]
        stop_s = la.stop_s[lane]
        front = s + half
        before = (~conn) & np.isfinite(stop_s) & (front <= stop_s + 1e-6)  # not yet past the stop line
        d_stop = np.where(before, stop_s - front, np.inf)
        committed = (~conn) & np.isfinite(stop_s) & ~before  # between stop line and junction box
        in_zone = conn | committed
        # Movement through the next junction (segment lanes: next is a connector).
        mv_turn = np.where(conn, la.turn[lane], la.turn[self.next])
        from_key = j * 4 + la.arm[lane]

        # ---- leaders: sort by (lane, s) ------------------------------------------------------------------
        order = np.lexsort((s, lane))
        sl = lane[order]
        same = np.zeros(nv, dtype=bool)
        same[:-1] = sl[1:] == sl[:-1]
        gap = np.full(nv, np.inf)
        vlead = np.zeros(nv)
        lead_idx = np.full(nv, -1, dtype=np.int64)
        o_i, o_n = order[:-1][same[:-1]], order[1:][same[:-1]]
        gap[o_i] = s[o_n] - half[o_n] - s[o_i] - half[o_i]
        vlead[o_i] = v[o_n]
        lead_idx[o_i] = o_n
        first_of = np.full(len(la.length), -1, dtype=np.int64)
        firsts = np.ones(nv, dtype=bool)
        firsts[1:] = sl[1:] != sl[:-1]
        first_of[sl[firsts]] = order[firsts]
        is_first = np.zeros(nv, dtype=bool)
        is_first[order[firsts]] = True
        last = order[~same]
        nl = self.next[last]
        f = first_of[nl]
        has = f >= 0
        rem = L[last] - s[last]
        g1 = np.where(has, rem + s[np.maximum(f, 0)] - half[np.maximum(f, 0)] - half[last], np.inf)
        nn = np.where(la.is_conn[nl], la.succ[nl, 0], -1)
        f2 = np.where(nn >= 0, first_of[np.maximum(nn, 0)], -1)
        g2 = np.where((~has) & (f2 >= 0), rem + la.length[nl] + s[np.maximum(f2, 0)] - half[np.maximum(f2, 0)]
                      - half[last], np.inf)
        gl = np.minimum(g1, g2)
        gap[last] = gl
        vlead[last] = np.where(has, v[np.maximum(f, 0)], v[np.maximum(f2, 0)])

        # ---- junction bookkeeping ------------------------------------------------------------------------
        nk = self.nj * 4
        zone_cnt = np.zeros(nk, dtype=np.int64)  # vehicles committed/inside, by (junction, arrival arm)
        np.add.at(zone_cnt, from_key[in_zone], 1)
        zone_nonleft = np.zeros(nk, dtype=np.int64)
        m = in_zone & (mv_turn != TURN_LEFT)
        np.add.at(zone_nonleft, from_key[m], 1)
        zone_to = np.zeros(nk, dtype=np.int64)  # vehicles in the junction heading to (junction, exit arm)
        np.add.at(zone_to, (j * 4 + np.where(conn, la.to_arm[lane], la.to_arm[self.next]))[in_zone], 1)
        # Vehicles still on the first metres of an exit lane are on that arm's crosswalk.
        src_j = la.src_junction[lane]
        on_exit_cw = (~conn) & (src_j >= 0) & (s - half < 5.0)
        np.add.at(zone_to, (src_j * 4 + la.src_arm[lane])[on_exit_cw], 1)
        zone_j = zone_cnt.reshape(self.nj, 4).sum(axis=1)
        approaching = before & (d_stop < 60.0)
        tta = d_stop / np.maximum(v, 1.0)
        tta_nonleft = np.full(nk, np.inf)
        m = approaching & (mv_turn != TURN_LEFT) & ((v > 1.0) | is_first)
        np.minimum.at(tta_nonleft, from_key[m], tta[m])
        tta_any = np.full(nk, np.inf)
        m = approaching & ((v > 1.0) | is_first)
        np.minimum.at(tta_any, from_key[m], tta[m])

        # ---- pedestrians (decide before vehicles so vehicles see who steps onto a crosswalk) --------------
        ped_on = self._step_peds(zone_to, tta_any, colors)

        # ---- admission at the stop line ------------------------------------------------------------------
        arm = la.arm[lane]
        to_arm = la.to_arm[self.next]
        opp_key = j * 4 + (arm + 2) % 4
        peds_clear = (ped_on[from_key] == 0) & (ped_on[j * 4 + to_arm] == 0)
        near = before & (d_stop < 80.0)
        stop_obs = np.zeros(nv, dtype=bool)
        red_clamp = np.zeros(nv, dtype=bool)
        left_blocked = (mv_turn == TURN_LEFT) & ((tta_nonleft[opp_key] < 5.0) | (zone_nonleft[opp_key] > 0))
        # Signalized.
        sig = near & (kind == KIND_SIGNAL)
        col = np.where(sig, colors[np.maximum(la.group[lane], 0)], GREEN)
        amber_new = sig & (col == AMBER) & (self.latch == 0)
        cant_stop = v * v / (2 * 3.0) > d_stop
        self.latch[amber_new] = np.where(cant_stop[amber_new], 1, 2)
        self.latch[sig & (col == GREEN)] = 0
        red = sig & (col == RED)
        stop_obs |= red | (sig & (col == AMBER) & (self.latch == 2))
        stop_obs |= sig & (col == GREEN) & (left_blocked | ~peds_clear)
        red_clamp |= red
        # All-way stop: full stop, then first come first served with an empty junction.
        aws = near & (kind == KIND_STOP)
        at_line = before & (d_stop < 2.0) & (v < 0.3)
        newly = (aws | (near & (kind == KIND_PRIORITY))) & at_line & (self.arrival < 0)
        self.arrival[newly] = self.step_index
        cand = aws & (self.arrival >= 0)
        key = self.arrival * 8192 + np.arange(nv)
        win = np.full(self.nj, np.iinfo(np.int64).max)
        np.minimum.at(win, j[cand], key[cand])
        go_aws = cand & (key == win[j]) & (zone_j[j] == 0) & peds_clear
        stop_obs |= aws & ~go_aws
        # Priority T: the stem stops, then goes when the through road is clear.
        pri = near & (kind == KIND_PRIORITY)
        major_mask = self.major_mask  # (J*4,) bool: arm belongs to the through road
        is_major = major_mask[from_key]
        other_a, other_b = j * 4 + (arm + 1) % 4, j * 4 + (arm + 3) % 4
        major_busy = ((tta_any[other_a] < 6.0) & major_mask[other_a]) | ((tta_any[other_b] < 6.0) & major_mask[other_b])
        stem_in_zone = (self.stem[j] >= 0) & (zone_cnt[j * 4 + np.maximum(self.stem[j], 0)] > 0)
        go_stem = pri & ~is_major & (self.arrival >= 0) & ~major_busy & (zone_j[j] == zone_cnt[from_key]) & peds_clear
        stop_obs |= pri & ~is_major & ~go_stem
        stop_obs |= pri & is_major & (left_blocked | ~peds_clear | (stem_in_zone & (d_stop < 15.0)))
        # Bends: nothing to do. Keep a vehicle that has no stop line from entering a blocked crosswalk? n/a.
        # IDM keeps s0 to whatever is ahead; shift the virtual obstacle so the front stops ~0.3 m before the line.
        s0 = 2.0
        g_stop = d_stop + s0 - 0.3
        use_stop = stop_obs & (g_stop < gap)
        gap_eff = np.where(use_stop, g_stop, gap)
        vl_eff = np.where(use_stop, 0.0, vlead)

        # ---- IDM ------------------------------------------------------------------------------------------
        nxt = self.next
        v_lim = la.limit[lane]
        v_next = la.limit[nxt]
        v0 = np.where(self.is_bike, np.minimum(self.bike_v0, v_lim), v_lim * self.v0f)
        v0 = np.minimum(v0, np.sqrt(np.minimum(v_next * self.v0f, v0) ** 2 + 2.0 * 1.5 * np.maximum(L - s, 0.0)))
        v0 = np.maximum(v0, 1.0)
        b = 2.0
        dv = v - vl_eff
        s_star = s0 + np.maximum(0.0, v * self.T + v * dv / (2.0 * np.sqrt(self.amax * b)))
        gfin = np.maximum(gap_eff, 0.1)
        acc = self.amax * (1.0 - (v / v0) ** 4 - np.where(np.isfinite(gap_eff), (s_star / gfin) ** 2, 0.0))
        acc = np.clip(acc, -8.0, self.amax)
        v_new = np.maximum(v + acc * DT, 0.0)
        s_new = s + 0.5 * (v + v_new) * DT
        # Hard guards: never into the same-lane leader, never over a red stop line.
        lim = np.where(lead_idx >= 0, s[np.maximum(lead_idx, 0)] - half[np.maximum(lead_idx, 0)] - half - 0.5, np.inf)
        over = s_new > lim
        s_new = np.where(over, np.maximum(s, lim), s_new)
        v_new = np.where(over, np.minimum(v_new, vlead), v_new)
        lim_r = np.where(red_clamp, stop_s - half, np.inf)
        over_r = s_new > lim_r
        s_new = np.where(over_r, np.maximum(s, lim_r), s_new)
        v_new = np.where(over_r, 0.0, v_new)
        crossed = before & (s_new + half > stop_s + 1e-6)
        self.red_violations += int(np.count_nonzero(crossed & sig & (col == RED)))
        self.a = (v_new - v) / DT
        self.v = v_new
        self.s = s_new

        # ---- lane transitions ----------------------------------------------------------------------------
        for _ in range(3):
            tr = np.flatnonzero(self.s > la.length[self.lane])
            if len(tr) == 0:
                break
            self.s[tr] -= la.length[self.lane[tr]]
            self.lane[tr] = self.next[tr]
            self.next[tr] = self._choose_next(tr)
            self.latch[tr] = 0
            self.arrival[tr] = -1

        # ---- watchdog -------------------------------------------------------------------------------------
        self.still = np.where(self.v < 0.1, self.still + DT, 0.0)
        stuck = np.flatnonzero(self.still > STUCK_S)
        if len(stuck):
            self._place(stuck)
            self.v[stuck] = 0.0
            self.a[stuck] = 0.0
            self.still[stuck] = 0.0
            self.latch[stuck] = 0
            self.arrival[stuck] = -1
            self.incarnation[stuck] += 1
            self.next[stuck] = self._choose_next(stuck)
        self.t += DT
        self.step_index += 1

    def _step_peds(self, zone_to: np.ndarray, tta_any: np.ndarray, colors: np.ndarray) -> np.ndarray:
        """Advance pedestrians; return the number crossing per (junction, arm) key (J*4,)."""
        cw = self.p_cw
        ph = self.p_phase
        key = self.cw_key[cw]
        kind = self.jkind[self.cw_j[cw]]
        # Phase 0 -> 1: walking to the curb.
        w0 = ph == 0
        self.p_rem = np.where(w0, self.p_rem - self.p_speed * DT, self.p_rem)
        ph = np.where(w0 & (self.p_rem <= 0.0), 1, ph)
        # Phase 1 -> 2: permission to cross.
        g = self.cw_group[cw]
        _, remaining = self.plan.colors(self.t)
        sig_ok = (g >= 0) & (colors[np.maximum(g, 0)] == GREEN) & (remaining[np.maximum(g, 0)] >
                                                                     self.cw_len[cw] / self.p_speed + 2.0)
        gap_ok = (tta_any[key] > 5.0) | (self.p_wait > 45.0)
        ok = np.where(kind == KIND_SIGNAL, sig_ok, gap_ok) & (zone_to[key] == 0)
        w1 = ph == 1
        self.p_wait = np.where(w1, self.p_wait + DT, 0.0)
        start = w1 & ok
        ph = np.where(start, 2, ph)
        self.p_u = np.where(start, 0.0, self.p_u)
        # Phase 2: crossing.
        w2 = (ph == 2) & ~start
        self.p_u = np.where(w2, self.p_u + self.p_speed * DT, self.p_u)
        done = w2 & (self.p_u >= self.cw_len[cw])
        ph = np.where(done, 3, ph)
        self.p_rem = np.where(done, 0.0, self.p_rem)
        # Phase 3: walking away, then re-appear elsewhere walking towards a new crosswalk.
        w3 = (ph == 3) & ~done
        self.p_rem = np.where(w3, self.p_rem + self.p_speed * DT, self.p_rem)
        gone = np.flatnonzero(w3 & (self.p_rem >= self.p_away))
        if len(gone):
            self.p_cw[gone] = self.rng.integers(0, len(self.cw_len), len(gone))
            self.p_dir[gone] = self.rng.integers(0, 2, len(gone))
            self.p_rem[gone] = self.rng.uniform(15.0, 40.0, len(gone))
            self.p_away[gone] = self.rng.uniform(15.0, 40.0, len(gone))
            self.p_inc[gone] += 1
            ph[gone] = 0
        self.p_phase = ph
        on = np.zeros(self.nj * 4, dtype=np.int64)
        np.add.at(on, self.cw_key[self.p_cw][ph == 2], 1)
        return on

    # ---------------------------------------------------------------------------------------------------
    def vehicle_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (V, 2) m, yaw (V,) rad, curvature (V,) 1/m) of all vehicles; cyclists ride 1 m right of centre."""
        la = self.la
        lane = self.lane
        pos = np.clip(self.s / DS, 0.0, la.npts[lane] - 1.000001)
        i0 = la.off[lane] + pos.astype(np.int64)
        fr = (pos - np.floor(pos))[:, None]
        xy = la.xy[i0] * (1 - fr) + la.xy[i0 + 1] * fr
        yaw = la.heading[i0] + (la.heading[i0 + 1] - la.heading[i0]) * fr[:, 0]
        k = la.curv[i0]
        right = np.stack([np.sin(yaw), -np.cos(yaw)], axis=1)
        xy = xy + right * np.where(self.is_bike, 1.0, 0.0)[:, None]
        return xy, yaw, k

    def pedestrian_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (P, 2) m, yaw (P,) rad, speed (P,) m/s) of all pedestrians."""
        cw = self.p_cw
        a, b = self.cw_a[cw], self.cw_b[cw]
        fwd = self.p_dir == 0
        start = np.where(fwd[:, None], a, b)
        end = np.where(fwd[:, None], b, a)
        out = self.cw_out[cw]
        ph = self.p_phase
        u = np.clip(self.p_u / self.cw_len[cw], 0.0, 1.0)[:, None]
        xy = np.where((ph == 0)[:, None], start + out * np.maximum(self.p_rem, 0.0)[:, None],
                      np.where((ph == 1)[:, None], start,
                               np.where((ph == 2)[:, None], start + (end - start) * u,
                                        end + out * self.p_rem[:, None])))
        dirv = np.where((ph == 0)[:, None], -out, np.where((ph == 3)[:, None], out, end - start))
        yaw = np.arctan2(dirv[:, 1], dirv[:, 0])
        speed = np.where(ph == 1, 0.0, self.p_speed)
        return xy, yaw, speed

    def state(self) -> AgentState:
        """Ground truth of all agents now (vehicles first, ego at index 0, then pedestrians)."""
        xy, yaw, k = self.vehicle_pose()
        pxy, pyaw, pv = self.pedestrian_pose()
        nv, npd = len(self.s), len(self.p_cw)
        dims_v = np.stack([self.length, self.width, self.height], axis=1)
        dims_p = np.tile(np.array([0.6, 0.6, 1.7]), (npd, 1))
        return AgentState(
            xy=np.concatenate([xy, pxy]), yaw=np.concatenate([yaw, pyaw]),
            speed=np.concatenate([self.v, pv]), accel=np.concatenate([self.a, np.zeros(npd)]),
            yaw_rate=np.concatenate([self.v * k, np.zeros(npd)]),
            lat_accel=np.concatenate([self.v * self.v * k, np.zeros(npd)]),
            label=np.concatenate([self.label, np.full(npd, PEDESTRIAN, dtype=np.uint8)]),
            dims=np.concatenate([dims_v, dims_p]),
            agent_id=np.concatenate([np.arange(nv), 100000 + np.arange(npd)]),
            incarnation=np.concatenate([self.incarnation, self.p_inc]),
        )


__all__ = ["DT", "KIND_BEND", "RED", "AgentState", "LaneArrays", "Simulation", "build_lane_arrays"]

"""The traffic-light state governing a mined event's lane at its prediction time."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import shapely

from rotr_data.canonical.containers import wrap_angle
from rotr_data.canonical.store import LogData, VectorMap, polylines_to_numpy
from rotr_data.mining.config import NS, EventsConfig


def lane_signals(vmap: VectorMap) -> dict[str, str]:
    """lane_id -> signal_id of the light that governs it, by the events stage's rule: the lanes of
    ``traffic_light_lanes`` (the approaches), and the junction lanes (``is_intersection``) leaving an approach
    lane, one level only, so an exit lane never inherits the light of the junction behind it."""
    tll = vmap.traffic_light_lanes
    approach: dict[str, str] = dict(zip(tll.column("lane_id").to_pylist(), tll.column("signal_id").to_pylist()))
    out = dict(approach)
    lanes = vmap.lanes
    # From the map's association only (not from lanes filled in here): one level.
    for lid, pred, inter in zip(lanes.column("lane_id").to_pylist(), lanes.column("predecessors").to_pylist(),
                                lanes.column("is_intersection").to_pylist()):
        if lid not in out and inter:
            for q in pred:
                if q in approach:
                    out[lid] = approach[q]
                    break
    return out


def traffic_light_states(
    log: LogData, vmap: VectorMap, x0: np.ndarray, y0: np.ndarray, yaw0: np.ndarray, e_t0: np.ndarray,
    cfg: EventsConfig,
) -> np.ndarray:
    """State of the light governing the target's lane at t0 ('' when the lane has no light or none seen).

    The lane is the one whose centreline passes nearest (within 3 m) with a direction within 60 degrees
    of the target's heading. A light governs the lanes in ``traffic_light_lanes`` and, for junction lanes,
    the successors of those lanes. The state is the observation of that signal nearest t0 within twice
    the sampling tolerance. Vectorized: one STRtree query for all events, one sorted lookup for states.
    """
    out = np.full(len(e_t0), "", dtype=object)
    tll = vmap.traffic_light_lanes
    tl = log.traffic_lights
    if len(e_t0) == 0 or tll.num_rows == 0 or len(tl) == 0:
        return out
    lane_signal = lane_signals(vmap)
    lanes = vmap.lanes
    lane_ids = lanes.column("lane_id").to_pylist()
    pts, off = polylines_to_numpy(lanes.column("centerline"), 3)
    n_seg = np.maximum(np.diff(off) - 1, 0)
    seg_lane = np.repeat(np.arange(len(lane_ids)), n_seg)
    starts = np.repeat(off[:-1], n_seg) + (np.arange(n_seg.sum()) - np.repeat(np.cumsum(n_seg) - n_seg, n_seg))
    if len(starts) == 0:
        return out
    a, b = pts[starts, :2], pts[starts + 1, :2]
    seg_dir = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
    ev_idx, seg_idx = tree.query(shapely.points(x0, y0), predicate="dwithin", distance=3.0)
    if len(ev_idx) == 0:
        return out
    p = np.stack([x0[ev_idx], y0[ev_idx]], 1)
    ab = b[seg_idx] - a[seg_idx]
    u = np.clip(((p - a[seg_idx]) * ab).sum(1) / np.maximum((ab**2).sum(1), 1e-9), 0, 1)
    d = np.hypot(*(a[seg_idx] + u[:, None] * ab - p).T)
    ok = np.abs(wrap_angle(seg_dir[seg_idx] - yaw0[ev_idx])) < np.radians(60)
    ev_idx, seg_idx, d = ev_idx[ok], seg_idx[ok], d[ok]
    if len(ev_idx) == 0:
        return out
    order = np.lexsort((d, ev_idx))
    first = np.r_[True, ev_idx[order][1:] != ev_idx[order][:-1]]
    best_ev, best_seg = ev_idx[order][first], seg_idx[order][first]
    enc = pa.array(tl.signal_id, pa.string()).dictionary_encode()
    sig_code = {s: i for i, s in enumerate(enc.dictionary.to_pylist())}
    ev_sig = np.array([sig_code.get(lane_signal.get(lane_ids[seg_lane[k]], "\x01"), -1) for k in best_seg],
                      dtype=np.int64)
    has = ev_sig >= 0
    best_ev, ev_sig = best_ev[has], ev_sig[has]
    if len(best_ev) == 0:
        return out
    obs_sig = enc.indices.to_numpy().astype(np.int64)
    obs_t = tl.timestamp_ns
    order = np.lexsort((obs_t, obs_sig))
    t_min = min(int(obs_t.min()), int(e_t0.min()))
    span = max(int(obs_t.max()), int(e_t0.max())) - t_min + 1
    key_obs = obs_sig[order].astype(np.int64) * span + (obs_t[order] - t_min)
    key_q = ev_sig.astype(np.int64) * span + (e_t0[best_ev] - t_min)
    j = np.searchsorted(key_obs, key_q)
    lo, hi = np.clip(j - 1, 0, len(order) - 1), np.clip(j, 0, len(order) - 1)
    dlo = np.where(obs_sig[order][lo] == ev_sig, np.abs(obs_t[order][lo] - e_t0[best_ev]), np.iinfo(np.int64).max)
    dhi = np.where(obs_sig[order][hi] == ev_sig, np.abs(obs_t[order][hi] - e_t0[best_ev]), np.iinfo(np.int64).max)
    pick = np.where(dlo <= dhi, lo, hi)
    near = np.minimum(dlo, dhi) <= round(cfg.tolerance_s * NS) * 2
    out[best_ev[near]] = tl.state[order][pick[near]].astype(object)
    return out

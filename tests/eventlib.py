"""Hand-made canonical logs with known events, shared by the events/split/stats tests."""

from __future__ import annotations

import numpy as np

from rotr_data.canonical import EgoPoses, LogData, LogMeta, MapBuilder, MapMeta, Rejects, Tracks, TrafficLightStates
from rotr_data.canonical.store import VectorMap
from rotr_data.canonical.tables import TRACKS

NS = 1_000_000_000


def make_tracks(rows: list[tuple[str, float, float, float, str]], *, log_id: str = "L") -> Tracks:
    """rows: (track_id, t_s, x_m, y_m, class)."""
    n = len(rows)
    cols = {}
    empty = Tracks.empty()
    for f in TRACKS.fields:
        cols[f.name] = np.zeros(n, dtype=getattr(empty, f.name).dtype)
    tr = Tracks(**cols)
    tr.log_id[:] = log_id
    tr.track_id[:] = np.array([r[0] for r in rows], dtype=object)
    tr.timestamp_ns[:] = np.array([round(r[1] * NS) for r in rows], dtype=np.int64)
    tr.x_m[:] = [r[2] for r in rows]
    tr.y_m[:] = [r[3] for r in rows]
    tr.object_class[:] = np.array([r[4] for r in rows], dtype=object)
    tr.source_label[:] = "test"
    tr.existence_prob[:] = 1
    tr.length_m[:] = 4.5
    tr.width_m[:] = 1.9
    return tr


def straight_track(
    tid: str, t0: float, t1: float, x0: float, vx: float, *, y: float = 0.0, cls: str = "vehicle", hz: float = 10.0,
    jitter_s: float = 0.0, seed: int = 0,
) -> list[tuple[str, float, float, float, str]]:
    ts = np.arange(round((t1 - t0) * hz) + 1) / hz + t0
    if jitter_s:
        ts = ts + np.random.default_rng(seed).uniform(-jitter_s, jitter_s, len(ts))
    return [(tid, float(t), x0 + vx * (t - t0), y, cls) for t in ts]


def square_map(map_id: str = "m", centres: tuple[tuple[float, float], ...] = ((150.0, 0.0),), half: float = 10.0
               ) -> VectorMap:
    mb = MapBuilder(map_id)
    for k, (cx, cy) in enumerate(centres):
        mb.add_intersection(f"I{k}", [[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half],
                                      [cx - half, cy + half]], [], control="signalized", derivation="tagged")
    return mb.build(MapMeta(map_id=map_id, frame=f"{map_id}/map", source_type="test", licence="CC0", provenance="t"))


def make_log(tracks: Tracks, *, log_id: str = "L", map_id: str = "m") -> LogData:
    meta = LogMeta(log_id=log_id, map_id=map_id, frame=f"{map_id}/map", source_type="test", licence="CC0",
                   provenance="test")
    if len(tracks):
        meta.t_start_ns, meta.t_end_ns = int(tracks.timestamp_ns.min()), int(tracks.timestamp_ns.max())
    return LogData(meta, tracks, EgoPoses.empty(), TrafficLightStates.empty(), Rejects(log_id))

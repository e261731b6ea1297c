"""Generate the built-in sample world: a Lanelet2 map plus Autoware MCAP logs driven through it.

Each log is an independent simulation seeded by ``(seed, log index)`` with its own warm-up and ego route,
so logs can be produced by a process pool and the output is byte-identical for any worker count.
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data.canonical.io import atomic_write_bytes

from ..errors import ConfigError
from ..ros2.frames import OdometryFrame, TrafficSignalsFrame
from .osm import projector_info_yaml, town_to_osm
from .perception import Perception, PerceptionParams
from .signals import build_signal_plan
from .town import KIND_PRIORITY, KIND_SIGNAL, KIND_STOP, Town, build_town
from .traffic import DT, Simulation, build_lane_arrays

MAP_NAME = "sample_town.osm"
BASE_STAMP_NS = 1_700_000_000_000_000_000
"""Stamp of the first message of log 0 (fixed: no wall-clock anywhere)."""
LOG_GAP_NS = 60_000_000_000
"""Gap between the end of one log and the start of the next, ns."""


@dataclass(frozen=True)
class SampleWorldConfig:
    """Configuration of the sample world. Durations in seconds, distances in metres, sigmas as in
    :class:`~.perception.PerceptionParams` (``base + per_m * distance``)."""

    seed: int = 0
    duration_s: float = 3600.0
    """Total driving time over all logs."""
    log_duration_s: float = 600.0
    """Length of one log; the last one may be shorter."""
    warmup_s: float = 60.0
    """Simulated before each log starts recording (lets queues and signals settle)."""
    legacy_autoware: bool = False
    """Write ``autoware_auto_perception_msgs`` instead of ``autoware_perception_msgs``."""
    n_vehicles: int = 170
    n_pedestrians: int = 80
    n_cyclists: int = 12
    sensor_range_m: float = 90.0
    grid_nx: int = 5
    grid_ny: int = 5
    block_min_m: float = 120.0
    block_max_m: float = 200.0
    pos_sigma: float = 0.08
    pos_sigma_per_m: float = 0.004
    vel_sigma: float = 0.15
    vel_sigma_per_m: float = 0.006
    acc_sigma: float = 0.3
    acc_sigma_per_m: float = 0.008
    yaw_sigma: float = 0.02
    yaw_sigma_per_m: float = 0.0006
    dropout_rate: float = 0.002
    id_churn_rate: float = 0.0005
    class_confusion: float = 0.03
    ego_pos_sigma: float = 0.02
    """Localization noise of the ego odometry, m."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"sample world config: {name}={getattr(self, name)!r} {why}")

        for name in ("duration_s", "log_duration_s", "sensor_range_m", "block_min_m"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise bad(name, "must be a positive finite number")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise bad("seed", "must be a non-negative integer")
        if not isinstance(self.warmup_s, (int, float)) or not math.isfinite(self.warmup_s) or self.warmup_s < 0:
            raise bad("warmup_s", "must be >= 0")
        if not isinstance(self.legacy_autoware, bool):
            raise bad("legacy_autoware", "must be a boolean")
        for name in ("n_vehicles", "n_pedestrians", "n_cyclists"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise bad(name, "must be a non-negative integer")
        for name in ("grid_nx", "grid_ny"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not 3 <= v <= 12:
                raise bad(name, "must be an integer in [3, 12]")
        if not isinstance(self.block_max_m, (int, float)) or self.block_max_m < self.block_min_m:
            raise bad("block_max_m", "must be >= block_min_m")
        if self.block_min_m < 60.0:
            raise bad("block_min_m", "must be >= 60 (room for junction boxes and stop lines)")
        for f in dataclasses.fields(self):
            if f.name.endswith(("sigma", "per_m", "_rate", "confusion")):
                v = getattr(self, f.name)
                if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                    raise bad(f.name, "must be a finite number >= 0")
        for name in ("dropout_rate", "id_churn_rate", "class_confusion"):
            if getattr(self, name) > 1:
                raise bad(name, "must be a probability in [0, 1]")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SampleWorldConfig:
        """Build from a mapping (e.g. a YAML section); unknown keys raise :class:`ConfigError`."""
        if not isinstance(d, dict):
            raise ConfigError(f"sample world config must be a mapping, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"sample world config: unknown key(s) {', '.join(unknown)}")
        kw = dict(d)
        # Accept integral floats / ints where the other is expected (YAML writes 600 for 600.0).
        for f in dataclasses.fields(cls):
            if f.name in kw and f.type in ("float", float) and isinstance(kw[f.name], int) \
                    and not isinstance(kw[f.name], bool):
                kw[f.name] = float(kw[f.name])
        return cls(**kw)

    def perception_params(self) -> PerceptionParams:
        return PerceptionParams(
            sensor_range_m=self.sensor_range_m, pos_sigma=self.pos_sigma, pos_sigma_per_m=self.pos_sigma_per_m,
            vel_sigma=self.vel_sigma, vel_sigma_per_m=self.vel_sigma_per_m, acc_sigma=self.acc_sigma,
            acc_sigma_per_m=self.acc_sigma_per_m, yaw_sigma=self.yaw_sigma, yaw_sigma_per_m=self.yaw_sigma_per_m,
            dropout_rate=self.dropout_rate, id_churn_rate=self.id_churn_rate, class_confusion=self.class_confusion,
        )

    @property
    def n_logs(self) -> int:
        return max(1, math.ceil(self.duration_s / self.log_duration_s - 1e-9))

    def log_seconds(self, index: int) -> float:
        return min(self.log_duration_s, self.duration_s - index * self.log_duration_s)


@dataclass
class SampleWorldResult:
    """What :func:`generate_sample_world` wrote. Counts are totals over all logs."""

    map_path: Path
    log_paths: list[Path]
    map_id: str
    origin_latlon: tuple[float, float]
    n_intersections: int
    intersection_kinds: dict[str, int]
    n_messages: int = 0
    n_object_observations: int = 0
    n_red_violations: int = 0
    log_ids: list[str] = field(default_factory=list)


def log_id_for(seed: int, index: int) -> str:
    return f"sampleworld_s{seed}_{index:03d}"


def map_id_for(seed: int) -> str:
    return f"sample_town_s{seed}"


def make_town(config: SampleWorldConfig) -> Town:
    return build_town(config.seed, config.grid_nx, config.grid_ny, config.block_min_m, config.block_max_m)


def _signals_frame(plan_ids: np.ndarray, colors: np.ndarray, stamp_ns: int) -> TrafficSignalsFrame:
    g = len(plan_ids)
    return TrafficSignalsFrame(
        stamp_ns=stamp_ns, group_id=plan_ids.copy(), element_offsets=np.arange(g + 1, dtype=np.int64),
        color=colors.astype(np.uint8), shape=np.ones(g, dtype=np.uint8), status=np.full(g, 2, dtype=np.uint8),
        confidence=np.ones(g, dtype=np.float32),
    )


def _odometry(sim: Simulation, rng: np.random.Generator, sigma: float, stamp_ns: int) -> OdometryFrame:
    xy, yaw, k = sim.vehicle_pose()
    n = rng.standard_normal(3)
    pos = np.array([xy[0, 0] + sigma * n[0], xy[0, 1] + sigma * n[1], 0.0])
    y = yaw[0] + 0.002 * n[2]
    pc = np.diag([sigma**2, sigma**2, 0.01, 1e-4, 1e-4, 4e-6])
    tc = np.diag([0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4])
    return OdometryFrame(
        stamp_ns=stamp_ns, frame_id="map", child_frame_id="base_link", position=pos,
        orientation=np.array([0.0, 0.0, math.sin(0.5 * y), math.cos(0.5 * y)]), pose_cov=pc,
        twist_linear=np.array([sim.v[0], 0.0, 0.0]), twist_angular=np.array([0.0, 0.0, sim.v[0] * k[0]]),
        twist_cov=tc,
    )


def simulate_log(config: SampleWorldConfig, index: int, out_path: Path | None, map_bytes: bytes | None,
                 *, town: Town | None = None, progress_cb: Any = None) -> dict[str, int]:
    """Simulate log ``index`` and write it to ``out_path`` (or only simulate when ``out_path`` is None).

    Returns counts: messages, object observations, red-light violations (always 0 by construction).
    """
    town = town or make_town(config)
    plan = build_signal_plan(town, config.seed)
    lanes = build_lane_arrays(town, plan)
    sim = Simulation(town, plan, lanes, seed=config.seed, log_index=index, n_vehicles=config.n_vehicles,
                     n_pedestrians=config.n_pedestrians, n_cyclists=config.n_cyclists,
                     t0=index * (config.log_duration_s + 600.0))
    for _ in range(round(config.warmup_s / DT)):
        sim.step()
    n_agents = len(sim.s) + len(sim.p_cw)
    per = Perception(n_agents, config.perception_params(), seed=config.seed, log_index=index)
    odo_rng = np.random.default_rng([config.seed, index, 0x0D0])
    steps = round(config.log_seconds(index) / DT)
    t_start = BASE_STAMP_NS + index * (round(config.log_duration_s * 1e9) + LOG_GAP_NS)
    counts = {"messages": 0, "objects": 0}
    writer = None
    if out_path is not None:
        from ..ros2.writer import AutowareMcapWriter

        writer = AutowareMcapWriter(out_path, legacy=config.legacy_autoware, metadata={
            "log_id": log_id_for(config.seed, index), "map_id": map_id_for(config.seed),
            "licence": "CC0-1.0 (rotr synthetic sample world)",
            "provenance": f"rotr sample world seed={config.seed}",
        })
    try:
        for k in range(steps):
            stamp = t_start + k * 100_000_000
            sim.step()
            st = sim.state()
            frame = per.observe(st, 0, sim.t, stamp)
            sig = _signals_frame(plan.group_id, sim.colors, stamp)
            odo = _odometry(sim, odo_rng, config.ego_pos_sigma, stamp)
            counts["messages"] += 3
            counts["objects"] += len(frame)
            if writer is not None:
                writer.write_objects(frame)
                writer.write_signals(sig)
                writer.write_odometry(odo)
            if progress_cb is not None and k % 100 == 99:
                progress_cb(100)
        if writer is not None:
            # The map goes after the messages: a recording cut short loses the (re-obtainable) map, not the
            # messages before the cut.
            writer.attach_map(MAP_NAME, map_bytes or b"", t_start)
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    if writer is not None:
        writer.close()
    counts["red_violations"] = sim.red_violations
    return counts


def _worker(args: tuple[SampleWorldConfig, int, str, bytes]) -> dict[str, int]:
    config, index, path, map_bytes = args
    return simulate_log(config, index, Path(path), map_bytes)


def generate_sample_world(out_dir: Path, config: SampleWorldConfig | None = None, *, workers: int = 1,
                          progress: bool = True) -> SampleWorldResult:
    """Write ``out_dir/map/sample_town.osm`` (+ ``map_projector_info.yaml``) and ``out_dir/logs/<log_id>.mcap``.

    The output depends only on ``config`` (not on ``workers`` or the run).
    """
    config = config or SampleWorldConfig()
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers={workers!r} must be a positive integer")
    out_dir = Path(out_dir)
    (out_dir / "map").mkdir(parents=True, exist_ok=True)
    (out_dir / "logs").mkdir(parents=True, exist_ok=True)
    town = make_town(config)
    osm = town_to_osm(town)
    map_path = out_dir / "map" / MAP_NAME
    atomic_write_bytes(map_path, osm)
    atomic_write_bytes(out_dir / "map" / "map_projector_info.yaml", projector_info_yaml(town))
    ids = [log_id_for(config.seed, i) for i in range(config.n_logs)]
    paths = [out_dir / "logs" / f"{lid}.mcap" for lid in ids]
    bar = None
    if progress:
        from ..progress import progress_bar

        bar = progress_bar(total=round(config.duration_s / DT), unit="step", desc="sample world")
    results: list[dict[str, int]] = []
    try:
        if workers == 1 or len(paths) == 1:
            for i, p in enumerate(paths):
                results.append(simulate_log(config, i, p, osm, town=town,
                                            progress_cb=bar.update if bar is not None else None))
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(paths))) as ex:
                futs = [ex.submit(_worker, (config, i, str(p), osm)) for i, p in enumerate(paths)]
                for i, fu in enumerate(futs):
                    results.append(fu.result())
                    if bar is not None:
                        bar.update(round(config.log_seconds(i) / DT))
    finally:
        if bar is not None:
            bar.close()
    kinds = {"signalized": 0, "all_way_stop": 0, "priority": 0}
    for jn in town.intersections:
        kinds[{KIND_SIGNAL: "signalized", KIND_STOP: "all_way_stop", KIND_PRIORITY: "priority"}[jn.kind]] += 1
    return SampleWorldResult(
        map_path=map_path, log_paths=paths, map_id=map_id_for(config.seed), origin_latlon=town.origin,
        n_intersections=len(town.intersections), intersection_kinds=kinds,
        n_messages=sum(r["messages"] for r in results), n_object_observations=sum(r["objects"] for r in results),
        n_red_violations=sum(r["red_violations"] for r in results), log_ids=ids,
    )

"""Generate the built-in sample city: SUMO traffic on several networks, recorded as Autoware MCAP logs.

Per network (central Helsinki from OpenStreetMap, ``netgenerate`` random networks, or the user's own):

1. build the SUMO network (:mod:`.networks`) and convert it to a Lanelet2 map (:mod:`.net2lanelet`);
2. draw fringe-weighted trips with a time-of-day profile (:mod:`.demand`);
3. run SUMO once with N egos and record one log per ego (:mod:`.simulate`), each through its own perception
   model (:mod:`.perception`).

Networks are independent tasks, so a process pool generates them in parallel and the output is
byte-identical for any worker count.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, ClassVar

import numpy as np
from pydantic import BeforeValidator, Field, model_validator

from rotr_data.canonical.io import atomic_write_bytes
from rotr_data.configmodel import NonNegativeFloat, PositiveFloat, StrictConfig, StrTuple, seq_to_tuple

from ..errors import ConfigError
from ..progress import progress_bar
from ..ros2.writer import AutowareMcapWriter
from .demand import DemandConfig, write_demand
from .net2lanelet import NetIndex, convert_net
from .networks import GENERATED_LICENCE, OSM_LICENCE, NetworkSpec, build_network
from .osm import doc_to_osm
from .perception import PerceptionParams
from .simulate import DT_S, LateralParams, SimStats, run_simulation
from .sumo import sumo_version

Probability = Annotated[float, Field(ge=0.0, le=1.0)]

BASE_STAMP_NS = 1_700_006_400_000_000_000
"""2023-11-15 00:00:00 UTC: midnight of the first simulated day (fixed: no wall-clock anywhere)."""
DAY_NS = 86_400_000_000_000


def _iterations(value: Any) -> Any:
    value = seq_to_tuple(value)
    if isinstance(value, tuple) and len(value) == 2 and all(isinstance(x, int) for x in value) \
            and not (5 <= value[0] <= value[1] <= 2000):
        raise ValueError("must be [min, max] with 5 <= min <= max <= 2000")
    return value


def _range(lo: float, hi: float) -> BeforeValidator:
    """A value or a ``[min, max]`` range within ``[lo, hi]``, as a (min, max) tuple (a value v is (v, v))."""
    def check(value: Any) -> Any:
        value = seq_to_tuple(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = (value, value)
        if isinstance(value, tuple) and len(value) == 2 and \
                all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            if not lo <= value[0] <= value[1] <= hi:
                raise ValueError(f"must be a value or [min, max] with {lo:g} <= min <= max <= {hi:g}")
            return (float(value[0]), float(value[1]))
        return value  # the wrong type is named by the tuple[float, float] check

    return BeforeValidator(check)


FloatRange = tuple[float, float]
NETWORK_DRAW_SALT = 0xD0_4A1
"""Seeds the per-network draws of the randomized fields (:meth:`SampleWorldConfig.network_draws`)."""
PERCEPTION_SIGMAS = ("pos_sigma", "pos_sigma_per_m", "vel_sigma", "vel_sigma_per_m", "acc_sigma",
                     "acc_sigma_per_m", "yaw_sigma", "yaw_sigma_per_m")
"""The perception model's noise sigmas that ``perception_noise_scale`` multiplies."""


class SampleWorldConfig(StrictConfig):
    """Configuration of the sample city (``sample_world:`` in a recipe). Durations in seconds, distances in
    metres, sigmas as in :class:`~.perception.PerceptionParams` (``base + per_m * distance``).

    The networks are central Helsinki (``helsinki``), ``generated_networks`` random networks, and any
    ``net_files`` / ``osm_files`` of the user (when these are given, only they are simulated). Each network
    is simulated once with ``egos_per_network`` egos; each ego's recording is one log of
    ``duration_s / (networks x egos)`` seconds. A strict model (:mod:`rotr_data.configmodel`): wrong types,
    unknown keys and impossible values are a :class:`ConfigError` naming the field and the value.
    """

    section: ClassVar[str] = "sample_world"

    seed: Annotated[int, Field(ge=0)] = 0
    duration_s: PositiveFloat = 3600.0
    """Total recorded driving time over all logs."""
    egos_per_network: Annotated[int, Field(ge=1, le=64)] = 6
    helsinki: bool = True
    generated_networks: Annotated[int, Field(ge=0, le=500)] = 3
    generated_iterations: Annotated[tuple[int, int], BeforeValidator(_iterations)] = (35, 60)
    """Range of netgenerate growth steps per network (about the number of edges)."""
    max_lanes: Annotated[int, Field(ge=1, le=3)] = 3
    net_files: StrTuple = ()
    osm_files: StrTuple = ()
    warmup_s: NonNegativeFloat = 150.0
    """Simulated before recording starts (fills the network and lets signals settle)."""
    vehicles_per_lane_km_h: PositiveFloat = 40.0
    peak_factor: PositiveFloat = 1.6
    ego_spread_m: NonNegativeFloat = 200.0
    """Egos are cars moving when recording starts, this far apart where possible (0: the inserted egos)."""
    meter_halted_share: Annotated[float, Field(gt=0.0, le=1.0)] = 0.35
    """Insertion metering: no new trip enters while more than this share of the vehicles stand (1: off)."""
    pedestrians_per_vehicle: NonNegativeFloat = 0.35
    bicycle_share: NonNegativeFloat = 0.08
    legacy_autoware: bool = False
    """Write ``autoware_auto_perception_msgs`` instead of ``autoware_perception_msgs``."""
    sensor_range_m: PositiveFloat = 90.0
    # Perception noise calibrated on the AV2 Sensor tracks' second differences (bench/perception_noise.py,
    # rotr_data.realism): a sensor-model calibration, not the choice of a predictor constant.
    pos_sigma: NonNegativeFloat = 0.095
    pos_sigma_per_m: NonNegativeFloat = 0.0008
    vel_sigma: NonNegativeFloat = 0.05
    vel_sigma_per_m: NonNegativeFloat = 0.001
    acc_sigma: NonNegativeFloat = 0.04
    acc_sigma_per_m: NonNegativeFloat = 0.0015
    accel_smoothing_s: PositiveFloat = 3.0
    """Time constant of the tracker's acceleration low-pass (s): a tracker's acceleration lags and smooths
    the true one."""
    yaw_sigma: NonNegativeFloat = 0.004
    yaw_sigma_per_m: NonNegativeFloat = 0.0
    noise_rho: Probability = 0.97
    """Per-0.1 s AR(1) coefficient of the perception errors' drift."""
    noise_smoothing_s: NonNegativeFloat = 1.2
    """Time constant of each stage of the second-order smoother after the drift (s; 0: the old raw AR(1))."""
    dropout_rate: Probability = 0.002
    id_churn_rate: Probability = 0.0005
    class_confusion: Probability = 0.03
    ego_pos_sigma: NonNegativeFloat = 0.02
    """Localization noise of the ego odometry, m."""
    parking_edge_share: Probability = 0.3
    """Share of the road edges (at least 40 m long) with kerbside parking; 0: no parked cars."""
    parking_occupancy: Probability = 0.5
    """Share of the kerbside spaces (6.5 m each) holding a parked car when the simulation starts."""
    parking_turnover: Probability = 0.05
    """Share of the parked cars that pull out during the simulation; as many cars arrive and park."""
    speed_factor_mean: Annotated[FloatRange, _range(0.5, 1.5)] = (1.1, 1.1)
    """Mean drivers' speed factor (desired speed / speed limit); a [min, max] range is drawn per network."""
    speed_factor_dev: Annotated[float, Field(ge=0.0, le=0.5)] = 0.1
    """Standard deviation of the drivers' speed factor over the vehicles of a network."""
    lane_offset_sigma_m: Annotated[FloatRange, _range(0.0, 1.0)] = (0.3, 0.3)
    """Standard deviation of a driver's constant lateral offset from the lane centre line (m); a
    [min, max] range is drawn per network. Bounded so that the vehicle stays in its lane."""
    lane_wander_m: Annotated[FloatRange, _range(0.0, 0.5)] = (0.1, 0.1)
    """Amplitude of each of the two slow (15-45 s) sinusoids a driver wanders by about that offset (m);
    a [min, max] range is drawn per network."""
    perception_noise_scale: Annotated[FloatRange, _range(0.0, 10.0)] = (1.0, 1.0)
    """Factor on every perception noise sigma (position, velocity, acceleration, yaw; base and per metre);
    a [min, max] range is drawn per network."""
    lefthand_share: Probability = 0.0
    """Share of the generated networks built for left-hand traffic (mirrored: traffic keeps left)."""

    @model_validator(mode="after")
    def _has_networks(self) -> SampleWorldConfig:
        if not self.networks():
            raise ConfigError("sample_world.generated_networks: 0 with helsinki: false and no net or osm files "
                              "leaves no network to simulate")
        return self

    def networks(self) -> list[NetworkSpec]:
        """The networks to simulate, in a fixed order."""
        if self.net_files or self.osm_files:
            specs = [NetworkSpec(name=f"net{k:02d}_{Path(p).name.split('.')[0]}", kind="net", path=p)
                     for k, p in enumerate(self.net_files)]
            specs += [NetworkSpec(name=f"osm{k:02d}_{Path(p).name.split('.')[0]}", kind="osm", path=p)
                      for k, p in enumerate(self.osm_files)]
            return specs
        specs = [NetworkSpec(name="helsinki", kind="osm")] if self.helsinki else []
        lo, hi = self.generated_iterations
        for k in range(self.generated_networks):
            s = self.seed * 1000 + k
            # Low-discrepancy choice of the left-hand networks: the share holds over any first n networks.
            lefthand = (k * 0.6180339887498949 + 0.5) % 1.0 < self.lefthand_share
            iters = lo + (s * 7919) % (hi - lo + 1)
            # Generated networks are placed on a fictitious grid of origins so that no two share a place.
            specs.append(NetworkSpec(name=f"gen_s{self.seed}_{k:03d}", kind="generated", seed=s, iterations=iters,
                                     max_lanes=self.max_lanes, min_edge_m=60.0 + 10.0 * (k % 3),
                                     max_edge_m=160.0 + 20.0 * (k % 4),
                                     origin_lat_lon=(10.0 + 0.1 * (k // 50), 10.0 + 0.1 * (k % 50)),
                                     lefthand=lefthand))
        return specs

    def network_draws(self, k: int) -> dict[str, float]:
        """The randomized fields' values for network ``k`` (uniform in each [min, max]; fixed by seed, k)."""
        rng = np.random.default_rng([self.seed, k, NETWORK_DRAW_SALT])
        names = ("speed_factor_mean", "lane_offset_sigma_m", "lane_wander_m", "perception_noise_scale")
        u = rng.random(len(names))
        return {n: float(lo + x * (hi - lo)) for n, x, (lo, hi) in zip(names, u, (getattr(self, n) for n in names))}

    @property
    def n_logs(self) -> int:
        return len(self.networks()) * self.egos_per_network

    @property
    def log_duration_s(self) -> float:
        """Length of each log (s), a whole number of 0.1 s steps."""
        return max(round(self.duration_s / self.n_logs / DT_S), 1) * DT_S

    def perception_params(self) -> PerceptionParams:
        return PerceptionParams(
            sensor_range_m=self.sensor_range_m, pos_sigma=self.pos_sigma, pos_sigma_per_m=self.pos_sigma_per_m,
            vel_sigma=self.vel_sigma, vel_sigma_per_m=self.vel_sigma_per_m, acc_sigma=self.acc_sigma,
            acc_sigma_per_m=self.acc_sigma_per_m, accel_smoothing_s=self.accel_smoothing_s,
            yaw_sigma=self.yaw_sigma, yaw_sigma_per_m=self.yaw_sigma_per_m, noise_rho=self.noise_rho,
            noise_smoothing_s=self.noise_smoothing_s, dropout_rate=self.dropout_rate,
            id_churn_rate=self.id_churn_rate, class_confusion=self.class_confusion,
        )


@dataclass
class NetworkResult:
    """What one network's simulation wrote."""

    name: str
    map_path: Path
    map_id: str
    log_paths: list[Path]
    log_ids: list[str]
    licence: str
    n_intersections: int
    intersection_controls: dict[str, int]
    n_signal_groups: int
    stats: dict[str, Any]
    warnings: list[str] = field(default_factory=list)


@dataclass
class SampleWorldResult:
    """What :func:`generate_sample_world` wrote. Counts are totals over all networks."""

    networks: list[NetworkResult]
    manifest_path: Path

    @property
    def map_paths(self) -> list[Path]:
        return [n.map_path for n in self.networks]

    @property
    def log_paths(self) -> list[Path]:
        return [p for n in self.networks for p in n.log_paths]

    @property
    def log_ids(self) -> list[str]:
        return [i for n in self.networks for i in n.log_ids]

    @property
    def n_intersections(self) -> int:
        return sum(n.n_intersections for n in self.networks)

    @property
    def n_messages(self) -> int:
        return sum(int(n.stats["messages"]) for n in self.networks)

    @property
    def n_teleports(self) -> int:
        return sum(int(n.stats["teleports"]) for n in self.networks)


def log_id_for(network: str, ego: int) -> str:
    return f"{network}_ego{ego}"


def map_id_for(network: str) -> str:
    return f"city_{network}"


def _lane_km(index: Any) -> float:
    """Total length of the network's road lanes, km (sizes the demand)."""
    total = 0.0
    way_len: dict[int, float] = {}
    for w in index.doc.ways:
        xy = np.asarray([index.doc.points[n][:2] for n in w.nodes])
        way_len[w.id] = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0
    for ll in index.doc.lanelets:
        if ll.tags.get("subtype") == "road" and "turn_direction" not in ll.tags:
            total += 0.5 * (way_len[ll.left] + way_len[ll.right])
    return total / 1000.0


def simulate_network(config: SampleWorldConfig, k: int, spec: NetworkSpec, out_dir: Path,
                     progress_cb: Any = None) -> NetworkResult:
    """Build, convert and simulate network ``k``; write its map and its ego logs under ``out_dir``."""
    out_dir = Path(out_dir).absolute()  # SUMO's tools run in work folders of their own

    work = out_dir / "networks" / spec.name
    work.mkdir(parents=True, exist_ok=True)
    net = build_network(spec, work)
    index = convert_net(net, origin_lat_lon=spec.origin_lat_lon, generator=f"rotr sample city ({spec.name})")
    osm = doc_to_osm(index.doc)
    map_path = out_dir / "maps" / f"{spec.name}.osm"
    atomic_write_bytes(map_path, osm)
    licence = spec.licence or config_licence(spec)
    start_hour = (6.5 + 1.7 * k) % 24.0
    draws = config.network_draws(k)
    dcfg = _demand_config(config, start_hour, draws)
    base = config.perception_params()
    scale = draws["perception_noise_scale"]
    perception = dataclasses.replace(base, **{n: getattr(base, n) * scale for n in PERCEPTION_SIGMAS})
    lateral = LateralParams(offset_sigma_m=draws["lane_offset_sigma_m"], wander_m=draws["lane_wander_m"])
    record_s = config.log_duration_s
    routes = write_demand(net, work / "demand", seed=spec.seed * 31 + config.seed, lane_km=_lane_km(index),
                          duration_s=config.warmup_s + record_s, config=dcfg)
    # The first recorded message is at start_hour + warm-up on day k.
    start_ns = BASE_STAMP_NS + k * DAY_NS + round((start_hour * 3600.0 + config.warmup_s) * 1e9)
    logs = _LogWriters(config, spec, out_dir, licence)
    try:
        stats: SimStats = run_simulation(
            net=net, routes=routes, index=index, seed=config.seed * 7 + k, n_egos=config.egos_per_network,
            warmup_s=config.warmup_s, record_s=record_s, start_stamp_ns=start_ns,
            perception=perception, ego_pos_sigma=config.ego_pos_sigma, make_writer=logs.make_writer,
            progress_cb=progress_cb, meter_halted_share=config.meter_halted_share,
            ego_spread_m=config.ego_spread_m, lateral=lateral,
        )
        for w in logs.writers:
            # The map goes after the messages: a recording cut short loses the (re-obtainable) map, not the
            # messages before the cut.
            w.attach_map(map_path.name, osm, start_ns)
            w.close()
    except BaseException:
        for w in logs.writers:
            w.abort()
        raise
    finally:
        shutil.rmtree(work / "demand", ignore_errors=True)
    return _network_result(spec, index, stats, draws, map_path=map_path, logs=logs, licence=licence)


def _demand_config(config: SampleWorldConfig, start_hour: float, draws: dict[str, float]) -> DemandConfig:
    """The traffic demand of one network, from the world's config and the network's draws."""
    return DemandConfig(vehicles_per_lane_km_h=config.vehicles_per_lane_km_h, peak_factor=config.peak_factor,
                        start_hour=start_hour, bicycle_share=config.bicycle_share,
                        pedestrians_per_vehicle=config.pedestrians_per_vehicle,
                        parking_edge_share=config.parking_edge_share, parking_occupancy=config.parking_occupancy,
                        parking_turnover=config.parking_turnover, speed_factor_mean=draws["speed_factor_mean"],
                        speed_factor_dev=config.speed_factor_dev)


class _LogWriters:
    """The MCAP writers of one network's ego logs, opened as the simulation asks for them."""

    def __init__(self, config: SampleWorldConfig, spec: NetworkSpec, out_dir: Path, licence: str) -> None:
        self.config, self.spec, self.out_dir, self.licence = config, spec, out_dir, licence
        self.ids: list[str] = []
        self.paths: list[Path] = []
        self.writers: list[Any] = []

    def make_writer(self, ego: int) -> Any:
        lid = log_id_for(self.spec.name, ego)
        path = self.out_dir / "logs" / f"{lid}.mcap"
        path.parent.mkdir(parents=True, exist_ok=True)
        w = AutowareMcapWriter(path, legacy=self.config.legacy_autoware, metadata={
            "log_id": lid, "map_id": map_id_for(self.spec.name), "licence": self.licence,
            "provenance": f"rotr sample city seed={self.config.seed} network={self.spec.name} "
                          f"(SUMO {sumo_version()})",
            "ego": str(ego),
        })
        self.ids.append(lid)
        self.paths.append(path)
        self.writers.append(w)
        return w


def _network_result(spec: NetworkSpec, index: NetIndex, stats: SimStats, draws: dict[str, float], *,
                    map_path: Path, logs: _LogWriters, licence: str) -> NetworkResult:
    """What a simulated network reports: its map, logs, controls, simulation counts and warnings."""
    controls: dict[str, int] = {}
    for c in index.intersections.values():
        controls[c] = controls.get(c, 0) + 1
    warnings = list(index.warnings)
    if stats.egos_lost:
        warnings.append(f"{stats.egos_lost} ego(s) could not enter network {spec.name}; fewer logs")
    return NetworkResult(
        name=spec.name, map_path=map_path, map_id=map_id_for(spec.name), log_paths=logs.paths, log_ids=logs.ids,
        licence=licence, n_intersections=len(index.intersections), intersection_controls=dict(sorted(controls.items())),
        n_signal_groups=len(index.signals.group_id),
        stats={"sim_seconds": stats.sim_seconds, "wall_seconds": round(stats.wall_seconds, 3),
               "real_time_factor": round(stats.sim_seconds / max(stats.wall_seconds, 1e-9), 2),
               "messages": stats.messages, "objects": stats.objects, "teleports": stats.teleports,
               "collisions": stats.collisions, "max_vehicles": stats.max_vehicles, "logs": stats.logs_written,
               "metered_trips": stats.metered_trips, "halted_share_mean": round(stats.halted_share_mean, 4),
               "parked_vehicles": stats.parked_vehicles, "lefthand": spec.lefthand,
               "draws": {n: round(v, 4) for n, v in draws.items()}},
        warnings=warnings,
    )


def config_licence(spec: NetworkSpec) -> str:
    """Licence tag of a user's network: theirs to state; OSM-derived input is ODbL."""
    return OSM_LICENCE if spec.kind == "osm" else "user-supplied network (licence of its source)"


def _worker(args: tuple[SampleWorldConfig, int, NetworkSpec, str]) -> NetworkResult:
    config, k, spec, out = args
    return simulate_network(config, k, spec, Path(out))


def generate_sample_world(out_dir: Path, config: SampleWorldConfig | None = None, *, workers: int = 1,
                          progress: bool = True) -> SampleWorldResult:
    """Write ``out_dir/maps/<network>.osm``, ``out_dir/logs/<network>_ego<k>.mcap``,
    ``out_dir/networks/<network>/<network>.net.xml`` (the SUMO network) and ``out_dir/world.json``.

    The output depends only on ``config`` (not on ``workers`` or the run).
    """
    config = config or SampleWorldConfig()
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"workers={workers!r} must be a positive integer")
    # Absolute once, here: SUMO's tools run in work folders of their own, and pool workers get the path as text.
    out_dir = Path(out_dir).absolute()
    for sub in ("maps", "logs"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    specs = config.networks()
    bar = None
    if progress:
        bar = progress_bar(total=round(config.duration_s / DT_S), unit="frame", desc="sample city")
    results: list[NetworkResult] = []
    try:
        if workers == 1 or len(specs) == 1:
            for k, spec in enumerate(specs):
                results.append(simulate_network(config, k, spec, out_dir,
                                                progress_cb=bar.update if bar is not None else None))
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(specs))) as ex:
                futs = [ex.submit(_worker, (config, k, spec, str(out_dir))) for k, spec in enumerate(specs)]
                for fu in futs:
                    res = fu.result()
                    results.append(res)
                    if bar is not None:
                        bar.update(round(config.log_duration_s / DT_S) * res.stats["logs"])
    finally:
        if bar is not None:
            bar.close()
    world = {
        "sumo_version": sumo_version(), "seed": config.seed, "log_duration_s": config.log_duration_s,
        "networks": [{
            "name": r.name, "map": f"maps/{r.map_path.name}", "map_id": r.map_id, "licence": r.licence,
            "intersections": r.n_intersections, "controls": r.intersection_controls,
            "signal_groups": r.n_signal_groups, "log_ids": r.log_ids, "warnings": r.warnings,
            **{k: v for k, v in r.stats.items() if k != "wall_seconds" and k != "real_time_factor"},
        } for r in results],
    }
    manifest = out_dir / "world.json"
    atomic_write_bytes(manifest, (json.dumps(world, indent=2, sort_keys=True) + "\n").encode())
    return SampleWorldResult(results, manifest)


__all__ = ["GENERATED_LICENCE", "SampleWorldConfig", "SampleWorldResult", "generate_sample_world"]

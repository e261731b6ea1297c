"""Traffic demand for one network: vehicle, bicycle and pedestrian trips from SUMO's ``randomTrips.py``.

Trips are fringe-weighted (most start and end at the network's edge, as through traffic does), drawn with a
time-of-day profile (a morning and an evening peak), and sized below capacity from the network's lane length.
SUMO routes each trip at insertion and re-routes vehicles as travel times change (``device.rerouting``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .sumo import run_tool

VTYPES_XML = """<?xml version="1.0" encoding="UTF-8"?>
<additional>
    <vTypeDistribution id="vehicles">
        <vType id="car" vClass="passenger" length="4.6" width="1.85" height="1.5" probability="0.86"
               carFollowModel="Krauss" sigma="0" accel="0.8" decel="1.5" minGap="2.5" tau="1.2"
               speedFactor="normc(1.0,0.1,0.8,1.2)"/>
        <vType id="truck" vClass="truck" length="8.5" width="2.5" height="3.3" probability="0.06"
               carFollowModel="Krauss" sigma="0" accel="0.8" decel="2.0" minGap="2.5" tau="1.5"/>
        <vType id="bus" vClass="bus" length="12.0" width="2.55" height="3.2" probability="0.03"
               carFollowModel="Krauss" sigma="0" accel="0.8" decel="2.0" minGap="2.5" tau="1.5"/>
        <vType id="motorcycle" vClass="motorcycle" length="2.2" width="0.8" height="1.4" probability="0.05"
               carFollowModel="Krauss" sigma="0" accel="1.6" decel="3.0" minGap="2.0" tau="1.0"/>
    </vTypeDistribution>
    <vType id="bike" vClass="bicycle" length="1.8" width="0.6" height="1.7" maxSpeed="6.0"
           carFollowModel="Krauss" sigma="0" accel="0.8" decel="2.5"/>
</additional>
"""
"""Vehicle types: SUMO's Krauss car following without dawdling (``sigma=0``): vehicles cruise, and brake or
accelerate only when they must, as a tracker sees smooth traffic.
The route files that duarouter writes carry the types they use."""
EGO_VTYPE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<additional>
    <vType id="ego" vClass="passenger" length="4.8" width="1.9" height="1.6" color="0,1,0"
           carFollowModel="Krauss" sigma="0" accel="0.8" decel="1.5" minGap="2.5" tau="1.2"/>
</additional>
"""


@dataclass(frozen=True)
class DemandConfig:
    """Demand of one network.

    ``vehicles_per_lane_km_h`` scales vehicle insertions with the network's total road lane length (veh per
    lane-km per hour at the daily mean); ``peak_factor`` is the rush-hour multiplier; ``start_hour`` the
    local hour at which the simulation starts. Bicycles and pedestrians are fractions of the vehicle rate.
    """

    vehicles_per_lane_km_h: float = 45.0
    peak_factor: float = 1.6
    start_hour: float = 8.0
    bicycle_share: float = 0.08
    pedestrians_per_vehicle: float = 0.6
    fringe_factor: float = 1.0
    random_routing_factor: float = 8.0
    """Edge weights are disturbed by a factor from [1, this) when routing: fewer identical shortest paths,
    more turning traffic."""


def profile(hour: float, peak_factor: float) -> float:
    """Relative demand at local ``hour``: 1 at the daily mean, ``peak_factor`` at 8:00 and 17:30."""
    peaks = math.exp(-0.5 * ((hour - 8.0) / 1.2) ** 2) + math.exp(-0.5 * ((hour - 17.5) / 1.5) ** 2)
    return 0.55 + (peak_factor - 0.55) * peaks


def write_demand(net: Path, out_dir: Path, *, seed: int, lane_km: float, duration_s: float,
                 config: DemandConfig) -> list[Path]:
    """Trips for ``duration_s`` s of simulation; returns the route files (with their vehicle types)."""
    # randomTrips runs in out_dir (its side files land there): every path it gets must be absolute.
    net, out_dir = Path(net).absolute(), Path(out_dir).absolute()
    out_dir.mkdir(parents=True, exist_ok=True)
    vtypes = out_dir / "vtypes.add.xml"
    vtypes.write_text(VTYPES_XML, encoding="utf-8")
    # randomTrips takes a list of periods spread evenly over [begin, end]: one per 5 simulated minutes.
    n_slices = max(1, math.ceil(duration_s / 300.0))
    periods = []
    for k in range(n_slices):
        hour = config.start_hour + (k + 0.5) * (duration_s / n_slices) / 3600.0
        rate_h = max(config.vehicles_per_lane_km_h * lane_km * profile(hour % 24.0, config.peak_factor), 1.0)
        periods.append(3600.0 / rate_h)
    files: list[Path] = []
    common: list[str | Path] = [
        "-n", net, "--begin", "0", "--end", f"{duration_s:.0f}", "--fringe-factor", f"{config.fringe_factor:g}",
        "--min-distance", "150", "--random-depart", "--validate", "--additional-files", vtypes,
        "--random-routing-factor", f"{config.random_routing_factor:g}"]
    veh = out_dir / "vehicles.rou.xml"
    run_tool(["randomTrips.py", *common, "--seed", str(seed), "-o", out_dir / "vehicles.trips.xml",
              "-r", veh, "--prefix", "veh",
              "--trip-attributes", 'type="vehicles" departLane="best" departSpeed="max"',
              "--period", ",".join(f"{p:.3f}" for p in periods)], what=net, cwd=out_dir)
    files.append(veh)
    if config.bicycle_share > 0:
        bike = out_dir / "bicycles.rou.xml"
        run_tool(["randomTrips.py", *common, "--seed", str(seed + 1), "-o", out_dir / "bicycles.trips.xml",
                  "-r", bike, "--prefix", "bike",
                  "--trip-attributes", 'type="bike" departLane="best"',
                  "--period", ",".join(f"{p / config.bicycle_share:.3f}" for p in periods)], what=net,
                 cwd=out_dir)
        if bike.exists() and "<vehicle" in bike.read_text(encoding="utf-8"):
            files.append(bike)
    if config.pedestrians_per_vehicle > 0:
        ped = out_dir / "pedestrians.rou.xml"
        run_tool(["randomTrips.py", "-n", net, "--begin", "0", "--end", f"{duration_s:.0f}",
                  "--seed", str(seed + 2), "-o", ped, "--prefix", "ped", "--pedestrians",
                  "--max-distance", "600", "--random-depart",
                  "--period", ",".join(f"{p / config.pedestrians_per_vehicle:.3f}" for p in periods)],
                 what=net, cwd=out_dir)
        if ped.exists() and "<person" in ped.read_text(encoding="utf-8"):
            files.append(ped)
    (out_dir / "ego.add.xml").write_text(EGO_VTYPE_XML, encoding="utf-8")
    files.insert(0, out_dir / "ego.add.xml")
    for tmp in out_dir.glob("*.trips.xml"):
        tmp.unlink()
    for alt in out_dir.glob("*.alt.xml"):
        alt.unlink()
    return files

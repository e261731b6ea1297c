"""Traffic demand for one network: vehicle, bicycle and pedestrian trips from SUMO's ``randomTrips.py``.

Trips are fringe-weighted (most start and end at the network's edge, as through traffic does), drawn with a
time-of-day profile (a morning and an evening peak), and sized below capacity from the network's lane length.
SUMO routes each trip at insertion and re-routes vehicles as travel times change (``device.rerouting``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .sumo import run_tool

VTYPES_XML = """<?xml version="1.0" encoding="UTF-8"?>
<additional>
    <vTypeDistribution id="vehicles">
        <vType id="car" vClass="passenger" length="4.6" width="1.85" height="1.5" probability="0.86"
               carFollowModel="Krauss" sigma="0" accel="1.2" decel="2.0" minGap="2.5" tau="1.2"
               speedFactor="{speed_factor}" {lc}/>
        <vType id="truck" vClass="truck" length="8.5" width="2.5" height="3.3" probability="0.06"
               carFollowModel="Krauss" sigma="0" accel="0.8" decel="2.0" minGap="2.5" tau="1.5" {lc}/>
        <vType id="bus" vClass="bus" length="12.0" width="2.55" height="3.2" probability="0.03"
               carFollowModel="Krauss" sigma="0" accel="0.8" decel="2.0" minGap="2.5" tau="1.5" {lc}/>
        <vType id="motorcycle" vClass="motorcycle" length="2.2" width="0.8" height="1.4" probability="0.05"
               carFollowModel="Krauss" sigma="0" accel="1.6" decel="3.0" minGap="2.0" tau="1.0"
               speedFactor="{speed_factor}" {lc}/>
    </vTypeDistribution>
    <vType id="bike" vClass="bicycle" length="1.8" width="0.6" height="1.7" maxSpeed="6.0"
           carFollowModel="Krauss" sigma="0" accel="0.8" decel="2.5"/>
</additional>
"""
"""Vehicle types: SUMO's Krauss car following without dawdling (``sigma=0``): vehicles cruise, and brake or
accelerate only when they must, as a tracker sees smooth traffic. ``{speed_factor}`` is the drivers' speed
factor distribution and ``{lc}`` the lane-change model (:data:`LANE_CHANGE_ATTRS`). The route files that
duarouter writes carry the types they use."""
LANE_CHANGE_ATTRS = 'lcStrategic="1.0" lcSpeedGain="0.1" lcKeepRight="0" lcCooperative="0.5"'
"""LC2013 lane changing: lane changes that the route needs (strategic), rarely for speed gain and never to
keep right: town drivers stay in their lane, and a tracker sees few lane changes (SUMO's defaults change lanes
several times per km on multi-lane streets)."""
PARKING_MIN_EDGE_M = 40.0
"""Edges shorter than this have no kerbside parking (too little room between the junctions)."""
PARKING_CLEAR_M = (8.0, 15.0)
"""No parking this close to the edge's start and end (a junction's corner, the stop line's queue)."""
PARKING_SPACE_M = 6.5
"""Length of one kerbside space (a 4.6 m car and room to manoeuvre)."""
PARKING_SPACE_WIDTH_M = 2.2
"""Width of a kerbside space: SUMO puts its centre half a lane width plus half this beside the lane's centre
line, so that a parked car stands next to the lane, not in it."""
EGO_VTYPE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<additional>
    <vType id="ego" vClass="passenger" length="4.8" width="1.9" height="1.6" color="0,1,0"
           carFollowModel="Krauss" sigma="0" accel="0.8" decel="1.5" minGap="2.5" tau="1.2" {lc}/>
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
    parking_edge_share: float = 0.0
    """Share of the road edges (at least :data:`PARKING_MIN_EDGE_M` long) with a kerbside parking lane."""
    parking_occupancy: float = 0.5
    """Share of the kerbside spaces taken when the simulation starts."""
    parking_turnover: float = 0.05
    """Share of the parked cars that leave during the simulation; as many cars arrive and park."""
    speed_factor_mean: float = 1.0
    """Mean of the drivers' speed factor (desired speed / speed limit)."""
    speed_factor_dev: float = 0.1
    """Standard deviation of the drivers' speed factor."""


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
    sf = f"normc({config.speed_factor_mean:g},{config.speed_factor_dev:g},0.7,1.5)"
    vtypes.write_text(VTYPES_XML.format(speed_factor=sf, lc=LANE_CHANGE_ATTRS), encoding="utf-8")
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
    (out_dir / "ego.add.xml").write_text(EGO_VTYPE_XML.format(lc=LANE_CHANGE_ATTRS), encoding="utf-8")
    files.insert(0, out_dir / "ego.add.xml")
    if config.parking_edge_share > 0:
        files[1:1] = write_parking(net, out_dir, seed=seed + 3, duration_s=duration_s, config=config)
    for tmp in out_dir.glob("*.trips.xml"):
        tmp.unlink()
    for alt in out_dir.glob("*.alt.xml"):
        alt.unlink()
    return files


def write_parking(net: Path, out_dir: Path, *, seed: int, duration_s: float, config: DemandConfig) -> list[Path]:
    """Kerbside parking: ``parking.add.xml`` (SUMO ``parkingArea`` per chosen edge, on its kerbside car lane)
    and ``parked.rou.xml`` (the cars parked there).

    A share ``parking_occupancy`` of the spaces holds a car from the start (inserted parked,
    ``departPos="stop"``); most stay for the whole simulation, ``parking_turnover`` of them pull out at a
    random time and drive off, and as many cars arrive at random times, park in the spaces left free and stay.
    Parked cars stand off the lane (``parking="true"``: they block no one) and are vehicles like any other to
    the perception model.
    """
    import sumolib  # local: sumolib is heavy

    n = sumolib.net.readNet(str(net))
    rng = np.random.default_rng([seed, 0x9A4C])
    add = ET.Element("additional")
    # A car that starts parked at the kerb or ends its trip there (its own type: never an ego, and not
    # counted by insertion metering).
    ET.SubElement(add, "vType", id="parked_car", vClass="passenger", length="4.6", width="1.85", height="1.5",
                  carFollowModel="Krauss", sigma="0", accel="0.8", decel="1.5", minGap="2.5", tau="1.2",
                  lcSpeedGain="0.1", lcKeepRight="0")
    spaces: list[tuple[str, str, int]] = []  # (parking area, its edge, free spaces)
    lo, hi = PARKING_CLEAR_M
    road = [e for e in sorted(n.getEdges(), key=lambda e: e.getID())
            if e.getFunction() == "" and e.getLength() >= PARKING_MIN_EDGE_M]
    for e in road:
        if rng.random() >= config.parking_edge_share:
            continue
        # The kerbside car lane: SUMO's lane 0 is the kerb's (a sidewalk, when there is one, is lane 0).
        lane = next((ln for ln in sorted(e.getLanes(), key=lambda ln: ln.getIndex()) if ln.allows("passenger")),
                    None)
        if lane is None or not lane.allows("passenger") or lane.getIndex() > 1:
            continue
        cap = int((e.getLength() - lo - hi) // PARKING_SPACE_M)
        if cap < 1:
            continue
        pid = f"park_{e.getID()}"
        ET.SubElement(add, "parkingArea", id=pid, lane=lane.getID(), startPos=f"{lo:.1f}",
                      endPos=f"{lo + cap * PARKING_SPACE_M:.1f}", roadsideCapacity=str(cap),
                      width=f"{PARKING_SPACE_WIDTH_M:g}")
        spaces.append((pid, e.getID(), cap))
    trips: list[tuple[float, ET.Element]] = []
    if not spaces:
        return []
    edge_ids = [e.getID() for e in road]
    never = f"{duration_s + 3600.0:.0f}"
    k = 0
    free: list[tuple[str, str]] = []
    for pid, eid, cap in spaces:
        taken = int(rng.binomial(cap, config.parking_occupancy))
        free += [(pid, eid)] * (cap - taken)
        for _ in range(taken):
            leaves = rng.random() < config.parking_turnover
            dest = edge_ids[int(rng.integers(len(edge_ids)))] if leaves else eid
            el = ET.Element("trip", id=f"parked{k}", type="parked_car", depart="0", departPos="stop",
                            attrib={"from": eid, "to": dest})
            until = f"{rng.uniform(0.05, 1.0) * duration_s:.1f}" if leaves else never
            ET.SubElement(el, "stop", parkingArea=pid, until=until, parking="true")
            trips.append((0.0, el))
            k += 1
    n_arrive = min(len(free), round(config.parking_turnover * config.parking_occupancy
                                    * sum(c for *_, c in spaces)))
    for i in rng.permutation(len(free))[:n_arrive]:
        pid, eid = free[int(i)]
        origin = edge_ids[int(rng.integers(len(edge_ids)))]
        t = float(rng.uniform(0.0, duration_s))
        el = ET.Element("trip", id=f"parked{k}", type="parked_car", depart=f"{t:.1f}", departLane="best",
                        attrib={"from": origin, "to": eid})
        ET.SubElement(el, "stop", parkingArea=pid, until=never, parking="true")
        trips.append((t, el))
        k += 1
    add_path = out_dir / "parking.add.xml"
    ET.ElementTree(add).write(add_path, encoding="utf-8", xml_declaration=True)
    rou = ET.Element("routes")
    for _, el in sorted(trips, key=lambda te: te[0]):  # SUMO loads a route file in departure order
        rou.append(el)
    rou_path = out_dir / "parked.rou.xml"
    ET.ElementTree(rou).write(rou_path, encoding="utf-8", xml_declaration=True)
    return [add_path, rou_path]

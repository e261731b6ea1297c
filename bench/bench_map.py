"""Lanelet2 map ingest (``rotr_data.adapters.lanelet2_osm.ingest_lanelet2``: pre-scan, lanelet2 load and routing
graph, lanes, topology, regulatory elements, derived intersections, drivable areas) against what lanelet2
itself spends on the same file: ``lanelet2.io.load`` plus ``lanelet2.routing.RoutingGraph`` (Germany vehicle
rules), in the same run; and against the former per-object ingest (``bench/baseline_map.py`` takes it from git
history at run time; without the history its column is left out with a note), whose canonical tables are the
same bytes (checked here, and in ``tests/test_map_identity.py``).

Maps: a generated sample-city network (``netgenerate`` + the SUMO -> Lanelet2 conversion; the default seed 1,
50 iterations, up to 3 lanes gives 44 intersections), central Helsinki (the built-in OSM extract through the
same conversion) and the shared Karlsruhe map (ROTR_SHARED_DATA/lanelet2/mapping_example.osm; left out with a
note when absent). Times are the best of ``--repeat`` wall-clock runs, one core.

    python bench/bench_map.py                         # 44-intersection generated map, Helsinki, Karlsruhe
    python bench/bench_map.py --seed 3 --iterations 80 --repeat 5
    python bench/bench_map.py --smoke                 # seconds: a small generated map, one repeat
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import baseline_map
import gitref
import smoke

from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
from rotr_data.adapters.lanelet2_scan import prescan
from rotr_data.canonical.store import write_map


def _best(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _lanelet2_load_and_graph(path: Path, origin: tuple[float, float]) -> Any:
    """What lanelet2 itself does with the file: load it (UTM about ``origin``) and build its routing graph."""
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    lmap = lanelet2.io.load(str(path), UtmProjector(Origin(*origin)))
    rules = lanelet2.traffic_rules.create(lanelet2.traffic_rules.Locations.Germany,
                                          lanelet2.traffic_rules.Participants.Vehicle)
    return lanelet2.routing.RoutingGraph(lmap, rules)


def _files(vmap: Any, out: Path) -> dict[str, bytes]:
    folder = write_map(out, vmap)
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _sample_city_map(spec: Any, work: Path) -> Path:
    """The Lanelet2 map the sample city writes for ``spec`` (SUMO network, then the conversion)."""
    from rotr_data.sampleworld.net2lanelet import convert_net
    from rotr_data.sampleworld.networks import build_network
    from rotr_data.sampleworld.osm import doc_to_osm

    net = build_network(spec, work)
    osm = work / f"{spec.name}.osm"
    osm.write_bytes(doc_to_osm(convert_net(net, origin_lat_lon=spec.origin_lat_lon).doc))
    return osm


def _former_ingest() -> Callable[[Path], Any] | None:
    """The per-object ingest of bench/baseline_map.py, or None (with a printed note) without the git history."""
    try:
        return baseline_map.ingest_lanelet2
    except gitref.HistoryUnavailableError as exc:
        print(f"note: the former per-object ingest is left out: {exc}", flush=True)
        return None


def measure(name: str, path: Path, repeat: int, work: Path, former: Callable[[Path], Any] | None) -> dict[str, Any]:
    scan = prescan(path)
    assert scan.mean_latlon is not None, path
    origin = (round(scan.mean_latlon[0], 3), round(scan.mean_latlon[1], 3))  # the ingest's default origin
    ours_s, vmap = _best(lambda: ingest_lanelet2(path), repeat)
    ll2_s, _ = _best(lambda: _lanelet2_load_and_graph(path, origin), repeat)
    row = dict(map=name, mb=path.stat().st_size / 1e6, lanes=vmap.lanes.num_rows,
               intersections=vmap.intersections.num_rows, ours_s=ours_s, ll2_s=ll2_s, base_s=float("nan"),
               same="-")
    if former is not None:
        row["base_s"], ref = _best(lambda: former(path), repeat)
        row["same"] = "yes" if _files(vmap, work / "new" / name) == _files(ref, work / "ref" / name) else "NO"
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1, help="netgenerate seed of the generated network (default 1)")
    ap.add_argument("--iterations", type=int, default=50,
                    help="netgenerate growth steps of the generated network (default 50: 44 intersections)")
    ap.add_argument("--max-lanes", type=int, default=3, help="lanes per road of the generated network (1-3)")
    ap.add_argument("--no-helsinki", action="store_true", help="leave out the Helsinki map")
    ap.add_argument("--shared-data", type=Path, default=None,
                    help="the real-sample folder (default ROTR_SHARED_DATA, else ../shared/data)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement; the best counts (default 3)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the former per-object ingest")
    ap.add_argument("--work", type=Path, default=None, help="folder for the generated maps (default: temporary)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        args.iterations, args.repeat = 12, 1
    if not 1 <= args.max_lanes <= 3:
        smoke.fail(f"--max-lanes {args.max_lanes}: expected 1, 2 or 3")

    from rotr_data.sampleworld.networks import NetworkSpec

    with tempfile.TemporaryDirectory(prefix="rotr_bench_map_") as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        maps: list[tuple[str, Path]] = []
        gen = NetworkSpec(name=f"gen_seed{args.seed}_it{args.iterations}", seed=args.seed,
                          iterations=args.iterations, max_lanes=args.max_lanes)
        maps.append((f"generated (seed {args.seed}, {args.iterations} it.)", _sample_city_map(gen, work)))
        if not args.no_helsinki:
            maps.append(("Helsinki", _sample_city_map(NetworkSpec(name="helsinki", kind="osm"), work)))
        karlsruhe = smoke.shared_data(args.shared_data) / "lanelet2" / "mapping_example.osm"
        if karlsruhe.is_file():
            maps.append(("Karlsruhe (shared)", karlsruhe))
        else:
            print(f"note: {karlsruhe} not found (set ROTR_SHARED_DATA); Karlsruhe left out", flush=True)
        former = None if args.no_baseline else _former_ingest()
        rows = [measure(name, path, args.repeat, work / "tables", former) for name, path in maps]

    print(f"\n{'map':<30} {'MB':>5} {'lanes':>6} {'inters.':>7} {'ours s':>8} {'lanelet2 s':>10} {'ratio':>6} "
          f"{'former s':>9} {'speed-up':>8} {'same bytes':>10}")
    for r in rows:
        print(f"{r['map']:<30} {r['mb']:>5.2f} {r['lanes']:>6} {r['intersections']:>7} {r['ours_s']:>8.3f} "
              f"{r['ll2_s']:>10.3f} {r['ours_s'] / r['ll2_s']:>5.2f}x {r['base_s']:>9.3f} "
              f"{r['base_s'] / r['ours_s']:>7.2f}x {r['same']:>10}")
    print("\nours: rotr ingest_lanelet2; lanelet2: lanelet2.io.load + RoutingGraph on the same file; ratio = "
          f"ours / lanelet2; former: the per-object ingest of commit {baseline_map.REF[:12]} (bench/baseline_map.py)")
    return 1 if any(r["same"] == "NO" for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())

"""Road networks for the sample city: SUMO ``.net.xml`` files from three kinds of source.

* ``generated``: a ``netgenerate --rand`` network (irregular angles, 1-3 lanes, left-turn lanes), whose
  junction control is then drawn per junction (signalized, priority, all-way stop, right-before-left, and
  priority junctions turned into roundabouts) and rebuilt by ``netconvert`` with sidewalks, crossings and
  actuated signal programs.
* ``osm``: an OpenStreetMap extract (``.osm`` or ``.osm.pbf``) imported by ``netconvert``; the built-in city is
  central Helsinki (:data:`HELSINKI_PBF`, © OpenStreetMap contributors, ODbL 1.0).
* ``net``: a user's own SUMO network, used as it is.

Every network is a pure function of its spec: the same spec gives the same network.
"""

from __future__ import annotations

import math
import re
import shutil
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .sumo import SumoError, run_tool

HELSINKI_PBF = Path(__file__).with_name("data") / "helsinki_center.osm.pbf"
"""685 KB OSM extract of central Helsinki (© OpenStreetMap contributors, ODbL 1.0), shipped with rotr."""
OSM_LICENCE = "ODbL-1.0 (© OpenStreetMap contributors)"
GENERATED_LICENCE = "CC0-1.0 (rotr synthetic sample city)"

# Junction control of generated networks: probabilities over junctions with >= 3 roads.
CONTROL_WEIGHTS: dict[str, float] = {
    "traffic_light": 0.34, "priority": 0.34, "allway_stop": 0.14, "right_before_left": 0.06, "roundabout": 0.12,
}
ROUNDABOUT_RADIUS_M = 12.0

_NETCONVERT_COMMON = [
    "--sidewalks.guess", "--crossings.guess", "--walkingareas",
    "--tls.default-type", "actuated", "--tls.min-dur", "4", "--tls.max-dur", "12",
    "--tls.yellow.time", "3", "--tls.allred.time", "1", "--tls.left-green.time", "0",
    "--junctions.corner-detail", "5", "--junctions.limit-turn-speed", "7",
    "--no-turnarounds.except-deadend", "--no-warnings",
]


@dataclass(frozen=True)
class NetworkSpec:
    """One network of the sample city.

    ``kind`` is ``generated``, ``osm`` or ``net``. ``path`` is the OSM or net file (``osm``/``net``; empty for
    the built-in Helsinki extract). For ``generated``: ``seed``, ``iterations`` (netgenerate growth steps, about
    the number of edges), edge lengths ``min_edge_m``..``max_edge_m`` and ``max_lanes`` (1-3).
    ``origin_lat_lon`` places a network without its own projection on the globe (degrees). ``lefthand``
    (generated networks): built for left-hand traffic (``--lefthand``: vehicles keep left, roundabouts turn
    clockwise, unsigned junctions give way to the left).
    """

    name: str
    kind: str = "generated"
    seed: int = 0
    iterations: int = 40
    min_edge_m: float = 90.0
    max_edge_m: float = 220.0
    max_lanes: int = 2
    path: str = ""
    origin_lat_lon: tuple[float, float] = (49.0, 8.4)
    lefthand: bool = False

    @property
    def licence(self) -> str:
        return OSM_LICENCE if self.kind == "osm" else (GENERATED_LICENCE if self.kind == "generated" else "")


def _strip_header(path: Path) -> None:
    """Drop SUMO's generator comment (it holds the wall-clock time) so that equal inputs give equal files."""
    text = path.read_text(encoding="utf-8")
    text = re.sub(r"<!--.*?-->\s*", "", text, count=1, flags=re.S)
    path.write_text(text, encoding="utf-8")


def pbf_to_osm_xml(pbf: Path, out: Path) -> Path:
    """Convert an ``.osm.pbf`` extract to OSM XML with pyosmium (netconvert reads XML only)."""
    import osmium  # local: osmium (libosmium) is heavy and only OSM extracts need it

    out.unlink(missing_ok=True)
    try:
        with osmium.SimpleWriter(str(out)) as w:
            for obj in osmium.FileProcessor(str(pbf)):
                w.add(obj)
    except Exception as exc:  # osmium raises RuntimeError / ValueError on bad input
        raise SumoError(f"{pbf}: not a readable OSM PBF file: {exc}") from exc
    return out


def build_osm_network(osm: Path, out: Path, *, what: str | Path | None = None) -> Path:
    """``netconvert`` an OSM extract (XML or PBF) into ``out`` (.net.xml), guessing signals and sidewalks."""
    what = what or osm
    src = osm
    if osm.name.endswith(".pbf"):
        src = pbf_to_osm_xml(osm, out.with_suffix(".osm.xml"))
    run_tool([
        "netconvert", "--osm-files", str(src), "-o", str(out),
        "--geometry.remove", "--ramps.guess", "--junctions.join", "--tls.guess-signals", "--tls.discard-simple",
        "--tls.join", "--keep-edges.by-vclass", "passenger", "--remove-edges.isolated",
        "--roundabouts.guess", *_NETCONVERT_COMMON,
    ], what=what)
    if src is not osm:
        src.unlink(missing_ok=True)
    _strip_header(out)
    return out


class _PlainNet:
    """Index over plain node/edge XML: node positions and incident edges (kept current by the edits)."""

    def __init__(self, nodes: ET.Element, edges: ET.Element) -> None:
        self.nodes, self.edges = nodes, edges
        self.pos = {n.get("id", ""): (float(n.get("x", 0)), float(n.get("y", 0))) for n in nodes.findall("node")}
        self.incident: dict[str, list[ET.Element]] = {}
        for e in edges.findall("edge"):
            for end in (e.get("from", ""), e.get("to", "")):
                self.incident.setdefault(end, []).append(e)

    def arm_angles(self, nid: str) -> list[tuple[float, ET.Element, bool, float]]:
        """Incident edges of ``nid`` as (angle rad towards the other end, edge, outgoing, length m)."""
        cx, cy = self.pos[nid]
        out = []
        for e in self.incident.get(nid, []):
            outgoing = e.get("from") == nid
            ox, oy = self.pos[e.get("to", "") if outgoing else e.get("from", "")]
            out.append((math.atan2(oy - cy, ox - cx), e, outgoing, math.hypot(ox - cx, oy - cy)))
        return out


def _arms(incident: list[tuple[float, ET.Element, bool, float]]) -> list[float]:
    """Road arms of a junction: incident edges grouped by direction (the two ways of a road differ a little,
    e.g. where only the inbound way has a turn-lane split node)."""
    arms: list[float] = []
    for a, *_ in sorted(incident, key=lambda t: t[0]):
        if not arms or min(abs(math.remainder(a - b, 2 * math.pi)) for b in arms) > math.radians(20):
            arms.append(a)
    return arms


def _make_roundabout(net: _PlainNet, node: ET.Element, *, lefthand: bool = False) -> bool:
    """Replace junction ``node`` by a one-lane roundabout: one ring node per arm, ring edges counter-clockwise
    (clockwise in left-hand traffic).

    Arms keep their far ends; their near ends move to the ring. Returns False (nothing changed) unless the
    junction has 3-4 arms at least 50 degrees apart and long enough for a ring.
    """
    nid = node.get("id", "")
    nodes, edges = net.nodes, net.edges
    cx, cy = net.pos[nid]
    incident = net.arm_angles(nid)
    arms = sorted(_arms(incident))
    if not 3 <= len(arms) <= 4 or any(ln < ROUNDABOUT_RADIUS_M + 12.0 for *_, ln in incident):
        return False
    gaps = np.diff([*arms, arms[0] + 2 * math.pi])
    if gaps.min() < math.radians(50):
        return False
    ring_ids = []
    for k, a in enumerate(arms):
        rid = f"{nid}_rb{k}"
        ring_ids.append(rid)
        x, y = cx + ROUNDABOUT_RADIUS_M * math.cos(a), cy + ROUNDABOUT_RADIUS_M * math.sin(a)
        ET.SubElement(nodes, "node", id=rid, x=f"{x:.2f}", y=f"{y:.2f}", type="priority")
        net.pos[rid] = (round(x, 2), round(y, 2))
    for a, e, outgoing, _ in incident:
        k = int(np.argmin([abs(math.remainder(a - b, 2 * math.pi)) for b in arms]))
        e.set("from" if outgoing else "to", ring_ids[k])
        e.attrib.pop("shape", None)
        net.incident.setdefault(ring_ids[k], []).append(e)
    ring_edges = []
    step = -1 if lefthand else 1
    for k, rid in enumerate(ring_ids):
        eid = f"{nid}_ring{k}"
        ring_edges.append(eid)
        nxt = ring_ids[(k + step) % len(ring_ids)]
        ring = ET.SubElement(edges, "edge", id=eid, attrib={"from": rid, "to": nxt},
                             numLanes="1", speed="8.33", priority="10")
        net.incident.setdefault(rid, []).append(ring)
        net.incident.setdefault(nxt, []).append(ring)
    ET.SubElement(edges, "roundabout", nodes=" ".join(ring_ids), edges=" ".join(ring_edges))
    nodes.remove(node)
    net.incident.pop(nid, None)
    return True


def build_generated_network(spec: NetworkSpec, out: Path) -> Path:
    """``netgenerate`` a random network, draw each junction's control, and ``netconvert`` it to ``out``."""
    work = out.parent / f".{out.stem}.work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    side = ["--lefthand"] if spec.lefthand else []
    try:
        prefix = work / "g"
        run_tool([
            "netgenerate", "--rand", "--seed", str(spec.seed), "--rand.iterations", str(spec.iterations),
            "--rand.min-distance", f"{spec.min_edge_m:g}", "--rand.max-distance", f"{spec.max_edge_m:g}",
            "--rand.min-angle", "40", "--rand.connectivity", "0.95", "--rand.neighbor-dist5", "0",
            "--rand.neighbor-dist6", "0", "--random-lanenumber", "-L", str(spec.max_lanes),
            "--turn-lanes", "1", "--turn-lanes.length", "30", "-S", "13.89", "--junctions.join",
            "--no-turnarounds.except-deadend", "--plain-output-prefix", str(prefix), "-o", str(work / "raw.net.xml"),
            "--no-warnings", *side,
        ], what=f"netgenerate seed {spec.seed}")
        ntree, etree = ET.parse(f"{prefix}.nod.xml"), ET.parse(f"{prefix}.edg.xml")
        nodes, edges = ntree.getroot(), etree.getroot()
        rng = np.random.default_rng([spec.seed, 0xC0DE])
        plain = _PlainNet(nodes, edges)
        kinds = list(CONTROL_WEIGHTS)
        p = np.array([CONTROL_WEIGHTS[k] for k in kinds])
        for node in sorted(nodes.findall("node"), key=lambda n: n.get("id", "")):
            deg = len(_arms(plain.arm_angles(node.get("id", ""))))
            if deg < 3:
                node.set("type", "priority")
                continue
            kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
            if kind == "roundabout":
                if deg <= 4 and _make_roundabout(plain, node, lefthand=spec.lefthand):
                    continue
                kind = "priority"
            if kind == "right_before_left" and spec.lefthand:
                kind = "left_before_right"  # the unsigned junction's rule of left-hand traffic
            node.set("type", kind)
        ntree.write(work / "n.nod.xml", encoding="utf-8", xml_declaration=True)
        etree.write(work / "e.edg.xml", encoding="utf-8", xml_declaration=True)
        run_tool(["netconvert", "--node-files", str(work / "n.nod.xml"), "--edge-files", str(work / "e.edg.xml"),
                  "-o", str(out), *_NETCONVERT_COMMON, *side], what=f"netconvert of generated network {spec.name}")
        _strip_header(out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return out


def build_network(spec: NetworkSpec, out_dir: Path) -> Path:
    """The SUMO network of ``spec`` as ``out_dir/<name>.net.xml``."""
    out_dir = Path(out_dir).absolute()  # SUMO's tools get these paths; they must not depend on a cwd
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{spec.name}.net.xml"
    if spec.kind == "generated":
        return build_generated_network(spec, out)
    if spec.kind == "osm":
        src = Path(spec.path).absolute() if spec.path else HELSINKI_PBF
        if not src.exists():
            raise SumoError(f"{src}: no such OSM file")
        return build_osm_network(src, out)
    if spec.kind == "net":
        src = Path(spec.path).absolute()
        if not src.exists():
            raise SumoError(f"{src}: no such SUMO network file")
        shutil.copyfile(src, out)
        return out
    raise SumoError(f"network {spec.name}: unknown kind {spec.kind!r} (generated, osm, net)")

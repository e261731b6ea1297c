"""Lanelet2 OSM documents: the primitives (:class:`LaneletDoc`) and their serialisation as OSM XML 0.6.

Nodes carry WGS84 ``lat``/``lon`` (inverse UTM about the document's origin, so that
``lanelet2.projection.UtmProjector(Origin(*origin))`` reproduces the local frame) and the exact local
metric coordinates as ``local_x``/``local_y``/``ele`` tags (Autoware convention). Output is byte
deterministic: fixed number formats, elements in id order, tags sorted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np
import pyproj


@dataclass
class Way:
    """An OSM way: ``nodes`` are point indices (``LaneletDoc.points``), ``tags`` its OSM tags."""

    id: int
    nodes: list[int]
    tags: dict[str, str]


@dataclass
class Lanelet:
    """A Lanelet2 lanelet. ``left``/``right`` are way ids in the driving direction; ``regulatory`` are the
    regulatory element ids the lanelet references."""

    id: int
    left: int
    right: int
    tags: dict[str, str]
    regulatory: list[int] = field(default_factory=list)


@dataclass
class RegElem:
    """A regulatory element relation: ``members`` are (osm type, ref id, role)."""

    id: int
    tags: dict[str, str]
    members: list[tuple[str, int, str]]


@dataclass
class LaneletDoc:
    """All primitives of one Lanelet2 map. ``points`` (x, y, z) m in the local metric frame about ``origin``
    (WGS84 lat, lon degrees; local = UTM(lat, lon) - UTM(origin)); ``point_ids`` their OSM node ids. One id
    space for nodes, ways and relations, as Lanelet2 wants."""

    points: list[tuple[float, float, float]]
    point_ids: list[int]
    ways: list[Way]
    lanelets: list[Lanelet]
    regelems: list[RegElem]
    origin: tuple[float, float]
    generator: str = "rotr sample city"


def utm_epsg(lat: float, lon: float) -> int:
    """EPSG code of the WGS84 UTM zone containing (lat, lon) (as Lanelet2's UtmProjector picks it)."""
    zone = int((lon + 180.0) // 6.0) + 1
    return (32600 if lat >= 0 else 32700) + zone


def local_to_latlon(xy: np.ndarray, origin: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) local metres -> (lat, lon) degrees, with local = UTM(lat, lon) - UTM(origin)."""
    lat0, lon0 = origin
    tf = pyproj.Transformer.from_crs("EPSG:4326", f"EPSG:{utm_epsg(lat0, lon0)}", always_xy=True)
    e0, n0 = tf.transform(lon0, lat0)
    lon, lat = tf.transform(xy[:, 0] + e0, xy[:, 1] + n0, direction="INVERSE")
    return np.asarray(lat), np.asarray(lon)


def _tags(tags: dict[str, str]) -> str:
    return "".join(f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>\n" for k, v in sorted(tags.items()))


def doc_to_osm(town: LaneletDoc) -> bytes:
    """The Lanelet2 OSM document of ``town`` as UTF-8 bytes."""
    xyz = np.asarray(town.points, dtype=np.float64)
    lat, lon = local_to_latlon(xyz[:, :2], town.origin)
    out: list[str] = [
        "<?xml version='1.0' encoding='UTF-8'?>\n",
        f"<osm version=\"0.6\" generator={quoteattr(town.generator)}>\n",
        f"  <!-- local frame origin: lat={town.origin[0]:.7f} lon={town.origin[1]:.7f} (UTM offset) -->\n",
        f"  <bounds minlat=\"{lat.min():.9f}\" minlon=\"{lon.min():.9f}\" maxlat=\"{lat.max():.9f}\" "
        f"maxlon=\"{lon.max():.9f}\"/>\n",
    ]
    for k in range(len(xyz)):
        out.append(
            f"  <node id=\"{town.point_ids[k]}\" version=\"1\" lat=\"{lat[k]:.11f}\" lon=\"{lon[k]:.11f}\">\n"
            f"    <tag k=\"ele\" v=\"{xyz[k, 2]:.4f}\"/>\n"
            f"    <tag k=\"local_x\" v=\"{xyz[k, 0]:.4f}\"/>\n"
            f"    <tag k=\"local_y\" v=\"{xyz[k, 1]:.4f}\"/>\n"
            "  </node>\n"
        )
    for w in sorted(town.ways, key=lambda w: w.id):
        nds = "".join(f"    <nd ref=\"{town.point_ids[n]}\"/>\n" for n in w.nodes)
        out.append(f"  <way id=\"{w.id}\" version=\"1\">\n{nds}{_tags(w.tags)}  </way>\n")
    rels: list[tuple[int, str]] = []
    for ll in town.lanelets:
        mem = (f"    <member type=\"way\" ref=\"{ll.left}\" role=\"left\"/>\n"
               f"    <member type=\"way\" ref=\"{ll.right}\" role=\"right\"/>\n")
        mem += "".join(f"    <member type=\"relation\" ref=\"{r}\" role=\"regulatory_element\"/>\n"
                       for r in ll.regulatory)
        rels.append((ll.id, f"  <relation id=\"{ll.id}\" version=\"1\">\n{mem}{_tags(ll.tags)}  </relation>\n"))
    for re in town.regelems:
        mem = "".join(f"    <member type=\"{t}\" ref=\"{ref}\" role=\"{role}\"/>\n" for t, ref, role in re.members)
        rels.append((re.id, f"  <relation id=\"{re.id}\" version=\"1\">\n{mem}{_tags(re.tags)}  </relation>\n"))
    out += [r for _, r in sorted(rels)]
    out.append("</osm>\n")
    return "".join(out).encode("utf-8")


def projector_info_yaml(origin: tuple[float, float]) -> bytes:
    """Autoware ``map_projector_info.yaml`` for a map origin (lat, lon degrees)."""
    return (
        "projector_type: LocalCartesianUTM\n"
        "vertical_datum: WGS84\n"
        "map_origin:\n"
        f"  latitude: {origin[0]:.7f}\n"
        f"  longitude: {origin[1]:.7f}\n"
        "  altitude: 0.0\n"
    ).encode()

"""Serialise a :class:`~rotr_data.sampleworld.town.Town` as a Lanelet2 OSM (XML 0.6) file.

Nodes carry WGS84 ``lat``/``lon`` (inverse UTM about the town origin, so that
``lanelet2.projection.UtmProjector(Origin(*origin))`` reproduces the local frame) and the exact local
metric coordinates as ``local_x``/``local_y``/``ele`` tags (Autoware convention). Output is byte
deterministic: fixed number formats, elements in id order, tags sorted.
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np
import pyproj

from .town import Town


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


def town_to_osm(town: Town) -> bytes:
    """The Lanelet2 OSM document of ``town`` as UTF-8 bytes."""
    xyz = np.asarray(town.points, dtype=np.float64)
    lat, lon = local_to_latlon(xyz[:, :2], town.origin)
    out: list[str] = [
        "<?xml version='1.0' encoding='UTF-8'?>\n",
        "<osm version=\"0.6\" generator=\"rotr sample world\">\n",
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


def projector_info_yaml(town: Town) -> bytes:
    """Autoware ``map_projector_info.yaml`` for the town origin."""
    return (
        "projector_type: LocalCartesianUTM\n"
        "vertical_datum: WGS84\n"
        "map_origin:\n"
        f"  latitude: {town.origin[0]:.7f}\n"
        f"  longitude: {town.origin[1]:.7f}\n"
        "  altitude: 0.0\n"
    ).encode()

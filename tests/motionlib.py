"""Generated inputs for the motion-dataset adapter tests: a Lanelet2 crossing map and a straight drive."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyproj


def crossing_osm(path: Path, *, origin: tuple[float, float] = (0.0, 0.0), local_xy: bool = False,
                 half_len_m: float = 60.0, half_width_m: float = 1.75) -> Path:
    """A Lanelet2 map of two one-lane roads crossing at (0, 0): lanelet 100 runs west -> east along y = 0,
    lanelet 200 south -> north along x = 0. Node lat/lon are the UTM inverse about ``origin`` (as INTERACTION
    maps are); with ``local_xy`` the nodes also carry ``local_x``/``local_y`` in metres."""
    zone = int((origin[1] + 180) // 6) + 1
    utm = pyproj.Proj(proj="utm", zone=zone, ellps="WGS84", south=origin[0] < 0)
    e0, n0 = utm(origin[1], origin[0])
    L, w = half_len_m, half_width_m
    pts = {
        1: (-L, w), 2: (L, w), 3: (-L, -w), 4: (L, -w),  # road A: left (north) and right (south) bounds
        5: (-w, -L), 6: (-w, L), 7: (w, -L), 8: (w, L),  # road B: left (west) and right (east) bounds
    }
    nodes = []
    for nid, (x, y) in pts.items():
        lon, lat = utm(e0 + x, n0 + y, inverse=True)
        tags = f'<tag k="local_x" v="{x}"/><tag k="local_y" v="{y}"/>' if local_xy else ""
        nodes.append(f'<node id="{nid}" lat="{lat:.11f}" lon="{lon:.11f}">{tags}</node>')
    ways = [(10, (1, 2), "line_thin", "solid"), (11, (3, 4), "line_thin", "solid"),
            (12, (5, 6), "line_thin", "solid"), (13, (7, 8), "line_thin", "solid")]
    way_xml = [f'<way id="{wid}">' + "".join(f'<nd ref="{n}"/>' for n in nds)
               + f'<tag k="type" v="{t}"/><tag k="subtype" v="{st}"/></way>' for wid, nds, t, st in ways]
    rels = [(100, 10, 11), (200, 12, 13)]
    rel_xml = [f'<relation id="{rid}"><member type="way" ref="{left}" role="left"/>'
               f'<member type="way" ref="{right}" role="right"/><tag k="type" v="lanelet"/>'
               '<tag k="subtype" v="road"/><tag k="location" v="urban"/><tag k="one_way" v="yes"/>'
               '<tag k="region" v="de"/></relation>' for rid, left, right in rels]
    path.write_text('<?xml version="1.0"?>\n<osm version="0.6" generator="rotr-tests">\n'
                    + "\n".join(nodes + way_xml + rel_xml) + "\n</osm>\n")
    return path


def straight_drive(n: int = 100, dt_s: float = 0.1, x0_m: float = -40.0, speed_mps: float = 8.0
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, x_m, y_m)`` of a vehicle driving east along y = 0 through the crossing."""
    t = (np.arange(n) + 1) * dt_s
    return t, x0_m + speed_mps * (t - t[0]), np.zeros(n)

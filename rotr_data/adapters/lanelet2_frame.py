"""The metric frame of a Lanelet2 OSM map: UTM about an origin, or the map's own ``local_x``/``local_y`` frame
anchored to UTM where it can be (see :func:`local_frame`)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pyproj
import yaml

from rotr_data.canonical.store import Projection
from rotr_data.errors import InputError


def utm_crs(lat: float, lon: float) -> str:
    """EPSG code of the WGS84 UTM zone containing (lat, lon), e.g. ``EPSG:32632``."""
    zone = math.floor((lon + 180.0) / 6.0) % 60 + 1
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


PROJECTOR_INFO = "map_projector_info.yaml"
ANCHOR_TOLERANCE_M = 0.5
"""Largest deviation of a node's (projected lat/lon - local_x/local_y) from the map's median shift for
the nodes' lat/lon to anchor the local frame."""


def declared_origin(path: Path) -> tuple[float, float] | None:
    """The ``map_origin`` of an Autoware ``map_projector_info.yaml`` beside the map (LocalCartesianUTM)."""
    p = path.with_name(PROJECTOR_INFO)
    if not p.is_file():
        return None
    try:
        doc = yaml.safe_load(p.read_text())
        if doc.get("projector_type") not in ("LocalCartesianUTM", "LocalCartesian"):
            return None
        o = doc["map_origin"]
        lat, lon = float(o["latitude"]), float(o["longitude"])
    except (OSError, yaml.YAMLError, AttributeError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{p}: unreadable map projector info: {exc}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise InputError(f"{p}: map_origin ({lat}, {lon}) is not a valid latitude/longitude")
    return lat, lon


def local_frame(path: Path, origin: tuple[float, float], shift: np.ndarray, frame_id: str | None
                 ) -> tuple[Projection, str, str]:
    """Projection, frame name and an optional warning for a map in its own ``local_x``/``local_y`` frame.

    The frame is anchored to UTM (``Projection.crs`` + ``origin_easting_m``/``origin_northing_m``: local =
    UTM - origin), so that maps of one place unify whatever their file names, from, in this order:

    1. an Autoware ``map_projector_info.yaml`` beside the map (``LocalCartesianUTM`` with ``map_origin``:
       the declared origin);
    2. the nodes' own lat/lon, when (projected lat/lon - local x/y) is one constant shift within
       :data:`ANCHOR_TOLERANCE_M` (a map whose lat/lon are placeholders is not anchored).

    ``frame_id`` (``ingest.map_frame_id``) declares the identity of an unanchored local frame; without
    one, the frame is named after the file and only compares equal to itself.
    """
    crs = utm_crs(*origin)
    tf = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    e0, n0 = tf.transform(origin[1], origin[0])
    declared = declared_origin(path)
    note = ""
    anchor: tuple[float, float, float, float] | None = None  # lat, lon, easting, northing
    fit = None
    if len(shift):
        med = np.median(shift, axis=0)
        if np.abs(shift - med).max() <= ANCHOR_TOLERANCE_M:
            fit = (float(e0 + med[0]), float(n0 + med[1]))
    if declared is not None:
        crs = utm_crs(*declared)
        tf = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)
        de, dn = tf.transform(declared[1], declared[0])
        anchor = (declared[0], declared[1], float(de), float(dn))
        if fit is not None and utm_crs(*origin) == crs and max(abs(fit[0] - de), abs(fit[1] - dn)) > 1.0:
            note = (f"{PROJECTOR_INFO}: its map_origin disagrees with the nodes' lat/lon by "
                    f"{max(abs(fit[0] - de), abs(fit[1] - dn)):.1f} m; using the declared origin")
    elif fit is not None:
        lon, lat = tf.transform(fit[0], fit[1], direction="INVERSE")
        anchor = (float(lat), float(lon), fit[0], fit[1])
    if anchor is not None:
        proj = Projection(kind="local_xy", origin_lat_deg=round(anchor[0], 9), origin_lon_deg=round(anchor[1], 9),
                          origin_alt_m=0.0, crs=crs, origin_easting_m=round(anchor[2], 3),
                          origin_northing_m=round(anchor[3], 3))
    else:
        proj = Projection(kind="local_xy")
    frame = f"local/{frame_id}" if frame_id else f"lanelet2_local/{path.stem}"
    return proj, frame, note



def utm_projection(origin: tuple[float, float]) -> tuple[Projection, str]:
    """The UTM projection about ``origin`` (lat, lon) and its frame name."""
    crs = utm_crs(*origin)
    e0, n0 = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True).transform(origin[1], origin[0])
    projection = Projection(kind="utm", origin_lat_deg=origin[0], origin_lon_deg=origin[1], origin_alt_m=0.0,
                            crs=crs, origin_easting_m=float(e0), origin_northing_m=float(n0))
    return projection, f"utm/{crs}/{origin[0]:.6f},{origin[1]:.6f}"


def use_local_xy(lmap: Any) -> np.ndarray:
    """Overwrite the projected point coordinates of ``lmap`` by their ``local_x``/``local_y`` (and
    ``local_z``, else ``ele``); returns per point (projected - local) x, y.

    Runs before any centreline is computed (lanelet2 caches them). Before that, pt.x/pt.y are the nodes'
    lat/lon projected about the load origin: their offset from local_x/local_y anchors the local frame
    geodetically when it is one constant shift (:func:`local_frame`).
    """
    shift = []
    for pt in lmap.pointLayer:
        a = pt.attributes
        lx, ly = float(a["local_x"]), float(a["local_y"])
        shift.append((pt.x - lx, pt.y - ly))
        pt.x, pt.y = lx, ly
        if "local_z" in a:
            pt.z = float(a["local_z"])
        elif "ele" in a:
            pt.z = float(a["ele"])
    return np.asarray(shift, dtype=np.float64)


__all__ = ["ANCHOR_TOLERANCE_M", "PROJECTOR_INFO", "local_frame", "use_local_xy", "utm_crs", "utm_projection"]

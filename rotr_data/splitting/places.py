"""Where intersections are: the same physical place under several maps (so that the split never parts it),
and the strata (control type, source network) a split can be balanced over."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pyproj
import shapely

from rotr_data.canonical.store import polylines_to_numpy, read_map


def place_frame(meta: Any) -> tuple[str, tuple[str, float, float] | None]:
    """Where a map's coordinates live, for comparing places across maps.

    Returns ``(key, anchor)``. A map whose ``map.json`` projection records a CRS and the origin's easting
    and northing (geodetic sources, and local frames anchored by a projector file or by their nodes'
    lat/lon) is in the shared key ``"geodetic"`` with ``anchor = (crs, easting_m, northing_m)``: its
    absolute position is ``(x + easting, y + northing)`` in ``crs``. Any other map is compared only with
    maps of the same declared frame identity (``frame``, e.g. ``av2/PIT_city`` or ``local/<frame_id>``).
    """
    pr = meta.projection
    if pr.crs and pr.origin_easting_m is not None and pr.origin_northing_m is not None:
        return "geodetic", (str(pr.crs), float(pr.origin_easting_m), float(pr.origin_northing_m))
    return f"frame:{meta.frame}", None


def same_place_groups(dataset_dir: str, map_ids: list[str]) -> list[list[str]]:
    """Pairs of global intersection ids of *different* maps whose polygons overlap in a common frame.

    The same physical intersection can appear under several map ids: the cropped per-log maps of an AV2
    city, or two versions of one Lanelet2 map. Splitting them apart would leak a test place into
    training. Maps are compared in a common CRS when their ``map.json`` records a geodetic anchor
    (:func:`place_frame`; geodetic maps in different UTM zones are reprojected with pyproj into the zone of
    the first), else by their declared frame identity, never by file name.
    """
    by_frame: dict[str, list[tuple[str, Any]]] = {}
    common_crs: str | None = None
    for mid in sorted(set(map_ids)):
        d = Path(dataset_dir) / "canonical" / "maps" / mid
        if not (d / "map.json").exists():
            continue
        vm = read_map(d)
        key, anchor = place_frame(vm.meta)
        pts, off = polylines_to_numpy(vm.intersections.column("polygon"), 2)
        pts = np.asarray(pts, dtype=np.float64)
        if anchor is not None and len(pts):
            crs, e0, n0 = anchor
            pts = pts + np.array([e0, n0])
            if common_crs is None:
                common_crs = crs
            if crs != common_crs:
                tf = pyproj.Transformer.from_crs(crs, common_crs, always_xy=True)
                x, y = tf.transform(pts[:, 0], pts[:, 1])
                pts = np.stack([np.asarray(x), np.asarray(y)], 1)
        for k, iid in enumerate(vm.intersections.column("intersection_id").to_pylist()):
            poly = shapely.make_valid(shapely.Polygon(pts[off[k]:off[k + 1]]))
            by_frame.setdefault(key, []).append((f"{mid}/{iid}", poly))
    groups: list[list[str]] = []
    for items in by_frame.values():
        maps = {gid.rsplit("/", 1)[0] for gid, _ in items}
        if len(items) < 2 or len(maps) < 2:
            continue
        tree = shapely.STRtree([p for _, p in items])
        a_idx, b_idx = tree.query([p for _, p in items], predicate="intersects")
        for a_, b_ in zip(a_idx.tolist(), b_idx.tolist()):
            ga, gb = items[a_][0], items[b_][0]
            if a_ < b_ and ga.rsplit("/", 1)[0] != gb.rsplit("/", 1)[0]:
                groups.append([ga, gb])
    return groups


def intersection_strata(root: Any, events: pa.Table, keys: tuple[str, ...]) -> dict[str, str]:
    """Stratum key per global intersection id: its control type (from the canonical intersections table)
    and/or its events' licence tag (the source network), joined by ``|``."""
    control: dict[str, str] = {}
    if "control" in keys:
        for mid in sorted(pc.unique(events.column("map_id")).to_pylist()):
            p = root / "canonical" / "maps" / mid / "intersections.parquet"
            if p.exists():
                t = pq.read_table(p, columns=["intersection_id", "control"])
                for iid, c in zip(t.column("intersection_id").to_pylist(), t.column("control").to_pylist()):
                    control[f"{mid}/{iid}"] = str(c)
    source: dict[str, str] = {}
    if "source" in keys:
        # The licence of each intersection's first event (in table order), from one ordered aggregation.
        first = events.select(["intersection_id", "licence"]).group_by("intersection_id", use_threads=False) \
            .aggregate([("licence", "first")])
        source = {str(i): str(lic) for i, lic in zip(first.column("intersection_id").to_pylist(),
                                                     first.column("licence_first").to_pylist())}
    out = {}
    for iid in pc.unique(events.column("intersection_id")).to_pylist():
        parts = [control.get(iid, "unknown") if k == "control" else source.get(iid, "") for k in keys]
        out[iid] = "|".join(parts)
    return out

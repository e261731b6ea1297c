"""Lanelet2 OSM adapter on the real Karlsruhe map (ROTR_SHARED_DATA) and a tiny local_xy map."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyproj
import pytest
import shapely

from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
from rotr_data.canonical.store import read_map, write_map

SHARED = Path(os.environ.get("ROTR_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
KARLSRUHE = SHARED / "lanelet2" / "mapping_example.osm"


@pytest.fixture(scope="module")
def karlsruhe():
    if not KARLSRUHE.exists():
        pytest.skip(f"Lanelet2 sample map not found at {KARLSRUHE} (set ROTR_SHARED_DATA)")
    return ingest_lanelet2(KARLSRUHE, origin=(49.0, 8.4))


def test_karlsruhe_tables(karlsruhe, tmp_path: Path) -> None:
    vmap = read_map(write_map(tmp_path, karlsruhe))
    assert vmap.meta.warnings == []
    lanes = vmap.lanes.to_pylist()
    # README §6: road 337 + highway 8 (vehicle), bicycle_lane 14, crosswalk 8.
    assert sum(r["lane_type"] == "vehicle" for r in lanes) == 345
    assert sum(r["lane_type"] == "bike" for r in lanes) == 14
    assert vmap.crosswalks.num_rows == 8
    # 28 stop_line ways, all become stop lines (the right_of_way ref lines are shared with traffic lights).
    assert vmap.road_lines.num_rows == 28
    # 6 traffic_light elements referenced by 10 lanelets.
    tl = vmap.traffic_light_lanes.to_pylist()
    assert len(tl) == 10 and len({r["signal_id"] for r in tl}) == 6 and all(r["stop_line_id"] for r in tl)
    assert sum(len(r["successors"]) for r in lanes) > 300
    assert sum(len(r["left_neighbors"]) for r in lanes) == sum(len(r["right_neighbors"]) for r in lanes) > 50
    ids = {r["lane_id"] for r in lanes}
    for r in lanes:
        assert set(r["successors"]) <= ids and set(r["left_neighbors"]) <= ids
        assert len(r["centerline"]) >= 2
    assert {"line_thin:dashed", "curbstone:high", "virtual"} <= {r["left_marking_source"] for r in lanes} | {
        r["right_marking_source"] for r in lanes}
    assert vmap.drivable_areas.num_rows >= 1
    area = shapely.unary_union([shapely.Polygon(p) for p in vmap.drivable_areas.column("polygon").to_pylist()])
    assert area.area > 10_000


def test_karlsruhe_projection_reproducible(karlsruhe) -> None:
    proj = karlsruhe.meta.projection
    assert proj.kind == "utm" and proj.crs == "EPSG:32632"
    assert (proj.origin_lat_deg, proj.origin_lon_deg) == (49.0, 8.4)
    # Lanelet 44968's left bound: recompute one lane vertex from the OSM lat/lon with pyproj.
    import xml.etree.ElementTree as ET

    root = ET.parse(KARLSRUHE).getroot()
    nodes = {n.get("id"): (float(n.get("lat")), float(n.get("lon"))) for n in root.iter("node")}
    tf = pyproj.Transformer.from_crs("EPSG:4326", proj.crs, always_xy=True)
    ll = np.array(list(nodes.values()))
    e, n = tf.transform(ll[:, 1], ll[:, 0])
    xy = np.stack([e - proj.origin_easting_m, n - proj.origin_northing_m], axis=1)
    lane_pts = np.concatenate([np.asarray(b)[:, :2] for b in karlsruhe.lanes.column("left_boundary").to_pylist()])
    d = np.min(np.linalg.norm(xy[None, :, :] - lane_pts[:200, None, :], axis=2), axis=1)
    assert np.max(d) < 0.01  # every boundary vertex is a pyproj-projected node, to 1 cm


def test_karlsruhe_junctions(karlsruhe) -> None:
    inter = karlsruhe.intersections.to_pylist()
    summary = [(r["intersection_id"], len(r["lane_ids"]), r["control"], round(shapely.Polygon(r["polygon"]).area))
               for r in inter]
    print("Karlsruhe junctions:", summary)
    assert len(inter) == 3 and all(r["derivation"] == "clustered" for r in inter)
    sig = [r for r in inter if r["control"] == "signalized"]
    assert len(sig) == 1 and len(sig[0]["lane_ids"]) > 20
    # README sanity check: every lanelet referencing a traffic_light / right_of_way element (10 + 16
    # references) ends at the signalised junction.
    poly = shapely.Polygon(sig[0]["polygon"]).buffer(0.5)
    lanes = {r["lane_id"]: r for r in karlsruhe.lanes.to_pylist()}
    approaches = {r["lane_id"] for r in karlsruhe.traffic_light_lanes.to_pylist()}
    approaches |= {"44968", "44970", "44972", "45070", "45082", "45088", "45134", "45136", "45014", "45016"}
    for lid in approaches:
        assert poly.covers(shapely.Point(lanes[lid]["centerline"][-1][:2])), lid
    members = [lid for r in inter for lid in r["lane_ids"]]
    assert len(members) == len(set(members))
    assert {lid for lid, r in lanes.items() if r["is_intersection"]} == set(members)
    for r in inter:
        assert r["intersection_id"] == min(r["lane_ids"], key=int)
        assert all(lanes[lid]["intersection_id"] == r["intersection_id"] for lid in r["lane_ids"])


def test_karlsruhe_deterministic(karlsruhe) -> None:
    again = ingest_lanelet2(KARLSRUHE, origin=(49.0, 8.4))
    for name in ("lanes", "intersections", "road_lines", "drivable_areas", "traffic_light_lanes"):
        a, b = again.table(name), karlsruhe.table(name)
        if name == "lanes":  # NaN != NaN in Table.equals
            np.testing.assert_array_equal(a.column("speed_limit_mps"), b.column("speed_limit_mps"))
            a, b = a.drop_columns(["speed_limit_mps"]), b.drop_columns(["speed_limit_mps"])
        assert a.equals(b), name


def test_default_origin_is_rounded_mean(karlsruhe) -> None:
    vmap = ingest_lanelet2(KARLSRUHE)
    p = vmap.meta.projection
    assert p.origin_lat_deg == pytest.approx(49.005, abs=0.01) and p.origin_lon_deg == pytest.approx(8.43, abs=0.02)
    assert len(vmap.intersections) == len(karlsruhe.intersections)


# lat/lon roughly agree with local_x/local_y: lanelet2 orients the bounds from the projected geometry at load time.
LOCAL_XY = """<?xml version='1.0' encoding='UTF-8'?>
<osm version='0.6'>
  <node id='1' lat='35.0' lon='139.0'><tag k='local_x' v='100.0'/><tag k='local_y' v='200.0'/>
    <tag k='ele' v='5'/></node>
  <node id='2' lat='35.0' lon='139.00011'><tag k='local_x' v='110.0'/><tag k='local_y' v='200.0'/>
    <tag k='ele' v='5'/></node>
  <node id='3' lat='35.000027' lon='139.0'><tag k='local_x' v='100.0'/><tag k='local_y' v='203.0'/>
    <tag k='ele' v='5'/></node>
  <node id='4' lat='35.000027' lon='139.00011'><tag k='local_x' v='110.0'/><tag k='local_y' v='203.0'/>
    <tag k='ele' v='5'/></node>
  <way id='10'><nd ref='3'/><nd ref='4'/><tag k='type' v='line_thin'/><tag k='subtype' v='solid_dashed'/></way>
  <way id='11'><nd ref='1'/><nd ref='2'/><tag k='type' v='curbstone'/><tag k='subtype' v='high'/></way>
  <relation id='20'>
    <member type='way' ref='10' role='left'/><member type='way' ref='11' role='right'/>
    <tag k='type' v='lanelet'/><tag k='subtype' v='road'/><tag k='turn_direction' v='left'/>
  </relation>
</osm>
"""


def test_local_xy_tags_win(tmp_path: Path) -> None:
    p = tmp_path / "local.osm"
    p.write_text(LOCAL_XY)
    vmap = ingest_lanelet2(p, map_id="tiny")
    assert vmap.meta.projection.kind == "local_xy"
    lane = vmap.lanes.to_pylist()[0]
    np.testing.assert_allclose(np.asarray(lane["right_boundary"]), [[100, 200, 5], [110, 200, 5]])
    np.testing.assert_allclose(np.asarray(lane["centerline"])[:, 1], 201.5)
    assert lane["left_marking"] == "solid_dashed" and lane["left_marking_source"] == "line_thin:solid_dashed"
    assert lane["right_marking"] == "curb" and lane["turn_direction"] == "left"
    # a single turn_direction lanelet still forms a (clustered) junction
    assert vmap.intersections.num_rows == 1 and lane["is_intersection"]

"""Broken Lanelet2 maps: dangling references raise MapError naming the id; unambiguous defects are repaired
and counted in MapMeta.warnings. The maps are tiny OSM files written here by hand."""

from __future__ import annotations

from pathlib import Path

import pytest

from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
from rotr_data.errors import MapError

# Two lanelets in a row along +x near (0, 0); ~11 m long, 3.3 m wide each.
NODES = """
  <node id='1' lat='0.0' lon='0.0'/><node id='2' lat='0.0' lon='0.0001'/><node id='3' lat='0.0' lon='0.0002'/>
  <node id='4' lat='0.00003' lon='0.0'/><node id='5' lat='0.00003' lon='0.0001'/>
  <node id='6' lat='0.00003' lon='0.0002'/>
"""
WAYS = """
  <way id='10'><nd ref='4'/><nd ref='5'/><tag k='type' v='line_thin'/><tag k='subtype' v='dashed'/></way>
  <way id='11'><nd ref='1'/><nd ref='2'/><tag k='type' v='road_border'/></way>
  <way id='12'><nd ref='5'/><nd ref='6'/><tag k='type' v='line_thin'/><tag k='subtype' v='dashed'/></way>
  <way id='13'><nd ref='2'/><nd ref='3'/><tag k='type' v='road_border'/></way>
"""
LANELETS = """
  <relation id='20'><member type='way' ref='10' role='left'/><member type='way' ref='11' role='right'/>
    <tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>
  <relation id='21'><member type='way' ref='12' role='left'/><member type='way' ref='13' role='right'/>
    <tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>
"""

REG_TRAFFIC_LIGHT = """
  <node id='7' lat='0.00004' lon='0.0001'/><node id='8' lat='0.00005' lon='0.0001'/>
  <way id='30'><nd ref='7'/><nd ref='8'/><tag k='type' v='traffic_light'/><tag k='subtype' v='red_yellow_green'/></way>
  <way id='31'><nd ref='2'/><nd ref='5'/><tag k='type' v='stop_line'/></way>
  <relation id='40'><member type='way' ref='30' role='refers'/><member type='way' ref='31' role='ref_line'/>
    <member type='way' ref='555' role='refers'/>
    <tag k='type' v='regulatory_element'/><tag k='subtype' v='traffic_light'/></relation>
"""
"""A traffic-light regulatory element (way 30, stop line 31) with a member that does not exist (way 555)."""


def write(tmp_path: Path, *parts: str) -> Path:
    p = tmp_path / "m.osm"
    p.write_text("<?xml version='1.0' encoding='UTF-8'?>\n<osm version='0.6'>" + "".join(parts) + "</osm>\n")
    return p


def test_valid_tiny_map(tmp_path: Path) -> None:
    vmap = ingest_lanelet2(write(tmp_path, NODES, WAYS, LANELETS))
    assert vmap.meta.warnings == []
    lanes = {r["lane_id"]: r for r in vmap.lanes.to_pylist()}
    assert lanes["20"]["successors"] == ["21"] and lanes["21"]["predecessors"] == ["20"]
    assert lanes["20"]["right_marking"] == "curb" and lanes["20"]["left_marking"] == "dashed"
    assert vmap.intersections.num_rows == 0 and vmap.drivable_areas.num_rows == 1


def test_lanelet_with_missing_way(tmp_path: Path) -> None:
    broken = LANELETS.replace("ref='13' role='right'", "ref='99' role='right'")
    with pytest.raises(MapError, match=r"lanelet 21.*way 99"):
        ingest_lanelet2(write(tmp_path, NODES, WAYS, broken))


def test_way_with_missing_node(tmp_path: Path) -> None:
    broken = WAYS.replace("<nd ref='2'/><nd ref='3'/>", "<nd ref='2'/><nd ref='77'/>")
    with pytest.raises(MapError, match=r"way 13 references missing node 77"):
        ingest_lanelet2(write(tmp_path, NODES, broken, LANELETS))


def test_lanelet_without_right_member(tmp_path: Path) -> None:
    broken = LANELETS.replace("<member type='way' ref='13' role='right'/>", "")
    with pytest.raises(MapError, match=r"lanelet 21 has 0 'right' members"):
        ingest_lanelet2(write(tmp_path, NODES, WAYS, broken))


def test_map_without_lanelets(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="no road/bus/bicycle lanelets"):
        ingest_lanelet2(write(tmp_path, NODES, WAYS))


def test_regulatory_element_missing_member_is_dropped(tmp_path: Path) -> None:
    reg = REG_TRAFFIC_LIGHT
    lan = LANELETS.replace("<tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>",
                           "<member type='relation' ref='40' role='regulatory_element'/>"
                           "<tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>", 1)
    lan = lan.replace("<member type='way' ref='12' role='left'/>",
                      "<member type='way' ref='12' role='left'/><member type='relation' ref='666' "
                      "role='regulatory_element'/>")
    vmap = ingest_lanelet2(write(tmp_path, NODES, WAYS, reg, lan))
    assert vmap.meta.warnings == [
        "1 lanelet members referencing missing elements dropped",
        "1 regulatory_element members referencing missing elements dropped",
    ]
    tl = vmap.traffic_light_lanes.to_pylist()
    assert tl == [{"map_id": vmap.meta.map_id, "signal_id": "40", "lane_id": "20", "stop_line_id": "31"}]
    stop = vmap.road_lines.to_pylist()
    got = [(r["line_id"], r["kind"], r["lane_ids"], r["regulatory_id"]) for r in stop]
    assert got == [("31", "stop", ["20"], "40")]
    # The signalised approach marks a junction at its end (the start of lanelet 21).
    inter = vmap.intersections.to_pylist()
    assert len(inter) == 1 and inter[0]["control"] == "signalized" and inter[0]["derivation"] == "clustered"


AREA_NODES = """
  <node id='50' lat='-0.00001' lon='0.00005'/><node id='51' lat='-0.00001' lon='0.00025'/>
  <node id='52' lat='0.00004' lon='0.00025'/><node id='53' lat='0.00004' lon='0.00015'/>
  <node id='54' lat='0.00008' lon='0.00015'/><node id='55' lat='0.00004' lon='0.00005'/>
"""


def test_unclosed_intersection_area_is_closed(tmp_path: Path) -> None:
    area = """<way id='60'><nd ref='50'/><nd ref='51'/><nd ref='52'/><nd ref='55'/>
      <tag k='type' v='intersection_area'/></way>"""
    lan = LANELETS.replace("<tag k='subtype' v='road'/></relation>",
                           "<tag k='subtype' v='road'/><tag k='intersection_area' v='60'/></relation>", 1)
    vmap = ingest_lanelet2(write(tmp_path, NODES, AREA_NODES, WAYS, area, lan))
    assert vmap.meta.warnings == ["1 unclosed intersection_area ways closed"]
    inter = vmap.intersections.to_pylist()
    assert [(r["intersection_id"], r["derivation"]) for r in inter] == [("60", "tagged")]
    assert inter[0]["lane_ids"] == ["20", "21"]  # 20 by tag, 21 by geometry (centreline inside)
    lanes = {r["lane_id"]: r for r in vmap.lanes.to_pylist()}
    assert lanes["20"]["intersection_id"] == "60" and lanes["21"]["is_intersection"]


def test_self_intersecting_area_repaired_or_rejected(tmp_path: Path) -> None:
    # A spike (53 -> 54 -> 53) makes the ring invalid; make_valid gives one polygon: repaired.
    spike = """<way id='61'><nd ref='50'/><nd ref='51'/><nd ref='52'/><nd ref='53'/><nd ref='54'/><nd ref='53'/>
      <nd ref='55'/><nd ref='50'/><tag k='type' v='intersection_area'/></way>"""
    vmap = ingest_lanelet2(write(tmp_path, NODES, AREA_NODES, WAYS, spike, LANELETS))
    assert vmap.meta.warnings == ["1 self-intersecting intersection_area polygons repaired with make_valid"]
    assert vmap.intersections.num_rows == 1
    # A bow tie splits into two polygons: ambiguous, so MapError naming the way.
    bowtie = """<way id='62'><nd ref='50'/><nd ref='51'/><nd ref='55'/><nd ref='52'/><nd ref='50'/>
      <tag k='type' v='intersection_area'/></way>"""
    with pytest.raises(MapError, match="intersection_area 62"):
        ingest_lanelet2(write(tmp_path, NODES, AREA_NODES, WAYS, bowtie, LANELETS))

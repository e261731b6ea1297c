"""The Lanelet2 map ingest (:mod:`rotr_data.adapters.lanelet2_osm`, columnar) writes the same canonical map
files, byte for byte, as the per-object reference implementation kept in ``bench/baseline_map.py``: on the
hand-written maps of the adapter tests, on generated sample-city maps (clean, and with defects that the
pre-scan repairs or rejects) and on the shared Karlsruhe map (ROTR_SHARED_DATA)."""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
from rotr_data.canonical.store import write_map
from rotr_data.errors import RotrError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import baseline_map
from conftest import shared_data_dir
from test_lanelet2_adapter import LOCAL_XY
from test_map_errors import AREA_NODES, LANELETS, NODES, REG_TRAFFIC_LIGHT, WAYS

KARLSRUHE = shared_data_dir() / "lanelet2" / "mapping_example.osm"


def _osm(*parts: str) -> str:
    return "<?xml version='1.0' encoding='UTF-8'?>\n<osm version='0.6'>" + "".join(parts) + "</osm>\n"


_REG = REG_TRAFFIC_LIGHT
_REG_LANELETS = LANELETS.replace(
    "<tag k='type' v='lanelet'/><tag k='subtype' v='road'/></relation>",
    "<member type='relation' ref='40' role='regulatory_element'/><tag k='type' v='lanelet'/>"
    "<tag k='subtype' v='road'/></relation>", 1)
_UNCLOSED = """<way id='60'><nd ref='50'/><nd ref='51'/><nd ref='52'/><nd ref='55'/>
      <tag k='type' v='intersection_area'/></way>"""
_SPIKE = """<way id='61'><nd ref='50'/><nd ref='51'/><nd ref='52'/><nd ref='53'/><nd ref='54'/><nd ref='53'/>
      <nd ref='55'/><nd ref='50'/><tag k='type' v='intersection_area'/></way>"""
_BOWTIE = """<way id='62'><nd ref='50'/><nd ref='51'/><nd ref='55'/><nd ref='52'/><nd ref='50'/>
      <tag k='type' v='intersection_area'/></way>"""

TINY: dict[str, str] = {
    "two_lanelets": _osm(NODES, WAYS, LANELETS),
    "signal_with_dangling_members": _osm(NODES, WAYS, _REG, _REG_LANELETS),
    "signal_without_lanes": _osm(NODES, WAYS, _REG.replace("<member type='way' ref='555' role='refers'/>", ""),
                                 LANELETS),
    "unclosed_area": _osm(NODES, AREA_NODES, WAYS, _UNCLOSED, LANELETS.replace(
        "<tag k='subtype' v='road'/></relation>", "<tag k='subtype' v='road'/><tag k='intersection_area' v='60'/>"
        "</relation>", 1)),
    "self_intersecting_area": _osm(NODES, AREA_NODES, WAYS, _SPIKE, LANELETS),
    "bowtie_area": _osm(NODES, AREA_NODES, WAYS, _BOWTIE, LANELETS),
    "missing_way": _osm(NODES, WAYS, LANELETS.replace("ref='13' role='right'", "ref='99' role='right'")),
    "missing_node": _osm(NODES, WAYS.replace("<nd ref='2'/><nd ref='3'/>", "<nd ref='2'/><nd ref='77'/>"), LANELETS),
    "no_lanelets": _osm(NODES, WAYS),
    "bad_latitude": _osm(NODES.replace("lat='0.0' lon='0.0001'", "lat='nan' lon='0.0001'"), WAYS, LANELETS),
    "not_xml": "<osm><node id='1'",
    "local_xy": LOCAL_XY,
    # XML the quick pre-scan must read as xml.etree does (or leave to the full scan).
    "default_namespace": _osm(NODES, WAYS, LANELETS).replace("<osm version='0.6'>", "<osm xmlns='urn:x'>"),
    "doctype": _osm(NODES, WAYS, LANELETS).replace("<osm ", "<!DOCTYPE osm [<!ENTITY r 'road'>]><osm ").replace(
        "v='road'", "v='&r;'"),
    "comments_and_nesting": _osm("<!-- <node id='9' lat='1' lon='1'/> -->", NODES, WAYS,
                                 "<bounds><tag k='type' v='lanelet'/></bounds>", LANELETS),
}


def _outcome(ingest: Callable[..., object], path: Path, out: Path) -> dict[str, bytes] | str:
    """The canonical map files written from ``path`` (name -> bytes), or the error's text."""
    try:
        vmap = ingest(path)
    except RotrError as exc:
        return f"{type(exc).__name__}: {exc}"
    folder = write_map(out, vmap)  # type: ignore[arg-type]
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def assert_same_as_reference(path: Path, tmp_path: Path) -> None:
    new = _outcome(ingest_lanelet2, path, tmp_path / "new")
    old = _outcome(baseline_map.ingest_lanelet2, path, tmp_path / "old")
    if isinstance(old, str) or isinstance(new, str):
        assert new == old
        return
    assert sorted(new) == sorted(old)
    for name in old:
        assert new[name] == old[name], f"{path.name}: {name} differs from the reference ingest"


@pytest.mark.parametrize("name", sorted(TINY))
def test_tiny_maps_identical(name: str, tmp_path: Path) -> None:
    p = tmp_path / f"{name}.osm"
    p.write_text(TINY[name])
    assert_same_as_reference(p, tmp_path)


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The generated network of tests/test_sample_world.py and that of the tiny sample world, as Lanelet2 maps."""
    from rotr_data.sampleworld.net2lanelet import convert_net
    from rotr_data.sampleworld.networks import NetworkSpec, build_network
    from rotr_data.sampleworld.osm import doc_to_osm

    out = tmp_path_factory.mktemp("gen")
    specs = [(NetworkSpec(name="g", seed=5, iterations=40, max_lanes=3), (49.0, 8.4)),
             (NetworkSpec(name="gen_s0_000", seed=0, iterations=25, min_edge_m=60.0, max_edge_m=160.0), (10.0, 10.0))]
    maps = {}
    for spec, origin in specs:
        net = build_network(spec, out)
        p = out / f"{spec.name}.osm"
        p.write_bytes(doc_to_osm(convert_net(net, origin_lat_lon=origin).doc))
        maps[spec.name] = p
    return maps


def _dangling_member(text: str) -> str:
    """A lanelet that names a missing regulatory element (dropped with a warning; the XML is rewritten)."""
    return text.replace('role="right"/>\n', 'role="right"/>\n    <member type="relation" ref="987654321" '
                        'role="regulatory_element"/>\n', 1)


def _unclosed_area(text: str) -> str:
    """An intersection_area way without its closing node (closed with a warning)."""
    m = re.search(r'\n\s*<nd ref="\d+"/>(\n\s*<tag k="area" v="yes"/>)?\n\s*<tag k="type" v="intersection_area"/>',
                  text)
    assert m, "the generated map has no intersection_area way"
    closing = text.index("\n", m.start() + 1)
    return text[:m.start()] + text[closing:]


def _missing_node(text: str) -> str:
    return text.replace('<nd ref="', '<nd ref="9', 1)


DEFECTS: dict[str, Callable[[str], str]] = {
    "clean": lambda t: t, "dangling_member": _dangling_member, "unclosed_area": _unclosed_area,
    "missing_node": _missing_node,
}


@pytest.mark.parametrize("defect", sorted(DEFECTS))
@pytest.mark.parametrize("which", ["g", "gen_s0_000"])
def test_generated_maps_identical(generated: dict[str, Path], which: str, defect: str, tmp_path: Path) -> None:
    text = generated[which].read_text()
    p = tmp_path / f"{which}.osm"
    p.write_text(DEFECTS[defect](text))
    if defect != "clean":
        assert p.read_text() != text
    assert_same_as_reference(p, tmp_path)


def test_shared_karlsruhe_identical(tmp_path: Path) -> None:
    if not KARLSRUHE.is_file():
        pytest.skip(f"shared Lanelet2 map not found at {KARLSRUHE} (set ROTR_SHARED_DATA)")
    assert_same_as_reference(KARLSRUHE, tmp_path)

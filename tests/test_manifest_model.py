"""The manifest is read and written only through :mod:`rotr_data.manifest`, as a typed model that writes back
the bytes it read; recipes hold their stage configs typed."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from rotr_data.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
OWNER = Path("rotr_data/manifest.py")
DICT_METHODS = {"get", "setdefault", "pop"}


def hand_indexing(source: str) -> list[tuple[int, str]]:
    """(line, what) of every place that indexes the manifest's ``"stages"`` or names ``manifest.json`` as a
    path to open, in ``source``."""
    out: list[tuple[int, str]] = []
    tree = ast.parse(source)
    # The one constant that names the file (``rotr_data.storage.MANIFEST_FILE``: storage publishes it last).
    named = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Assign) and len(n.targets) == 1
             and isinstance(n.targets[0], ast.Name) and n.targets[0].id == "MANIFEST_FILE"}
    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and node.slice.value == "stages":
            out.append((node.lineno, '["stages"]'))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in DICT_METHODS
              and node.args and isinstance(node.args[0], ast.Constant) and node.args[0].value == "stages"):
            out.append((node.lineno, f'.{node.func.attr}("stages")'))
        elif isinstance(node, ast.Dict) and any(isinstance(k, ast.Constant) and k.value == "stages"
                                                for k in node.keys):
            out.append((node.lineno, '{"stages": ...}'))
        elif isinstance(node, ast.Constant) and node.value == "manifest.json" and id(node) not in named:
            out.append((node.lineno, '"manifest.json"'))
    return sorted(out)


def test_the_checker_finds_hand_indexing() -> None:
    bad = '''
m = read_json(d / "manifest.json")
a = m["stages"]["events"]
b = m.get("stages", {}).get("ingest")
c = {"stages": {}}
'''
    assert [w for _, w in hand_indexing(bad)] == ['"manifest.json"', '["stages"]', '.get("stages")',
                                                  '{"stages": ...}']
    ok = '''
"""Reads ``manifest.json`` (``stages.events``)."""
m = read_manifest(d)
a = m.stages.events.config
STAGE_JOURNAL = "stages"
raise InputError(f"{d}: manifest.json has no rasterize stage")
MANIFEST_FILE = "manifest.json"
'''
    assert hand_indexing(ok) == []


def test_no_module_indexes_the_manifest_by_hand() -> None:
    found = []
    for top in ("rotr_data", "rotr_model", "bench"):
        for p in sorted((ROOT / top).rglob("*.py")):
            rel = p.relative_to(ROOT)
            if rel == OWNER:
                continue
            found += [f"{rel}:{line}: {what}" for line, what in hand_indexing(p.read_text(encoding="utf-8"))]
    assert found == [], "read the manifest through rotr_data.manifest:\n" + "\n".join(found)


def test_a_built_manifest_round_trips_byte_for_byte(tiny_world: Path) -> None:
    from rotr_data.canonical.io import canonical_json
    from rotr_data.manifest import read_manifest
    from rotr_data.mining.config import EventsConfig
    from rotr_data.raster.spec import RasterConfig
    from rotr_data.splitting.config import SplitConfig

    m = read_manifest(tiny_world)
    assert canonical_json(m.to_json()) == (tiny_world / "manifest.json").read_bytes()
    assert isinstance(m.stages.events.config, EventsConfig)
    assert isinstance(m.stages.rasterize.config, RasterConfig)
    assert isinstance(m.stages.split.report.config, SplitConfig)
    assert m.stages.ingest.logs and all(lg.log_id for lg in m.stages.ingest.logs)


def test_a_bad_manifest_names_the_file_and_the_field(tiny_world: Path, tmp_path: Path) -> None:
    from rotr_data.manifest import read_manifest

    doc = json.loads((tiny_world / "manifest.json").read_text())
    doc["stages"]["events"]["config"]["radius_m"] = "far"
    (tmp_path / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"manifest\.json: stages\.events\.config: events\.radius_m: .*'far'"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("[]")
    with pytest.raises(InputError, match=r"manifest\.json: a manifest must be a JSON object"):
        read_manifest(tmp_path)


def test_recipe_sections_are_typed_and_recorded_as_written() -> None:
    from rotr_data.config import recipe_from_dict
    from rotr_data.splitting.config import SplitConfig

    r = recipe_from_dict({"name": "n", "licence": "l", "split": {"cap": 10, "stratify_by": ["control"]},
                          "rasterize": {"extent_m": 40}})
    assert isinstance(r.split, SplitConfig) and r.split.cap == 10 and r.split.stratify_by == ("control",)
    assert r.rasterize.extent_m == 40.0
    # The manifest records the sections as written (an int stays an int), so its bytes do not change.
    rec = r.to_json()
    assert rec["split"] == {"cap": 10, "stratify_by": ["control"]} and rec["rasterize"] == {"extent_m": 40}
    assert rec["events"] == {}
    assert r.split_config({"seed": 3}).cap == 10 and r.split_config({"seed": 3}).seed == 3

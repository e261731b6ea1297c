"""The source registry (rotr_data.adapters.registry): every adapter has the one protocol shape, the registry is
the one list of source types, the shared samples are detected as and read by their own adapter, the sources
table prints, and a missing per-source extra is one error line naming it."""

from __future__ import annotations

import ast
import dataclasses
import itertools
import sys
from pathlib import Path

import click
import pytest

from rotr_data.adapters import registry
from rotr_data.adapters.protocol import Adapter, Ingested, IngestRequest, MissingExtraError
from rotr_data.canonical.store import LogData, VectorMap, read_log, read_map, write_log, write_map
from rotr_data.cli import main
from rotr_data.config import SOURCE_TYPES, IngestConfig, load_recipe
from rotr_data.stages.ingest import detect_inputs

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]

SAMPLE_SOURCE = {
    "av2-motion": "av2-motion", "av2-sensor": "av2-sensor", "interaction": "interaction", "lanelet2": "lanelet2",
    "lyft-l5": "lyft-l5", "nuscenes-mini-scenarionet": "scenarionet", "nuscenes-mini-scenarionet-more": "scenarionet",
    "waymo-motion": "waymo-motion", "waymo-scenarionet": "scenarionet",
}
"""Shared sample folder -> the source type of every input in it."""

"""Helper modules of rotr_data/adapters that any adapter may import (they register no source)."""


def test_every_adapter_has_the_protocol_shape() -> None:
    fields = {f.name for f in dataclasses.fields(Adapter)}
    assert {"name", "detect", "detect_rule", "recipe", "licence", "extra", "ingest"} <= fields
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for line in registry.SOURCES:
        a = registry.load_adapter(line.name)
        assert isinstance(a, Adapter) and a.name == line.name and a.extra == line.extra
        assert callable(a.detect) and callable(a.ingest) and callable(a.expand) and callable(a.find)
        assert a.detect_rule and "\n" not in a.detect_rule
        recipe = load_recipe(a.recipe)  # a built-in pipelines/*.yaml
        assert (REPO / "pipelines" / f"{a.recipe}.yaml").is_file()
        assert recipe.source_type == a.name and recipe.licence == a.licence
        if a.extra is not None:
            assert a.extra in extras and a.requires, a.name
            assert a.extra in extras["all"][0]  # rotr[all] installs it


def test_names_are_unique_and_are_the_source_types() -> None:
    names = [s.name for s in registry.SOURCES]
    assert len(names) == len(set(names))
    assert tuple(names) == SOURCE_TYPES == registry.SOURCE_TYPES
    assert SOURCE_TYPES == ("autoware-mcap", "lanelet2", "av2-sensor", "av2-motion", "interaction", "lyft-l5",
                            "waymo-motion", "scenarionet")  # the CLI's choices, in their order
    from rotr_data.cli import cli

    ingest = cli.get_command(click.Context(cli), "ingest")
    assert ingest is not None
    choices = {p.name: p for p in ingest.params}["source_type"].type.choices
    assert tuple(choices) == SOURCE_TYPES


def test_no_adapter_imports_another() -> None:
    adapters = {s.module.rsplit(".", 1)[1] for s in registry.SOURCES}
    for name in adapters:
        tree = ast.parse((REPO / "rotr_data" / "adapters" / f"{name}.py").read_text(encoding="utf-8"))
        imported = {n.module.rsplit(".", 1)[1] for n in ast.walk(tree)
                    if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("rotr_data.adapters.")}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                     and n.module == "rotr_data.adapters" for a in n.names}
        # Helper modules of one source (e.g. womd_map of waymo_motion) and the neutral ones are fine; another
        # registered source is not.
        assert not imported & adapters, f"{name} imports the adapters {sorted(imported & adapters)}"


@pytest.mark.parametrize("sample", sorted(SAMPLE_SOURCE))
def test_each_shared_sample_is_detected_by_its_adapter(shared_data: Path, sample: str) -> None:
    folder = shared_data / sample
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    found = detect_inputs([folder])
    assert found and {si.source_type for si in found} == {SAMPLE_SOURCE[sample]}
    adapters = registry.available_adapters()[0]
    # Folder searches skip the files a source reads through its inputs (INTERACTION's maps).
    entries = [q for q in sorted(folder.rglob("*")) if not any(a.owns and a.owns(q) for a in adapters)]
    claims = [a.name for a in adapters if a.detect(folder) or a.find(folder, entries)]
    assert claims == [SAMPLE_SOURCE[sample]]  # no other adapter claims anything in it
    assert {si.source_type for si in detect_inputs([folder], source_type=SAMPLE_SOURCE[sample])} \
        == {SAMPLE_SOURCE[sample]}


def _cli(args: list[str]) -> int:
    """``rotr-data ARGS`` in-process; its exit status."""
    try:
        main(args)
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def _request(path: Path, root: Path, licence: str) -> IngestRequest:
    return IngestRequest(path, licence, "test", root, settings=IngestConfig())


@pytest.mark.parametrize("sample", sorted(SAMPLE_SOURCE))
def test_each_adapter_round_trips_its_shared_sample(shared_data: Path, sample: str, tmp_path: Path) -> None:
    folder = shared_data / sample
    if not folder.is_dir():
        pytest.skip(f"{folder} not found")
    si = detect_inputs([folder])[0]
    a = registry.require_adapter(si.source_type)
    root = tmp_path / "canonical"
    items = list(itertools.islice(a.ingest(_request(si.path, root, a.licence)), 2))  # a WOMD file holds hundreds
    assert items and all(isinstance(it, Ingested) for it in items)
    for it in items:
        assert it.log is not None or it.map is not None
        if it.map is not None:
            assert isinstance(it.map, VectorMap)
            back = read_map(write_map(root, it.map))  # written tables are validated against their schemas
            assert back.meta.map_id == it.map.meta.map_id and back.lanes.num_rows == it.map.lanes.num_rows
        if it.log is not None:
            assert isinstance(it.log, LogData) and it.log.meta.source_type
            back_log = read_log(write_log(root, it.log))
            assert back_log.meta.log_id == it.log.meta.log_id and len(back_log.tracks) == len(it.log.tracks) > 0
    assert a.maps_only == all(it.log is None for it in items)


def test_list_sources_prints_the_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert _cli(["ingest", "--list-sources"]) == 0
    out = capsys.readouterr().out
    lines = out.strip().splitlines()
    assert lines[0] == "| source type | detected as | default licence | extra |" and len(lines) == 2 + len(SOURCE_TYPES)
    for name, line in zip(SOURCE_TYPES, lines[2:]):
        a = registry.load_adapter(name)
        assert line == f"| `{name}` | {a.detect_rule} | {a.licence} | {f'rotr[{a.extra}]' if a.extra else '(base)'} |"
    assert "| rotr[lyft] |" in out and "| rotr[waymo] |" in out
    # The sources page shows the same table, so it cannot go stale.
    assert out.strip() in (REPO / "docs" / "sources.md").read_text(encoding="utf-8")


def test_ingest_help_names_list_sources(capsys: pytest.CaptureFixture[str]) -> None:
    assert _cli(["ingest", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--list-sources" in out and "rotr-data ingest --list-sources" in out


def test_missing_extra_is_one_error_line(shared_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "zarr", None)  # as if 'pip install rotr' without [lyft]
    with pytest.raises(MissingExtraError, match=r"^lyft-l5 needs 'pip install rotr\[lyft\]'$"):
        registry.require_adapter("lyft-l5")
    zarr_dir = shared_data / "lyft-l5" / "single_scene.zarr"
    if not zarr_dir.is_dir():
        pytest.skip(f"{zarr_dir} not found")
    assert _cli(["ingest", "lyft-l5", str(zarr_dir), "--out", str(tmp_path / "out"), "-q"]) == 2
    assert capsys.readouterr().err == "error: lyft-l5 needs 'pip install rotr[lyft]'\n"
    # Detected, not named: the same line, before any work.
    assert _cli(["build", str(zarr_dir.parent), "--out", str(tmp_path / "out2"), "-q"]) == 2
    assert capsys.readouterr().err == "error: lyft-l5 needs 'pip install rotr[lyft]'\n"
    assert not (tmp_path / "out2" / "canonical" / "logs").exists()


def test_a_source_whose_module_cannot_import_leaves_the_others(shared_data: Path, monkeypatch: pytest.MonkeyPatch
                                                               ) -> None:
    # As if 'pip install rotr' without [waymo]: the WOMD adapter's module fails to import.
    monkeypatch.setitem(sys.modules, "google_crc32c", None)
    for mod in ("rotr_data.formats.tfrecord", "rotr_data.adapters.waymo_motion", "rotr_data.adapters.scenarionet"):
        package, _, name = mod.rpartition(".")
        monkeypatch.setattr(sys.modules[package], name, sys.modules[mod])  # put back with the module afterwards
        monkeypatch.delitem(sys.modules, mod)
    with pytest.raises(MissingExtraError, match=r"^waymo-motion needs 'pip install rotr\[waymo\]'$"):
        registry.load_adapter("waymo-motion")
    found, missing = registry.available_adapters()
    assert [a.name for a in found] == [s for s in SOURCE_TYPES if s != "waymo-motion"]
    assert [m.source for m in missing] == ["waymo-motion"]
    assert "| `waymo-motion` | (not installed: pip install 'rotr[waymo]') |" in registry.sources_markdown()
    for sample in ("nuscenes-mini-scenarionet", "av2-motion"):  # ScenarioNet (WOMD vocabulary too) still reads
        if (shared_data / sample).is_dir():
            assert {si.source_type for si in detect_inputs([shared_data / sample])} == {SAMPLE_SOURCE[sample]}
    womd = sorted((shared_data / "waymo-motion").glob("*tfrecord*"))
    if womd:
        with pytest.raises(MissingExtraError):
            detect_inputs([womd[0]], source_type="waymo-motion")
        with pytest.raises(Exception, match=r"waymo-motion needs 'pip install rotr\[waymo\]'"):
            detect_inputs([womd[0]])  # cannot detect it, and says which source was not looked for

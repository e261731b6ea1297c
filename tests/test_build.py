"""End-to-end builds on the tiny sample world: determinism, validated tables, rebuild stability, bad input."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rotr_data.build import BuildOptions, build
from rotr_data.canonical.io import read_json, read_table
from rotr_data.canonical.store import list_logs, list_maps, read_log, read_map
from rotr_data.config import load_recipe, recipe_from_dict
from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world
from rotr_data.splitting.config import REGISTRY
from rotr_data.splitting.leakage import check_dataset


def tiny_build(out: Path, workers: int, **kw) -> object:  # type: ignore[no-untyped-def]
    return build(BuildOptions([], out, load_recipe("sample_world_tiny"), workers=workers, quiet=True, **kw))


def tree_bytes(root: Path, skip: tuple[str, ...] = ("run.json",)) -> dict[str, bytes]:
    """Every file of a dataset folder except run.json (timings) and the build journal (a task cache)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in skip and ".journal" not in p.relative_to(root).parts}


@pytest.fixture(scope="module")
def tiny_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 40 s logs of the sample city (current layout) and the same in the legacy layout."""
    base = tmp_path_factory.mktemp("raw")
    for legacy in (False, True):
        cfg = SampleWorldConfig(seed=3, duration_s=120, helsinki=False, generated_networks=1,
                                generated_iterations=(25, 25), egos_per_network=3, warmup_s=90,
                                legacy_autoware=legacy)
        generate_sample_world(base / ("legacy" if legacy else "current"), cfg, workers=1, progress=False)
    return base


def test_build_is_byte_identical_for_1_and_2_workers(tmp_path: Path) -> None:
    tiny_build(tmp_path / "w1", 1)
    tiny_build(tmp_path / "w2", 2)
    a, b = tree_bytes(tmp_path / "w1"), tree_bytes(tmp_path / "w2")
    assert a.keys() == b.keys()
    differing = [k for k in a if a[k] != b[k] and not k.endswith(".png")]
    assert differing == []
    assert (tmp_path / "w1" / "run.json").exists()


def test_sample_world_ingests_to_valid_canonical_tables(tmp_path: Path) -> None:
    res = tiny_build(tmp_path / "d", 1)
    root = tmp_path / "d" / "canonical"
    logs, maps = list_logs(root), list_maps(root)
    assert len(logs) == 2 and len(maps) == 1
    vm = read_map(maps[0])
    assert vm.intersections.num_rows >= 10
    assert set(vm.intersections.column("control").to_pylist()) >= {"signalized", "priority"}
    assert vm.meta.projection.kind == "local_xy"
    for lg in logs:
        ld = read_log(lg)
        assert len(ld.tracks) > 1000 and len(ld.ego) > 100 and len(ld.traffic_lights) > 100
        assert ld.meta.map_id == vm.meta.map_id and ld.meta.frame == vm.meta.frame
        assert set(ld.traffic_lights.state) <= {"go", "yield", "stop", "unknown"}
        assert any(len(x) for x in ld.traffic_lights.lane_ids), "signals carry the lanes they control"
    man = read_json(tmp_path / "d" / "manifest.json")
    assert man["stages"]["ingest"]["logs"][0]["licence"].startswith("CC0")
    assert {"events", "split", "stats"} <= set(man["stages"])
    assert all(len(i["sha256"]) == 64 for i in man["inputs"])
    assert check_dataset(tmp_path / "d").ok
    assert res.manifest_path.exists()  # type: ignore[attr-defined]


def test_legacy_and_current_layouts_ingest_identically(tiny_raw: Path, tmp_path: Path) -> None:
    for name in ("current", "legacy"):
        build(BuildOptions([tiny_raw / name / "logs"], tmp_path / name, load_recipe("auto"), workers=1, quiet=True,
                           stages=("ingest",)))
    for lg in list_logs(tmp_path / "current" / "canonical"):
        a = read_table(__import__("rotr_data.canonical.tables", fromlist=["TRACKS"]).TRACKS, lg / "tracks.parquet")
        b_path = tmp_path / "legacy" / "canonical" / "logs" / lg.name / "tracks.parquet"
        b = read_table(__import__("rotr_data.canonical.tables", fromlist=["TRACKS"]).TRACKS, b_path)
        assert a.equals(b)
        ta = read_log(lg).traffic_lights
        tb = read_log(b_path.parent).traffic_lights
        assert list(ta.state) == list(tb.state)


def test_raw_folder_with_attached_and_standalone_map_gives_one_map(tiny_raw: Path, tmp_path: Path) -> None:
    res = build(BuildOptions([tiny_raw / "current"], tmp_path / "o", load_recipe("auto"), workers=1, quiet=True,
                             stages=("ingest",)))
    assert [m["map_id"] for m in res.manifest["stages"]["ingest"]["maps"]] == ["city_gen_s3_000"]


def test_map_override(tiny_raw: Path, tmp_path: Path) -> None:
    osm = tiny_raw / "current" / "maps" / "gen_s3_000.osm"
    renamed = tmp_path / "my_town.osm"
    shutil.copy(osm, renamed)
    res = build(BuildOptions([tiny_raw / "current" / "logs"], tmp_path / "o", load_recipe("auto"), workers=1,
                             quiet=True, map_override=renamed, stages=("ingest",)))
    ing = res.manifest["stages"]["ingest"]
    assert [m["map_id"] for m in ing["maps"]] == ["my_town"]
    assert {lg["map_id"] for lg in ing["logs"]} == {"my_town"}


def test_rebuild_with_an_extra_log_keeps_every_split(tiny_raw: Path, tmp_path: Path) -> None:
    logs = sorted((tiny_raw / "current" / "logs").glob("*.mcap"))
    out = tmp_path / "ds"
    rec = recipe_from_dict({**load_recipe("auto").to_json(), "split": {"tolerance": 0.9}})
    build(BuildOptions(logs[:2], out, rec, workers=1, quiet=True))
    first = read_table(REGISTRY, out / "splits" / "registry.parquet").to_pydict()
    before = dict(zip(first["intersection_id"], first["split"]))
    build(BuildOptions(logs, out, rec, workers=1, quiet=True))
    second = read_table(REGISTRY, out / "splits" / "registry.parquet").to_pydict()
    after = dict(zip(second["intersection_id"], second["split"]))
    assert before and all(after[i] == s for i, s in before.items())
    assert read_json(out / "splits" / "report.json")["reused_registry_entries"] == len(before)


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data.cli", *args], capture_output=True, text=True, timeout=300)


def test_truncated_mcap_fails_unless_allow_partial(tiny_raw: Path, tmp_path: Path) -> None:
    src = sorted((tiny_raw / "current" / "logs").glob("*.mcap"))[0]
    cut = tmp_path / "cut.mcap"
    data = src.read_bytes()
    import struct

    first_chunk, o = None, 8
    while first_chunk is None:  # walk MCAP records (opcode u8, length u64) to the first chunk (0x06)
        op, length = data[o], struct.unpack_from("<Q", data, o + 1)[0]
        first_chunk = o if op == 0x06 else None
        o += 9 + length
    cut.write_bytes(data[: first_chunk + 150_000])  # inside the first (zstd) chunk
    osm = tiny_raw / "current" / "maps" / "gen_s3_000.osm"
    res = run_cli("ingest", "autoware-mcap", str(cut), "--map", str(osm), "--out", str(tmp_path / "a"), "-q")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "cut.mcap" in res.stderr and "offset" in res.stderr and "lost" in res.stderr
    res = run_cli("ingest", "autoware-mcap", str(cut), "--map", str(osm), "--out", str(tmp_path / "b"), "-q",
                  "--allow-partial")
    assert res.returncode == 0, res.stderr
    assert "partial input" in res.stderr
    meta = read_log(list_logs(tmp_path / "b" / "canonical")[0]).meta
    assert meta.partial and meta.partial["byte_offset"] > 0 and meta.partial["messages_recovered"] > 0


def test_av2_events_land_on_their_own_map(shared_data: Path, tmp_path: Path) -> None:
    res = build(BuildOptions([shared_data / "av2-sensor"], tmp_path / "av2", load_recipe("auto"), workers=1,
                             quiet=True))
    ev = read_table(__import__("rotr_data.mining.schema", fromlist=["EVENTS"]).EVENTS,
                    tmp_path / "av2" / "events.parquet").to_pydict()
    assert len(ev["event_id"]) > 0
    for map_id, inter in zip(ev["map_id"], ev["intersection_id"]):
        assert inter.startswith(f"{map_id}/")
    maps = {m["map_id"]: m for m in res.manifest["stages"]["ingest"]["maps"]}  # type: ignore[attr-defined]
    assert set(ev["map_id"]) <= set(maps)
    assert {lg["licence"] for lg in res.manifest["stages"]["ingest"]["logs"]} == {  # type: ignore[attr-defined]
        "CC BY-NC-SA 4.0 (Argoverse 2 terms of use; non-commercial)"}

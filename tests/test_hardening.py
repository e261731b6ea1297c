"""Regression tests of issue 12 (silent wrong results, leakage, permissions, CLI errors).

Each test names the numbered case it covers; each failed on the code before the fix.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import mcapbuild as mb
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from test_shards import tiny_raster

from rotr_data.canonical.io import read_json
from rotr_data.errors import InputError, SchemaError


def town_osm(tiny: Path) -> Path:
    """The sample world's Lanelet2 map (the raw layout names it after the generated network)."""
    return sorted((tiny / "raw").rglob("*.osm"))[0]


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def _copy_dataset(src: Path, dst: Path, *, shards: bool = True) -> Path:
    dst.mkdir(parents=True)
    for name in ("manifest.json", "events.parquet"):
        shutil.copy(src / name, dst / name)
    for name in ("canonical", "splits", "events") + (("shards",) if shards else ()):
        shutil.copytree(src / name, dst / name)
    return dst


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_raster(tmp_path_factory)


# ------------------------------------------------------------------ case 1: scales after --align heading
def test_rasterize_align_heading_recomputes_map_aligned_scales(tiny: Path, tmp_path: Path) -> None:
    d = _copy_dataset(tiny, tmp_path / "d", shards=False)
    before = read_json(d / "manifest.json")["stages"]["normalize"]
    assert before["config"]["align"] == "map"
    res = run_cli("rasterize", str(d), "--align", "heading", "-q", "-j", "1")
    assert res.returncode == 0, res.stderr
    after = read_json(d / "manifest.json")["stages"]["normalize"]
    assert after["config"]["align"] == "heading"
    # Heading-aligned vy (lateral) is much smaller than map-aligned vy: the scales must have changed.
    i_vy = after["channels"].index("target_vy")
    assert after["scales"][i_vy] < 0.8 * before["scales"][i_vy]
    from rotr_data.shards import read_dataset_info

    info = read_dataset_info(d)
    assert info.align == "heading" and np.allclose(info.scales, after["scales"])


def test_dataset_info_refuses_scales_of_another_frame(tiny: Path, tmp_path: Path) -> None:
    from rotr_data.shards import read_dataset_info

    d = tmp_path / "m"
    d.mkdir()
    m = read_json(tiny / "manifest.json")
    m["stages"]["normalize"]["config"]["align"] = "heading"
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(InputError, match=r"another raster frame.*align: 'heading' != 'map'"):
        read_dataset_info(d)


# ------------------------------------------------------------------ case 3: manifest vs working directory
def test_map_source_path_does_not_depend_on_the_working_directory(tiny: Path, tmp_path: Path) -> None:
    osm = tmp_path / "in" / "town.osm"
    osm.parent.mkdir()
    shutil.copy(town_osm(tiny), osm)
    outs = []
    for name in ("a", "b"):
        cwd = tmp_path / f"cwd_{name}"
        cwd.mkdir()
        out = tmp_path / "in" / f"out_{name}"
        res = run_cli("ingest", "lanelet2", str(osm), "--out", str(out), "-q", "-j", "1", cwd=cwd)
        assert res.returncode == 0, res.stderr
        outs.append(out)
    metas = [read_json(next((o / "canonical" / "maps").iterdir()) / "map.json") for o in outs]
    paths = [m["sources"][0]["path"] for m in metas]
    assert paths[0] == paths[1] == str(osm.resolve())  # outside the dataset: the absolute path, which exists
    assert Path(paths[0]).exists()
    ingest = [read_json(o / "manifest.json")["stages"]["ingest"] for o in outs]
    assert ingest[0] == ingest[1]


# ------------------------------------------------------------------ case 4: permissions under umask 022
def test_outputs_are_readable_by_others_under_umask_022(tiny: Path, tmp_path: Path) -> None:
    osm = town_osm(tiny)
    out = tmp_path / "perm"
    script = ("import os, sys; os.umask(0o022); from rotr_data.cli import main; "
              f"sys.argv = ['rotr-data', 'ingest', 'lanelet2', {str(osm)!r}, '--out', {str(out)!r}, '-q', '-j', '1']; "
              "main()")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    files = [p for p in out.rglob("*") if p.is_file()]
    assert len(files) > 5
    modes = {str(p.relative_to(out)): stat.S_IMODE(p.stat().st_mode) for p in files}
    assert all(m == 0o644 for m in modes.values()), modes


def test_atomic_writer_follows_a_strict_umask(tmp_path: Path) -> None:
    from rotr_data.canonical.io import atomic_write_bytes

    for name, umask, mode in (("x.json", 0o077, 0o600), ("y.json", 0o002, 0o664)):
        old = os.umask(umask)
        try:
            atomic_write_bytes(tmp_path / name, b"{}")
        finally:
            os.umask(old)
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == mode


# ------------------------------------------------------------------ case 8: schema mismatch names the column
def test_schema_mismatch_names_the_missing_column(tmp_path: Path) -> None:
    from rotr_data.canonical.io import read_table, write_table
    from rotr_data.splitting.config import REGISTRY

    p = tmp_path / "registry.parquet"
    write_table(REGISTRY, pa.table({"intersection_id": ["m/1"], "split": ["train"]}), p)
    t = pq.read_table(p)
    pq.write_table(t.drop_columns(["split"]).append_column("splitt", t.column("split")).replace_schema_metadata(
        t.schema.metadata), p)
    with pytest.raises(SchemaError) as exc:
        read_table(REGISTRY, p)
    msg = str(exc.value)
    assert "missing column(s) split" in msg and "unexpected column(s) splitt" in msg
    assert "\n" not in msg


# ------------------------------------------------------------------ case 7: strict configs
@pytest.mark.parametrize(("section", "text", "needle"), [
    ("events", "interpolate: 'no'", "events.interpolate: input should be a valid boolean, got 'no'"),
    ("events", "radius_m: true", "events.radius_m: input should be a valid number, got True"),
    ("events", "max_gap_s: -1", "events.max_gap_s: input should be greater than 0, got -1"),
    ("split", "seed: 'abc'", "split.seed: input should be a valid integer, got 'abc'"),
    ("split", 'test_intersections: "m/1"', "split.test_intersections: input should be a valid tuple, got 'm/1'"),
    ("split", "cap: 10.5", "split.cap: input should be a valid integer, got 10.5"),
    ("rasterize", "align: Heading", "rasterize.align: input should be 'map' or 'heading', got 'Heading'"),
    ("rasterize", "zstd_level: 30", "rasterize.zstd_level: input should be less than or equal to 19, got 30"),
    ("ingest", "allow_partial: 'yes'", "ingest.allow_partial: input should be a valid boolean, got 'yes'"),
    ("ingest", "map_origin_lat_lon: [99, 8]", "ingest.map_origin_lat_lon.0: input should be less than or equal"),
    ("ingest", "topics: {objects: 5}", "ingest.topics.objects: input should be a valid string, got 5"),
    ("events", "histroy_s: 1", "events.histroy_s: unknown field (value 1)"),
])
def test_recipe_values_of_the_wrong_type_are_refused(tmp_path: Path, section: str, text: str, needle: str) -> None:
    from rotr_data.config import load_recipe
    from rotr_data.errors import ConfigError

    p = tmp_path / "r.yaml"
    p.write_text(f"recipe_version: 1\nname: r\nlicence: x\n{section}:\n  {text}\n")
    with pytest.raises(ConfigError) as exc:
        load_recipe(p)
    assert str(p) in str(exc.value) and needle in str(exc.value), str(exc.value)


def test_recipe_errors_are_one_line_cli_errors(tmp_path: Path) -> None:
    p = tmp_path / "r.yaml"
    p.write_text("recipe_version: 1\nname: r\nlicence: x\nevents:\n  interpolate: 'no'\n")
    res = run_cli("build", "--recipe", str(p), "--out", str(tmp_path / "o"), str(tmp_path))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "events.interpolate" in lines[0], res.stderr


def test_config_models_are_strict_in_python_too() -> None:
    from rotr_data.errors import ConfigError
    from rotr_data.mining.config import EventsConfig
    from rotr_data.splitting.config import SplitConfig

    assert SplitConfig.from_dict({"test_intersections": ["m/1", "m/2"]}).test_intersections == ("m/1", "m/2")
    assert EventsConfig.from_dict({"radius_m": 30}).radius_m == 30.0  # an int is a valid float
    with pytest.raises(ConfigError, match="interpolate"):
        EventsConfig(interpolate="no")
    with pytest.raises(ConfigError, match=r"repeats \['m/1'\]"):
        SplitConfig(test_intersections=("m/1", "m/1"))


# ------------------------------------------------------------------ case 5: the MCAP scanner
def _mcap_file(tmp_path: Path, name: str = "x.mcap", *, n: int = 30, compression=None) -> Path:
    """An Autoware MCAP of ``n`` frames; with ``compression`` (mcap CompressionType) its messages are
    re-written by the mcap package's writer with that chunk compression (small chunks, CRCs, summary)."""
    from test_autoware_ingest import _frames

    from rotr_data.ros2.mcapio import scan_mcap
    from rotr_data.ros2.writer import AutowareMcapWriter

    p = tmp_path / name
    with AutowareMcapWriter(p, metadata={"log_id": "L", "map_id": "town"}, chunk_size=16 << 10) as w:
        objs, sigs, odo = _frames(n=n)
        for a, b, c in zip(objs, sigs, odo):
            w.write_objects(a)
            w.write_signals(b)
            w.write_odometry(c)
    if compression is None:
        return p
    mb.rewrite(p, scan_mcap(p.read_bytes()), compression=compression, chunk_size=16 << 10, library="test")
    return p


def test_healthy_file_scans_cleanly_with_statistics(tmp_path: Path) -> None:
    from rotr_data.ros2.mcapio import scan_mcap

    scan = scan_mcap(_mcap_file(tmp_path).read_bytes())
    assert scan.truncated_at is None and scan.error == "" and not scan.losses
    per = {}
    for c, _, _ in scan.messages:
        per[c] = per.get(c, 0) + 1
    assert scan.statistics_counts == per and sum(per.values()) == 90


def test_flipped_byte_in_an_uncompressed_chunk_is_caught_by_its_crc(tmp_path: Path) -> None:
    from mcap.writer import CompressionType

    from rotr_data.errors import PartialInputError
    from rotr_data.ros2.mcapio import scan_mcap
    from rotr_data.ros2.reader import read_autoware_mcap

    p = _mcap_file(tmp_path, compression=CompressionType.NONE)
    data = bytearray(p.read_bytes())
    o, _op, ln = next(r for r in mb.records(bytes(data)) if r[1] == 0x06)
    data[o + 9 + ln - 10] ^= 0x40  # inside the last message of the first chunk
    scan = scan_mcap(bytes(data))
    assert scan.losses and "CRC mismatch" in scan.losses[0].reason and scan.losses[0].exact_lost > 0
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(PartialInputError, match="CRC mismatch") as exc:
        read_autoware_mcap(bad)
    part = exc.value.recovered.partial
    # The summary's Statistics record makes the loss exact.
    assert part["lost_is_estimate"] is False and part["lost_is_lower_bound"] is False
    total = sum(1 for _ in scan_mcap(p.read_bytes()).messages)
    assert part["messages_recovered"] + part["messages_lost"] == total


def test_damaged_zstd_chunk_is_a_named_error(tmp_path: Path) -> None:
    from rotr_data.errors import PartialInputError
    from rotr_data.ros2.mcapio import scan_mcap
    from rotr_data.ros2.reader import read_autoware_mcap

    # A chunk that decompresses, without a CRC, into a schema record whose name is not UTF-8.
    junk = mb.rec(0x03, b"\x01\x00" + b"\x04\x00\x00\x00\xff\xfe\xfd\xfc" + mb.s("ros2msg") + b"\x00\x00\x00\x00")
    data = mb.MAGIC + mb.header() + mb.chunk(junk, crc=0) + mb.data_end() + mb.footer() + mb.MAGIC
    scan = scan_mcap(data)
    assert scan.losses and "corrupt record" in scan.losses[0].reason
    p = tmp_path / "junk.mcap"
    p.write_bytes(data)
    with pytest.raises(PartialInputError, match=r"junk\.mcap.*corrupt record"):
        read_autoware_mcap(p)
    res = run_cli("ingest", "autoware-mcap", str(p), "--out", str(tmp_path / "o"), "-q")
    assert res.returncode == 2 and "Traceback" not in res.stderr and "UnicodeDecodeError" not in res.stderr
    assert res.stderr.startswith("error: ") and "junk.mcap" in res.stderr


def test_lz4_chunked_file_is_read_in_full(tmp_path: Path) -> None:
    from mcap.writer import CompressionType

    from rotr_data.ros2.reader import read_autoware_mcap

    p = _mcap_file(tmp_path, compression=CompressionType.LZ4)
    data = p.read_bytes()
    assert b"lz4" in data
    log = read_autoware_mcap(p)
    assert log.partial is None and len(log.objects_index) == 30 and len(log.odometry_index) == 30


@pytest.mark.parametrize("blob", [b"\x89MC", b"", b"hello world, not mcap"])
def test_tiny_or_foreign_file_is_a_named_error(tmp_path: Path, blob: bytes) -> None:
    p = tmp_path / "tiny.mcap"
    p.write_bytes(blob)
    for args in (("ingest", "autoware-mcap", str(p)), ("build", str(p))):
        res = run_cli(*args, "--out", str(tmp_path / "o"), "-q")
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and "tiny.mcap" in lines[0], res.stderr
        assert "not an MCAP file" in lines[0]


def test_cut_file_reports_an_honest_lower_bound(tmp_path: Path) -> None:
    from rotr_data.errors import PartialInputError
    from rotr_data.ros2.reader import read_autoware_mcap

    p = _mcap_file(tmp_path, n=200)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(PartialInputError) as exc:
        read_autoware_mcap(cut)
    part = exc.value.recovered.partial
    true_lost = 600 - part["messages_recovered"]
    assert part["messages_lost"] <= true_lost  # never claims more than was lost ...
    assert part["lost_is_lower_bound"] and part["lost_after_cut"] == "unknown"
    assert f"at least {part['messages_lost']:,} lost" in str(exc.value)  # ... and says it is a lower bound


# ------------------------------------------------------------------ case 9: a cut-off attached map
def test_allow_partial_warns_when_the_attached_map_was_cut_off(tiny: Path, tmp_path: Path) -> None:
    src = sorted((tiny / "raw" / "logs").glob("*.mcap"))[0]
    data = src.read_bytes()
    att = next(o for o, op, _ in mb.records(data) if op == 0x09)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: att + 2000])  # inside the attached map
    res = run_cli("ingest", "autoware-mcap", str(cut), "--allow-partial", "--out", str(tmp_path / "o"), "-q")
    warn = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:") and "cut off" in ln]
    assert warn, res.stderr
    from rotr_data.ros2.mcapio import scan_mcap

    name = next(a[0] for a in scan_mcap(data, decode_chunks=False).attachments if a[0].endswith(".osm"))
    assert name in warn[0] and "--map" in warn[0] and "cut.mcap" in warn[0]
    meta = read_json(next((tmp_path / "o" / "canonical" / "logs").iterdir()) / "log.json")
    assert meta["partial"]["cut_attachment"] == name
    assert meta["partial"]["messages_lost"] == 0  # the messages all precede the map


# ------------------------------------------------------------------ case 2: one place in two map versions
def _events(rows: list[tuple[str, str, str, int]]) -> pa.Table:
    """Events (map_id, local intersection id, split, t0_s) with every other column filled."""
    from rotr_data.mining.schema import EVENTS

    n = len(rows)
    zero = {pa.string(): "", pa.float32(): 0.0, pa.int32(): 0, pa.int64(): 0}
    cols = {f.name: [zero.get(f.type)] * n for f in EVENTS.fields}
    for i, (mid, iid, split, t0) in enumerate(rows):
        for k, v in (("event_id", f"ev{i:04d}"), ("log_id", f"log_{mid}"), ("map_id", mid),
                     ("intersection_id", f"{mid}/{iid}"), ("split", split), ("t0_ns", t0 * 10**9),
                     ("track_id", "t"), ("object_class", "vehicle"), ("distance_m", 1.0), ("speed_mps", 1.0),
                     ("accel_mps2", 0.0), ("maneuver", "straight"), ("n_agents", 0), ("tl_state", ""),
                     ("licence", "x")):
            cols[k][i] = v
    return pa.table({f.name: pa.array(cols[f.name], f.type) for f in EVENTS.fields})


def _two_version_dataset(tmp_path: Path, osm_text: str, names: tuple[str, str], **kw: object) -> tuple[Path, str]:
    from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
    from rotr_data.canonical.io import write_table
    from rotr_data.canonical.store import write_map
    from rotr_data.mining.schema import EVENTS

    d = tmp_path / "ds"
    src = tmp_path / "src"
    src.mkdir(parents=True, exist_ok=True)
    mids = []
    for k, name in enumerate(names):
        p = src / name
        # The second version differs (one more tag), so it is a different file with another map id.
        p.write_text(osm_text if k == 0 else osm_text.replace("</osm>", "<!-- v2 -->\n</osm>"))
        opts = kw.get(f"opts{k}", {})
        vm = ingest_lanelet2(p, map_id=Path(name).stem, **opts)  # type: ignore[arg-type]
        write_map(d / "canonical", vm)
        mids.append(vm.meta.map_id)
    from rotr_data.canonical.store import read_map

    iid = read_map(d / "canonical" / "maps" / mids[0]).intersections.column("intersection_id")[0].as_py()
    write_table(EVENTS, _events([(mids[0], iid, "train", 10), (mids[1], iid, "test", 100)]), d / "events.parquet")
    return d, iid


@pytest.mark.parametrize("variant", ["local_xy_latlon", "local_xy_projector_file", "utm_two_origins",
                                     "local_placeholder_latlon_with_frame_id"])
def test_check_fails_on_one_junction_under_two_map_versions(tiny: Path, tmp_path: Path, variant: str) -> None:
    import re

    text = (town_osm(tiny)).read_text()
    kw: dict[str, object] = {}
    if variant == "local_xy_projector_file":
        # Placeholder lat/lon: only the Autoware projector file beside the maps anchors them.
        text = re.sub(r'lat="[^"]*" lon="[^"]*"', 'lat="49.0" lon="8.4"', text)
        (tmp_path / "src").mkdir()
        (tmp_path / "src" / "map_projector_info.yaml").write_text(
            "projector_type: LocalCartesianUTM\nvertical_datum: WGS84\nmap_origin:\n  latitude: 49.0069\n"
            "  longitude: 8.4037\n  altitude: 0.0\n")
    elif variant == "utm_two_origins":
        text = re.sub(r'\s*<tag k="local_[xy]" v="[^"]*"/>', "", text)
        kw = {"opts0": {"origin": (49.0, 8.4)}, "opts1": {"origin": (49.01, 8.41)}}
    elif variant == "local_placeholder_latlon_with_frame_id":
        text = re.sub(r'lat="[^"]*" lon="[^"]*"', 'lat="0.0" lon="0.0"', text)
        kw = {"opts0": {"frame_id": "karlsruhe_depot"}, "opts1": {"frame_id": "karlsruhe_depot"}}
    d, iid = _two_version_dataset(tmp_path, text, ("town_2023.osm", "town_2024_rev2.osm"), **kw)
    res = run_cli("check", str(d))
    assert res.returncode == 2, res.stdout + res.stderr
    assert f"town_2023/{iid}" in res.stderr and f"town_2024_rev2/{iid}" in res.stderr and "one place" in res.stderr


def test_maps_of_different_places_do_not_unify(tiny: Path, tmp_path: Path) -> None:
    """Placeholder lat/lon and no declared frame: the local frames stay apart (no false leakage)."""
    import re

    text = (town_osm(tiny)).read_text()
    text = re.sub(r'lat="[^"]*" lon="[^"]*"', 'lat="0.0" lon="0.0"', text)
    d, _ = _two_version_dataset(tmp_path, text, ("a.osm", "b.osm"))
    res = run_cli("check", str(d))
    assert res.returncode == 0, res.stderr


def test_adjacent_windows_of_one_log_count_as_overlapping() -> None:
    from rotr_data.splitting.leakage import check_events

    ev = _events([("m", "1", "train", 10), ("m", "2", "test", 17)])
    t0 = pa.array([10 * 10**9, 17_500_000_000], pa.int64())
    ev = ev.set_column(ev.schema.get_field_index("t0_ns"), "t0_ns", t0)
    ev = ev.set_column(ev.schema.get_field_index("log_id"), "log_id", pa.array(["L", "L"]))
    rep = check_events(ev, window_ns=7_500_000_000)  # t0s exactly one window apart: they share a sample
    assert rep.counts["train_heldout_overlapping_pairs"] == 1 and rep.warnings
    rep = check_events(ev, window_ns=7_499_999_999)
    assert rep.counts["train_heldout_overlapping_pairs"] == 0


# ------------------------------------------------------------------ further defects found in review
def test_unknown_state_values_do_not_inflate_the_scales() -> None:
    from rotr_data.stages.normalize import _hist, scales_from_hist

    v = np.ones((100, 7))
    v[:5, 2] = np.nan  # 5 % unknown accelerations
    scales = scales_from_hist(_hist(v))
    assert scales[2] == pytest.approx(1.0, rel=0.02)  # was 1e6: NaN counted in the top bin


def test_check_uses_the_datasets_own_window(tmp_path: Path) -> None:
    from rotr_data.canonical.io import write_json, write_table
    from rotr_data.mining.schema import EVENTS
    from rotr_data.splitting.leakage import check_dataset

    ev = _events([("m", "1", "train", 10), ("m", "2", "test", 18)])
    ev = ev.set_column(ev.schema.get_field_index("log_id"), "log_id", pa.array(["L", "L"]))
    write_table(EVENTS, ev, tmp_path / "events.parquet")
    assert check_dataset(tmp_path).counts["train_heldout_overlapping_pairs"] == 0  # 8 s apart > 7.5 s
    write_json(tmp_path / "manifest.json", {"stages": {"events": {"config": {"history_s": 3.0, "future_s": 6.0,
                                                                             "window_s": 9.0}}}})
    assert check_dataset(tmp_path).counts["train_heldout_overlapping_pairs"] == 1  # 8 s < 9 s windows


@pytest.mark.parametrize("doc", [[], {"schema_version": 1, "projection": {"kind": "utm", "zone": 5}},
                                 {"schema_version": 1, "sources": [{"path": "a"}]}])
def test_malformed_map_json_is_a_schema_error(tmp_path: Path, doc: object) -> None:
    from rotr_data.canonical.store import MapMeta

    with pytest.raises(SchemaError, match=r"map\.json"):
        MapMeta.from_json(doc, source="x/map.json")  # type: ignore[arg-type]


def test_unreadable_table_metadata_is_a_schema_error(tmp_path: Path) -> None:
    from rotr_data.canonical.io import read_table_extra
    from rotr_data.canonical.spec import META_EXTRA

    p = tmp_path / "t.parquet"
    pq.write_table(pa.table({"a": [1]}).replace_schema_metadata({META_EXTRA: b"{not json"}), p)
    with pytest.raises(SchemaError, match="unreadable"):
        read_table_extra(p)


# ------------------------------------------------------------------ crashes the fuzzers found (tests/test_fuzz.py)
def test_mcap_schema_that_is_not_utf8_is_an_input_error(tmp_path: Path) -> None:
    from rotr_data.ros2.reader import read_autoware_mcap

    data = (mb.MAGIC + mb.header() + mb.schema(1, "autoware_perception_msgs/msg/TrackedObjects", "ros2msg", b"\xf3x")
            + mb.channel(1, 1, "/perception/object_recognition/tracking/objects") + mb.data_end() + mb.footer()
            + mb.MAGIC)
    p = tmp_path / "s.mcap"
    p.write_bytes(data)
    with pytest.raises(InputError, match="not UTF-8"):
        read_autoware_mcap(p, require=("objects",))


def test_schema_lacking_a_codec_field_is_an_input_error() -> None:
    from rotr_data.ros2 import autoware as aw

    name, text = aw.layout_schemas(False)["objects"]
    with pytest.raises(InputError, match="lacks the field"):
        aw.make_codec("objects", name, text.replace("Vector3 linear", "Vector3 minear"), source="x.mcap")


@pytest.mark.parametrize(("edit", "needle"), [
    (lambda t: t.replace(' lat="', ' lat="x', 1), "is not a finite number"),
    (lambda t: t.replace("encoding='UTF-8'", "encoding='TTF-8'", 1), "cannot parse OSM XML"),
    (lambda t: t.replace('<nd ref="', '<nd ref="q', 1), "is not an integer"),
    (lambda t: t.replace('v="0.0000"', 'v="inf"', 1), "is not a finite number"),
])
def test_osm_with_malformed_numbers_or_encoding_is_a_named_error(tiny: Path, tmp_path: Path, edit, needle) -> None:
    from rotr_data.adapters.lanelet2_osm import ingest_lanelet2
    from rotr_data.errors import RotrError

    text = (town_osm(tiny)).read_text()
    p = tmp_path / "bad.osm"
    p.write_text(edit(text))
    with pytest.raises(RotrError, match=needle):
        ingest_lanelet2(p)


def test_damaged_unverified_shard_rows_are_input_errors(tiny: Path, tmp_path: Path) -> None:
    from rotr_data.loaders import ShardSet, collate_numpy, densify_numpy
    from rotr_data.shards import read_dataset_info

    d = _copy_dataset(tiny, tmp_path / "d")
    shard = read_dataset_info(d).shards["train"][0].path
    data = bytearray(shard.read_bytes())
    n_bad = 0
    for k in range(40):  # flip bytes all over the file; each read either works or names the shard
        blob = bytearray(data)
        blob[(k * 7919 + 101) % len(blob)] ^= 0xFF
        shard.write_bytes(bytes(blob))
        try:
            ss = ShardSet(d, "train", verify=False)
            for i in range(len(ss)):
                densify_numpy(collate_numpy([ss.sample(i)]))
        except (InputError, SchemaError) as exc:
            assert shard.name in str(exc)
            n_bad += 1
    assert n_bad > 0


@pytest.mark.parametrize("key", ["columns", "shards", "tensor", "scales"])
def test_malformed_manifest_entries_are_input_errors(tiny: Path, tmp_path: Path, key: str) -> None:
    from rotr_data.shards import read_dataset_info

    d = tmp_path / "m"
    d.mkdir()
    m = read_json(tiny / "manifest.json")
    if key == "scales":
        m["stages"]["normalize"]["scales"] = None
    else:
        m["stages"]["rasterize"][key] = None
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(InputError, match=r"manifest\.json"):
        read_dataset_info(d)


def test_recipe_with_an_impossible_unicode_escape_is_a_config_error(tmp_path: Path) -> None:
    """Found by bench/fuzz.py: PyYAML raises ValueError (not YAMLError) for "\\U7fffffff"."""
    from rotr_data.config import load_recipe
    from rotr_data.errors import ConfigError

    p = tmp_path / "r.yaml"
    p.write_text('recipe_version: 1\nname: "\\U7fffffff"\nlicence: x\n')
    with pytest.raises(ConfigError, match="unreadable recipe"):
        load_recipe(p)


def test_layer_codes_beyond_the_palettes_are_input_errors(tiny: Path, tmp_path: Path) -> None:
    """Found by bench/fuzz.py: a road code past the palette raised IndexError in densify_numpy."""
    import pyarrow as pa

    from rotr_data.loaders import ShardSet
    from rotr_data.shards import read_dataset_info

    d = _copy_dataset(tiny, tmp_path / "d")
    info = read_dataset_info(d)
    path = info.shards["train"][0].path
    tab = pa.ipc.open_file(pa.BufferReader(path.read_bytes())).read_all()  # in memory: the file is rewritten
    shape = info.columns["layers"]["shape"]
    raw = pa.decompress(tab["layers"][0].as_py(), int(np.prod(shape)), codec="zstd", asbytes=True)
    layers = np.frombuffer(raw, np.uint8).reshape(shape).copy()
    layers[0, 0, 0] = 200
    bad = pa.compress(layers.tobytes(), codec="zstd", asbytes=True)
    col = tab["layers"].to_pylist()
    col[0] = bad
    tab = tab.set_column(tab.schema.get_field_index("layers"), tab.schema.field("layers"),
                         pa.array(col, tab.schema.field("layers").type))
    tmp = path.with_name("rewritten.arrow")
    with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, tab.schema) as w:
        w.write_table(tab)
    tmp.replace(path)
    with pytest.raises(InputError, match="outside the road palette"):
        ShardSet(d, "train", verify=False).sample(0)


def test_schema_difference_of_a_damaged_schema() -> None:
    """Found by bench/fuzz.py: a column name that is not UTF-8 raised UnicodeDecodeError while reporting."""
    import pyarrow as pa

    from rotr_data.canonical.io import schema_difference

    good = pa.schema([("a", pa.int32())])
    bad = pa.ipc.read_schema(pa.py_buffer(good.serialize().to_pybytes().replace(b"a\x00", b"\xfe\x00", 1)))
    assert "not valid UTF-8" in schema_difference(good, bad)

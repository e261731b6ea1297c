"""The canonical tables: validation on write and read, versioning, quarantine, schema documents."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rotr_data.canonical import (
    EgoPoses,
    LogData,
    LogMeta,
    MapBuilder,
    MapMeta,
    Rejects,
    Tracks,
    TrafficLightStates,
    quarantine_tracks,
    read_log,
    read_map,
    write_log,
    write_map,
)
from rotr_data.canonical.io import read_table, write_table
from rotr_data.canonical.spec import META_VERSION, FieldSpec, TableSpec
from rotr_data.canonical.tables import TRACKS
from rotr_data.errors import InputError, SchemaError
from rotr_data.schema_docs import check_schema_dir

REPO = Path(__file__).resolve().parents[1]


def make_tracks(n: int, *, log_id: str = "log0") -> Tracks:
    t = Tracks.empty()
    cols = {}
    for f in TRACKS.fields:
        dtype = getattr(t, f.name).dtype
        cols[f.name] = np.zeros(n, dtype=dtype)
    tr = Tracks(**cols)
    tr.log_id[:] = log_id
    tr.track_id[:] = np.array([f"t{i % 3}" for i in range(n)], dtype=object)
    tr.timestamp_ns[:] = (np.arange(n) // 3) * 100_000_000
    tr.object_class[:] = "vehicle"
    tr.source_label[:] = "CAR"
    tr.existence_prob[:] = 1.0
    tr.x_m[:] = np.arange(n, dtype=float)
    tr.length_m[:] = 4.5
    tr.width_m[:] = 1.9
    tr.height_m[:] = 1.5
    return tr


def test_tracks_round_trip(tmp_path: Path) -> None:
    tr = make_tracks(9)
    write_table(TRACKS, tr.to_arrow(), tmp_path / "tracks.parquet")
    back = Tracks.from_arrow(read_table(TRACKS, tmp_path / "tracks.parquet"))
    assert len(back) == 9
    np.testing.assert_array_equal(back.x_m, tr.x_m)
    assert list(back.track_id) == list(tr.track_id)
    meta = pq.read_schema(tmp_path / "tracks.parquet").metadata
    assert meta[b"rotr.table"] == b"tracks" and meta[b"rotr.schema_version"] == b"1"
    assert pq.ParquetFile(tmp_path / "tracks.parquet").metadata.row_group(0).column(0).compression == "ZSTD"


def test_write_is_deterministic_and_sorted(tmp_path: Path) -> None:
    tr = make_tracks(12)
    perm = np.random.default_rng(0).permutation(12)
    write_table(TRACKS, tr.to_arrow(), tmp_path / "a.parquet")
    write_table(TRACKS, tr.take(perm).to_arrow(), tmp_path / "b.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_write_rejects_bad_values(tmp_path: Path) -> None:
    tr = make_tracks(3)
    tr.x_m[1] = np.nan
    with pytest.raises(SchemaError, match=r"x_m.*non-finite.*row 1"):
        write_table(TRACKS, tr.to_arrow(), tmp_path / "t.parquet")
    tr = make_tracks(3)
    tr.object_class[2] = "spaceship"
    with pytest.raises(SchemaError, match=r"object_class.*spaceship"):
        write_table(TRACKS, tr.to_arrow(), tmp_path / "t.parquet")
    assert not list(tmp_path.iterdir()), "a failed write leaves no file behind"


def test_missing_column_is_named(tmp_path: Path) -> None:
    table = make_tracks(2).to_arrow().drop(["yaw_rad"])
    with pytest.raises(SchemaError, match="missing columns \\['yaw_rad'\\]"):
        write_table(TRACKS, table, tmp_path / "t.parquet")


def test_read_refuses_other_table_and_newer_version(tmp_path: Path) -> None:
    p = tmp_path / "t.parquet"
    write_table(TRACKS, make_tracks(3).to_arrow(), p)
    from rotr_data.canonical.tables import EGO

    with pytest.raises(SchemaError, match="expected a 'ego' table, found tracks"):
        read_table(EGO, p)
    table = pq.read_table(p)
    meta = dict(table.schema.metadata)
    meta[META_VERSION] = b"99"
    pq.write_table(table.replace_schema_metadata(meta), p)
    with pytest.raises(SchemaError, match=r"version 99, newer than this rotr supports"):
        read_table(TRACKS, p)
    pq.write_table(pa.table({"a": [1]}), p)
    with pytest.raises(SchemaError, match="no rotr table tag"):
        read_table(TRACKS, p)
    p.write_bytes(b"not parquet")
    with pytest.raises(InputError, match="not a readable Parquet file"):
        read_table(TRACKS, p)


def test_old_version_is_migrated_or_refused(tmp_path: Path) -> None:
    v1 = TableSpec("thing", 1, "test", (FieldSpec("a", pa.int64(), "", "a"),))
    write_table(v1, pa.table({"a": [1, 2]}), tmp_path / "t.parquet")

    def add_b(t: pa.Table) -> pa.Table:
        return t.append_column("b", pa.array([0.0] * t.num_rows))

    v2 = TableSpec("thing", 2, "test", (FieldSpec("a", pa.int64(), "", "a"), FieldSpec("b", pa.float64(), "m", "b")),
                   migrations={1: add_b})
    t = read_table(v2, tmp_path / "t.parquet")
    assert t.column_names == ["a", "b"] and t.column("b").to_pylist() == [0.0, 0.0]
    v2_nomig = TableSpec("thing", 2, "test", v2.fields)
    with pytest.raises(SchemaError, match="cannot be migrated"):
        read_table(v2_nomig, tmp_path / "t.parquet")


def test_quarantine_reasons() -> None:
    tr = make_tracks(9)  # tracks t0,t1,t2 at three timestamps
    tr.x_m[0] = np.inf                       # non-finite
    tr.object_class[1] = ""                  # unknown label
    tr.source_label[1] = "ZEPPELIN"
    tr.width_m[2] = 0.0                      # zero-size
    tr.timestamp_ns[3] = tr.timestamp_ns[0]  # t0 duplicate timestamp of row 0? row 0 is rejected already
    tr.timestamp_ns[6] = tr.timestamp_ns[3]  # t0 at row 6 repeats row 3 -> duplicate
    tr.timestamp_ns[7] = -5                  # t1 goes back in time -> out of order
    rej = Rejects("log0")
    clean = quarantine_tracks(tr, rej, source="test")
    reasons = dict(zip(rej.rows["record"], rej.rows["reason"]))
    assert reasons == {
        "row 0": "non_finite", "row 1": "unknown_class_label", "row 2": "zero_size_box",
        "row 6": "duplicate_timestamp_track", "row 7": "out_of_order_timestamp",
    }
    assert len(clean) == 4
    assert rej.counts() == {"duplicate_timestamp_track": 1, "non_finite": 1, "out_of_order_timestamp": 1,
                            "unknown_class_label": 1, "zero_size_box": 1}
    assert "ZEPPELIN" in rej.rows["detail"][rej.rows["record"].index("row 1")]


def test_log_and_map_store_round_trip(tmp_path: Path) -> None:
    tr = make_tracks(6)
    ego = EgoPoses.empty()
    tl = TrafficLightStates(
        log_id=np.array(["log0"], dtype=object), timestamp_ns=np.array([5], dtype=np.int64),
        signal_id=np.array(["100"], dtype=object), lane_ids=np.array([["1", "2"], None], dtype=object)[:1],
        state=np.array(["go"], dtype=object), source_state=np.array(["green/circle/solid_on"], dtype=object),
    )
    rej = Rejects("log0")
    meta = LogMeta(log_id="log0", map_id="m", frame="m/map", source_type="test", licence="CC0", provenance="unit")
    write_log(tmp_path, LogData(meta, tr, ego, tl, rej))
    back = read_log(tmp_path / "logs" / "log0")
    assert len(back.tracks) == 6 and back.meta.row_counts["tracks"] == 6
    assert list(back.traffic_lights.lane_ids[0]) == ["1", "2"]

    mb = MapBuilder("m")
    line = [[0, 0, 0], [10, 0, 0]]
    mb.add_lane("1", centerline=line, left_boundary=[[0, 1.5], [10, 1.5]], right_boundary=[[0, -1.5], [10, -1.5]])
    mb.add_intersection("i1", [[0, 0], [4, 0], [4, 4], [0, 4]], ["1"], control="signalized", derivation="tagged")
    vm = mb.build(MapMeta(map_id="m", frame="m/map", source_type="test", licence="CC0", provenance="unit"))
    write_map(tmp_path, vm)
    vm2 = read_map(tmp_path / "maps" / "m")
    assert vm2.lanes.num_rows == 1
    assert vm2.intersections.column("centroid_x_m")[0].as_py() == pytest.approx(2.0)
    # Missing z becomes NaN (unknown), never a fake 0.
    assert np.isnan(vm2.lanes.column("left_boundary")[0].as_py()[0][2])


def test_schema_documents_are_in_sync() -> None:
    assert check_schema_dir(REPO / "schemas") == [], "run `rotr-data schemas --write schemas/`"

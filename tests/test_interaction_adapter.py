"""INTERACTION adapter: the format-test sample (ROTR_SHARED_DATA) and generated recordings with a crossing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from motionlib import crossing_osm, straight_drive

from rotr_data.adapters.interaction import VEHICLE_COLUMNS, find_map, ingest_interaction, read_track_csv
from rotr_data.build import BuildOptions, build
from rotr_data.canonical.enums import FieldFlag
from rotr_data.canonical.store import polylines_to_numpy, read_log, read_map
from rotr_data.config import load_recipe
from rotr_data.errors import InputError
from rotr_data.stages.ingest import detect_inputs

HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width"


def make_dataset(root: Path, *, scenario: str = "DR_TEST_Crossing", rows: list[str] | None = None,
                 header: str = HEADER, pedestrians: bool = True) -> Path:
    """``root/maps/<scenario>.osm`` (a crossing about (0, 0)) + one recording with a car driving through it."""
    (root / "maps").mkdir(parents=True, exist_ok=True)
    crossing_osm(root / "maps" / f"{scenario}.osm")
    rec = root / "recorded_trackfiles" / scenario
    rec.mkdir(parents=True, exist_ok=True)
    if rows is None:
        t, x, y = straight_drive()
        rows = [f"1,{i + 1},{round(ts * 1000)},car,{xi:.3f},{yi:.3f},8.0,0.0,0.0,4.5,1.9"
                for i, (ts, xi, yi) in enumerate(zip(t, x, y))]
    (rec / "vehicle_tracks_000.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    if pedestrians:
        (rec / "pedestrian_tracks_000.csv").write_text(
            "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy\n"
            + "\n".join(f"1,{i + 1},{(i + 1) * 100},pedestrian/bicycle,5.0,{-10 + 0.1 * i:.2f},0.0,1.0"
                        for i in range(50)) + "\n")
    return root


def test_real_sample_ingests_in_the_maps_projection(shared_data: Path, tmp_path: Path) -> None:
    root = shared_data / "interaction"
    inputs = detect_inputs([root])
    assert [(d.path.name, d.source_type) for d in inputs] == [("vehicle_tracks_000.csv", "interaction")]
    build(BuildOptions([root], tmp_path / "ds", load_recipe("auto"), workers=1, quiet=True, stages=("ingest",)))
    log = read_log(tmp_path / "ds" / "canonical" / "logs" / "interaction_TestScenarioForScripts_000")
    vmap = read_map(tmp_path / "ds" / "canonical" / "maps" / "interaction_TestScenarioForScripts")
    assert len(log.tracks) == 170 and len(log.rejects) == 0
    assert log.meta.frame == vmap.meta.frame and vmap.meta.projection.kind == "utm"
    assert (vmap.meta.projection.origin_lat_deg, vmap.meta.projection.origin_lon_deg) == (0.0, 0.0)
    # UTM about (0, 0): the map spans x 1..101 m, y 1..7 m (README), and the cars drive inside it.
    pts, off = polylines_to_numpy(vmap.drivable_areas.column("polygon"), 2)
    assert 0.5 < pts[:, 0].min() < 1.5 and 100 < pts[:, 0].max() < 102
    da = shapely.union_all([shapely.Polygon(pts[off[i]:off[i + 1]]) for i in range(len(off) - 1)])
    assert shapely.contains_xy(da, log.tracks.x_m, log.tracks.y_m).mean() > 0.95
    # Acceleration is derived wherever the causal fit has three positions (all but ~2 rows per track).
    has_acc = (log.tracks.derived_mask & FieldFlag.ACCELERATION) > 0
    assert np.all(log.tracks.measured_mask & FieldFlag.YAW)
    assert np.array_equal(has_acc, np.isfinite(log.tracks.ax_mps2)) and has_acc.mean() > 0.9
    assert any("psi_rad disagrees" in n for n in log.meta.notes)  # track 2: psi = pi while vx = +10


def test_generated_recording_builds_end_to_end_with_events(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "raw")
    res = build(BuildOptions([root], tmp_path / "ds", load_recipe("auto"), workers=1, quiet=True))
    funnel = json.loads((tmp_path / "ds" / "events" / "funnel.json").read_text())["total"]
    assert funnel["accepted"] == 1 and funnel["not_vehicle"] == 1  # the car; the pedestrian is not a target
    assert sorted((tmp_path / "ds" / "shards").rglob("*.arrow"))
    assert [m["map_id"] for m in res.manifest["stages"]["ingest"]["maps"]] == ["interaction_DR_TEST_Crossing"]
    log = read_log(tmp_path / "ds" / "canonical" / "logs" / "interaction_DR_TEST_Crossing_000")
    ped = log.tracks.track_id == "p1"
    assert ped.sum() == 50 and set(log.tracks.object_class[ped]) == {"pedestrian"}
    assert np.all(log.tracks.derived_mask[ped] & FieldFlag.YAW)
    np.testing.assert_allclose(log.tracks.yaw_rad[ped], np.pi / 2)


def test_missing_map_is_a_named_error(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "raw")
    (root / "maps" / "DR_TEST_Crossing.osm").unlink()
    with pytest.raises(InputError, match=r"no map found \(looked for .*DR_TEST_Crossing\.osm\); pass --map"):
        find_map(root / "recorded_trackfiles" / "DR_TEST_Crossing" / "vehicle_tracks_000.csv")


def test_missing_column_is_a_named_error(tmp_path: Path) -> None:
    root = make_dataset(tmp_path, header=HEADER.replace(",psi_rad", ""),
                        rows=["1,1,100,car,1,2,3,4,4.5,1.9"], pedestrians=False)
    f = root / "recorded_trackfiles" / "DR_TEST_Crossing" / "vehicle_tracks_000.csv"
    with pytest.raises(InputError, match=r"vehicle_tracks_000\.csv: missing column\(s\) \['psi_rad'\]"):
        ingest_interaction(f)


@pytest.mark.parametrize(("cell", "needle"), [
    ("abc", r"data row 3 \(line 5\), column 'x': non-numeric value 'abc', expected a number"),
    ("", r"data row 3 \(line 5\), column 'x': empty cell"),
])
def test_non_numeric_or_empty_cell_names_file_row_and_column(tmp_path: Path, cell: str, needle: str) -> None:
    rows = [f"1,{i + 1},{(i + 1) * 100},car,{cell if i == 3 else i},0,8,0,0,4.5,1.9" for i in range(6)]
    root = make_dataset(tmp_path, rows=rows, pedestrians=False)
    f = root / "recorded_trackfiles" / "DR_TEST_Crossing" / "vehicle_tracks_000.csv"
    with pytest.raises(InputError, match=r"vehicle_tracks_000\.csv: " + needle):
        read_track_csv(f, VEHICLE_COLUMNS)


def test_non_integer_id_is_named(tmp_path: Path) -> None:
    rows = ["1,1,100,car,0,0,8,0,0,4.5,1.9", "1,2,2OO,car,1,0,8,0,0,4.5,1.9"]
    root = make_dataset(tmp_path, rows=rows, pedestrians=False)
    with pytest.raises(InputError, match=r"data row 1 \(line 3\), column 'timestamp_ms': non-numeric value '2OO', "
                                         "expected an integer"):
        ingest_interaction(root / "recorded_trackfiles" / "DR_TEST_Crossing" / "vehicle_tracks_000.csv")


def test_non_finite_values_and_unknown_labels_are_quarantined_and_counted(tmp_path: Path) -> None:
    rows = [f"1,{i + 1},{(i + 1) * 100},car,{'nan' if i == 2 else i},0,8,0,0,4.5,1.9" for i in range(5)]
    rows += ["2,1,100,spaceship,0,5,0,0,0,4,2", "3,1,100,car,0,9,0,0,0,0,2", "1,5,500,car,4,0,8,0,0,4.5,1.9"]
    root = make_dataset(tmp_path, rows=rows, pedestrians=False)
    log = ingest_interaction(root / "recorded_trackfiles" / "DR_TEST_Crossing" / "vehicle_tracks_000.csv")
    assert len(log.tracks) == 4
    assert log.rejects.counts() == {"duplicate_timestamp_track": 1, "non_finite": 1, "unknown_class_label": 1,
                                    "zero_size_box": 1}
    # The fit ran on the surviving rows only (the NaN row would poison the windows after it); the causal
    # fit gives acceleration from a track's third position on.
    ax = np.asarray(log.tracks.ax_mps2)
    assert np.isnan(ax[:2]).all() and np.isfinite(ax[2:]).all()
    assert "vehicle_tracks_000.csv row 2" in log.rejects.rows["record"]


def test_cli_bad_cell_is_one_error_line_exit_2(tmp_path: Path) -> None:
    rows = ["1,1,100,car,0,0,8,0,0,4.5,1.9", "1,2,200,car,x1,0,8,0,0,4.5,1.9"]
    root = make_dataset(tmp_path / "raw", rows=rows, pedestrians=False)
    res = subprocess.run([sys.executable, "-m", "rotr_data.cli", "ingest", "interaction", str(root), "--out",
                          str(tmp_path / "ds"), "-q"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "column 'x'" in lines[0] and "line 3" in lines[0]

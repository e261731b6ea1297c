"""Case 6 of issue 12: predictions that must be refused, one named error per defect; strict metrics.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rotr_model import predictions as P

EVENTS = ["e0", "e1", "e2"]
F = 5


def table(n_events: int = 3, k: int = 2, **cols: object) -> pa.Table:
    """A valid predictions table: k modes (probs 0.7/0.3 or 1), F steps, for the first n_events."""
    probs = [0.7, 0.3] if k == 2 else [1.0]
    rows = {c: [] for c in ("event_id", "mode", "prob", "step", "x", "y")}
    for e in EVENTS[:n_events]:
        for m in range(k):
            for s in range(1, F + 1):
                rows["event_id"].append(e)
                rows["mode"].append(m)
                rows["prob"].append(probs[m])
                rows["step"].append(s)
                rows["x"].append(float(s + m))
                rows["y"].append(0.5 * s)
    t = pa.table({"event_id": pa.array(rows["event_id"]), "mode": pa.array(rows["mode"], pa.int32()),
                  "prob": pa.array(rows["prob"], pa.float32()), "step": pa.array(rows["step"], pa.int32()),
                  "x": pa.array(rows["x"]), "y": pa.array(rows["y"])})
    return t


def read(t: pa.Table, tmp_path: Path) -> pa.Table:
    p = tmp_path / "p.parquet"
    pq.write_table(t, p)
    return P.read_predictions(p)


def with_value(t: pa.Table, col: str, row: int, value: object) -> pa.Table:
    vals = t.column(col).to_pylist()
    vals[row] = value
    return t.set_column(t.schema.get_field_index(col), col, pa.array(vals, t.schema.field(col).type))


def validate(t: pa.Table, tmp_path: Path, **kw: object) -> dict:
    return P.validate_predictions(read(t, tmp_path), EVENTS, F, source="p.parquet", **kw)


def test_valid_table_round_trips(tmp_path: Path) -> None:
    out = validate(table(), tmp_path)
    assert out["pred"].shape == (3, 2, F, 2) and out["present"].all()
    np.testing.assert_allclose(out["prob"], [[0.7, 0.3]] * 3, rtol=1e-6)
    assert out["counts"] == {"duplicate_rows": 0, "events_without_predictions": 0}


def test_negative_probability(tmp_path: Path) -> None:
    t = table()
    probs = t.column("prob").to_pylist()
    probs = [(-0.3 if p < 0.5 else 1.3) for p in probs]  # sums to 1 per event, but negative
    t = t.set_column(2, "prob", pa.array(probs, pa.float32()))
    with pytest.raises(P.NegativeProbabilityError, match=r"p\.parquet: row 5 .*negative probability"):
        validate(t, tmp_path)


def test_conflicting_duplicate_rows(tmp_path: Path) -> None:
    t = table()
    dup = t.slice(0, 1)
    dup = with_value(dup, "x", 0, 99.0)
    with pytest.raises(P.ConflictingDuplicateError, match=r"rows 0 and 30 .*event 'e0', mode 0, step 1"):
        validate(pa.concat_tables([t, dup]), tmp_path)
    # An identical duplicate is tolerated and counted.
    out = validate(pa.concat_tables([t, t.slice(0, 1)]), tmp_path)
    assert out["counts"]["duplicate_rows"] == 1


def test_per_step_probabilities_disagree_within_a_mode(tmp_path: Path) -> None:
    t = with_value(table(), "prob", 3, 0.5)
    with pytest.raises(P.ModeProbabilityMismatchError, match="event 'e0' mode 0: its steps give different"):
        validate(t, tmp_path)


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_coordinates(tmp_path: Path, value: float) -> None:
    with pytest.raises(P.NonFiniteCoordinateError, match="row 7"):
        validate(with_value(table(), "y", 7, value), tmp_path)


def test_missing_events_need_allow_missing(tmp_path: Path) -> None:
    t = table(n_events=2)
    with pytest.raises(P.MissingEventsError, match=r"1 of 3 events .* e\.g\. 'e2'; pass --allow-missing"):
        validate(t, tmp_path)
    out = validate(t, tmp_path, allow_missing=True)
    assert out["present"].tolist() == [True, True, False] and out["counts"]["events_without_predictions"] == 1


@pytest.mark.parametrize(("col", "row", "value", "err"), [
    ("prob", 0, float("nan"), P.InvalidProbabilityError),
    ("step", 0, 9, P.IndexRangeError),
    ("mode", 0, 10_000_000, P.IndexRangeError),
    ("event_id", 0, "zz", P.UnknownEventError),
    ("event_id", 0, None, P.NullValueError),
])
def test_other_defect_classes(tmp_path: Path, col: str, row: int, value: object, err: type) -> None:
    with pytest.raises(err):
        validate(with_value(table(), col, row, value), tmp_path)


def test_probabilities_must_sum_to_one_and_modes_be_complete(tmp_path: Path) -> None:
    t = table()
    probs = [p * 0.5 for p in t.column("prob").to_pylist()]
    with pytest.raises(P.ProbabilitySumError, match=r"sum to probability 0\.5"):
        validate(t.set_column(2, "prob", pa.array(probs, pa.float32())), tmp_path)
    with pytest.raises(P.IncompleteModeError, match="has 4 of 5 steps"):
        validate(t.slice(1), tmp_path)


def test_bad_covariances(tmp_path: Path) -> None:
    t = table()
    n = t.num_rows
    t = t.append_column("sigma_x", pa.array(np.full(n, 1.0), pa.float32()))
    t = t.append_column("sigma_y", pa.array(np.full(n, 1.0), pa.float32()))
    t = t.append_column("rho", pa.array(np.zeros(n), pa.float32()))
    validate(t, tmp_path)
    for col, value in (("sigma_x", -1.0), ("rho", 1.5), ("sigma_y", float("nan"))):
        with pytest.raises(P.InvalidCovarianceError, match="row 2"):
            validate(with_value(t, col, 2, value), tmp_path)


def test_strict_json_replaces_nan_with_null() -> None:
    from rotr_model.evaluate import strict_json

    doc = strict_json({"a": float("nan"), "b": [np.float32(1.5), np.inf], "c": np.int64(3), "d": (1, 2)})
    assert doc == {"a": None, "b": [1.5, None], "c": 3, "d": [1, 2]}
    json.dumps(doc, allow_nan=False)


# ------------------------------------------------------------------------- through the CLI on a dataset
@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_shards import tiny_raster

    return tiny_raster(tmp_path_factory)


def _eval(*args: str) -> object:
    from click.testing import CliRunner

    from rotr_model.cli import cli

    return CliRunner().invoke(cli, ["eval", *args, "--quiet", "--boot", "20"])


def _strict_load(path: Path) -> dict:
    def refuse(name: str) -> None:
        raise AssertionError(f"{path} is not strict JSON: {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_eval_refuses_bad_predictions_and_writes_strict_json(dataset: Path, tmp_path: Path) -> None:
    base = tmp_path / "base"
    r = _eval(str(dataset), "--baseline", "linear", "--out", str(base))
    assert r.exit_code == 0, r.output
    _strict_load(base / "metrics.json")
    good = pq.read_table(base / "predictions.parquet")
    # Negative probability.
    bad = good.set_column(2, "prob", pa.array(np.full(good.num_rows, -1.0), pa.float32()))
    pq.write_table(bad, tmp_path / "neg.parquet")
    r = _eval(str(dataset), "--predictions", str(tmp_path / "neg.parquet"), "--out", str(tmp_path / "o1"))
    assert r.exit_code == 2 and r.output.startswith("error: ") and "negative probability" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    # Conflicting duplicates: the last row would have won before.
    dup = good.slice(0, 1)
    dup = dup.set_column(4, "x", pa.array([dup.column("x")[0].as_py() + 50.0]))
    # Without the map-frame columns, which the changed x would no longer match (a defect of its own).
    pq.write_table(pa.concat_tables([good, dup]).drop_columns(["x_map", "y_map"]), tmp_path / "dup.parquet")
    r = _eval(str(dataset), "--predictions", str(tmp_path / "dup.parquet"), "--out", str(tmp_path / "o2"))
    assert r.exit_code == 2 and "different values" in r.output, r.output
    # Missing events need --allow-missing; then they are counted.
    first = good.column("event_id")[0].as_py()
    keep = pa.array([e != first for e in good.column("event_id").to_pylist()])
    pq.write_table(good.filter(keep), tmp_path / "miss.parquet")
    r = _eval(str(dataset), "--predictions", str(tmp_path / "miss.parquet"), "--out", str(tmp_path / "o3"))
    assert r.exit_code == 2 and "--allow-missing" in r.output, r.output
    r = _eval(str(dataset), "--predictions", str(tmp_path / "miss.parquet"), "--out", str(tmp_path / "o4"),
              "--allow-missing")
    assert r.exit_code == 0, r.output
    assert _strict_load(tmp_path / "o4" / "metrics.json")["extra"]["events_without_predictions"] == 1


def test_undefined_metrics_are_written_as_null(dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rotr_model import evaluate as E
    from rotr_model.data import open_dataset

    monkeypatch.setattr(E, "score", lambda *a, **k: {"metrics": {"nll": {"value": float("nan"), "lo": float("inf")}}})
    E.run_eval(open_dataset(dataset), out_dir=tmp_path / "o", baseline="linear", n_boot=10)
    text = (tmp_path / "o" / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert _strict_load(tmp_path / "o" / "metrics.json")["metrics"]["nll"] == {"value": None, "lo": None}


def test_predictions_with_max_events(dataset: Path, tmp_path: Path) -> None:
    """--max-events N scores the first N events; the file's rows for later events are not an error."""
    base = tmp_path / "base"
    assert _eval(str(dataset), "--baseline", "linear", "--out", str(base)).exit_code == 0
    r = _eval(str(dataset), "--predictions", str(base / "predictions.parquet"), "--out", str(tmp_path / "o"),
              "--max-events", "2")
    assert r.exit_code == 0, r.output
    doc = _strict_load(tmp_path / "o" / "metrics.json")
    assert doc["extra"]["rows_beyond_max_events"] > 0


def test_strings_that_are_not_utf8_are_refused(tmp_path: Path) -> None:
    """Found by bench/fuzz.py: Parquet does not check UTF-8 on read; the validator then crashed."""
    arr = pa.Array.from_buffers(pa.string(), 1, [None, pa.py_buffer(b"\x00\x00\x00\x00\x02\x00\x00\x00"),
                                                 pa.py_buffer(b"\xe5\x00")])
    t = table().slice(0, 1).set_column(0, "event_id", arr)
    pq.write_table(t, tmp_path / "u.parquet")
    with pytest.raises(P.UserError, match="Invalid UTF8"):
        P.read_predictions(tmp_path / "u.parquet")

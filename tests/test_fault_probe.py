"""Faults a user meets (a registry that keeps a split off target, damaged canonical tables, implausible
predictions, a full disk, a garbage checkpoint, a wrong shard digest, a damaged MCAP attachment, usage errors,
Ctrl-C, paths with spaces): each is one ``error:`` (or ``warning:``) line naming the file and the cause."""

from __future__ import annotations

import errno
import json
import re
import shlex
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_shards import tiny_raster

    return tiny_raster(tmp_path_factory)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("raw"))
    return dst


def _run(main: Callable[[list[str]], None], argv: list[str],
         capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """A console entry point ``main`` on ARGV: (exit status, stdout, stderr)."""
    with pytest.raises(SystemExit) as ei:
        main(argv)
        raise SystemExit(0)
    out = capsys.readouterr()
    return int(ei.value.code or 0), out.out, out.err


def _data(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``rotr-data ARGV`` through its console entry point: (exit status, stdout, stderr)."""
    from rotr_data.cli import main

    return _run(main, argv, capsys)


def _model(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``rotr-model ARGV`` through its console entry point: (exit status, stdout, stderr)."""
    from rotr_model.cli import main

    return _run(main, argv, capsys)


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _one_error(err: str) -> str:
    lines = _lines(err)
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


# --------------------------------------------------------------- 5: split fractions held by the registry
@pytest.mark.parametrize("flag, name", [("--test-fraction", "test"), ("--val-fraction", "val")])
def test_split_warns_when_the_registry_holds_the_fraction_off_target(
        tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str, name: str) -> None:
    d = _copy(tiny, tmp_path / "d")
    code, _, err = _data(["split", str(d), flag, "0.5"], capsys)
    assert code == 0, err
    rep = json.loads((d / "splits" / "report.json").read_text())
    reg = d / "splits" / "registry.parquet"
    n_reg = pq.read_table(reg).num_rows
    achieved = rep["events"][name] / sum(rep["events"].values())
    line = next((ln for ln in err.splitlines() if ln.startswith(f"warning: {name} fraction")), None)
    assert line is not None, err
    assert f"{name} fraction {achieved:.3f}" in line
    assert "target 0.500" in line
    assert f"holds {n_reg} intersection(s) already assigned" in line
    fresh = line.split("delete the registry and rerun: ", 1)[1]
    assert fresh.startswith(f"rm {shlex.quote(str(reg))} && rotr-data split {shlex.quote(str(d))} ")
    assert f"{flag} 0.5" in fresh
    # The command given does start afresh: the fraction then comes close to what was asked for.
    reg.unlink()
    args = shlex.split(fresh.split(" && ", 1)[1])[1:]
    code, _, err = _data(args, capsys)
    assert code == 0, err
    assert not [ln for ln in err.splitlines() if ln.startswith(f"warning: {name} fraction") and "registry" in ln]


# --------------------------------------------------------------- 6: journaled tasks and damaged tables
def _garble_first_track_table(d: Path, seed: int) -> Path:
    """Overwrite the first canonical log's ``tracks.parquet`` with random bytes; returns its path."""
    bad = sorted((d / "canonical" / "logs").iterdir())[0] / "tracks.parquet"
    bad.write_bytes(np.random.default_rng(seed).bytes(3000))
    return bad


def _refused_as_changed(argv: list[str], bad: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``rotr-data ARGV`` exits 2 with one error line naming ``bad`` as differing from what was recorded."""
    code, _, err = _data(argv, capsys)
    line = _one_error(err)
    assert code == 2 and str(bad) in line and "differ" in line, err


def test_events_refuses_a_damaged_canonical_table(tiny: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    d = _copy(tiny, tmp_path / "d")
    bad = _garble_first_track_table(d, seed=0)
    _refused_as_changed(["events", str(d)], bad, capsys)


def test_split_refuses_events_mined_from_a_since_damaged_track_table(tiny: Path, tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    d = _copy(tiny, tmp_path / "d")
    assert _data(["split", str(d)], capsys)[0] == 0  # records the verified inputs (the fast path below)
    bad = _garble_first_track_table(d, seed=1)
    _refused_as_changed(["split", str(d)], bad, capsys)


def test_split_refuses_a_damaged_map_table(tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _copy(tiny, tmp_path / "d")
    bad = sorted((d / "canonical" / "maps").iterdir())[0] / "intersections.parquet"
    t = pq.read_table(bad)
    pq.write_table(t.slice(0, max(t.num_rows - 1, 0)), bad)  # a valid Parquet file, other bytes
    _refused_as_changed(["split", str(d)], bad, capsys)


def test_split_refuses_a_damaged_events_table(tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = _copy(tiny, tmp_path / "d")
    bad = sorted((d / "events").glob("*.parquet"))[0]
    t = pq.read_table(bad)
    pq.write_table(t.slice(0, t.num_rows - 1), bad)
    code, _, err = _data(["split", str(d)], capsys)
    assert code == 2 and str(bad) in _one_error(err), err


# --------------------------------------------------------------- 8: implausible predictions
def _baseline_predictions(tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> pa.Table:
    code, _, err = _model(["eval", str(tiny), "--baseline", "linear", "--out", str(tmp_path / "base"), "--quiet",
                           "--boot", "10"], capsys)
    assert code == 0, err
    return pq.read_table(tmp_path / "base" / "predictions.parquet")


def _set(t: pa.Table, col: str, row: int, value: float) -> pa.Table:
    v = t.column(col).to_numpy().copy()
    v[row] = value
    return t.set_column(t.schema.get_field_index(col), col, pa.array(v))


@pytest.mark.parametrize("col, value, cause", [("x", 1e300, "beyond MAX_DISTANCE_FROM_T0_M"),
                                               ("y", 1500.0, "beyond MAX_DISTANCE_FROM_T0_M"),
                                               ("x", float("inf"), "not finite"),
                                               ("x_map", None, "map_from_raster")])
def test_eval_refuses_implausible_predictions(tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              col: str, value: float | None, cause: str) -> None:
    good = _baseline_predictions(tiny, tmp_path, capsys)
    row = 3
    if value is None:  # x_map 5 m off x mapped by the event's transform
        value = float(good.column("x_map")[row].as_py()) + 5.0
    bad = _set(good, col, row, value)
    f = tmp_path / "bad.parquet"
    pq.write_table(bad, f)
    code, _, err = _model(["eval", str(tiny), "--predictions", str(f), "--out", str(tmp_path / "o"), "--quiet",
                           "--boot", "10"], capsys)
    line = _one_error(err)
    assert code == 2, err
    assert str(f) in line and f"row {row} " in line and f"column {col} " in line and cause in line, line
    ev = good.column("event_id")[row].as_py()
    assert repr(ev) in line


# --------------------------------------------------------------- 9: full disk during build, then resume
def test_full_disk_during_build_is_one_line_and_a_rerun_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    from rotr_data.canonical import io as cio

    out = tmp_path / "out"
    real = cio.pq.write_table
    hit: list[str] = []

    def full(table: pa.Table, where: object, *a: object, **k: object) -> None:
        # The disk fills up while the events stage writes its second log's table (the first is done).
        if Path(str(where)).parent.name == "events":
            hit.append(str(where))
            if len(hit) > 1:
                raise OSError(errno.ENOSPC, "No space left on device")
        real(table, where, *a, **k)

    monkeypatch.setattr(cio.pq, "write_table", full)
    argv = ["build", "--recipe", "sample_world_tiny", "--out", str(out), "--workers", "1", "--quiet"]
    code, _, err = _data(argv, capsys)
    line = _one_error(err)
    assert code == 2 and len(hit) == 2, err
    assert re.search(rf"{re.escape(str(out / 'events'))}/[^ ]+\.parquet: No space left on device", line), line
    assert "rerun the same command" in line
    assert not list((out / "events").glob(".*.tmp")), "the temporary file is removed"
    # Space freed: the same command finishes, reusing the events task that had finished.
    monkeypatch.setattr(cio.pq, "write_table", real)
    code, _, err = _data(argv, capsys)
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["reused_tasks"]["events"] == 1
    assert (out / "events.parquet").exists()


def test_full_disk_without_a_file_names_the_stage(tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from rotr_data.stages import split as S

    def full(*a: object, **k: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(S, "run_split", full)
    d = _copy(tiny, tmp_path / "d")
    code, _, err = _data(["split", str(d)], capsys)
    line = _one_error(err)
    assert code == 2 and "stage 'split'" in line and "No space left on device" in line, line


def test_shard_writer_names_the_shard_on_a_full_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rotr_data import shards as S

    class Full:
        def __init__(self, *a: object, **k: object) -> None:
            pass

        def write_batch(self, *a: object) -> None:
            raise OSError(errno.ENOSPC, "No space left on device")

    w = S.ShardWriter.__new__(S.ShardWriter)
    w.out_dir, w.split, w.shards = tmp_path / "shards" / "train", "train", []
    w._n_pending, w._pending, w._sliced, w._writer = 1, [object()], False, Full()
    w._rows = {"event_id": []}
    with pytest.raises(OSError) as ei:
        w._flush_batch()
    assert ei.value.errno == errno.ENOSPC and ei.value.filename == str(tmp_path / "shards" / "train" /
                                                                         "train-00000.arrow")


def test_mcap_writer_names_the_log_on_a_full_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The sample world's MCAP writer hits a full disk inside the mcap package, whose bare OSError names no file."""
    import builtins

    from rotr_data.ros2 import writer as W

    real_open = builtins.open

    class Full:
        def __init__(self, fh: object) -> None:
            self._fh = fh

        def write(self, data: bytes) -> int:
            raise OSError(errno.ENOSPC, "No space left on device")

        def __getattr__(self, name: str) -> object:
            return getattr(self._fh, name)

    def full_open(path: object, mode: str = "r", *a: object, **k: object) -> object:
        fh = real_open(path, mode, *a, **k)  # type: ignore[call-overload]
        return Full(fh) if "w" in mode and str(path).endswith(".mcap.tmp") else fh

    monkeypatch.setattr(W, "open", full_open, raising=False)
    log = tmp_path / "drive.mcap"
    with pytest.raises(OSError) as ei:
        w = W.AutowareMcapWriter(log)
        w.attach_map("town.osm", b"<osm/>" * 1000, 0)
        w.close()
    assert ei.value.errno == errno.ENOSPC and ei.value.filename == str(log)


# --------------------------------------------------------------- 9: garbage checkpoint
@pytest.mark.parametrize("content", [b"\x80\x04garbage" + bytes(range(256)) * 4, b"hello", "pickle"])
def test_garbage_checkpoint_is_one_line_without_torch_advice(tiny: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str],
                                                             content: bytes | str) -> None:
    import os
    import pickle

    f = tmp_path / "model.pt"
    f.write_bytes(pickle.dumps(os.system, protocol=4) if content == "pickle" else content)  # type: ignore[arg-type]
    code, _, err = _model(["eval", str(tiny), "--checkpoint", str(f), "--out", str(tmp_path / "o"), "--quiet"],
                          capsys)
    line = _one_error(err)
    assert code == 2 and str(f) in line and "not a rotr checkpoint" in line, err
    for advice in ("weights_only=False", "weights_only` set to `False`", "trusted source", "file an issue"):
        assert advice not in err, err


# --------------------------------------------------------------- 9: wrong manifest digest
def test_shard_checksum_mismatch_shows_full_digests(tiny: Path, tmp_path: Path) -> None:
    from rotr_data.errors import InputError
    from rotr_data.loaders import ShardSet
    from rotr_data.shards import sha256_path

    d = tmp_path / "d"
    d.mkdir()
    shutil.copy(tiny / "manifest.json", d / "manifest.json")
    shutil.copytree(tiny / "shards", d / "shards")
    m = json.loads((d / "manifest.json").read_text())
    ref = m["stages"]["rasterize"]["shards"]["train"][0]
    actual = sha256_path(d / ref["path"])
    wrong = actual[:16] + ("0" if actual[16] != "0" else "1") + actual[17:]  # same 16-hex prefix
    ref["sha256"] = wrong
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(InputError) as ei:
        ShardSet(d, "train").sample(0)
    msg = str(ei.value)
    assert actual in msg and wrong in msg, msg


# --------------------------------------------------------------- 9: damaged MCAP attachment
def test_damaged_mcap_attachment_names_it_and_its_offset(tmp_path: Path) -> None:
    from test_autoware_ingest import _frames, _write

    from rotr_data.adapters.autoware_mcap import ingest_autoware_mcap
    from rotr_data.errors import PartialInputError

    p = _write(tmp_path / "x.mcap", *_frames(n=5))
    data = bytearray(p.read_bytes())
    at = data.index(b"<osm version")
    data[at + 1] ^= 0x20  # inside the attachment's data: its CRC no longer matches
    p.write_bytes(bytes(data))
    with pytest.raises(PartialInputError) as ei:
        ingest_autoware_mcap(p)
    msg = str(ei.value)
    assert "None" not in msg and "town.osm" in msg, msg
    off = int(re.search(r"byte offset (\d+)", msg).group(1))  # type: ignore[union-attr]
    assert data[off] == 0x09 and off < at, msg  # the attachment record's opcode


# --------------------------------------------------------------- 9: click usage errors
@pytest.mark.parametrize("run, argv, words", [
    (_data, ["--bogus"], ["--bogus", "rotr-data --help"]),
    (_data, ["split"], ["DATASET_DIR", "rotr-data split --help"]),
    (_data, ["build", "--out", "x", "--executor", "nope"], ["--executor", "nope"]),
    (_model, ["--bogus"], ["--bogus", "rotr-model --help"]),
    (_model, ["eval"], ["DATASET_DIR", "rotr-model eval --help"]),
    (_model, ["train", ".", "--model", "nope"], ["--model", "nope"]),
])
def test_usage_errors_are_one_line(capsys: pytest.CaptureFixture[str], run: object, argv: list[str],
                                   words: list[str]) -> None:
    code, out, err = run(argv, capsys)  # type: ignore[operator]
    line = _one_error(err)
    assert code == 2 and not out.strip(), (out, err)
    assert "Usage:" not in err
    for w in words:
        assert w in line, line


@pytest.mark.parametrize("run, prog", [(_data, "rotr-data"), (_model, "rotr-model")])
def test_help_still_works(capsys: pytest.CaptureFixture[str], run: object, prog: str) -> None:
    code, out, err = run(["--help"], capsys)  # type: ignore[operator]
    assert code == 0 and out.startswith(f"Usage: {prog}") and not err


# --------------------------------------------------------------- 9: Ctrl-C
def test_ctrl_c_names_the_stage_and_how_to_resume(tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from rotr_data.stages import split as S

    def stop(*a: object, **k: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(S, "run_split", stop)
    d = _copy(tiny, tmp_path / "d")
    code, _, err = _data(["split", str(d)], capsys)
    line = _one_error(err)
    assert code == 130 and "stage 'split'" in line and "rerun the same command to resume" in line, line


def test_ctrl_c_in_training_says_resume(tiny: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from rotr_model import train as T

    def stop(*a: object, **k: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(T, "train", stop)
    code, _, err = _model(["train", str(tiny), "--model", "gaussian", "--out", str(tmp_path / "run")], capsys)
    line = _one_error(err)
    assert code == 130 and "rotr-model train" in line and "--resume" in line, line


# --------------------------------------------------------------- 9: next steps with spaces in paths
def test_next_steps_are_shell_quoted(tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rotr_data.cli_pipeline import _print_next_steps

    d = _copy(tiny, tmp_path / "my data")
    stages = json.loads((d / "manifest.json").read_text())["stages"]
    _print_next_steps(d, stages)
    cmds = [ln.split("#", 1)[0].strip() for ln in capsys.readouterr().out.splitlines() if ln.startswith("  ")]
    assert cmds and all(shlex.split(c)[2] == str(d) for c in cmds), cmds


def test_error_hints_are_shell_quoted(tmp_path: Path) -> None:
    from rotr_data.errors import InputError
    from rotr_data.shards import read_dataset_info

    d = tmp_path / "my data"
    d.mkdir()
    (d / "manifest.json").write_text(json.dumps({"stages": {}}))
    with pytest.raises(InputError) as ei:
        read_dataset_info(d)
    hint = re.search(r"`([^`]+)`", str(ei.value)).group(1)  # type: ignore[union-attr]
    assert shlex.split(hint)[-1] == str(d), hint

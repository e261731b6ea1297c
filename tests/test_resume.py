"""Builds that resume and grow: ``kill -9`` at several points, then the same command finishes the remaining
partitions without redoing completed ones, byte-identical to a clean build (after the split stage: every data
file identical, the split report counting the registry it reused); adding a log reruns only its tasks."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_build import tree_bytes

from rotr_data.canonical.io import read_json
from rotr_data.sampleworld.generate import SampleWorldConfig, generate_sample_world

RAW = dict(seed=0, duration_s=120.0, helsinki=False, generated_networks=1, generated_iterations=(25, 25),
           egos_per_network=6, warmup_s=60.0)


@pytest.fixture(scope="module")
def raw_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("raw")
    generate_sample_world(out, SampleWorldConfig(**RAW), workers=1, progress=False)
    return sorted((out / "logs").glob("*.mcap"))


def _cmd(logs: list[Path], out: Path) -> list[str]:
    return [sys.executable, "-m", "rotr_data", "build", *map(str, logs), "--out", str(out), "-q", "-j", "1",
            "--val-fraction", "0.2"]


def _build(logs: list[Path], out: Path) -> dict:  # type: ignore[type-arg]
    res = subprocess.run(_cmd(logs, out), capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    return read_json(out / "run.json")


@pytest.fixture(scope="module")
def clean(raw_logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("clean") / "ds"
    run = _build(raw_logs, out)
    assert run["reused_tasks"]["ingest"] == {"map_tasks": 0, "log_tasks": 0}
    return out


def _kill_when(logs: list[Path], out: Path, stage: str, n: int) -> int:
    """Start the build and kill -9 its whole process group once ``n`` tasks of ``stage`` are journaled;
    returns how many were journaled at the kill (or -1 if the build finished first)."""
    proc = subprocess.Popen(_cmd(logs, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    folder = out / ".journal" / stage
    t_end = time.time() + 600
    try:
        while time.time() < t_end:
            done = len(list(folder.glob("*.json"))) if folder.is_dir() else 0
            if done >= n:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                # Counted again after the kill: the build may have moved on between the look and the kill.
                return len(list(folder.glob("*.json"))) if folder.is_dir() else 0
            if proc.poll() is not None:
                return -1
            time.sleep(0.005)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    raise AssertionError("build did not reach the kill point")


@pytest.mark.parametrize("stage, n", [("ingest-logs", 1), ("ingest-logs", 4), ("events", 3), ("normalize", 1),
                                      ("rasterize", 2), ("stages", 4)])
def test_kill_9_then_rerun_finishes_the_rest_byte_identically(raw_logs: list[Path], clean: Path, tmp_path: Path,
                                                             stage: str, n: int) -> None:
    out = tmp_path / "ds"
    done = _kill_when(raw_logs, out, stage, n)
    assert done != -1, "the build finished before the kill point"
    # Rasterize parts are spent (deleted) once merged, so that count may have moved on; "stages" counts the
    # stage records (events, split, normalize, rasterize: the kill lands in stats).
    assert stage == "rasterize" or done >= n
    assert not (out / "run.json").exists()
    run = _build(raw_logs, out)
    reused = run["reused_tasks"]
    if stage == "ingest-logs":
        assert reused["ingest"]["log_tasks"] >= done
        assert reused["ingest"]["map_tasks"] == 1
    elif stage == "events":
        assert reused["ingest"]["log_tasks"] == len(raw_logs)
        assert reused["events"] >= done
    else:
        # Stages that had finished are not run again (fingerprint and written files unchanged): their
        # journaled entries are recorded as they were, the split report included.
        assert reused["events"] == reused["split"] == "stage"
        if stage == "normalize":  # the kill may land after the last normalize task (few train logs)
            assert reused["normalize"] == "stage" or reused["normalize"] >= done
        elif stage == "rasterize":
            assert reused["normalize"] == "stage"
            assert reused["rasterize"] == "stage" or reused["rasterize"] >= done
        else:
            assert reused["normalize"] == reused["rasterize"] == "stage"
    assert tree_bytes(out) == tree_bytes(clean)


def test_adding_a_log_reruns_only_its_tasks(raw_logs: list[Path], clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    first = raw_logs[:-1]
    _build(first, out)
    run = _build(raw_logs, out)
    assert run["reused_tasks"]["ingest"] == {"map_tasks": 1, "log_tasks": len(first)}
    assert run["reused_tasks"]["events"] == len(first)
    # The grown dataset holds every log; its split keeps the first build's intersections where they were.
    man = read_json(out / "manifest.json")
    assert len(man["stages"]["ingest"]["logs"]) == len(raw_logs)


def test_a_damaged_journal_entry_is_a_cache_miss(raw_logs: list[Path], clean: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    shutil.copytree(clean, out)
    entries = sorted((out / ".journal" / "ingest-logs").glob("*.json"))
    entries[0].write_text("{not json")
    # An output changed behind the journal's back: that task reruns too.
    events = sorted((out / "events").glob("*.parquet"))
    events[0].write_bytes(events[0].read_bytes() + b"x")
    run = _build(raw_logs, out)
    assert run["reused_tasks"]["ingest"]["log_tasks"] == len(raw_logs) - 1
    assert run["reused_tasks"]["events"] <= len(raw_logs) - 1
    assert run["reused_tasks"]["split"] == "stage"  # the rewritten events file has the bytes the entry lists
    # A rebuild of the undamaged folder re-runs no stage, and both give the clean build's bytes.
    ref = tmp_path / "ref"
    shutil.copytree(clean, ref)
    again = _build(raw_logs, ref)["reused_tasks"]
    assert again["ingest"]["log_tasks"] == len(raw_logs)
    assert all(again[s] == "stage" for s in ("events", "split", "normalize", "rasterize", "stats")), again
    assert tree_bytes(out) == tree_bytes(ref) == tree_bytes(clean)

"""The output folder lock: a second run into a held folder fails at once naming the holder; stale locks
of killed processes never block."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rotr_data.cli import main
from rotr_data.lock import LOCK_NAME, FolderLockedError, acquire, is_locked, output_lock, read_holder, release

HOLD = """
import sys, time
from rotr_data.lock import acquire
acquire(sys.argv[1], command="test holder")
print("locked", flush=True)
time.sleep(120)
"""


def _holder(folder: Path) -> subprocess.Popen[str]:
    """A process that takes the folder's lock and sleeps."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def _kill(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


def _wait_for_record(lock: Path, timeout_s: float = 120.0) -> dict[str, object]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rec = read_holder(lock, wait_s=0)
        if rec:
            return rec
        time.sleep(0.1)
    raise AssertionError(f"{lock}: no holder record after {timeout_s} s")


def test_second_build_fails_at_once_naming_the_running_build(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "rotr_data", "build", "--recipe", "sample_world_tiny", "--out", str(out), "--quiet"]
    first = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        rec = _wait_for_record(out / LOCK_NAME)
        assert rec["pid"] == first.pid and "build" in str(rec["command"])
        t0 = time.monotonic()
        second = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
        took_s = time.monotonic() - t0
        assert first.poll() is None, "the first build must still be running for this test to mean anything"
    finally:
        _kill(first)
    assert second.returncode == 2
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in second.stderr
    assert f"pid {first.pid}" in lines[0] and "in use by another rotr-data run" in lines[0]
    assert "started " in lines[0] and "--recipe sample_world_tiny" in lines[0] and str(out) in lines[0]
    print(f"second build refused after {took_s:.2f} s")  # for the log; no timing assertion
    # The first build was killed: its lock died with it, and a new run takes the folder.
    assert not is_locked(out)
    with output_lock(out, command="after the kill"):
        assert read_holder(out / LOCK_NAME)["pid"] == os.getpid()


def test_stale_lock_file_of_a_killed_process_does_not_block(tmp_path: Path) -> None:
    proc = _holder(tmp_path)
    assert is_locked(tmp_path)
    with pytest.raises(FolderLockedError) as info:
        acquire(tmp_path)
    assert info.value.holder["pid"] == proc.pid and f"pid {proc.pid}" in str(info.value)
    _kill(proc)
    # The dead holder's record is still in the file, but the kernel dropped its lock.
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == proc.pid
    assert not is_locked(tmp_path)
    with output_lock(tmp_path, command="new holder"):
        rec = read_holder(tmp_path / LOCK_NAME)
        assert rec["pid"] == os.getpid() and rec["command"] == "new holder"
    assert (tmp_path / LOCK_NAME).read_text() == ""  # emptied on release: rebuilt folders stay byte-identical


def test_lock_is_reentrant_in_one_process(tmp_path: Path) -> None:
    with output_lock(tmp_path):
        acquire(tmp_path)  # a stage run inside a build
        release(tmp_path)
        assert read_holder(tmp_path / LOCK_NAME)["pid"] == os.getpid()
        # Still held after the inner release: another process cannot take it.
        probe = subprocess.run([sys.executable, "-c", "import sys; from rotr_data.lock import is_locked; "
                                "sys.exit(3 if is_locked(sys.argv[1]) else 0)", str(tmp_path)], timeout=60)
        assert probe.returncode == 3
    assert not is_locked(tmp_path)


@pytest.mark.parametrize("command", [["events"], ["split"], ["stats"], ["normalize"], ["rasterize"],
                                     ["ingest", "lanelet2", "x.osm", "--out"]])
def test_stage_commands_refuse_a_held_folder(tmp_path: Path, command: list[str], capsys) -> None:  # type: ignore[no-untyped-def]
    (tmp_path / "x.osm").write_text("<osm/>")
    proc = _holder(tmp_path)
    try:
        with pytest.raises(SystemExit) as info:
            main([*command, str(tmp_path)])
    finally:
        _kill(proc)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and f"pid {proc.pid}" in err[0] and "test holder" in err[0]

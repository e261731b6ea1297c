"""Shared fixtures. Real public samples are read from ROTR_SHARED_DATA (default ../shared/data)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("ROTR_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    p = shared_data_dir()
    if not p.is_dir():
        pytest.skip(f"real sample data not found at {p} (set ROTR_SHARED_DATA to the shared/data folder)")
    return p


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``sample_world_tiny`` recipe built once per session, shards included; read-only for the tests that
    share it (the Ray Data and Lightning integrations, the examples)."""
    import subprocess
    import sys

    d = tmp_path_factory.mktemp("tiny_world") / "city"
    exe = [sys.executable, "-m", "rotr_data"]
    subprocess.run([*exe, "build", "--recipe", "sample_world_tiny", "--out", str(d), "-j", "2", "-q"], check=True,
                   capture_output=True)
    return d

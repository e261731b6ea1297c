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

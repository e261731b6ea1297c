"""Shared fixtures. Real public samples are read from ROTR_SHARED_DATA (default ../shared/data)."""

from __future__ import annotations

import os
import shutil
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


def tiny_world_copy(tmp_path_factory: pytest.TempPathFactory, name: str) -> Path:
    """A private copy of the session's tiny dataset (``test_shards.tiny_raster``: the tiny recipe built and
    rasterized once per session), for a module that writes into its dataset folder. Copying takes well under a
    second; building another takes most of a minute on a 2-core machine."""
    from test_shards import tiny_raster

    d = tmp_path_factory.mktemp(name) / "ds"
    shutil.copytree(tiny_raster(tmp_path_factory), d, symlinks=True)
    return d


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's tiny dataset (``test_shards.tiny_raster``: the ``sample_world_tiny`` recipe built and
    rasterized once per session); read-only for the tests that share it (the Ray Data and Lightning
    integrations, the examples, the bench smoke runs)."""
    from test_shards import tiny_raster

    return tiny_raster(tmp_path_factory)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]):  # type: ignore[no-untyped-def]
    """A test whose baseline comes from git history (bench/gitref.py) skips, naming why, where the history is
    not there (a tarball without ``.git``, a shallow clone), as tests of the shared data skip without it."""
    outcome = yield
    rep = outcome.get_result()
    exc = call.excinfo
    if exc is not None and rep.failed and type(exc.value).__name__ == "HistoryUnavailableError":
        rep.outcome = "skipped"
        rep.longrepr = (str(item.path), item.location[1] or 0, f"Skipped: baseline not in git history: {exc.value}")

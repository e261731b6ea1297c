"""bench/gitref.py without git history: one-line HistoryUnavailableError, and the tests that need a baseline
skip (tests/conftest.py) instead of failing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import gitref


def test_a_tree_without_history_is_a_one_line_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(gitref, "REPO", tmp_path)  # a folder that is no git repository
    with pytest.raises(gitref.HistoryUnavailableError) as e:
        gitref.tree("64e75fda4063f86982cf27d91861e88b69636432", tmp_path / "out", gitref.PACKAGES)
    assert "\n" not in str(e.value) and "64e75fda4063" in str(e.value)


def test_a_test_needing_history_skips_without_it(tmp_path: Path) -> None:
    (tmp_path / "conftest.py").write_text((Path(__file__).parent / "conftest.py").read_text(encoding="utf-8"))
    (tmp_path / "test_x.py").write_text(
        "class HistoryUnavailableError(ImportError):\n    pass\n\n\n"
        "def test_needs_history():\n    raise HistoryUnavailableError('commit abc not readable from git history')\n\n\n"
        "def test_other_failure():\n    raise ImportError('a real import error')\n")
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", str(tmp_path)],
                         capture_output=True, text=True, cwd=tmp_path)
    assert "1 failed, 1 skipped" in res.stdout, res.stdout
    assert "baseline not in git history: commit abc not readable from git history" in res.stdout

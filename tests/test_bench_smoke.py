"""Every script of bench/ answers ``--help`` and runs its ``--smoke`` mode (seconds, tiny sizes, the same code
path as the full benchmark and its baseline), so a refactor that breaks a benchmark fails here.

The protocol (``bench/smoke.py``): ``python bench/X.py --smoke``, plus ``--data DIR`` when the script has an
option spelled ``--data`` (DIR: the tiny sample world, built once per session) and ``--out PATH`` when it has one
spelled ``--out`` (PATH: fresh, under the test's temporary folder). New scripts are picked up by the glob.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "bench"

EXCLUDED: set[str] = set()  # scripts exempt from --help/--smoke (none; a new entry must say why)


def _is_script(path: Path) -> bool:
    """A bench module is a script when it has an ``if __name__ == "__main__":`` block; the others are helpers
    imported by scripts (bench/smoke.py, bench/baseline_raster.py)."""
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare) and \
                isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__":
            return True
    return False


def _imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.split(".")[0])
    return names


ALL = sorted(p for p in BENCH.glob("*.py") if p.name not in EXCLUDED)
SCRIPTS = [p for p in ALL if _is_script(p)]
HELPERS = [p for p in ALL if not _is_script(p)]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("ROTR_SHARED_DATA", str(REPO.parent / "shared" / "data"))
    env["MPLBACKEND"] = "Agg"
    return env


def _run(args: list[str], timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], cwd=REPO, env=_env(), capture_output=True, text=True,
                          timeout=timeout_s)


def _options(help_text: str) -> set[str]:
    """The option strings of an argparse ``--help`` (every alias), not words of the descriptions."""
    opts: set[str] = set()
    for line in help_text.splitlines():
        m = re.match(r"^  (-\S.*?)(?: {2,}|$)", line)
        if m:
            opts |= {w.split()[0] for w in m.group(1).split(", ") if w.startswith("-")}
    return opts


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_shards import tiny_raster

    return tiny_raster(tmp_path_factory)


def test_discovery() -> None:
    names = {p.name for p in SCRIPTS}
    assert {"bench_raster.py", "bench_events.py", "learn.py"} <= names
    assert "bad_inputs.py" in names
    # Exclusions name existing files only (a stale entry would hide nothing and mislead).
    assert all((BENCH / n).is_file() for n in EXCLUDED)


@pytest.mark.parametrize("helper", HELPERS, ids=lambda p: p.name)
def test_helper_is_imported_by_a_script(helper: Path) -> None:
    """A module without a ``__main__`` block is only exempt as a helper some script imports (so its code runs in
    that script's smoke); a script that lost its ``__main__`` block fails here."""
    users = [p.name for p in SCRIPTS if helper.stem in _imported_modules(p)]
    assert users, f"{helper.name} has no __main__ block and no script of bench/ imports it"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_help(script: Path) -> None:
    res = _run([str(script), "--help"], timeout_s=120)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.startswith("usage:"), res.stdout[:500]
    assert "--smoke" in _options(res.stdout)


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_smoke(script: Path, tiny_world: Path, tmp_path: Path) -> None:
    opts = _options(_run([str(script), "--help"], timeout_s=120).stdout)
    args = [str(script), "--smoke"]
    if "--data" in opts:
        args += ["--data", str(tiny_world)]
    if "--out" in opts:
        args += ["--out", str(tmp_path / "out")]
    res = _run(args, timeout_s=600)
    assert res.returncode == 0, f"{' '.join(args[1:])}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    # A script with nothing to measure on this machine (bench/smoke.py:skipped) is a skip, not a pass.
    skip = next((ln for ln in res.stdout.splitlines() if re.match(r"^smoke: .*; skipped$", ln)), None)
    if skip:
        pytest.skip(skip)
    assert res.stdout.strip(), "a smoke run prints its table"


def test_learn_gpu_profile_code_path_runs_on_cpu(tiny_world: Path, tmp_path: Path) -> None:
    """The ``cuda`` profile of bench/learn.py (batch 64, 30 epochs, the torch grid decoder) runs end to end on a
    CPU at the tiny size, so the GPU run's code path cannot rot on machines without one."""
    import json

    out = tmp_path / "gpu"
    res = _run([str(BENCH / "learn.py"), "--smoke", "--profile", "cuda", "--data", str(tiny_world), "--out",
                str(out), "--only", "gauss_all,grid_all"], timeout_s=600)
    assert res.returncode == 0, res.stderr[-3000:]
    doc = json.loads((out / "learn_results.json").read_text())
    assert (doc["recipe_profile"], doc["device"], doc["dp_backend"], doc["batch_size"]) == ("cuda", "cpu", "torch", 64)
    assert {r["name"] for r in doc["rows"]} >= {"Linear", "Constant velocity"} and len(doc["timings"]) == 2

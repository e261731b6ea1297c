"""The command line: help with examples everywhere, one-line errors with exit status 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import click
import pytest

from rotr_data.cli import cli


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def test_every_command_has_help_with_examples() -> None:
    names = ["", *cli.list_commands(click.Context(cli))]
    for name in names:
        res = run(*([name] if name else []), "--help")
        assert res.returncode == 0, (name, res.stderr)
        assert "Examples:" in res.stdout, f"`rotr-data {name} --help` shows no examples"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["build", "/no/such/input", "--out", "OUT"], "no such file or folder"),
        (["build", "--out", "OUT", "--recipe", "no_such_recipe"], "recipe 'no_such_recipe' not found"),
        (["ingest", "lanelet2", "/no/such.osm", "--out", "OUT"], "no such file or folder"),
        (["ingest", "bogus-type", "x", "--out", "OUT"], "'bogus-type' is not one of"),
        (["sample-world", "OUT", "--duration", "forever"], "--duration: cannot parse 'forever'"),
        (["build", "--out", "OUT", "--workers", "0"], "Invalid value for '--workers'"),
        (["validate", "."], "no canonical logs or maps"),
    ],
)
def test_user_errors_are_one_line_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    res = run(*args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr
    assert "Traceback" not in res.stderr


def test_unreadable_input_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.osm"
    bad.write_text("<osm><node id='1' lat='x'")
    res = run("ingest", "lanelet2", str(bad), "--out", str(tmp_path / "o"), "--quiet")
    assert res.returncode == 2
    assert "broken.osm" in res.stderr and "Traceback" not in res.stderr


def test_verbose_shows_traceback(tmp_path: Path) -> None:
    res = run("--verbose", "build", "/no/such/input", "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "Traceback" in res.stderr and "no such file or folder" in res.stderr


def test_schemas_command_lists_tables() -> None:
    res = run("schemas")
    assert res.returncode == 0 and "tracks.v1" in res.stdout and "manifest.v1" in res.stdout


def test_rotr_data_imports_without_torch() -> None:
    code = (
        "import sys, builtins\n"
        "real = builtins.__import__\n"
        "def guard(name, *a, **k):\n"
        "    if name == 'torch' or name.startswith('torch.'):\n"
        "        raise ImportError('torch blocked')\n"
        "    return real(name, *a, **k)\n"
        "builtins.__import__ = guard\n"
        "import rotr_data.cli, rotr_data.build, rotr_data.canonical, rotr_data.stages.ingest\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr

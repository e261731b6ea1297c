"""Releases: one version source, a changelog entry for it, the schema versions of each release listed."""

from __future__ import annotations

import re
import sys
from pathlib import Path

from click.testing import CliRunner

import rotr_data
import rotr_model

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]


def test_one_version_source() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "rotr_data.__version__"}
    assert rotr_model.__version__ == rotr_data.__version__
    assert re.fullmatch(r"\d+\.\d+\.\d+", rotr_data.__version__)


def test_both_clis_print_the_version() -> None:
    from rotr_data.cli import cli as data_cli
    from rotr_model.cli import cli as model_cli

    for cli, prog in ((data_cli, "rotr-data"), (model_cli, "rotr-model")):
        r = CliRunner().invoke(cli, ["--version"])
        assert r.exit_code == 0 and r.output.strip() == f"{prog}, version {rotr_data.__version__}"


def _changelog() -> str:
    return (REPO / "CHANGELOG.md").read_text(encoding="utf-8")


def test_changelog_leads_with_this_version() -> None:
    versions = re.findall(r"^## \[(\d+\.\d+\.\d+)\]", _changelog(), flags=re.M)
    assert versions and versions[0] == rotr_data.__version__
    key = [tuple(int(x) for x in v.split(".")) for v in versions]
    assert key == sorted(key, reverse=True) and len(set(key)) == len(key)


def test_changelog_lists_the_schema_versions_of_this_release() -> None:
    """The last column of the schema table is this release and matches schemas/ (the newest file per table)."""
    text = _changelog().split("## Schema versions per release", 1)[1]
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in text.splitlines() if ln.startswith("|")]
    header, body = rows[0], rows[2:]
    versions = re.findall(r"^## \[(\d+\.\d+\.\d+)\]", _changelog(), flags=re.M)
    assert header[1:] == versions[::-1]
    newest: dict[str, int] = {}
    for p in (REPO / "schemas").glob("*.v*.json"):
        table, v = re.fullmatch(r"(.+)\.v(\d+)\.json", p.name).groups()  # type: ignore[union-attr]
        newest[table] = max(newest.get(table, 0), int(v))
    assert {r[0]: int(r[-1]) for r in body} == newest

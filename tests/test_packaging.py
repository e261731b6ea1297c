"""Packaging: every Python package ships in the wheel, with the recipes and schema documents."""

from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]


def test_every_package_is_listed_in_pyproject() -> None:
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {
        ".".join(p.parent.relative_to(REPO).parts)
        for root in ("rotr_data", "rotr_model")
        for p in (REPO / root).rglob("__init__.py")
    }
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
    assert cfg["package-dir"] == {"rotr_data.pipelines": "pipelines", "rotr_data.schemas": "schemas"}


def test_readme_holds_the_tested_shard_snippet_and_ci_command() -> None:
    from rotr_data.shards import README_SNIPPET

    readme = (REPO / "README.md").read_text()
    assert "```python\n" + README_SNIPPET + "```" in readme
    lines = readme.splitlines()
    first_cmds = [ln for ln in lines[:10] if ln.startswith("python3 -m venv")]
    assert len(first_cmds) == 2 and "rotr-data build" in first_cmds[0] and "pytest" in first_cmds[1]

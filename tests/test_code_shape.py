"""The code's shape limits (docs/development.md): no module over 500 lines, no function over 80, and
function-local imports only where they keep a heavy or optional dependency out of a module's import.

A module or function may exceed its limit only when it is generated or table code, and says so with a
``# size: <reason>`` comment (a module: in its first five lines; a function: on its ``def`` line). A kept
function-local import carries a trailing ``# local: <which import, and why>`` comment.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rotr_data", "rotr_model")
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
MAX_LOCAL_IMPORTS = 60


def _modules(root: Path = ROOT) -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (root / pkg).rglob("*.py") if not p.name.endswith("_pb2.py"))


def _rel(p: Path, root: Path) -> str:
    return p.relative_to(root).as_posix()


def long_modules(root: Path = ROOT) -> list[str]:
    out = []
    for p in _modules(root):
        lines = p.read_text(encoding="utf-8").splitlines()
        if len(lines) > MAX_MODULE_LINES and not any("# size:" in s for s in lines[:5]):
            out.append(f"{_rel(p, root)}: {len(lines)} lines")
    return out


def _functions(tree: ast.AST) -> list[ast.FunctionDef | ast.AsyncFunctionDef]:
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def long_functions(root: Path = ROOT) -> list[str]:
    out = []
    for p in _modules(root):
        text = p.read_text(encoding="utf-8")
        lines = text.splitlines()
        for f in _functions(ast.parse(text)):
            n = f.end_lineno - f.lineno + 1
            # The def line may wrap: the marker may sit on any line of the signature.
            sig = lines[f.lineno - 1: f.body[0].lineno - 1] or [lines[f.lineno - 1]]
            if n > MAX_FUNCTION_LINES and not any("# size:" in s for s in sig):
                out.append(f"{_rel(p, root)}:{f.lineno} {f.name}: {n} lines")
    return out


def local_imports(root: Path = ROOT) -> tuple[list[str], list[str]]:
    """(every function-local import, those without a ``# local:`` reason)."""
    every, bare = [], []
    for p in _modules(root):
        text = p.read_text(encoding="utf-8")
        lines = text.splitlines()
        seen: set[int] = set()
        for f in _functions(ast.parse(text)):
            for node in ast.walk(f):
                if isinstance(node, (ast.Import, ast.ImportFrom)) and node.lineno not in seen:
                    seen.add(node.lineno)
                    where = f"{_rel(p, root)}:{node.lineno}"
                    every.append(where)
                    span = lines[node.lineno - 1: node.end_lineno]
                    if not any("# local:" in s for s in span):
                        bare.append(where)
    return every, bare


def test_no_module_over_the_limit() -> None:
    assert long_modules() == []


def test_no_function_over_the_limit() -> None:
    assert long_functions() == []


def test_function_local_imports_are_few_and_justified() -> None:
    every, bare = local_imports()
    assert bare == []
    assert len(every) <= MAX_LOCAL_IMPORTS, f"{len(every)} function-local imports (at most {MAX_LOCAL_IMPORTS})"


def test_the_checkers_see_violations(tmp_path: Path) -> None:
    pkg = tmp_path / "rotr_data"
    pkg.mkdir()
    (tmp_path / "rotr_model").mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(85))
    (pkg / "big.py").write_text("\n" * 501 + f"def f():\n{body}\n")
    (pkg / "ok.py").write_text("# size: generated table\n" + "\n" * 501
                               + f"def g():  # size: one table\n{body}\n")
    (pkg / "imp.py").write_text("def h():\n    import json\n    import torch  # local: torch is heavy\n")
    assert long_modules(tmp_path) == [f"rotr_data/big.py: {501 + 86} lines"]
    assert long_functions(tmp_path) == ["rotr_data/big.py:502 f: 86 lines"]
    every, bare = local_imports(tmp_path)
    assert every == ["rotr_data/imp.py:2", "rotr_data/imp.py:3"] and bare == ["rotr_data/imp.py:2"]


@pytest.mark.parametrize("limit", [MAX_MODULE_LINES, MAX_FUNCTION_LINES, MAX_LOCAL_IMPORTS])
def test_limits_are_the_documented_ones(limit: int) -> None:
    text = (ROOT / "docs" / "development.md").read_text(encoding="utf-8")
    assert str(limit) in text

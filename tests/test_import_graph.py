"""The package's modules import each other without cycles (function-level imports included), stage staleness
follows from the declared stage inputs, and the CLI adds its command modules instead of being imported back."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import click
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _graph(package: str) -> dict[str, set[str]]:
    base = ROOT / package
    mods: dict[str, Path] = {}
    for p in base.rglob("*.py"):
        name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
        mods[name.removesuffix(".__init__")] = p
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                graph[m].update(a.name for a in node.names if a.name in mods)
            elif isinstance(node, ast.ImportFrom):
                mod = node.module or ""
                if node.level:
                    parts = pkg.split(".")
                    mod = ".".join(parts[: len(parts) - node.level + 1] + ([mod] if mod else []))
                subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in mods]
                # `from pkg import submodule` imports the submodule; only names that are not modules import
                # the package's own code.
                if len(subs) < len(node.names) and mod in mods:
                    graph[m].add(mod)
                graph[m].update(subs)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.mark.parametrize("package", ["rotr_data", "rotr_model"])
def test_no_import_cycles(package: str) -> None:
    assert _cycles(_graph(package)) == []


def test_the_checker_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_stages_never_import_the_build_module() -> None:
    g = _graph("rotr_data")
    assert not [m for m in g if m.startswith("rotr_data.stages") and "rotr_data.build" in g[m]]
    assert not [m for m in ("rotr_data.cli_raster", "rotr_data.cli_viz") if "rotr_data.cli" in g[m]]


def _foreign_imports(package: str, other: str, root: Path = ROOT) -> dict[str, set[str]]:
    """Per module of ``package``: the modules of package ``other`` it imports, anywhere in it (function-level
    imports included)."""
    out: dict[str, set[str]] = {}
    for p in (root / package).rglob("*.py"):
        name = ".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            mods: list[str] = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                mods = [node.module] + [f"{node.module}.{a.name}" for a in node.names if node.module == other]
            hit = {m for m in mods if m == other or m.startswith(other + ".")}
            if hit:
                out.setdefault(name, set()).update(hit)
    return out


# The one import of rotr_model by rotr_data: the schema documents include the predictions format of
# `rotr-model eval` (defined with the evaluator, imported only when the documents are written).
ALLOWED_MODEL_IMPORTS = {"rotr_data.schema_docs": {"rotr_model", "rotr_model.predictions"}}


def test_the_data_package_never_imports_the_model_package() -> None:
    assert _foreign_imports("rotr_data", "rotr_model") == ALLOWED_MODEL_IMPORTS


def test_the_foreign_import_checker_sees_function_level_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg_a"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "m.py").write_text("def f():\n    from pkg_b.x import y\n    import pkg_b\n")
    assert _foreign_imports("pkg_a", "pkg_b", tmp_path) == {"pkg_a.m": {"pkg_b", "pkg_b.x"}}


def test_staleness_follows_from_declared_inputs() -> None:
    from rotr_data.manifest import ALL_STAGES, STAGE_INPUTS, STALE, stale_after

    assert set(STAGE_INPUTS) == set(ALL_STAGES)
    assert STALE == {
        "ingest": ALL_STAGES,
        "events": ("events", "split", "normalize", "rasterize", "stats"),
        "split": ("split", "normalize", "rasterize", "stats"),
        "normalize": ("normalize", "stats"),
        "rasterize": ("rasterize", "stats"),
        "stats": ("stats",),
    }
    # Every stage reads only stages that run before it.
    for s, ins in STAGE_INPUTS.items():
        assert all(ALL_STAGES.index(i) < ALL_STAGES.index(s) for i in ins)
    from rotr_data.errors import InputError

    with pytest.raises(InputError, match="unknown stage"):
        stale_after("nope")


def test_cli_has_every_command() -> None:
    from rotr_data.cli import COMMANDS, cli

    assert {"build", "ingest", "events", "split", "normalize", "rasterize", "stats", "check", "show",
            "export-mcap", "sample-world", "schemas", "validate", "export-hf"} == set(COMMANDS)
    ctx = click.Context(cli)
    for name in cli.list_commands(ctx):
        cmd = cli.get_command(ctx, name)
        assert cmd is not None and cmd.name == name


def test_cli_start_up_imports_only_the_command_it_runs() -> None:
    """The root group imports a command's module when that command runs: ``--version`` and ``validate``
    import nothing of the build's stack (the start-up every CLI call pays)."""
    code = ("import sys\nfrom rotr_data.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.startswith(('rotr_data', 'pyarrow'))))\n")
    for args, absent in ((["--version"], ["rotr_data.build", "rotr_data.cli_pipeline", "pyarrow"]),
                         (["validate", "/no/such/dir"], ["rotr_data.build", "rotr_data.cli_pipeline"])):
        res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        loaded = set(ast.literal_eval(res.stdout.strip().splitlines()[-1]))
        assert not loaded & set(absent), (args, loaded & set(absent))
    res = subprocess.run([sys.executable, "-c", code, "build", "--help"], capture_output=True, text=True, timeout=60)
    assert "rotr_data.cli_pipeline" in ast.literal_eval(res.stdout.strip().splitlines()[-1])


# The floors of rotr_data, lowest first: a module imports only modules of its own floor or of the floors
# below it (function-level imports included). A module is on the floor of its longest listed prefix.
FLOORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundation", ("rotr_data", "rotr_data.errors", "rotr_data.units", "rotr_data.safepath", "rotr_data.storage",
                    "rotr_data.columnar", "rotr_data.configmodel", "rotr_data.progress", "rotr_data.lock",
                    "rotr_data.executor", "rotr_data.stage_specs",
                    "rotr_data.canonical", "rotr_data.formats", "rotr_data.maps", "rotr_data.ros2",
                    "rotr_data.realism", "rotr_data.geometry")),
    ("domain", ("rotr_data.adapters", "rotr_data.sampleworld", "rotr_data.mining", "rotr_data.splitting",
                "rotr_data.routing", "rotr_data.raster", "rotr_data.reporting", "rotr_data.viz", "rotr_data.shards",
                "rotr_data.shardio", "rotr_data.manifest", "rotr_data.journal",
                "rotr_data.loaders", "rotr_data.torch", "rotr_data.ray", "rotr_data.config")),
    ("stages", ("rotr_data.stages",)),
    ("top", ("rotr_data.build", "rotr_data.hf", "rotr_data.schema_docs", "rotr_data.cli", "rotr_data.cli_hf",
             "rotr_data.cli_options", "rotr_data.cli_paths", "rotr_data.cli_raster", "rotr_data.cli_viz",
             "rotr_data.cli_world", "rotr_data.cli_canonical", "rotr_data.cli_pipeline",
             "rotr_data.__main__")),
)


def _floor(module: str, floors: tuple[tuple[str, tuple[str, ...]], ...] = FLOORS) -> int:
    best = (-1, -1)
    for level, (_, prefixes) in enumerate(floors):
        for p in prefixes:
            if (module == p or module.startswith(p + ".")) and len(p) > best[0]:
                best = (len(p), level)
    if best[1] < 0:
        raise AssertionError(f"{module} is on no floor; add it to FLOORS")
    return best[1]


def _upward_imports(graph: dict[str, set[str]],
                    floors: tuple[tuple[str, tuple[str, ...]], ...] = FLOORS) -> list[tuple[str, str]]:
    """Every (importer, imported) pair whose imported module sits on a higher floor than its importer (every
    module must be on a floor)."""
    floor = {m: _floor(m, floors) for m in graph}
    return sorted((m, d) for m in graph for d in graph[m] if floor[d] > floor[m])


def test_no_import_runs_upward() -> None:
    assert _upward_imports(_graph("rotr_data")) == []


def test_the_layering_checker_finds_an_upward_import() -> None:
    floors = (("low", ("p.a",)), ("high", ("p.b",)))
    graph = {"p.a.x": {"p.b"}, "p.a.y": {"p.a.x"}, "p.b": {"p.a.y"}}
    assert _upward_imports(graph, floors) == [("p.a.x", "p.b")]
    with pytest.raises(AssertionError, match="on no floor"):
        _upward_imports({"q": set()}, floors)


def test_rotr_model_names_a_bad_dataset_folder_before_importing_torch() -> None:
    code = ("import sys\nfrom rotr_model.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules)\n")
    for cmd in (["train", "--model", "gaussian"], ["eval"], ["ablation"]):
        res = subprocess.run([sys.executable, "-c", code, *cmd, "/no/such/dataset", "--out", "/tmp/unused"],
                             capture_output=True, text=True, timeout=60)
        assert "error: /no/such/dataset: no such dataset folder" in res.stderr, (cmd, res.stderr)
        assert res.stdout.strip().splitlines()[-1] == "False", cmd

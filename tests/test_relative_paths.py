"""Every path a user gives works relative to the current directory, for every command of both CLIs.

One tiny sample world is built as the README's first command does it (a subprocess, a relative ``--out``, from a
folder that is not the repository); every command that takes a path then runs from a fresh folder of its own
with relative paths to links or copies of that dataset, and must write its outputs relative to that folder.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import click
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from rotr_data.cli import cli as data_cli
from rotr_data.cli_paths import absolute_paths, recipe_path

REPO = Path(__file__).resolve().parents[1]
TINY_OUT = "data/t"  # as a newcomer types it: relative to the shell's folder


def _env() -> dict[str, str]:
    """The subprocess runs this checkout's code whatever its current folder."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("ROTR_VERBOSE", None)
    return env


@dataclass
class TinyBuild:
    cwd: Path
    proc: subprocess.CompletedProcess[str]

    @property
    def dataset(self) -> Path:
        return self.cwd / TINY_OUT


@pytest.fixture(scope="module")
def tiny_build(tmp_path_factory: pytest.TempPathFactory) -> TinyBuild:
    cwd = tmp_path_factory.mktemp("newcomer")
    proc = subprocess.run([sys.executable, "-m", "rotr_data", "build", "--recipe", "sample_world_tiny", "--out",
                           TINY_OUT, "-q", "-j", "2"], cwd=cwd, env=_env(), capture_output=True, text=True)
    return TinyBuild(cwd, proc)


@pytest.fixture(scope="module")
def dataset(tiny_build: TinyBuild) -> Path:
    if tiny_build.proc.returncode != 0:
        pytest.fail(f"tiny build failed: {tiny_build.proc.stderr}")
    return tiny_build.dataset


def test_sample_world_build_with_a_relative_out_from_another_folder(tiny_build: TinyBuild) -> None:
    assert tiny_build.proc.returncode == 0, tiny_build.proc.stderr
    assert (tiny_build.cwd / TINY_OUT / "manifest.json").is_file()
    assert (tiny_build.cwd / TINY_OUT / "shards" / "train").is_dir()


def _test_event(ds: Path) -> str:
    ev = pq.read_table(ds / "events.parquet", columns=["event_id", "split"]).to_pylist()
    return min(r["event_id"] for r in ev if r["split"] == "test")


def _invoke(which: str, args: list[str]) -> str:
    if which == "model":
        from rotr_model.cli import cli as model_cli

        group = model_cli
    else:
        group = data_cli
    r = CliRunner().invoke(group, args)
    assert r.exit_code == 0, f"{which} {' '.join(args)}:\n{r.output}\n{r.exception!r}"
    return r.output


@dataclass
class ModelRuns:
    """A tiny training run and a baseline evaluation, run once with relative paths and shared by the cases."""

    cwd: Path
    outputs: dict[str, str] = field(default_factory=dict)


@pytest.fixture(scope="module")
def model_runs(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ModelRuns]:
    pytest.importorskip("torch")
    cwd = tmp_path_factory.mktemp("model")
    (cwd / "ds").symlink_to(dataset, target_is_directory=True)
    runs = ModelRuns(cwd)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        runs.outputs["train"] = _invoke("model", [
            "train", "ds", "--model", "gaussian", "--size", "tiny", "--epochs", "1", "--max-batches", "2",
            "--batch-size", "8", "--quiet", "--device", "cpu", "--out", "runs/g"])
        # No --out: the default folder, ./eval-linear, is relative to the current folder.
        runs.outputs["eval-baseline"] = _invoke("model", [
            "eval", "ds", "--baseline", "linear", "--quiet", "--boot", "10", "--device", "cpu"])
    yield runs


@dataclass
class Work:
    """The current folder of one case (not the repository), with relative links or copies of its inputs."""

    cwd: Path
    dataset: Path
    model_runs: Callable[[], ModelRuns]

    def link(self, name: str, target: Path) -> str:
        (self.cwd / name).symlink_to(target, target_is_directory=target.is_dir())
        return name

    def link_dataset(self) -> str:
        return self.link("ds", self.dataset)

    def copy_dataset(self, *remove: str) -> str:
        """A private copy (for commands that write into the dataset) without ``remove`` (outputs to rewrite)."""
        shutil.copytree(self.dataset, self.cwd / "ds", ignore=shutil.ignore_patterns("raw"))
        for rel in remove:
            p = self.cwd / "ds" / rel
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        return "ds"

    def raw_log_and_map(self) -> tuple[str, str]:
        self.link("raw", self.dataset / "raw")
        log = sorted((self.dataset / "raw" / "logs").glob("*.mcap"))[0].name
        map_ = sorted((self.dataset / "raw" / "maps").glob("*.osm"))[0].name
        return f"raw/logs/{log}", f"raw/maps/{map_}"


Commands = list[tuple[str, list[str]]]
"""(``data`` | ``model``, arguments) run in order."""


def _build(w: Work) -> tuple[Commands, list[str]]:
    log, map_ = w.raw_log_and_map()
    shutil.copyfile(REPO / "pipelines" / "auto.yaml", w.cwd / "my_recipe.yaml")
    return ([("data", ["build", log, "--map", map_, "--recipe", "my_recipe.yaml", "--out", "out/b", "-q", "-j", "1"])],
            ["out/b/manifest.json", "out/b/shards/train", "out/b/stats/stats.json"])


def _ingest(w: Work) -> tuple[Commands, list[str]]:
    log, map_ = w.raw_log_and_map()
    return ([("data", ["ingest", "autoware-mcap", log, "--map", map_, "--out", "out/i", "-q", "-j", "1"])],
            ["out/i/manifest.json", "out/i/canonical/logs"])


def _events(w: Work) -> tuple[Commands, list[str]]:
    ds = w.copy_dataset("events/funnel.json")
    return [("data", ["events", ds, "-q", "-j", "1"])], ["ds/events/funnel.json"]


def _split(w: Work) -> tuple[Commands, list[str]]:
    ds = w.copy_dataset("splits/report.json")
    return [("data", ["split", ds])], ["ds/splits/report.json"]


def _check(w: Work) -> tuple[Commands, list[str]]:
    return [("data", ["check", w.link_dataset()])], []


def _normalize(w: Work) -> tuple[Commands, list[str]]:
    ds = w.copy_dataset()
    return [("data", ["normalize", ds, "-q", "-j", "1"])], ["ds/manifest.json"]


def _rasterize(w: Work) -> tuple[Commands, list[str]]:
    ds = w.copy_dataset("shards")
    return [("data", ["rasterize", ds, "-q", "-j", "1"])], ["ds/shards/train", "ds/shards/test"]


def _stats(w: Work) -> tuple[Commands, list[str]]:
    ds = w.copy_dataset("stats", "README.md")
    return [("data", ["stats", ds])], ["ds/stats/stats.json", "ds/stats/report.html", "ds/README.md"]


def _validate(w: Work) -> tuple[Commands, list[str]]:
    return [("data", ["validate", w.link_dataset()])], []


def _show(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    return [("data", ["show", ds, _test_event(w.dataset), "-o", "figs/e.png", "--grid", "g.png"])], ["figs/e.png",
                                                                                                     "g.png"]


def _show_default_out(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    eid = _test_event(w.dataset)
    return [("data", ["show", ds, eid, "--no-grid"])], [f"{eid}.png"]


def _show_predictions(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    preds = w.link("preds.parquet", w.model_runs().cwd / "eval-linear" / "predictions.parquet")
    return ([("data", ["show", ds, _test_event(w.dataset), "-o", "p.png", "--no-grid", "--predictions", preds])],
            ["p.png"])


def _export_mcap(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    return [("data", ["export-mcap", ds, _test_event(w.dataset), "-o", "out/e.mcap"])], ["out/e.mcap"]


def _export_hf(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    return [("data", ["export-hf", ds, "hub/t"])], ["hub/t/README.md", "hub/t/rotr_shard.json",
                                                    "hub/t/data/train-*.parquet"]


def _sample_world(w: Work) -> tuple[Commands, list[str]]:
    w.link("raw", w.dataset / "raw")
    net = sorted((w.dataset / "raw" / "networks").glob("*/*.net.xml"))[0].relative_to(w.dataset)
    shutil.copyfile(REPO / "rotr_data" / "sampleworld" / "data" / "helsinki_center.osm.pbf", w.cwd / "h.osm.pbf")
    return ([("data", ["sample-world", "sw", "--duration", "10s", "--egos", "1", "--net", str(net),
                       "--osm", "h.osm.pbf", "-q", "-j", "1"])],
            ["sw/world.json", "sw/maps", "sw/logs"])


def _schemas(w: Work) -> tuple[Commands, list[str]]:
    return ([("data", ["schemas", "--write", "sch"]), ("data", ["schemas", "--check", "sch"])],
            ["sch/events.v*.json", "sch/manifest.v*.json"])


def _train(w: Work) -> tuple[Commands, list[str]]:
    w.link("m", w.model_runs().cwd)
    return [], ["m/runs/g/best.pt", "m/runs/g/config.json"]


def _eval_baseline(w: Work) -> tuple[Commands, list[str]]:
    w.link("m", w.model_runs().cwd)
    return [], ["m/eval-linear/metrics.json", "m/eval-linear/predictions.parquet"]


def _eval_checkpoint(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    w.link("runs", w.model_runs().cwd / "runs")
    return ([("model", ["eval", ds, "--checkpoint", "runs/g/best.pt", "--out", "ev/ck", "--quiet", "--boot", "10",
                        "--device", "cpu"])],
            ["ev/ck/metrics.json"])


def _eval_predictions(w: Work) -> tuple[Commands, list[str]]:
    ds = w.link_dataset()
    preds = w.link("preds.parquet", w.model_runs().cwd / "eval-linear" / "predictions.parquet")
    return ([("model", ["eval", ds, "--predictions", preds, "--out", "ev/p", "--quiet", "--boot", "10",
                        "--device", "cpu"])],
            ["ev/p/metrics.json"])


def _ablation(w: Work) -> tuple[Commands, list[str]]:
    pytest.importorskip("torch")
    ds = w.link_dataset()
    return ([("model", ["ablation", ds, "--heads", "gaussian", "--size", "tiny", "--epochs", "1", "--max-batches",
                        "1", "--batch-size", "8", "--boot", "10", "--max-events", "4", "--quiet", "--device", "cpu",
                        "--out", "abl"])],
            ["abl/ablation.md", "abl/gaussian-target/best.pt"])


CASES: dict[str, Callable[[Work], tuple[Commands, list[str]]]] = {
    "build": _build, "ingest": _ingest, "events": _events, "split": _split, "check": _check,
    "normalize": _normalize, "rasterize": _rasterize, "stats": _stats, "validate": _validate, "show": _show,
    "show-default-out": _show_default_out, "show-predictions": _show_predictions, "export-mcap": _export_mcap,
    "export-hf": _export_hf,
    "sample-world": _sample_world, "schemas": _schemas, "train": _train, "eval-baseline": _eval_baseline,
    "eval-checkpoint": _eval_checkpoint, "eval-predictions": _eval_predictions, "ablation": _ablation,
}


def _all_commands() -> list[tuple[str, click.Command]]:
    """Every leaf command of both CLIs, as ``"rotr-data build"``; a new command joins the tests by itself."""
    from rotr_model.cli import cli as model_cli  # imports no torch

    out: list[tuple[str, click.Command]] = []

    def walk(group: click.Group, prefix: str) -> None:
        ctx = click.Context(group)
        for name in group.list_commands(ctx):  # the lazy group imports each command's module here
            cmd = group.get_command(ctx, name)
            assert cmd is not None, name
            if isinstance(cmd, click.Group):
                walk(cmd, f"{prefix} {name}")
            else:
                out.append((f"{prefix} {name}", cmd))

    walk(data_cli, "rotr-data")
    walk(model_cli, "rotr-model")
    return out


# Parameter names (split at "_") that say a value is a path even when its click type is a plain string.
_PATH_WORDS = {"dir", "dirs", "path", "paths", "file", "files", "out", "inputs", "override", "recipe", "checkpoint",
               "predictions"}


def _path_params(cmd: click.Command) -> list[click.Parameter]:
    return [p for p in cmd.params
            if p.name and (isinstance(p.type, click.Path) or _PATH_WORDS & set(p.name.split("_")))]


COMMANDS = [(n, c) for n, c in _all_commands() if _path_params(c)]  # (rotr-model info takes no path)


@pytest.mark.parametrize("name,cmd", COMMANDS, ids=[n for n, _ in COMMANDS])
def test_every_path_parameter_is_made_absolute_at_the_cli(name: str, cmd: click.Command, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Each path option or argument of each command has the callback that makes it absolute, so the command's
    body (and every layer below it) never sees a path relative to the current directory."""
    params = _path_params(cmd)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "rel").mkdir()
    (tmp_path / "rel" / "x.yaml").write_text("{}\n", encoding="utf-8")
    ctx = click.Context(cmd)
    for p in params:
        assert p.callback in (absolute_paths, recipe_path), f"{name} {p.name}: no absolute-path callback"
        as_path = isinstance(p.type, click.Path) and p.type.type is Path
        one: str | Path = Path("rel/x.yaml") if as_path else "rel/x.yaml"
        value = (one,) if p.multiple or p.nargs != 1 else one
        got = p.callback(ctx, p, value)
        for v in got if isinstance(got, tuple) else (got,):
            assert type(v) is type(one) and Path(v) == tmp_path / "rel" / "x.yaml", f"{name} {p.name}: {v!r}"


def test_every_command_has_a_relative_path_case() -> None:
    """A new command that takes a path also needs its end-to-end case (CASES keys start with its name)."""
    names = {n.split(" ", 1)[1] for n, cmd in _all_commands() if _path_params(cmd)}
    assert sorted(n for n in names if not any(c == n or c.startswith(f"{n}-") for c in CASES)) == []


@pytest.mark.parametrize("case", list(CASES))
def test_command_with_relative_paths(case: str, dataset: Path, request: pytest.FixtureRequest, tmp_path: Path,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    cwd = tmp_path / "here"
    cwd.mkdir()
    assert REPO not in (cwd, *cwd.parents)
    work = Work(cwd, dataset, lambda: request.getfixturevalue("model_runs"))
    commands, expected = CASES[case](work)
    monkeypatch.chdir(cwd)
    for which, args in commands:
        _invoke(which, args)
    missing = [p for p in expected if not any(cwd.glob(p))]
    assert missing == []


def test_build_refuses_an_out_inside_its_input(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A dataset written inside its input folder would be read back as input by the next build (its
    canonical/map_sources/*.osm), so that the rerun changes the manifest: refused before anything is written."""
    from motionlib import crossing_osm

    (tmp_path / "IN").mkdir()
    crossing_osm(tmp_path / "IN" / "town.osm")
    monkeypatch.chdir(tmp_path)
    runs = [["build", "IN", "--out", out] for out in ("IN/out", "IN", "IN/../IN/deeper/out")]
    runs.append(["ingest", "lanelet2", "IN", "--out", "IN/canon"])
    runs.append(["build", "IN/town.osm", "IN", "--out", str(tmp_path / "IN" / "abs")])
    for args in runs:
        r = subprocess.run([sys.executable, "-m", "rotr_data", *args, "-q", "-j", "1"], env=_env(),
                           capture_output=True, text=True)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, (args, r.stderr)
        assert len(lines) == 1 and lines[0].startswith("error: --out "), r.stderr
        assert "inside the input" in lines[0] or "is the input" in lines[0]
        assert lines[0].endswith("; write the dataset elsewhere")
    assert sorted(p.name for p in (tmp_path / "IN").iterdir()) == ["town.osm"]  # nothing was written


def _grid_net(path: Path) -> None:
    from rotr_data.sampleworld.sumo import run_tool

    run_tool(["netgenerate", "--grid", "--grid.number", "3", "--grid.length", "200", "--no-turnarounds", "-o", path],
             what="grid")


def test_sumo_tools_take_relative_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The library itself (not only the CLI) accepts relative paths: randomTrips runs in its own work folder."""
    from rotr_data.sampleworld.demand import DemandConfig, write_demand
    from rotr_data.sampleworld.sumo import run_tool

    monkeypatch.chdir(tmp_path)
    _grid_net(Path("g.net.xml"))
    other = tmp_path / "elsewhere"
    other.mkdir()
    # A relative Path names the same file when the tool runs in another folder.
    run_tool(["netconvert", "--sumo-net-file", Path("g.net.xml"), "-o", Path("copy.net.xml")], what="g", cwd=other)
    assert (tmp_path / "copy.net.xml").is_file() and not (other / "copy.net.xml").exists()
    files = write_demand(Path("g.net.xml"), Path("demand"), seed=1, lane_km=2.0, duration_s=120.0,
                         config=DemandConfig(start_hour=8.0, bicycle_share=0.1, pedestrians_per_vehicle=0.2))
    assert files and all(f.is_file() for f in files)
    assert (tmp_path / "demand" / "vehicles.rou.xml").is_file()


def test_mixed_sumo_releases_fail_at_import_naming_each_part(tmp_path: Path) -> None:
    """A resolver that mixes SUMO releases (one part newer than the others) is caught when rotr loads SUMO,
    with one error line through the CLI that names every part and its version."""
    fake = ("import importlib.metadata as m\n"
            "real = m.version\n"
            "m.version = lambda n: '1.27.1' if n == 'libsumo' else real(n)\n"
            "from rotr_data.cli import main\n"
            "main(['sample-world', 'sw', '--duration', '10s'])\n")
    r = subprocess.run([sys.executable, "-c", fake], cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert not (tmp_path / "sw").exists()  # refused before anything is written
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("error: SUMO parts from different releases: ")
    from importlib.metadata import version

    for part in ("eclipse-sumo", "sumo-data", "sumolib", "traci"):
        assert f"{part} {version(part)}" in lines[0]
    assert "libsumo 1.27.1" in lines[0]


def test_sumo_version_check(monkeypatch: pytest.MonkeyPatch) -> None:
    from rotr_data.sampleworld import sumo

    same = dict.fromkeys(sumo.SUMO_DISTRIBUTIONS, sumo.SUMO_RELEASE)
    sumo.check_sumo_versions(same)  # one release: fine
    sumo.check_sumo_versions()  # this environment: one release
    fake = {**same, "traci": "1.29.0"}
    monkeypatch.setattr(sumo.importlib_metadata, "version", lambda n: fake[n])
    with pytest.raises(sumo.SumoError, match=r"eclipse-sumo 1\.28\.0, libsumo 1\.28\.0, sumo-data 1\.28\.0, "
                                             r"sumolib 1\.28\.0, traci 1\.29\.0"):
        sumo.check_sumo_versions()


def test_pyproject_pins_every_sumo_part_to_the_checked_release() -> None:
    import tomllib

    from rotr_data.sampleworld.sumo import SUMO_DISTRIBUTIONS, SUMO_RELEASE

    deps = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["dependencies"]
    pins = {d.split("==")[0].strip(): d.split("==")[1].strip() for d in deps if "==" in d}
    assert {n: pins.get(n) for n in SUMO_DISTRIBUTIONS} == dict.fromkeys(SUMO_DISTRIBUTIONS, SUMO_RELEASE)

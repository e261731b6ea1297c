"""Writes never follow a link inside an output folder (rotr_data.safepath), and rotr-model run folders are locked
and never mix two runs (rotr_model.runs).

Each defect test failed on the code before the fix: writes went through ``.journal``/``shards``/``events``/
``canonical`` links and deleted through them, ``rotr-model train`` wrote through an ``epochs.csv`` link, two
trains shared one folder, and ``--out FILE`` was a traceback.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_hardening import _copy_dataset, town_osm
from test_shards import tiny_raster

from rotr_data import safepath
from rotr_data.canonical.io import atomic_write_bytes


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_raster(tmp_path_factory)


def rotr_data_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rotr_data", *args], capture_output=True, text=True, timeout=600,
                          cwd=cwd)


def _one_error_line(stderr: str, *words: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in stderr, stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (to show a link's target was not touched)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _moved_behind_a_link(d: Path, name: str, elsewhere: Path) -> dict[str, bytes]:
    """Move folder ``d/name`` to ``elsewhere`` and leave a link to it in its place; returns the files there."""
    (d / name).rename(elsewhere)
    (d / name).symlink_to(elsewhere)
    return _tree(elsewhere)


def _refused_as_a_link(link: Path, *args: str) -> None:
    """``rotr-data ARGS`` exits 2 with one error line saying ``link`` is a symlink."""
    res = rotr_data_cli(*args)
    assert res.returncode == 2
    _one_error_line(res.stderr, f"{link}: is a symlink")


# ------------------------------------------------------------------ the guard itself
def test_guard_refuses_links_below_the_root_but_not_the_root_itself(tmp_path: Path) -> None:
    real = tmp_path / "real"
    (real / "sub").mkdir(parents=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    (real / "linked").symlink_to(outside)
    root = tmp_path / "root-link"
    root.symlink_to(real)  # the output folder itself may be a link
    assert safepath.check_inside(root / "sub" / "x.json", root) == root / "sub" / "x.json"
    with pytest.raises(safepath.LinkError, match="linked: is a symlink"):
        safepath.check_inside(root / "linked" / "x.json", root)
    with pytest.raises(safepath.LinkError, match="outside the output folder"):
        safepath.check_inside(root / "sub" / ".." / ".." / "x.json", root)
    with pytest.raises(safepath.LinkError, match="is a symlink"):
        safepath.check_tree(root)  # the walk finds the link below the root
    with pytest.raises(safepath.LinkError):
        safepath.remove_tree(root / "linked", root)
    assert outside.is_dir()


def test_atomic_writer_refuses_a_linked_folder_of_a_locked_output_folder(tmp_path: Path) -> None:
    """The low-level writer finds the output folder by its lock file (worker processes hold no lock)."""
    root = tmp_path / "ds"
    root.mkdir()
    (root / ".rotr.lock").touch()
    outside = tmp_path / "outside"
    outside.mkdir()
    (root / "canonical").symlink_to(outside)
    with pytest.raises(safepath.LinkError, match="canonical: is a symlink"):
        atomic_write_bytes(root / "canonical" / "maps" / "m" / "map.json", b"{}")
    assert list(outside.iterdir()) == []
    atomic_write_bytes(tmp_path / "free" / "x.json", b"{}")  # under no output folder: written as before
    assert (tmp_path / "free" / "x.json").read_bytes() == b"{}"


# ------------------------------------------------------------------ defect 1: the lock file is a link
def test_a_linked_lock_file_is_refused_and_its_target_keeps_its_bytes(tiny: Path, tmp_path: Path) -> None:
    """On the old code taking the lock opened the link and emptied its target (``ftruncate``)."""
    d = _copy_dataset(tiny, tmp_path / "d")
    victim = tmp_path / "victim"
    victim.write_text("data\n")
    (d / ".rotr.lock").unlink(missing_ok=True)
    (d / ".rotr.lock").symlink_to(victim)
    res = rotr_data_cli("stats", str(d))
    assert res.returncode != 0
    _one_error_line(res.stderr, f"{d / '.rotr.lock'}", "symlink")
    assert victim.read_bytes() == b"data\n"
    assert (d / ".rotr.lock").is_symlink()


def test_a_dangling_lock_link_creates_nothing(tiny: Path, tmp_path: Path) -> None:
    """On the old code ``O_CREAT`` through the dangling link created its target (and wrote the holder there)."""
    d = _copy_dataset(tiny, tmp_path / "d")
    target = tmp_path / "nowhere" / "made"
    (tmp_path / "nowhere").mkdir()
    (d / ".rotr.lock").unlink(missing_ok=True)
    (d / ".rotr.lock").symlink_to(target)
    res = rotr_data_cli("stats", str(d))
    assert res.returncode != 0
    _one_error_line(res.stderr, f"{d / '.rotr.lock'}", "symlink")
    assert not os.path.lexists(target) and list((tmp_path / "nowhere").iterdir()) == []


# ------------------------------------------------------------------ defect 2: links inside a dataset folder
def _rasterize_refuses_a_linked_journal(dataset: Path, named: Path, v2: Path) -> None:
    """``.journal`` of ``dataset`` links to ``v2``: ``rotr-data rasterize NAMED`` (the dataset, or a link to it)
    refuses it by the name given, and deletes and writes nothing there."""
    (v2 / "rasterize").mkdir(parents=True)
    (v2 / "rasterize" / "keep").write_text("keep")
    (dataset / ".journal").symlink_to(v2)
    _refused_as_a_link(named / ".journal", "rasterize", str(named), "-q")
    assert _tree(v2) == {"rasterize/keep": b"keep"}  # nothing deleted there, nothing written there


def test_rasterize_refuses_a_linked_journal_and_deletes_nothing_through_it(tiny: Path, tmp_path: Path) -> None:
    d = _copy_dataset(tiny, tmp_path / "d")
    _rasterize_refuses_a_linked_journal(d, d, tmp_path / "v2")


def test_build_refuses_a_linked_journal_before_generating_anything(tmp_path: Path) -> None:
    """The probe's case: on the old code the build ran and then emptied the link's ``rasterize/``."""
    v2 = tmp_path / "v2"
    (v2 / "rasterize").mkdir(parents=True)
    (v2 / "rasterize" / "keep").touch()
    d = tmp_path / "d"
    d.mkdir()
    (d / ".journal").symlink_to(v2)
    _refused_as_a_link(d / ".journal", "build", "--recipe", "sample_world_tiny", "--out", str(d), "-q", "-j", "2")
    assert (v2 / "rasterize" / "keep").exists()
    assert sorted(p.name for p in d.iterdir()) == [".journal", ".rotr.lock"]


def test_linked_shards_folder_is_refused_and_leaves_nothing_behind(tiny: Path, tmp_path: Path) -> None:
    d = _copy_dataset(tiny, tmp_path / "d")
    elsewhere = tmp_path / "elsewhere"
    before = _moved_behind_a_link(d, "shards", elsewhere)
    listing = sorted(p.name for p in d.iterdir())
    _refused_as_a_link(d / "shards", "rasterize", str(d), "-q")
    assert not (d / "shards.tmp").exists()
    assert sorted(p.name for p in d.iterdir()) == sorted({*listing, ".rotr.lock"})
    assert _tree(elsewhere) == before


def test_a_linked_events_folder_is_refused(tiny: Path, tmp_path: Path) -> None:
    d = _copy_dataset(tiny, tmp_path / "d")
    ev = tmp_path / "events-elsewhere"
    before = _moved_behind_a_link(d, "events", ev)
    _refused_as_a_link(d / "events", "events", str(d), "-q")
    assert _tree(ev) == before


def test_a_linked_canonical_folder_is_refused(tiny: Path, tmp_path: Path) -> None:
    """Ingest writes the canonical maps under ``canonical/``: on the old code into the link's target."""
    out = tmp_path / "o"
    out.mkdir()
    canon = tmp_path / "canonical-elsewhere"
    canon.mkdir()
    (out / "canonical").symlink_to(canon)
    _refused_as_a_link(out / "canonical", "ingest", "lanelet2", str(town_osm(tiny)), "--out", str(out), "-q", "-j", "1")
    assert list(canon.iterdir()) == []


def test_a_dataset_folder_that_is_itself_a_link_is_checked_inside_and_still_builds(tiny: Path,
                                                                                    tmp_path: Path) -> None:
    """The folder named on the command line may be a link; a link inside it is refused all the same."""
    real = _copy_dataset(tiny, tmp_path / "real", shards=False)
    link = tmp_path / "link"
    link.symlink_to(real)
    _rasterize_refuses_a_linked_journal(real, link, tmp_path / "v2")
    (real / ".journal").unlink()
    res = rotr_data_cli("rasterize", str(link), "-q")
    assert res.returncode == 0, res.stderr
    # The same shards as the fixture's (same inputs and config: byte-identical).
    assert _tree(real / "shards") == _tree(tiny / "shards")


# ------------------------------------------------------------------ defect 3: rotr-model run folders
def _model_cli(args: list[str]):  # type: ignore[no-untyped-def]
    from rotr_model.cli import cli

    return CliRunner().invoke(cli, args, catch_exceptions=False)


def _train_args(dataset: Path, out: Path) -> list[str]:
    return ["train", str(dataset), "--model", "gaussian", "--size", "tiny", "--max-batches", "1", "--epochs", "1",
            "--batch-size", "8", "--quiet", "--device", "cpu", "--out", str(out)]


def _eval_args(dataset: Path, out: Path) -> list[str]:
    return ["eval", str(dataset), "--baseline", "linear", "--quiet", "--boot", "10", "--out", str(out)]


def test_second_train_into_one_out_needs_overwrite(tiny: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert _model_cli(_train_args(tiny, run)).exit_code == 0
    (run / "tensorboard").mkdir()
    (run / "tensorboard" / "old-run").touch()
    (run / "notes.txt").write_text("mine")
    r = _model_cli(_train_args(tiny, run))
    assert r.exit_code == 2
    _one_error_line(r.output, f"{run}: already holds a run", "--overwrite", "--resume")
    old_umask = os.umask(0o022)
    try:
        r = _model_cli([*_train_args(tiny, run), "--overwrite"])
    finally:
        os.umask(old_umask)
    assert r.exit_code == 0, r.output
    # Atomic writes keep the modes of the plain writes they replaced (0644 under umask 022).
    for name in ("config.json", "epochs.csv", "epochs.json", "best.pt", "last.pt"):
        assert (run / name).stat().st_mode & 0o777 == 0o644, name
    # The old run's files went first (nothing of it outlives the new run); files that are not a run's stay.
    assert not (run / "tensorboard").exists() and (run / "notes.txt").read_text() == "mine"
    assert len(json.loads((run / "epochs.json").read_text())) == 1 and (run / "best.pt").is_file()
    # A folder holding only an evaluation is another run too: on the old code train wrote beside it.
    ev = tmp_path / "ev"
    assert _model_cli(_eval_args(tiny, ev)).exit_code == 0
    r = _model_cli(_train_args(tiny, ev))
    assert r.exit_code == 2
    _one_error_line(r.output, "metrics.json", "--overwrite")


def test_second_eval_into_one_out_needs_overwrite(tiny: Path, tmp_path: Path) -> None:
    ev = tmp_path / "ev"
    assert _model_cli(_eval_args(tiny, ev)).exit_code == 0
    r = _model_cli(_eval_args(tiny, ev))
    assert r.exit_code == 2
    _one_error_line(r.output, f"{ev}: already holds a run", "metrics.json", "--overwrite")
    assert _model_cli([*_eval_args(tiny, ev), "--overwrite"]).exit_code == 0


HOLD = """
import sys, time
from rotr_data.lock import acquire
acquire(sys.argv[1], command="test holder")
print("locked", flush=True)
time.sleep(120)
"""


def test_train_refuses_a_run_folder_locked_by_another_process(tiny: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(run)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
        r = _model_cli(_train_args(tiny, run))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert r.exit_code == 2
    _one_error_line(r.output, f"{run}: in use by another", f"pid {proc.pid}", "test holder")
    assert sorted(p.name for p in run.iterdir()) == [".rotr.lock"]


def test_train_never_writes_through_an_epochs_csv_link(tiny: Path, tmp_path: Path) -> None:
    victim = tmp_path / "victim.csv"
    victim.write_text("keep me\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / "epochs.csv").symlink_to(victim)
    for extra in ([], ["--overwrite"]):  # --overwrite does not delete through the link either
        r = _model_cli([*_train_args(tiny, run), *extra])
        assert r.exit_code == 2
        _one_error_line(r.output, f"{run / 'epochs.csv'}: is a symlink")
    assert victim.read_text() == "keep me\n"
    assert not (run / "last.pt").exists()


def test_train_into_a_run_folder_that_is_itself_a_link(tiny: Path, tmp_path: Path) -> None:
    """``--out`` may name a link to a folder: the run goes there, and a second run through the link is refused
    like any other unless --overwrite."""
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    assert _model_cli(_train_args(tiny, link)).exit_code == 0
    assert (real / "best.pt").is_file() and (real / "epochs.csv").is_file()
    r = _model_cli(_train_args(tiny, link))
    assert r.exit_code == 2
    _one_error_line(r.output, f"{link}: already holds a run", "--overwrite")
    assert _model_cli([*_train_args(tiny, link), "--overwrite"]).exit_code == 0
    assert link.is_symlink() and (real / "best.pt").is_file()


@pytest.mark.parametrize("command", ["train", "eval"])
def test_out_that_is_a_file_is_one_error_line(tiny: Path, tmp_path: Path, command: str) -> None:
    out = tmp_path / "FILE"
    out.write_text("x")
    args = _train_args(tiny, out) if command == "train" else _eval_args(tiny, out)
    r = _model_cli(args)
    assert r.exit_code == 2
    assert _one_error_line(r.output) == f"error: {out}: --out must be a folder, and this is a file"
    assert out.read_text() == "x"


def test_help_says_what_holds_a_run() -> None:
    for command in ("train", "eval"):
        text = " ".join(_model_cli([command, "--help"]).output.split())
        assert "--overwrite" in text and "holds a run when it has any of config.json" in text, command

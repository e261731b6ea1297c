"""Run folders (``rotr-model train/eval --out``): locked while written, never written through a link, never
silently mixed with another run.

* **Lock.** ``train`` and ``eval`` hold the flock of ``OUT/.rotr.lock`` (:mod:`rotr_data.lock`, as a dataset
  build does) for the whole run: a second run into the same folder fails at once naming the first.
* **Links.** No symlink may be inside the run folder (:func:`rotr_data.safepath.check_tree`); the folder
  itself may be one. Every file is written through a temporary file and a rename.
* **Another run.** A folder *holds a run* when any of :data:`RUN_FILES` is there (what ``train`` and ``eval``
  write). ``train`` refuses such a folder unless ``--resume`` (continue it) or ``--overwrite`` (delete the
  old run's files first: :data:`RUN_FILES`, ``tensorboard/`` and the ``eval-*/`` folders of its
  evaluations); ``eval`` refuses it unless ``--overwrite`` (replace ``metrics.json`` and
  ``predictions.parquet``, keep the rest). Other files in the folder are never touched.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

from rotr_data import safepath
from rotr_data.canonical.io import atomic_write_bytes
from rotr_data.lock import output_lock
from rotr_model.errors import UserError

TRAIN_FILES = ("config.json", "last.pt", "best.pt", "epochs.csv", "epochs.json")
"""What ``train`` writes into its run folder."""
EVAL_FILES = ("metrics.json", "predictions.parquet")
"""What ``eval`` writes into its output folder."""
RUN_FILES = TRAIN_FILES + EVAL_FILES
"""Any of these in a folder: it holds a run."""

HOLDS_A_RUN_HELP = ("A folder holds a run when it has any of " + ", ".join(RUN_FILES) + ".")
"""For ``--help``."""


def check_is_folder(out_dir: Path) -> None:
    """``--out`` names a folder, or nothing yet (a link to a folder is a folder)."""
    if os.path.lexists(out_dir) and not out_dir.is_dir():
        what = "this is a file" if out_dir.is_file() else "this is not one"
        raise UserError(f"{out_dir}: --out must be a folder, and {what}")


def held_files(out_dir: Path) -> list[str]:
    """The :data:`RUN_FILES` present in ``out_dir``."""
    return [n for n in RUN_FILES if os.path.lexists(out_dir / n)]


@contextlib.contextmanager
def run_folder(out_dir: Path) -> Iterator[Path]:
    """Create and lock ``out_dir`` for the ``with`` block, after refusing a file there, then refuse a link
    inside it (:class:`rotr_data.safepath.LinkError`)."""
    out_dir = Path(out_dir)
    check_is_folder(out_dir)
    with output_lock(out_dir, tool="rotr-model"):
        safepath.check_tree(out_dir)
        yield out_dir


def refuse_another_run(out_dir: Path, *, overwrite: bool, hint: str = "") -> list[str]:
    """Raise :class:`UserError` when ``out_dir`` holds a run and ``overwrite`` is false; returns the run files
    found. ``hint``: another way out to name in the message (train: ``--resume``)."""
    held = held_files(out_dir)
    if held and not overwrite:
        raise UserError(f"{out_dir}: already holds a run ({', '.join(held)}); pass --overwrite to replace it"
                        f"{hint}, or pick another --out")
    return held


def remove_run(out_dir: Path, names: Sequence[str], *, eval_folders: bool = False) -> None:
    """Delete ``names`` (and their leftover ``.tmp`` files) from ``out_dir``; with ``eval_folders``, also
    ``tensorboard/`` and every ``eval-*/`` folder that holds an evaluation. Never through a link."""
    for n in names:
        for p in (out_dir / n, out_dir / f"{n}.tmp"):
            safepath.remove_file(p, out_dir)
    if eval_folders:
        safepath.remove_tree(out_dir / "tensorboard", out_dir)
        for sub in sorted(out_dir.glob("eval-*")):
            if sub.is_dir() and not sub.is_symlink() and held_files(sub):
                safepath.remove_tree(sub, out_dir)


def write_text(path: Path, text: str) -> None:
    """Atomic text write that never goes through a link (rotr_data's atomic writer)."""
    atomic_write_bytes(path, text.encode())


__all__ = ["EVAL_FILES", "HOLDS_A_RUN_HELP", "RUN_FILES", "TRAIN_FILES", "check_is_folder", "held_files",
           "refuse_another_run", "remove_run", "run_folder", "write_text"]

"""Shared ``--smoke`` plumbing of the bench scripts.

Helper module, imported by the scripts of bench/ (``python bench/X.py`` puts bench/ on ``sys.path``): not a
script (no ``__main__``, no ``--smoke`` of its own).

Every script of bench/ takes ``--help`` and ``--smoke``: the same code path as its full run (same functions) at
tiny sizes, one repeat and tiny training budgets, in seconds, printing its table or ratio (whose numbers then mean
nothing). ``tests/test_bench_smoke.py`` runs every script's ``--smoke`` in CI, so a refactor that breaks a bench
fails there. The test's protocol: ``python bench/X.py --smoke``, plus ``--data DIR`` when one of the options of
the script's ``--help`` is spelled ``--data`` (DIR: the tiny sample world, built and rasterized once per test
session) and ``--out PATH`` when one is spelled ``--out`` (PATH: a fresh path in a temporary folder that does not
exist yet). So ``--data`` is reserved for a built dataset (``rotr-data build``), and a script that needs one must
not fail without it in smoke mode: :func:`dataset` builds the tiny world then.

Modules of bench/ without a ``if __name__ == "__main__":`` block (this one, ``baseline_raster``) are helpers, not
scripts; the test checks that some script imports each of them, so their code runs in that script's smoke.
"""

from __future__ import annotations

import argparse
import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

from rotr_data.manifest import has_manifest

SMOKE_HELP = ("run in seconds: the same code path at tiny sizes, one repeat (its figures mean nothing; CI runs it, "
              "see tests/test_bench_smoke.py)")
DATA_HELP = ("a built dataset (rotr-data build --out DIR); with --smoke, the tiny sample world (rotr-data build "
             "--recipe sample_world_tiny --out DIR), built in a temporary folder when not given")


def add_smoke(ap: argparse.ArgumentParser) -> None:
    """The ``--smoke`` flag, with the same help everywhere."""
    ap.add_argument("--smoke", action="store_true", help=SMOKE_HELP)


def skipped(reason: str) -> None:
    """A smoke run with nothing to measure here (e.g. no real sample on this machine): one line that
    tests/test_bench_smoke.py reports as a skip, exit status 0."""
    print(f"smoke: {reason}; skipped", flush=True)
    raise SystemExit(0)



def fail(message: str) -> None:
    """A user mistake: one ``error:`` line on stderr, exit status 2."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def build_tiny(out: Path) -> Path:
    """Build the tiny sample world (``sample_world_tiny``: every stage, rasterized) into ``out``."""
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    print(f"smoke: building the tiny sample world into {out} (~30 s; pass --data DIR to reuse a build)", flush=True)
    build(BuildOptions([], out, load_recipe("sample_world_tiny"), workers=min(2, os.cpu_count() or 1), quiet=True))
    return out


def dataset(given: Path | None, smoke: bool, what: str = "--data DIR") -> Path:
    """The dataset folder to use: ``given``; else in smoke mode the tiny world, built once into a temporary folder
    that is removed at exit. Outside smoke mode a missing dataset is the user's mistake (exit 2)."""
    if given is not None:
        if not has_manifest(given):
            fail(f"{given}: not a built dataset (no manifest.json)")
        return given
    if not smoke:
        fail(f"{what} is required (a built dataset: rotr-data build --out DIR)")
    tmp = Path(tempfile.mkdtemp(prefix="rotr_bench_tiny_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    return build_tiny(tmp / "tiny")


def shared_data(given: Path | None) -> Path:
    """The real-sample folder: ``given``, else ``ROTR_SHARED_DATA``, else ../shared/data beside the repository."""
    if given is not None:
        return given
    repo = Path(__file__).resolve().parents[1]
    return Path(os.environ.get("ROTR_SHARED_DATA", repo.parent / "shared" / "data"))

"""Baselines taken from git history: the code of a named commit, materialized and imported at run time.

A bench that times the current code beside a previous implementation names the commit where that
implementation was the live code and takes it from there, instead of keeping a frozen copy in bench/.
:func:`tree` unpacks a commit's packages (``git archive``, no worktree registered) into a temporary folder
removed at exit; :func:`load` imports one module of that tree in this process, isolated from the current
packages: while it imports, the current ``rotr_data`` / ``rotr_model`` modules are set aside, so the old module
gets the old tree's versions of everything it imports at module level (but the current error classes,
:data:`SHARED`); afterwards the current modules are put
back and the old ones stay reachable only through the returned module (and in ``sys.modules`` under
``_gitref_<commit>.<name>``). Imports the old code runs inside its functions resolve to the current packages.

When the history is not there (a tarball without ``.git``, a shallow clone without the commit), :func:`load`
and :func:`tree` raise :class:`HistoryUnavailableError`, whose message is one line; benches print it as a note
and leave out the baseline rows.

Helper module, imported by the scripts of bench/ and by bench/baseline_*.py: not a script (no ``__main__``, no
``--smoke``); its code runs in the ``--smoke`` of bench/bench_raster.py, bench_map.py, bench_model.py,
bench_dp.py and bench_build.py.
"""

from __future__ import annotations

import atexit
import importlib
import io
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("rotr_data", "rotr_model")
"""The top-level packages a commit's tree provides (the rest, numpy, torch, ..., is this environment's)."""
SHARED = ("rotr_data.errors", "rotr_model.errors")
"""Modules the old code gets in their current version: the error classes (unchanged since, only added to), so
that ``except RotrError`` catches the old code's errors as it catches the current code's."""

_TREES: dict[str, Path] = {}
_MODULES: dict[tuple[str, str], ModuleType] = {}


class HistoryUnavailableError(ImportError):
    """The baseline's commit cannot be read from git here; the message is one line naming why."""


def _own(name: str) -> bool:
    return name.split(".", 1)[0] in PACKAGES and name not in SHARED


def tree(ref: str, dest: Path, paths: tuple[str, ...] = ()) -> Path:
    """The files of commit ``ref`` (only ``paths`` when given) unpacked into ``dest``; raises
    :class:`HistoryUnavailableError` when git cannot give them."""
    try:
        arc = subprocess.run(["git", "-C", str(REPO), "archive", ref, *paths], capture_output=True)
    except OSError as exc:
        why = exc.strerror or exc
        raise HistoryUnavailableError(f"git history unavailable ({why}): commit {ref} not read") from None
    if arc.returncode != 0:
        why = (arc.stderr.decode(errors="replace").strip().splitlines() or ["git archive failed"])[-1]
        raise HistoryUnavailableError(f"{REPO}: commit {ref} not readable from git history ({why})")
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(arc.stdout)) as tar:
        tar.extractall(dest, filter="data")
    return dest


def package_tree(ref: str) -> Path:
    """The packages of commit ``ref`` in a temporary folder (one per commit and process, removed at exit)."""
    if ref not in _TREES:
        dest = Path(tempfile.mkdtemp(prefix=f"rotr_gitref_{ref[:12]}_"))
        atexit.register(shutil.rmtree, dest, ignore_errors=True)
        try:
            _TREES[ref] = tree(ref, dest, PACKAGES)
        except HistoryUnavailableError:
            shutil.rmtree(dest, ignore_errors=True)
            raise
    return _TREES[ref]


def import_isolated(root: Path, module: str, alias: str) -> ModuleType:
    """Import ``module`` from the packages under ``root`` with the current ``rotr_data`` / ``rotr_model``
    modules (but :data:`SHARED`) set aside, then put them back; the imported tree's modules are kept as
    ``<alias>.<name>`` (and reused by the next call with the same alias)."""
    for name in SHARED:
        importlib.import_module(name)
    saved = {k: sys.modules.pop(k) for k in list(sys.modules) if _own(k)}
    # the tree's modules an earlier call imported are reused (one old package per tree, not one per call)
    sys.modules.update({k[len(alias) + 1:]: m for k, m in list(sys.modules.items()) if k.startswith(alias + ".")})
    sys.path.insert(0, str(root))
    importlib.invalidate_caches()
    try:
        mod = importlib.import_module(module)
    finally:
        sys.path.remove(str(root))
        loaded = {k: sys.modules.pop(k) for k in list(sys.modules) if _own(k)}
        sys.modules.update(saved)
    for k, m in loaded.items():
        sys.modules[f"{alias}.{k}"] = m
    return mod


def load(ref: str, module: str) -> ModuleType:
    """``module`` (e.g. ``rotr_data.raster.render``) as it was at commit ``ref``, imported once per process."""
    key = (ref, module)
    if key not in _MODULES:
        _MODULES[key] = import_isolated(package_tree(ref), module, f"_gitref_{ref[:12]}")
    return _MODULES[key]

"""Writes and deletions under an output folder never go through a link.

An output folder (a dataset folder, a ``rotr-model`` run folder) is written by renaming temporary files into
place and deleting stale outputs with ``rmtree``. Both follow a symbolic link in the middle of a path: a
``DIR/.journal`` that links to another folder has its ``rasterize/`` emptied there, a ``DIR/canonical`` link
gets the canonical tables written into its target. So before writing or deleting ``DIR/a/b/c`` rotr checks
that none of ``DIR/a``, ``DIR/a/b``, ``DIR/a/b/c`` (those that exist) is a link and that the path resolves
inside ``DIR``; a link there is an :class:`LinkError` (one ``error:`` line naming it). The output folder
*itself* may be a link (``--out`` naming a link to a real folder is the user's choice); only links inside it
are refused.

Two places apply the check:

* at a boundary, where the folder is known: the stage runner (:func:`rotr_data.stages.runner.guard_stage`)
  walks every path a stage writes, and the journal, with :func:`check_tree` before the stage starts, so a
  refused link leaves nothing behind; ``rotr-model train``/``eval`` do the same for their run folder;
* in the low-level writers (the atomic writers of :mod:`rotr_data.canonical.io`, the shard writer, the
  journal), which only see a path. They find its output folder as the nearest folder above it that holds
  the lock file ``.rotr.lock``: every command that writes into a folder holds that folder's lock
  (:mod:`rotr_data.lock`), and the file stays after the run, so worker processes, which hold no lock
  themselves, find the same folder. A path under no locked folder is not checked.

Not covered: a link created while a run is writing (a race with the user, not a mistake a check can catch).
"""

from __future__ import annotations

import os
import shutil
import stat
from collections.abc import Iterable
from pathlib import Path

from rotr_data.errors import RotrError

ROOT_MARKER = ".rotr.lock"
"""The lock file's name (:data:`rotr_data.lock.LOCK_NAME`): a folder holding it is an output folder."""


class LinkError(RotrError):
    """A path inside an output folder is a symbolic link, or resolves outside the folder."""


def find_root(path: Path | str) -> Path | None:
    """The nearest folder above ``path`` (lexically, links not resolved) that holds ``.rotr.lock``, else None."""
    p = Path(os.path.abspath(path))
    for parent in p.parents:
        if os.path.lexists(parent / ROOT_MARKER):
            return parent
    return None


def _link_error(path: Path, root: Path) -> LinkError:
    try:
        target = f" (to {os.readlink(path)})"
    except OSError:
        target = ""
    return LinkError(f"{path}: is a symlink{target} inside the output folder {root}; rotr does not write or "
                     "delete through links there: replace it with a real folder or file, or remove it")


def check_inside(path: Path | str, root: Path | str | None = None) -> Path:
    """Refuse (:class:`LinkError`) a ``path`` with a link at or below ``root`` (``path`` itself included, when
    it exists), or that resolves outside ``root``. ``root`` None: the output folder :func:`find_root` finds;
    no such folder, nothing to check. Returns ``path``."""
    path = Path(path)
    if root is None:
        root = find_root(path)
        if root is None:
            return path
    root_abs = Path(os.path.abspath(root))
    p_abs = Path(os.path.abspath(path))  # lexical: ".." cannot step out unseen
    try:
        rel = p_abs.relative_to(root_abs)
    except ValueError:
        raise LinkError(f"{path}: outside the output folder {root}") from None
    cur = root_abs
    for part in rel.parts:
        cur = cur / part
        try:
            st = os.lstat(cur)
        except (FileNotFoundError, NotADirectoryError):
            break  # the rest does not exist yet: it is created as real folders and files
        if stat.S_ISLNK(st.st_mode):
            raise _link_error(Path(root) / cur.relative_to(root_abs), Path(root))
    real_root, real = os.path.realpath(root_abs), os.path.realpath(p_abs)
    if os.path.commonpath([real_root, real]) != real_root:
        raise LinkError(f"{path}: resolves to {real}, outside the output folder {root}")
    return path


def check_paths(root: Path | str, rels: Iterable[str]) -> None:
    """:func:`check_inside` of ``root/rel`` for every ``rel`` (cheap: one ``lstat`` per component)."""
    for rel in rels:
        check_inside(Path(root) / rel, root)


def check_tree(root: Path | str, rels: Iterable[str] = (".",)) -> None:
    """:func:`check_inside` of ``root/rel`` for every ``rel``, and no link anywhere in the tree below it (a walk
    that follows no link). What a stage writes is checked so before it starts."""
    for rel in rels:
        top = check_inside(Path(root) / rel, root)
        if not top.is_dir():
            continue
        stack = [str(top)]
        while stack:
            with os.scandir(stack.pop()) as entries:
                for e in entries:
                    if e.is_symlink():
                        raise _link_error(Path(e.path), Path(root))
                    if e.is_dir(follow_symlinks=False):
                        stack.append(e.path)


def ensure_dir(path: Path | str, root: Path | str | None = None) -> Path:
    """``mkdir -p path`` after :func:`check_inside` (``mkdir`` of a missing part makes a real folder)."""
    path = check_inside(path, root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def ensure_parent(path: Path | str, root: Path | str | None = None) -> Path:
    """For a file about to be written at ``path``: :func:`check_inside` of it, then ``mkdir -p`` of its folder."""
    path = check_inside(path, root)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def remove_tree(path: Path | str, root: Path | str | None = None) -> None:
    """``rm -rf path`` after :func:`check_inside` (``rmtree`` itself unlinks links below it, never follows them).
    A missing path is nothing to do; errors inside the tree are ignored, as a stale output's are."""
    path = check_inside(path, root)
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.lexists(path):
        path.unlink(missing_ok=True)


def remove_file(path: Path | str, root: Path | str | None = None) -> None:
    """``rm -f path`` after :func:`check_inside`."""
    check_inside(path, root).unlink(missing_ok=True)


__all__ = ["LinkError", "check_inside", "check_paths", "check_tree", "ensure_dir", "ensure_parent", "find_root",
           "remove_file", "remove_tree"]

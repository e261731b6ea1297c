"""An advisory lock on a dataset folder, so that two runs never write into one folder at once.

Every command that writes into a dataset folder (``build``, ``ingest`` and the stage commands) holds an
exclusive :func:`fcntl.flock` on ``DIR/.rotr.lock`` while it runs. A second run fails at once with a
:class:`FolderLockedError` (one ``error:`` line, exit 2) that names the holder: its pid, host, start time and
command line, which the holder writes into the lock file.

The kernel drops a ``flock`` when its holder exits, however it exits (``kill -9`` included), so a lock file
left behind by a dead process never blocks: the next run takes the lock and overwrites the holder record.
The file itself is never deleted (unlinking a lock file races with a process that has just opened it); on a
clean release it is emptied, so two builds of the same inputs still leave byte-identical folders.

The lock is re-entrant within one process (library code that locks can be called from a locked command), and
its file descriptor is not inherited across ``exec`` (``os.open`` makes it close-on-exec), so tools started
as subprocesses, such as SUMO or a local Ray instance, do not keep a folder locked. ``flock`` is reliable on
local filesystems; on NFS it depends on the server (Linux maps it to POSIX locks there).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import json
import os
import socket
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from rotr_data.errors import RotrError

LOCK_NAME = ".rotr.lock"
"""The lock file's name inside the dataset folder."""


class FolderLockedError(RotrError):
    """Another process holds the dataset folder's lock. The message names the holder."""

    def __init__(self, message: str, *, holder: dict[str, object] | None = None) -> None:
        super().__init__(message)
        self.holder = holder or {}


@dataclass
class _Held:
    fd: int
    depth: int


_held: dict[str, _Held] = {}
_guard = threading.Lock()


def _holder_record(command: str | None) -> bytes:
    started = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    rec = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started_utc": started,
        "command": command if command is not None else " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
    }
    return (json.dumps(rec, sort_keys=True) + "\n").encode()


def read_holder(lock_path: Path, *, wait_s: float = 0.5) -> dict[str, object]:
    """The holder record in a lock file ({} when unreadable). A holder that has just taken the lock may not
    have written its record yet, so an empty file is re-read for up to ``wait_s`` seconds."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            text = lock_path.read_text(encoding="utf-8").strip()
        except OSError:
            text = ""
        if text:
            try:
                rec = json.loads(text)
                return rec if isinstance(rec, dict) else {}
            except json.JSONDecodeError:
                pass  # a record being written: read again
        if time.monotonic() >= deadline:
            return {}
        time.sleep(0.02)


def _describe(holder: dict[str, object]) -> str:
    if not holder:
        return "a process that has not written its record yet"
    return (f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')}, "
            f"started {holder.get('started_utc', '?')}, command: {holder.get('command', '?')}")


def acquire(dataset_dir: Path | str, *, command: str | None = None, tool: str = "rotr-data") -> Path:
    """Take the folder's lock (creating the folder) or raise :class:`FolderLockedError` at once. ``tool`` names
    the kind of run in the message (``rotr-model`` locks its run folders too).

    A lock file that is a symlink is refused (:class:`RotrError`): taking the lock empties the file, which
    through a link would truncate whatever it points to.

    Returns the lock file's path. Pair every call with :func:`release`; prefer :func:`output_lock`.
    """
    folder = Path(dataset_dir)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:
        raise RotrError(f"{folder}: exists and is not a folder") from exc
    lock_path = folder / LOCK_NAME
    key = str(lock_path.resolve())
    with _guard:
        held = _held.get(key)
        if held is not None:
            held.depth += 1
            return lock_path
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise RotrError(f"{lock_path}: the folder's lock file is a symlink; rotr does not open it "
                                "through a link (taking the lock empties the file): remove the link") from None
            raise RotrError(f"{lock_path}: cannot open the folder's lock file: {exc.strerror}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise RotrError(f"{lock_path}: cannot lock the folder: {exc.strerror}") from exc
            holder = read_holder(lock_path)
            raise FolderLockedError(
                f"{folder}: in use by another {tool} run ({_describe(holder)}); wait for it to finish or "
                f"write to another folder (lock file {lock_path})", holder=holder) from None
        # Ours now: replace whatever record a dead holder left.
        os.ftruncate(fd, 0)
        os.pwrite(fd, _holder_record(command), 0)
        os.fsync(fd)
        _held[key] = _Held(fd, 1)
    return lock_path


def release(dataset_dir: Path | str) -> None:
    """Give back a lock taken by :func:`acquire` (the outermost release empties the record and unlocks)."""
    lock_path = Path(dataset_dir) / LOCK_NAME
    key = str(lock_path.resolve())
    with _guard:
        held = _held.get(key)
        if held is None:
            return
        held.depth -= 1
        if held.depth > 0:
            return
        del _held[key]
        try:
            os.ftruncate(held.fd, 0)
        finally:
            fcntl.flock(held.fd, fcntl.LOCK_UN)
            os.close(held.fd)


@contextlib.contextmanager
def output_lock(dataset_dir: Path | str, *, command: str | None = None, tool: str = "rotr-data") -> Iterator[Path]:
    """Hold the dataset folder's lock for the ``with`` block (see the module docstring)."""
    path = acquire(dataset_dir, command=command, tool=tool)
    try:
        yield path
    finally:
        release(dataset_dir)


def is_locked(dataset_dir: Path | str) -> bool:
    """Whether another process holds the folder's lock now (this process's own hold counts as unlocked)."""
    lock_path = Path(dataset_dir) / LOCK_NAME
    if not lock_path.exists():
        return False
    if str(lock_path.resolve()) in _held:
        return False
    try:
        fd = os.open(lock_path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return False  # a link is not a lock file any run could hold (acquire refuses it)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)  # closing drops a lock we may have taken
    return False


__all__ = ["LOCK_NAME", "FolderLockedError", "acquire", "is_locked", "output_lock", "read_holder", "release"]

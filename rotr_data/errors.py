"""Exceptions. Every :class:`RotrError` is a user-facing problem: the CLI prints its message on one
line and exits 2, without a traceback (``--verbose`` shows it)."""

from __future__ import annotations

import errno as _errno
import os
import os as _os


class RotrError(Exception):
    """Base of all errors caused by input or configuration rather than by a bug."""


class SchemaError(RotrError):
    """A table does not match its versioned schema."""


class InputError(RotrError):
    """An input file is missing, unreadable or malformed. The message names the file and the record."""


class MapError(InputError):
    """A map is broken in a way that cannot be repaired unambiguously. Names the element id."""


class ConfigError(RotrError):
    """A configuration value is impossible. The message names the field."""


class PartialInputError(InputError):
    """An input was only partly recoverable (e.g. a truncated MCAP). The recovered data is kept."""

    def __init__(self, message: str, *, recovered: object = None) -> None:
        super().__init__(message)
        self.recovered = recovered


_DISK_HINTS = {
    "ENOSPC": "the disk is full: free space and rerun the same command{resume}",
    "EDQUOT": "the disk quota is used up: free space and rerun the same command{resume}",
    "EROFS": "the file system is read-only: write to another folder, or remount it writable and rerun",
    "EIO": "the disk reported an I/O error: check it, then rerun the same command{resume}",
}


def with_filename(exc: OSError, path: str | os.PathLike[str]) -> OSError:
    """``exc`` with ``path`` as its file when it names none (a write that hit a full disk names no file; the
    CLI's error line then names the table it was writing)."""
    if exc.filename is not None or exc.errno is None:
        return exc
    return OSError(exc.errno, os.strerror(exc.errno), str(path))


def os_error_line(exc: OSError, *, resume: str = "the build resumes where it stopped",
                  context: str | None = None) -> str | None:
    """The one ``error:`` line for an operating-system error the user can act on: a full disk, a used-up quota,
    a read-only file system or an I/O error (with what to do; ``resume``, what a rerun keeps, if anything), or any other
    error that names its file (``FileNotFoundError``, ``PermissionError``...). None for one that names no file
    and no such cause: a bug, whose traceback the CLI shows. ``context`` (e.g. ``stage 'rasterize'``) stands
    in for the file where the error names none."""

    name = _errno.errorcode.get(exc.errno or -1, "")
    files = [str(f) for f in (exc.filename, exc.filename2) if f is not None]
    if name not in _DISK_HINTS and not files:
        return None
    reason = _os.strerror(exc.errno) if exc.errno else (exc.strerror or str(exc))
    where = " -> ".join(files)
    where = where or (f"while running {context}" if context else "")
    line = f"{where}: {reason}" if where else reason
    if name in _DISK_HINTS:
        line += f" ({_DISK_HINTS[name].format(resume=f'; {resume}' if resume else '')})"
    return line

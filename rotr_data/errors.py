"""Exceptions. Every :class:`RotrError` is a user-facing problem: the CLI prints its message on one
line and exits 2, without a traceback (``--verbose`` shows it)."""

from __future__ import annotations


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

"""Which stage is running: the CLI names it when Ctrl-C or an OS error stops a build.

A module of its own, importing nothing of rotr, so that the CLI's error handling does not import the stage runner.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

CURRENT_STAGE: dict[str, str | None] = {"name": None}
"""The stage this process is running (:func:`stage_running`); still set after a stage stopped by an exception
(Ctrl-C), so that the CLI can say which stage stopped."""


@contextmanager
def stage_running(stage: str) -> Iterator[None]:
    """Mark ``stage`` as running in :data:`CURRENT_STAGE`; restored when it ends normally, left set when it
    raises (what the CLI reports on Ctrl-C)."""
    prev = CURRENT_STAGE["name"]
    CURRENT_STAGE["name"] = stage
    yield
    CURRENT_STAGE["name"] = prev

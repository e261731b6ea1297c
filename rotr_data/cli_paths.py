"""User paths made absolute once, at the command-line boundary (used by both CLIs; imports only click).

Every later layer then sees absolute paths, so nothing depends on the process's current directory: SUMO's
tool scripts run with ``cwd`` set to a work folder, pool and Ray workers may start elsewhere. Paths are made
absolute against the current directory without resolving links (``Path.absolute``), so a linked input keeps
its own name (log and map ids come from file names). URIs (``s3://``, ``gs://``, ``file://``, any
``scheme://``) pass through untouched; storage resolves them, or rejects an unknown scheme by name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import click

P = TypeVar("P", str, Path)


def absolute_path(value: P) -> P:
    """``value`` made absolute against the current directory; the same type back. URIs are returned as is."""
    if isinstance(value, str):
        if "://" in value:
            return value
        return str(Path(value).absolute())
    return Path(value).absolute()


def absolute_paths(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """Click callback: :func:`absolute_path` of an option or argument's value (``None`` and tuples too)."""
    del ctx, param
    if value is None:
        return None
    if isinstance(value, tuple):
        return tuple(absolute_path(v) for v in value)
    return absolute_path(value)


def recipe_path(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """Click callback for ``--recipe``: a YAML path that exists is made absolute; a built-in name stays."""
    del ctx, param
    if value is None:
        return None
    p = Path(value)
    return str(p.absolute()) if p.suffix in (".yaml", ".yml") and p.exists() else value


__all__ = ["absolute_path", "absolute_paths", "recipe_path"]

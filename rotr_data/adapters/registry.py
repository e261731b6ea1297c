"""Every source type rotr reads, one line each.

A line names the source type, the module whose ``ADAPTER`` (:class:`rotr_data.adapters.protocol.Adapter`)
reads it and the pip extra that carries its own dependencies. Modules are imported only when a source is
used (detected, listed or ingested), so a missing optional dependency of one source leaves the others
working; ingesting that source then fails with ``error: <source> needs 'pip install rotr[<extra>]'``.

The order is that of ``SOURCE_TYPES`` (the CLI's choices), and the precedence of detection: when two
sources recognise one path, the first listed takes it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from rotr_data.adapters.protocol import Adapter, MissingExtraError
from rotr_data.errors import InputError


@dataclass(frozen=True)
class Source:
    """A registry line: a source type, the module of its adapter, its pip extra (None: the base install)."""

    name: str
    module: str
    extra: str | None = None


SOURCES: tuple[Source, ...] = (
    Source("autoware-mcap", "rotr_data.adapters.autoware_mcap"),
    Source("lanelet2", "rotr_data.adapters.lanelet2_osm"),
    Source("av2-sensor", "rotr_data.adapters.av2_sensor"),
    Source("av2-motion", "rotr_data.adapters.av2_motion"),
    Source("interaction", "rotr_data.adapters.interaction"),
    Source("lyft-l5", "rotr_data.adapters.lyft_l5", extra="lyft"),
    Source("waymo-motion", "rotr_data.adapters.waymo_motion", extra="waymo"),
    Source("scenarionet", "rotr_data.adapters.scenarionet"),
)

SOURCE_TYPES: tuple[str, ...] = tuple(s.name for s in SOURCES)
MAP_SOURCE = "lanelet2"
"""The source that reads every map task: standalone ``.osm`` inputs, MCAP attachments, INTERACTION maps, ``--map``."""


def source(name: str) -> Source:
    for s in SOURCES:
        if s.name == name:
            return s
    raise InputError(f"unknown source type {name!r} (one of {', '.join(SOURCE_TYPES)})")


def load_adapter(name: str) -> Adapter:
    """The adapter of a source type, its module imported on first use.

    Raises:
        MissingExtraError: the module needs a package of the source's extra that is not installed.
    """
    s = source(name)
    try:
        module = importlib.import_module(s.module)
    except ModuleNotFoundError as exc:
        # A missing third-party package of a source with an extra: name the extra. A missing module of
        # rotr itself (or of a base source) is a broken install, and keeps its traceback.
        if s.extra is None or (exc.name or "").split(".")[0] == "rotr_data":
            raise
        raise MissingExtraError(s.name, s.extra) from None
    adapter: Adapter = module.ADAPTER
    return adapter


def require_adapter(name: str) -> Adapter:
    """The adapter of a source type, with every module of its extra importable (else MissingExtraError)."""
    adapter = load_adapter(name)
    adapter.check_installed()
    return adapter


def available_adapters() -> tuple[list[Adapter], list[MissingExtraError]]:
    """The adapters whose modules import, in registry order, and why the others do not."""
    found: list[Adapter] = []
    missing: list[MissingExtraError] = []
    for s in SOURCES:
        try:
            found.append(load_adapter(s.name))
        except MissingExtraError as exc:
            missing.append(exc)
    return found, missing


def sources_table() -> list[tuple[str, str, str, str]]:
    """(source type, detection rule, default licence, pip extra) of every registered source."""
    rows = []
    for s in SOURCES:
        extra = f"rotr[{s.extra}]" if s.extra else "(base)"
        try:
            a = load_adapter(s.name)
        except MissingExtraError:
            rows.append((s.name, f"(not installed: pip install 'rotr[{s.extra}]')", "", extra))
            continue
        rows.append((a.name, a.detect_rule, a.licence, extra))
    return rows


def sources_markdown() -> str:
    """:func:`sources_table` as a Markdown table (``rotr-data ingest --list-sources``; docs/sources.md)."""
    lines = ["| source type | detected as | default licence | extra |", "|---|---|---|---|"]
    lines += [f"| `{name}` | {rule} | {licence} | {extra} |" for name, rule, licence, extra in sources_table()]
    return "\n".join(lines)


__all__ = [
    "MAP_SOURCE", "SOURCES", "SOURCE_TYPES", "Source", "available_adapters", "load_adapter", "require_adapter",
    "source", "sources_markdown", "sources_table",
]

"""The one shape every source adapter has.

Each source module (``rotr_data/adapters/<source>.py``) ends with an ``ADAPTER = Adapter(...)`` block that
names the source type, says how its inputs are recognised, which built-in recipe tags them, which pip extra
carries its dependencies, and wraps its entry point as one ``ingest(request) -> Iterator[Ingested]``. The
ingest stage (:mod:`rotr_data.stages.ingest`) knows no source by name: it asks the registry
(:mod:`rotr_data.adapters.registry`).

Detection has three parts, because a path named on the command line, a file met while walking a folder and a
path given with an explicit SOURCE_TYPE are recognised differently by some sources:

* ``detect(path)``: a path named as INPUT is one input (or a folder of inputs) of this source;
* ``find(folder, entries)``: the inputs of this source below a folder nothing claimed (``entries``: every
  path under it, sorted, listed once for all sources);
* ``expand(path)``: the inputs at or below a path named with this SOURCE_TYPE (raises when there are none).
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rotr_data.errors import InputError

if TYPE_CHECKING:  # the config module reads the registry, which reads this module: it stays light (no pyarrow)
    from rotr_data.canonical.store import LogData, VectorMap


class MissingExtraError(InputError):
    """A source's optional dependencies are not installed (``pip install rotr[<extra>]``)."""

    def __init__(self, source: str, extra: str) -> None:
        super().__init__(f"{source} needs 'pip install rotr[{extra}]'")
        self.source, self.extra = source, extra


@dataclass(frozen=True)
class IngestRequest:
    """What one ingest task hands an adapter: the input, its tag and the already ingested maps."""

    path: Path
    licence: str
    provenance: str
    canonical_root: Path
    """``DIR/canonical``: maps are ingested before logs, so a log can read the map it is placed on."""
    map_id: str | None = None
    """The map the log is placed on (attached, found beside it or ``--map``); None: the adapter's own or none."""
    settings: Any = None
    """The recipe's ``ingest`` section (:class:`rotr_data.config.IngestConfig`), ``--allow-partial`` applied."""
    origin: tuple[float, float] | None = None
    """Geodetic origin (deg) of a Lanelet2 map; None: from the map."""
    frame_id: str | None = None
    """Declared frame id of a Lanelet2 map without a geodetic anchor."""

    def map_folder(self) -> Path | None:
        """The ingested map's folder, when ``map_id`` names one that is written."""
        if not self.map_id:
            return None
        folder = self.canonical_root / "maps" / self.map_id
        return folder if (folder / "map.json").exists() else None

    def map_frame(self) -> str | None:
        """The frame named by the ingested map's ``map.json`` (None if no such map)."""
        folder = self.map_folder()
        return json.loads((folder / "map.json").read_text(encoding="utf-8"))["frame"] if folder is not None else None


@dataclass(frozen=True)
class AttachedMap:
    """The map a log comes with (an MCAP attachment, a file beside the tracks)."""

    map_id: str | None
    osm_path: Path | None
    """The Lanelet2 file to ingest (None: the log names ``map_id`` but carries no map)."""
    tag: tuple[str, str] | None = None
    """(licence, provenance) the log itself declares; used by the sample world, whose maps differ in licence."""


@dataclass
class Ingested:
    """One canonical result of an adapter: a log, its map, or both (in that log's frame)."""

    log: LogData | None = None
    map: VectorMap | None = None
    partial_error: str | None = None
    """Set when the log is what a damaged input yielded (kept with ``--allow-partial``)."""


def ingest_log_and_map(
    ingest: Callable[..., tuple[LogData, VectorMap]],
) -> Callable[[IngestRequest], Iterator[Ingested]]:
    """The :attr:`Adapter.ingest` of a source whose every input is one log with its own map, read by
    ``ingest(path, licence=..., provenance=...) -> (log, map)``."""

    def run(req: IngestRequest) -> Iterator[Ingested]:
        log, vmap = ingest(req.path, licence=req.licence, provenance=req.provenance)
        yield Ingested(log=log, map=vmap)

    return run


def _named_inputs(path: Path) -> list[Path]:
    return [path]


def files_below(source: str, pattern: str, below: Callable[[Path], list[Path]]) -> Callable[[Path], list[Path]]:
    """The :attr:`Adapter.expand` of a source whose inputs are files: a path that is no folder is one input, a
    folder holds the inputs ``below(folder)`` lists (none: an InputError naming ``pattern``)."""

    def expand(p: Path) -> list[Path]:
        if not p.is_dir():
            return [p]
        files = below(p)
        if not files:
            raise InputError(f"{p}: no {pattern} files found for source type {source}")
        return files

    return expand


def detected_below(source: str, what: str, detect: Callable[[Path], bool]) -> Callable[[Path], list[Path]]:
    """The :attr:`Adapter.expand` of a source whose inputs are folders: the folder named and those below it
    that ``detect`` accepts (none: an InputError saying the input is ``what``)."""

    def expand(p: Path) -> list[Path]:
        found = [q for q in [p, *sorted(p.rglob("*"))] if detect(q)] if p.is_dir() else []
        if not found:
            raise InputError(f"{p}: no {source} input found ({what})")
        return found

    return expand


@dataclass(frozen=True)
class Adapter:
    """One source type: how its inputs are recognised and turned into canonical logs and maps."""

    name: str
    """The source type (``SOURCE_TYPE`` on the command line and in recipes)."""
    detect: Callable[[Path], bool]
    """A path named as INPUT is this source's."""
    detect_rule: str
    """``detect`` in one line, for people (``rotr-data ingest --list-sources``)."""
    recipe: str
    """The built-in recipe (``pipelines/<recipe>.yaml``) whose licence/provenance tag its inputs take."""
    licence: str
    """The licence of that recipe: the default tag of this source's outputs."""
    ingest: Callable[[IngestRequest], Iterator[Ingested]]
    """The entry point: every canonical log and/or map of one input, one at a time."""
    extra: str | None = None
    """The pip extra that carries this source's own dependencies (None: the base install has them)."""
    requires: tuple[str, ...] = ()
    """The modules of that extra, imported before ingesting (a missing one names the extra)."""
    expand: Callable[[Path], list[Path]] = _named_inputs
    """The inputs at or below a path named with this SOURCE_TYPE; raises InputError when there are none."""
    find: Callable[[Path, Sequence[Path]], list[Path]] | None = None
    """The inputs of this source below a folder that no source claimed as a whole (None: the entries that
    ``detect`` accepts)."""
    many_logs: bool = False
    """One input may hold several logs (its task result lists them: ``{"kind": "logs", "logs": [...]}``)."""
    maps_only: bool = False
    """The source is maps only (its inputs are map tasks, read before every log)."""
    takes_map: bool = False
    """Its logs are placed on a Lanelet2 map: ``--map``, else the one ``attached_map`` finds."""
    attached_map: Callable[[Path, Path], AttachedMap | None] | None = None
    """``(input, DIR/canonical/map_sources) ->`` the map a log comes with (None: none)."""
    owns: Callable[[Path], bool] | None = None
    """Files this source reads through its inputs (not inputs of their own): folder walks skip them."""
    map_origin: tuple[float, float] | None = None
    """Lanelet2 maps of this source (its own and ``--map``) are read about this geodetic origin (deg)."""

    def __post_init__(self) -> None:
        if self.find is None:
            detect = self.detect
            object.__setattr__(self, "find", lambda folder, entries: [q for q in entries if detect(q)])

    def check_installed(self) -> None:
        """Raise :class:`MissingExtraError` when a module of this source's extra cannot be imported."""
        for module in self.requires:
            try:
                importlib.import_module(module)
            except ImportError:
                raise MissingExtraError(self.name, self.extra or "all") from None


__all__ = ["Adapter", "AttachedMap", "IngestRequest", "Ingested", "MissingExtraError", "detected_below", "files_below"]

"""The per-object Lanelet2 map ingest: ``rotr_data/adapters/lanelet2_osm.py`` as it was before the columnar
rewrite (per-object shapely loops), taken from git history at run time (commit :data:`REF`, through
bench/gitref.py) rather than kept as a copy. tests/test_map_identity.py checks that both give the same canonical
map tables, bit for bit, and bench/bench_map.py times both.

``ingest_lanelet2`` is looked up on first use; without the git history it raises
:class:`gitref.HistoryUnavailableError` (an ImportError with a one-line message).

Helper module, imported by bench/bench_map.py: not a script (no ``__main__``, no ``--smoke``); its code runs in
``python bench/bench_map.py --smoke``.
"""

from __future__ import annotations

from typing import Any

import gitref

REF = "1c93cbc8c2918d5d2ff69bf905c868d7494b8f24"
"""The last commit of the per-object ingest (the next change to the module is the columnar rewrite)."""
MODULE = "rotr_data.adapters.lanelet2_osm"


def __getattr__(name: str) -> Any:
    if name in ("ingest_lanelet2", "derive_intersections"):
        return getattr(gitref.load(REF, MODULE), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

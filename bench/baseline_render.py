"""The previous raster kernel: ``rotr_data/raster/render.py`` as it was before the chunked render and the
pointer-hash string encoding, taken from git history at run time (commit :data:`REF`, through bench/gitref.py)
rather than kept as a copy. bench/bench_raster.py times it beside the current kernel in the same run, prints the
ratio and checks that both give the same bytes; tests/test_raster_kernel.py checks the same bytes.

``LogRasterizer`` is looked up on first use; without the git history it raises
:class:`gitref.HistoryUnavailableError` (an ImportError with a one-line message).

Helper module, imported by bench/bench_raster.py: not a script (no ``__main__``, no ``--smoke``); its code runs
in ``python bench/bench_raster.py --smoke``.
"""

from __future__ import annotations

from typing import Any

import gitref

REF = "64e75fda4063f86982cf27d91861e88b69636432"
"""The last commit whose raster kernel renders event by event and encodes string ids through pyarrow."""
MODULE = "rotr_data.raster.render"


def __getattr__(name: str) -> Any:
    if name == "LogRasterizer":
        return gitref.load(REF, MODULE).LogRasterizer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

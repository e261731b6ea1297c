"""Progress bars (tqdm) that stay silent when asked, or when stderr is not a terminal in CI."""

from __future__ import annotations

import os
import sys
from typing import Any

from tqdm.auto import tqdm


def progress_bar(*, total: int | None, desc: str, disable: bool = False, unit: str = "it") -> Any:
    """A tqdm bar on stderr. Disabled by ``disable``, ``ROTR_QUIET=1`` or when stderr is not a terminal
    (``ROTR_PROGRESS=1`` forces it on, e.g. under a log collector that renders carriage returns)."""
    interactive = sys.stderr.isatty() or os.environ.get("ROTR_PROGRESS") == "1"
    off = disable or os.environ.get("ROTR_QUIET") == "1" or not interactive
    return tqdm(total=total, desc=desc, disable=off, unit=unit, leave=False, dynamic_ncols=True, file=sys.stderr)

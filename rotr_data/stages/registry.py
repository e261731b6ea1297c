"""The stage registry: the declared stages (:mod:`rotr_data.stage_specs`) and the resolution of their plan
and reduce functions.

The plan and reduce functions are named as ``module:function`` and imported when the stage runs
(:func:`resolve`), as entry points are: the declarations stay data that :mod:`rotr_data.manifest` can read
(staleness follows from ``reads``) without importing every stage, and no stage imports the registry.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from rotr_data.stage_specs import STAGES, StageSpec

__all__ = ["STAGES", "StageSpec", "resolve"]


def resolve(ref: str) -> Callable[..., Any]:
    """The function named by ``module:function``."""
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)  # type: ignore[no-any-return]

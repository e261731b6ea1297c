"""The training input path as it was before the channels-last rewrite, taken from git history at run time
(commit :data:`REF`, through bench/gitref.py) rather than kept as a copy: the reference of bench/bench_model.py's
``base`` rows and of tests/test_model_speed.py's equality checks. ``densify`` (``rotr_data.torch.densify``) and
``densify_pooled`` (``rotr_model.data.densify_pooled``), both building contiguous (B, T, 20, H, W) float32
tensors.

Both are looked up on first use; without the git history they raise :class:`gitref.HistoryUnavailableError`
(an ImportError with a one-line message).

Helper module, imported by bench/bench_model.py: not a script (no ``__main__``, no ``--smoke``); its code runs
in ``python bench/bench_model.py --smoke``.
"""

from __future__ import annotations

from typing import Any

import gitref

REF = "993902c9349ea97a6770abc85f2f9c9469561b97"
"""The commit before the channels-last rewrite of the training input."""
_WHERE = {"densify": "rotr_data.torch", "densify_pooled": "rotr_model.data"}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(gitref.load(REF, _WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

"""A restricted unpickler for data pickles (ScenarioNet scenarios): numpy arrays and plain containers only.

``pickle.load`` runs whatever callable a file names, so an untrusted pickle can execute code. This
unpickler resolves a global only if it is one of numpy's array-reconstruction callables, or
``collections.defaultdict`` with a plain-type factory, listed in :data:`ALLOWED_GLOBALS`; any other name
(``os.system``, ``builtins.eval``, a class of any package, even other numpy functions) raises
:class:`UnsafePickleError` *before* anything is called. Dicts, lists, tuples, sets, str, bytes, int, float,
bool and None need no global and load as usual.

numpy >= 2 moved ``numpy.core`` to ``numpy._core``; both spellings are accepted and resolved to the
installed module.
"""

from __future__ import annotations

import collections
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data.errors import InputError

try:  # numpy >= 2
    from numpy._core import multiarray as _multiarray
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]

_FACTORIES = (int, float, list, dict, set, str)
"""The ``default_factory`` values a pickled ``collections.defaultdict`` may name (ScenarioNet's Waymo
conversion stores ``defaultdict(int)`` counters); calling any of them builds a plain value and runs nothing
else."""


def _defaultdict(factory: Any = None, *args: Any) -> collections.defaultdict:
    """``collections.defaultdict`` restricted to :data:`_FACTORIES` (or none) and no other arguments."""
    if args or (factory is not None and factory not in _FACTORIES):
        raise UnsafePickleError(f"refused defaultdict factory {factory!r}")
    return collections.defaultdict(factory)


ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    ("collections", "defaultdict"): _defaultdict,
    **{("builtins", f.__name__): f for f in _FACTORIES},
    ("numpy.core.multiarray", "_reconstruct"): _multiarray._reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _multiarray._reconstruct,
    ("numpy.core.multiarray", "scalar"): _multiarray.scalar,
    ("numpy._core.multiarray", "scalar"): _multiarray.scalar,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
}
"""(module, name) -> object: ndarray reconstruction (``_reconstruct``, ``ndarray``, ``dtype``), numpy scalar
reconstruction (``scalar``), and ``collections.defaultdict`` with a plain-type factory (the builtins ``int``,
``float``, ``list``, ``dict``, ``set``, ``str``, which construct values and nothing else)."""


class UnsafePickleError(InputError):
    """A pickle names a global outside :data:`ALLOWED_GLOBALS`; nothing it names was called."""


class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose ``find_class`` allows only :data:`ALLOWED_GLOBALS`."""

    def __init__(self, file: Any, *, source: str) -> None:
        super().__init__(file)
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        obj = ALLOWED_GLOBALS.get((module, name))
        if obj is None:
            raise UnsafePickleError(f"{self.source}: refused to unpickle global {module}.{name} (only numpy array "
                                    "reconstruction is allowed)")
        return obj

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"{self.source}: refused persistent id {pid!r}")


def load_pickle(path: Path | str) -> Any:
    """Load a data pickle with :class:`RestrictedUnpickler`.

    Raises:
        UnsafePickleError: the pickle names a refused global.
        InputError: unreadable file or malformed pickle stream.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read pickle: {exc}") from None
    return loads(data, source=str(path))


def loads(data: bytes, *, source: str) -> Any:
    """:func:`load_pickle` for bytes in memory."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), source=source).load()
    except UnsafePickleError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError,
            MemoryError, OverflowError, UnicodeDecodeError, SystemError) as exc:
        # SystemError: numpy's dtype/array __setstate__ reports some malformed state tuples that way.
        raise InputError(f"{source}: malformed pickle: {type(exc).__name__}: {exc}") from None


__all__ = ["ALLOWED_GLOBALS", "RestrictedUnpickler", "UnsafePickleError", "load_pickle", "loads"]

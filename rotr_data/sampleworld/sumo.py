"""Locating and running Eclipse SUMO (the ``eclipse-sumo`` wheel ships its binaries and tools).

No manual ``SUMO_HOME`` is needed: it is taken from the installed ``sumo`` package when unset. PROJ's data
directory comes from pyproj, so that ``netconvert`` can project OSM input. Every tool failure is raised as a
:class:`SumoError` that names the input file and passes on SUMO's own message.

SUMO comes in five distributions (the binaries and tool scripts in ``eclipse-sumo`` and ``sumo-data``, the
Python bindings ``libsumo``, ``traci`` and ``sumolib``) that are released together and pinned together in
pyproject.toml. A resolver can still mix releases (e.g. when one part has a newer release than the others);
importing this module checks that they agree, so a mix fails at once, naming the parts, instead of somewhere in
a simulation.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from functools import cache
from importlib import metadata as importlib_metadata
from pathlib import Path

import pyproj

from ..errors import RotrError


class SumoError(RotrError):
    """A SUMO tool failed on an input: ``str(err)`` names the file and carries SUMO's own message."""


SUMO_RELEASE = "1.28.0"
"""The SUMO release that pyproject.toml pins every part to (a test checks that they agree)."""

SUMO_DISTRIBUTIONS = ("eclipse-sumo", "libsumo", "sumo-data", "sumolib", "traci")
"""The pip distributions of one SUMO release."""


def installed_sumo_versions() -> dict[str, str]:
    """Version of each installed SUMO distribution (those not installed are left out)."""
    out: dict[str, str] = {}
    for name in SUMO_DISTRIBUTIONS:
        try:
            out[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            continue
    return out


def check_sumo_versions(versions: Mapping[str, str] | None = None) -> None:
    """Raise :class:`SumoError` when the installed SUMO parts come from different releases."""
    found = installed_sumo_versions() if versions is None else dict(versions)
    if len(set(found.values())) <= 1:
        return
    parts = ", ".join(f"{n} {v}" for n, v in sorted(found.items()))
    fix = " ".join(f"'{n}=={SUMO_RELEASE}'" for n in SUMO_DISTRIBUTIONS)
    raise SumoError(f"SUMO parts from different releases: {parts}; pip install {fix}")


check_sumo_versions()


@cache
def sumo_home() -> Path:
    """The SUMO installation (``SUMO_HOME`` if set, else the ``eclipse-sumo`` package); exported to the env."""
    home = os.environ.get("SUMO_HOME")
    if not home:
        try:
            import sumo  # local: the eclipse-sumo wheel, optional where SUMO_HOME is set
        except ImportError as exc:  # pragma: no cover - a broken install
            raise SumoError("Eclipse SUMO is not installed: pip install eclipse-sumo") from exc
        home = sumo.SUMO_HOME
        os.environ["SUMO_HOME"] = home
    return Path(home)


@cache
def sumo_version() -> str:
    """The SUMO release, e.g. ``1.28.0`` (recorded with every generated world)."""
    try:
        return importlib_metadata.version("eclipse-sumo")
    except Exception:  # pragma: no cover - SUMO from another installer
        return "unknown"


def tool_env() -> dict[str, str]:
    """Environment for SUMO subprocesses: SUMO_HOME and PROJ's data directory (for netconvert's projection)."""
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    try:
        env.setdefault("PROJ_DATA", pyproj.datadir.get_data_dir())
        env.setdefault("PROJ_LIB", env["PROJ_DATA"])
    except Exception:  # pragma: no cover - pyproj is a hard dependency
        pass
    return env


def binary(name: str) -> Path:
    """Path of a SUMO binary (``netconvert``, ``netgenerate``, ``sumo``, ``duarouter``)."""
    p = sumo_home() / "bin" / name
    if not p.exists():
        raise SumoError(f"SUMO binary {name!r} not found under {sumo_home()}")
    return p


def _sumo_message(text: str) -> str:
    """SUMO's error lines ("Error: ...") or the tail of its output, folded onto one line."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errs = [ln for ln in lines if ln.lower().startswith(("error", "fatal"))]
    pick = errs or lines[-3:]
    return " | ".join(pick)[:800] or "no output"


def run_tool(args: Sequence[str | Path], *, what: str | Path, cwd: Path | None = None,
             timeout_s: float = 600.0) -> str:
    """Run a SUMO binary or tool script; return its stderr+stdout.

    ``args[0]`` is a binary name (``netconvert``) or a tool script under ``tools/`` (``randomTrips.py``).
    Pass file arguments as :class:`~pathlib.Path`: they are made absolute against this process's current
    directory, so they name the same files when the tool runs in ``cwd`` (a ``str`` is passed on as is).
    ``what`` names the input the user gave, for the error message.
    """
    name = str(args[0])
    rest = [str(a.absolute()) if isinstance(a, Path) else a for a in args[1:]]
    cwd = cwd.absolute() if cwd is not None else None
    if name.endswith(".py"):
        cmd = [sys.executable, str(sumo_home() / "tools" / name), *rest]
    else:
        cmd = [str(binary(name)), *rest]
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True, timeout=timeout_s,
                              check=False)
    except subprocess.TimeoutExpired as exc:
        raise SumoError(f"{what}: {name} did not finish within {timeout_s:.0f} s") from exc
    out = (proc.stderr or "") + (proc.stdout or "")
    if proc.returncode != 0:
        raise SumoError(f"{what}: {name} failed: {_sumo_message(out)}")
    return out

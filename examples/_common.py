"""Helpers the examples share: run the rotr CLIs with this interpreter, and the CI switch."""

from __future__ import annotations

import os
import subprocess
import sys

QUICK = os.environ.get("ROTR_EXAMPLE_QUICK", "") not in ("", "0")
"""ROTR_EXAMPLE_QUICK=1 (CI): the tiny sample world and a few training steps instead of minutes."""


def rotr(tool: str, *args: object) -> str:
    """Run ``rotr-data`` / ``rotr-model`` (as ``python -m``, so the interpreter's rotr runs); its stdout."""
    module = {"rotr-data": "rotr_data", "rotr-model": "rotr_model.cli"}[tool]
    cmd = [sys.executable, "-m", module, *map(str, args)]
    print("$", tool, *map(str, args), flush=True)
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode:
        sys.exit(f"error: {tool} {args[0]} failed (exit {res.returncode}): {res.stderr.strip()[-2000:]}")
    print(res.stdout.strip()[-1500:], flush=True)
    return res.stdout

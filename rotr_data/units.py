"""Parsing of human-friendly quantities on the command line."""

from __future__ import annotations

import re

from rotr_data.errors import ConfigError

_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(h|m|min|s|ms)?\s*$")
_FACTOR = {"h": 3600.0, "m": 60.0, "min": 60.0, "s": 1.0, "ms": 1e-3, None: 1.0}


def parse_duration_s(text: str | float | int, *, field: str = "duration") -> float:
    """'1h', '10m', '90s', '250ms' or a bare number of seconds -> seconds (float)."""
    if isinstance(text, int | float):
        value = float(text)
    else:
        m = _DURATION.match(str(text))
        if not m:
            raise ConfigError(f"{field}: cannot parse {text!r}; use e.g. 1h, 10m, 90s")
        value = float(m.group(1)) * _FACTOR[m.group(2)]
    if value <= 0:
        raise ConfigError(f"{field}: must be positive, got {text!r}")
    return value

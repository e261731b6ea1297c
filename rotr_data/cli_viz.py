"""``rotr-data show`` and ``rotr-data export-mcap`` (registered on import by rotr_data.cli)."""

from __future__ import annotations

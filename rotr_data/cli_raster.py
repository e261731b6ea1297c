"""``rotr-data`` commands of the rasterize / normalize stages (registered on import by rotr_data.cli)."""

from __future__ import annotations

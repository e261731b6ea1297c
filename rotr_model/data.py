"""Data access for rotr_model: everything goes through the rotr_data loaders (``rotr_data.shards`` /
``rotr_data.torch``); this module only adapts them to one small interface, ``Source``, so that training and
evaluation can also run on the synthetic ``rotr_model.testing.FakeSource``.

Batch contract (``rotr_data.torch.collate_compact``): ``event_id``, ``split``, ``intersection_id``, ``map_id``,
``log_id``, ``maneuver``, ``object_class`` (lists of str); ``t0_ns`` (B,) int64; ``future_xy`` (B, F, 2) float32
raster-frame m; ``future_valid`` (B, F) bool; ``future_cell`` (B, F) int64 (−1 outside the grid);
``history_xy`` (B, T, 2); ``history_valid`` (B, T); ``t0_vel`` / ``t0_acc`` (B, 2) raster frame;
``map_from_raster`` (B, 3, 3) float64. ``densify(batch)`` gives the rasters (B, T, 20, H, W) float32.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rotr_model.errors import UserError

CHANNEL_GROUPS = ("target", "other", "dynamic", "road")
META_KEYS = ("event_id", "split", "intersection_id", "map_id", "log_id", "maneuver", "object_class")
ARRAY_KEYS = ("t0_ns", "future_xy", "future_valid", "future_cell", "history_xy", "history_valid", "t0_vel",
              "t0_acc", "map_from_raster")


class Source(Protocol):
    """What training and evaluation need from a dataset."""

    info: Any
    """``rotr_data.shards.DatasetInfo`` (or an object with the same fields)."""
    dataset_dir: Path | None

    def num_events(self, split: str) -> int: ...

    def batches(self, split: str, batch_size: int, *, shuffle: bool = False, seed: int = 0) -> Iterator[dict]: ...

    def densify(self, batch: dict, channels: tuple[str, ...] | None = None, device: Any = None) -> Any: ...


def to_numpy(x: Any) -> np.ndarray:
    """Tensor or array-like -> numpy array (no copy where possible)."""
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def parse_channels(text: str | None) -> tuple[str, ...]:
    """``"target,other,road"`` -> tuple of groups (validated); None/empty -> all four groups."""
    if not text:
        return CHANNEL_GROUPS
    groups = tuple(g.strip() for g in text.split(",") if g.strip())
    bad = [g for g in groups if g not in CHANNEL_GROUPS]
    if bad or not groups:
        raise UserError(f"--channels: unknown group(s) {bad}; choose from {','.join(CHANNEL_GROUPS)}")
    return tuple(g for g in CHANNEL_GROUPS if g in groups)


class ShardSource:
    """A rotr dataset on disk, read through ``rotr_data.shards`` and ``rotr_data.torch``."""

    def __init__(self, dataset_dir: str | Path) -> None:
        self.dataset_dir = Path(dataset_dir)
        if not self.dataset_dir.is_dir():
            raise UserError(f"{self.dataset_dir}: no such dataset folder")
        try:
            from rotr_data import shards as _shards
        except ImportError as exc:  # the loaders are a later release of rotr_data
            raise UserError(f"{self.dataset_dir}: this rotr_data has no shard reader (rotr_data.shards): {exc}"
                            ) from exc
        try:
            self.info = _shards.read_dataset_info(self.dataset_dir)
        except Exception as exc:
            raise UserError(f"{self.dataset_dir}: not a rasterized rotr dataset ({exc})") from exc
        from rotr_data import torch as rtorch

        self._rt = rtorch
        self._ds: dict[str, Any] = {}

    def _dataset(self, split: str) -> Any:
        if split not in self._ds:
            self._ds[split] = self._rt.ShardDataset(self.dataset_dir, split, normalize=True)
        return self._ds[split]

    def num_events(self, split: str) -> int:
        return int(self.info.split_sizes.get(split, 0))

    def batches(self, split: str, batch_size: int, *, shuffle: bool = False, seed: int = 0) -> Iterator[dict]:
        import torch
        from torch.utils.data import DataLoader

        if self.num_events(split) == 0:
            return iter(())
        gen = torch.Generator().manual_seed(seed)
        loader = DataLoader(self._dataset(split), batch_size=batch_size, shuffle=shuffle, generator=gen,
                            collate_fn=self._rt.collate_compact, num_workers=0)
        return iter(loader)

    def densify(self, batch: dict, channels: tuple[str, ...] | None = None, device: Any = None) -> Any:
        return self._rt.densify(batch, channels=list(channels) if channels else None, device=device)


def open_dataset(dataset_dir: str | Path) -> Source:
    """Open a dataset folder built by ``rotr-data build``. Raises ``UserError`` with a one-line reason."""
    return ShardSource(dataset_dir)


def steps_s(info: Any) -> np.ndarray:
    """Times of the future steps after t0 (F,) s."""
    return (np.arange(1, int(info.future_steps) + 1) * float(info.future_dt_s)).astype(np.float64)


def grid_geometry(info: Any) -> Any:
    from rotr_model.gridmap import GridGeometry

    return GridGeometry(int(info.grid_cells), float(info.extent_m), float(getattr(info, "grid_forward_offset_m", 0.0)))

"""A synthetic, deterministic stand-in for a rotr dataset (``FakeSource``) with the batch contract of
``rotr_data.torch``: for tests, benchmarks and smoke runs without a rasterized dataset.

Each event: the target starts at the raster origin with velocity v and acceleration a (raster frame); its future
is v·t + ½·a·t² (+ small noise) at t = 1 … F s. The target channels (0–3: vx, vy, ax, ay, scaled by 1/10) hold
the state at the centre pixels of the last frame; the road channels (17–19) hold a stripe along the future
path, so models can learn from them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rotr_data.raster.contract import RasterContract
from rotr_data.shards import DatasetInfo
from rotr_model.data import CHANNEL_GROUPS
from rotr_model.gridmap import GridGeometry

GROUP_SLICES = {"target": slice(0, 7), "other": slice(7, 14), "dynamic": slice(14, 17), "road": slice(17, 20)}


class FakeSource:
    """``n`` events per split (dict), deterministic from ``seed``, with the rasters of ``info``'s contract (default:
    :class:`~rotr_data.raster.contract.RasterContract`'s, no normalization scales)."""

    def __init__(self, n: dict[str, int] | None = None, *, seed: int = 0, info: DatasetInfo | None = None,
                 n_intersections: int = 6) -> None:
        self.info = info or DatasetInfo("", RasterContract(), scales={})
        n = n or {"train": 32, "val": 8, "test": 16}
        self.info.split_sizes = dict(n)
        self.dataset_dir: Path | None = None
        self._data = {s: self._make(s, k, seed + i, n_intersections) for i, (s, k) in enumerate(sorted(n.items()))}

    def _make(self, split: str, n: int, seed: int, n_int: int) -> dict[str, Any]:
        info = self.info
        rng = np.random.default_rng(seed)
        f, t = info.future_steps, info.history_frames
        speed = rng.uniform(0, 10, n)
        head = rng.uniform(-np.pi, np.pi, n)
        v = np.stack([speed * np.cos(head), speed * np.sin(head)], 1)
        acc = rng.normal(0, 0.8, (n, 2))
        ts = np.arange(1, f + 1) * info.future_dt_s
        fut = v[:, None] * ts[None, :, None] + 0.5 * acc[:, None] * ts[None, :, None] ** 2
        fut = fut + rng.normal(0, 0.1, fut.shape)
        th = -np.arange(t - 1, -1, -1) * 0.5
        hist = v[:, None] * th[None, :, None]
        geo = GridGeometry(info.grid_cells, info.extent_m, info.grid_forward_offset_m)
        ang = rng.uniform(-np.pi, np.pi, n)
        m = np.zeros((n, 3, 3))
        m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = np.cos(ang), -np.sin(ang), np.sin(ang), np.cos(ang)
        m[:, :2, 2] = rng.uniform(-500, 500, (n, 2))
        m[:, 2, 2] = 1
        valid = np.ones((n, f), bool)
        if n > 3:
            valid[3, -1] = False  # one event with a missing last step
        ids = [f"{split}{k:05d}" for k in range(n)]
        return {
            "event_id": ids, "split": [split] * n,
            "intersection_id": [f"m/{k % n_int}" for k in range(n)], "map_id": ["m"] * n,
            "log_id": [f"log{k % 3}" for k in range(n)],
            "maneuver": [("straight", "left", "right", "stationary")[k % 4] for k in range(n)],
            "object_class": ["vehicle"] * n, "t0_ns": np.arange(n, dtype=np.int64) * 7_500_000_000,
            "future_xy": fut.astype(np.float32), "future_valid": valid,
            "future_cell": geo.xy_to_cell(fut).astype(np.int64), "history_xy": hist.astype(np.float32),
            "history_valid": np.ones((n, t), bool), "t0_vel": v.astype(np.float32), "t0_acc": acc.astype(np.float32),
            "map_from_raster": m,
        }

    def num_events(self, split: str) -> int:
        return len(self._data.get(split, {"event_id": []})["event_id"])

    def batches(self, split: str, batch_size: int, *, shuffle: bool = False, seed: int = 0) -> Iterator[dict]:
        d = self._data.get(split)
        if d is None:
            return
        n = len(d["event_id"])
        order = np.random.default_rng(seed).permutation(n) if shuffle else np.arange(n)
        for s in range(0, n, batch_size):
            idx = order[s: s + batch_size]
            b: dict[str, Any] = {}
            for k, v in d.items():
                if isinstance(v, list):
                    b[k] = [v[i] for i in idx]
                else:
                    b[k] = torch.as_tensor(v[idx])
            b["_index"] = idx
            b["_split"] = split
            yield b

    def densify(self, batch: dict, channels: tuple[str, ...] | None = None, device: Any = None) -> Any:
        info = self.info
        d = self._data[batch["_split"]]
        idx = batch["_index"]
        b, t, h = len(idx), info.history_frames, info.size_px
        x = np.zeros((b, t, info.channels, h, h), np.float32)
        c = h // 2
        v = d["t0_vel"][idx] / 10.0
        a = d["t0_acc"][idx] / 10.0
        for j, val in enumerate((v[:, 0], v[:, 1], a[:, 0], a[:, 1])):
            x[:, :, j, c - 1: c + 1, c - 1: c + 1] = val[:, None, None, None]
        # road: the future path drawn into channel 17 of every frame
        res = info.extent_m / h
        fut = d["future_xy"][idx]
        for k in range(b):
            for s in np.linspace(0, 1, 40):
                p = s * fut[k, -1]
                col = int(np.floor((p[0] + info.extent_m / 2) / res))
                row = int(np.floor((info.extent_m / 2 - p[1]) / res))
                if 0 <= row < h and 0 <= col < h:
                    x[k, :, 17, max(0, row - 1): row + 2, max(0, col - 1): col + 2] = 1.0
        keep = channels or CHANNEL_GROUPS
        for g, sl in GROUP_SLICES.items():
            if g not in keep:
                x[:, :, sl] = 0
        return torch.as_tensor(x, device=device)

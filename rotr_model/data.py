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

import copy
import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rotr_data.raster.spec import check_groups, dynamic_lut, road_lut
from rotr_data.shards import read_dataset_info
from rotr_data.storage import is_remote
from rotr_model.errors import UserError
from rotr_model.gridmap import GridGeometry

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
        # A dataset published to an object store (s3://, gs://) is read in place: its URI stays a string.
        self.dataset_dir: Any = str(dataset_dir) if is_remote(str(dataset_dir)) else Path(dataset_dir)
        if isinstance(self.dataset_dir, Path) and not self.dataset_dir.is_dir():
            raise UserError(f"{self.dataset_dir}: no such dataset folder")
        try:
            self.info = read_dataset_info(self.dataset_dir)
        except Exception as exc:
            raise UserError(f"{self.dataset_dir}: not a rasterized rotr dataset ({exc})") from exc
        from rotr_data import torch as rtorch  # local: it imports torch, optional here

        self._rt = rtorch
        self._ds: dict[str, Any] = {}

    def _dataset(self, split: str) -> Any:
        if split not in self._ds:
            self._ds[split] = self._rt.ShardDataset(self.dataset_dir, split, normalize=True, info=self.info)
        return self._ds[split]

    def with_scales(self, scales: Any) -> ShardSource:
        """The same dataset with its state channels divided by ``scales`` (14,) instead of its own manifest's:
        a model is evaluated on another dataset with the normalization it was trained with."""
        other = copy.copy(self)
        other.info = dataclasses.replace(self.info, scales=np.asarray(scales, np.float32))
        other._ds = {}
        return other

    def num_events(self, split: str) -> int:
        return int(self.info.split_sizes.get(split, 0))

    def batches(self, split: str, batch_size: int, *, shuffle: bool = False, seed: int = 0) -> Iterator[dict]:
        import torch  # local: optional here (scoring a predictions file needs no torch)
        from torch.utils.data import DataLoader  # local: as torch

        if self.num_events(split) == 0:
            return iter(())
        gen = torch.Generator().manual_seed(seed)
        loader = DataLoader(self._dataset(split), batch_size=batch_size, shuffle=shuffle, generator=gen,
                            collate_fn=self._rt.collate_compact, num_workers=0)
        return iter(loader)

    def densify(self, batch: dict, channels: tuple[str, ...] | None = None, device: Any = None, pool: int = 1
                ) -> Any:
        """Dense rasters, laid out channels-last (``rotr_data.torch.densify``); ``pool`` > 1: the p×p average
        pool of them, built directly at the pooled size (``densify_pooled``) so the full-resolution float tensor
        is never materialised."""
        if pool > 1:
            return densify_pooled(batch, channels, device, pool)
        return self._rt.densify(batch, channels=list(channels) if channels else None, device=device,
                                channels_last=True)


def densify_pooled(batch: dict, channels: tuple[str, ...] | None, device: Any, pool: int,
                   channels_last: bool = True) -> Any:
    """``avg_pool2d(rotr_data.torch.densify(batch, channels), pool)`` without building the (B, T, 20, H, W) tensor:
    state values are scatter-added into their pooled pixel (÷ p²), the dynamic layers are expanded through the
    colour tables and pooled per channel, the road layer (the same in every frame) once per event.
    ``channels_last`` (default): memory laid out (B, T, H/p, W/p, 20), as ``rotr_data.torch.densify``'s option of
    that name (the layout the encoder runs fastest in on CPU); False: contiguous."""
    import torch  # local: optional here (scoring a predictions file needs no torch)

    groups = check_groups(list(channels) if channels else None)
    dev = torch.device(device) if device is not None else batch["layers"].device
    layers = batch["layers"].to(dev)
    b, t1, h, w = layers.shape
    t, p = t1 - 1, int(pool)
    if h % p or w % p:
        raise UserError(f"raster size {h}x{w} is not divisible by the pool {p}")
    hp, wp = h // p, w // p
    key = (groups, str(dev))
    if key not in _POOL_LUTS:
        _POOL_LUTS[key] = (torch.from_numpy(dynamic_lut(groups).astype(np.float32) / 255.0).to(dev),
                           torch.from_numpy(road_lut(groups).astype(np.float32) / 255.0).to(dev))
    dl, rl = _POOL_LUTS[key]
    # Pixel-major (B, T, H/p·W/p, 20): every write below is a whole run of channels of one pooled pixel.
    out = torch.empty((b, t, hp * wp, 20), dtype=torch.float32, device=dev)
    out[..., :14] = 0.0
    inv = 1.0 / (p * p)

    def pooled_index(flat: Any) -> Any:
        return (flat // w // p) * wp + (flat % w) // p

    if "target" in groups:
        pix = batch["target_pix"].to(dev)
        bb, tt = torch.nonzero(pix >= 0, as_tuple=True)
        vals = batch["target_state"].to(dev, torch.float32)[bb, tt] * inv  # (M, 7)
        q = pooled_index(pix[bb, tt])
        out.index_put_((bb[:, None], tt[:, None], q[:, None], torch.arange(7, device=dev)[None, :]), vals,
                       accumulate=True)
    if "other" in groups and batch["others_index"].numel():
        ob = batch["others_batch"].to(dev)
        oi = batch["others_index"].to(dev)
        ot, op = oi // (h * w), oi % (h * w)
        vals = batch["others_state"].to(dev, torch.float32) * inv
        out.index_put_((ob[:, None], ot[:, None], pooled_index(op)[:, None],
                        torch.arange(7, 14, device=dev)[None, :]), vals, accumulate=True)

    def pooled_colours(codes: Any, lut: Any) -> Any:  # (N, H, W) uint8 codes -> (N, H/p·W/p, 3) block means
        # The block's colours summed in raster order (row by row), then ÷ p² (as embedding_bag's mean, bit for bit),
        # one gather per block pixel straight from the codes.
        n = codes.shape[0]
        blocks = codes.view(n, hp, p, wp, p)
        acc = None
        for i in range(p):
            for j in range(p):
                c = torch.index_select(lut, 0, blocks[:, :, i, :, j].reshape(-1).int())
                acc = c if acc is None else acc.add_(c)
        return acc.div_(p * p).view(n, hp * wp, 3)

    out[..., 14:17] = pooled_colours(layers[:, 1:].reshape(b * t, h, w), dl).view(b, t, hp * wp, 3)
    out[..., 17:20] = pooled_colours(layers[:, 0], rl)[:, None]
    out = out.view(b, t, hp, wp, 20).permute(0, 1, 4, 2, 3)
    return out if channels_last else out.contiguous()


_POOL_LUTS: dict[Any, Any] = {}


def dense_input(source: Any, batch: dict, cfg: Any, device: Any) -> Any:
    """The model input of a batch for ``cfg`` (``ModelConfig``): pooled at load time when the model pools its
    input (``stem_pool`` > 1) and the source can (``ShardSource``); otherwise full size (the model pools)."""
    p = int(getattr(cfg, "stem_pool", 1))
    if p > 1 and isinstance(source, ShardSource):
        return source.densify(batch, channels=cfg.channels, device=device, pool=p)
    return source.densify(batch, channels=cfg.channels, device=device)


def open_dataset(dataset_dir: str | Path) -> Source:
    """Open a dataset folder built by ``rotr-data build``. Raises ``UserError`` with a one-line reason."""
    return ShardSource(dataset_dir)


def steps_s(info: Any) -> np.ndarray:
    """Times of the future steps after t0 (F,) s."""
    return (np.arange(1, int(info.future_steps) + 1) * float(info.future_dt_s)).astype(np.float64)


def grid_geometry(info: Any) -> Any:
    return GridGeometry(int(info.grid_cells), float(info.extent_m), float(getattr(info, "grid_forward_offset_m", 0.0)))


ACCEL_LIMIT_MPS2 = 8.0
"""Largest t0 acceleration magnitude a model's kinematics input takes (m/s²): about 0.8 g, a car's emergency
braking on dry asphalt, beyond what any car accelerates. A larger estimate is a tracking error (a box that
jumps: the AV2 Motion sample has a standing car estimated at 16 m/s²), and a model must not extrapolate it."""


def kinematics(batch: dict, device: Any) -> Any:
    """(B, 4) float32 tensor of the target's t0 velocity and acceleration, raster frame (m/s, m/s²); the
    acceleration's magnitude clipped to :data:`ACCEL_LIMIT_MPS2` (its direction kept)."""
    import torch  # local: optional here (scoring a predictions file needs no torch)

    v = torch.as_tensor(to_numpy(batch["t0_vel"]), dtype=torch.float32)
    a = torch.nan_to_num(torch.as_tensor(to_numpy(batch["t0_acc"]), dtype=torch.float32))
    n = a.norm(dim=1, keepdim=True)
    a = a * (ACCEL_LIMIT_MPS2 / n.clamp_min(ACCEL_LIMIT_MPS2))
    return torch.cat([v, a], 1).to(device)


VECTOR_CHANNEL_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (2, 3), (7, 8), (9, 10))
"""(x, y) channel pairs of the state channels that are vectors in the raster frame (velocity, acceleration of
the target and of the others); the covariance norms (4–6, 11–13) are rotation invariant."""


def rotate_xy(xy: Any, k: int) -> Any:
    """Raster-frame points or vectors (..., 2) rotated by k·90° counter-clockwise: (x, y) -> (−y, x) per turn."""
    import torch  # local: optional here (scoring a predictions file needs no torch)

    for _ in range(int(k) % 4):
        xy = torch.stack([-xy[..., 1], xy[..., 0]], -1)
    return xy


def rotate90(x: Any, targets: dict[str, Any], kin: Any, k: int, grid_cells: int) -> tuple[Any, dict[str, Any], Any]:
    """Rotate a batch by k·90° counter-clockwise about the raster centre (the target), exactly: the pixel grid
    maps onto itself, vector channels and targets are rotated, (x, y) -> (−y, x) per quarter turn.

    x (B, T, C, H, W) dense input (any pooling), targets with ``future_xy`` (B, F, 2), ``future_cell`` (B, F)
    (flat row·G + col, −1 kept), kin (B, 4) or None. Valid for map-aligned rasters with the grid centred on the
    target (no forward offset)."""
    import torch  # local: optional here (scoring a predictions file needs no torch)

    k = int(k) % 4
    if k == 0:
        return x, targets, kin
    channels_last = x.dim() == 5 and x.stride(2) == 1 and x.shape[2] > 1  # laid out (B, T, H, W, C)
    x = torch.rot90(x, k, dims=(-2, -1))  # rows towards columns: counter-clockwise as displayed (row 0 on top)
    # a copy (the channels are written below) in the input's layout: channels-last stays so for the encoder
    x = x.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3) if channels_last else x.clone()

    def rot(xy: Any) -> Any:
        return rotate_xy(xy, k)

    for cx, cy in VECTOR_CHANNEL_PAIRS:
        v = rot(torch.stack([x[:, :, cx], x[:, :, cy]], -1))
        x[:, :, cx], x[:, :, cy] = v[..., 0], v[..., 1]
    t = dict(targets)
    t["future_xy"] = rot(targets["future_xy"])
    cell = targets["future_cell"]
    r, c = cell // grid_cells, cell % grid_cells
    g = grid_cells
    for _ in range(k):  # cell (r, c) -> (G − 1 − c, r) per counter-clockwise quarter turn
        r, c = g - 1 - c, r
    t["future_cell"] = torch.where(cell >= 0, r * g + c, cell)
    if kin is not None:
        kin = torch.cat([rot(kin[:, :2]), rot(kin[:, 2:4])], 1)
    return x, t, kin

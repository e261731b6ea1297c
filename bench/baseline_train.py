"""The training input path as it was before the channels-last rewrite, kept verbatim as the reference of
bench/bench_model.py's ``base`` rows and of tests/test_model_speed.py's equality checks: ``densify`` (was
``rotr_data.torch.densify``) and ``densify_pooled`` (was ``rotr_model.data.densify_pooled``), both building
contiguous (B, T, 20, H, W) float32 tensors.

Helper module, imported by bench/bench_model.py: not a script (no ``__main__``, no ``--smoke``); its code runs
in ``python bench/bench_model.py --smoke``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from rotr_data.raster.spec import check_groups, dynamic_lut, road_lut

_LUTS: dict[tuple[tuple[str, ...], str], tuple[torch.Tensor, torch.Tensor]] = {}
_POOL_LUTS: dict[Any, Any] = {}


def densify(batch: dict[str, Any], channels: Sequence[str] | None = None, device: Any = None,
            dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Dense (B, T, 20, H, W) tensor on ``device`` from a compact batch; disabled groups are zeros.

    The compact tensors are moved first (uint8 layers are 4x smaller than floats), then expanded there.
    """
    groups = check_groups(channels)
    dev = torch.device(device) if device is not None else batch["layers"].device
    layers = batch["layers"].to(dev, non_blocking=True)
    b, t1, h, w = layers.shape
    t, hw = t1 - 1, h * w
    key = (groups, str(dev))
    if key not in _LUTS:
        _LUTS[key] = (torch.from_numpy(dynamic_lut(groups).astype(np.float32) / 255.0).to(dev),
                      torch.from_numpy(road_lut(groups).astype(np.float32) / 255.0).to(dev))
    dl, rl = _LUTS[key]
    out = torch.empty((b, t, 20, h, w), dtype=dtype, device=dev)
    out[:, :, :14].zero_()
    st = out.view(b, t, 20, hw)
    if "target" in groups:
        pix = batch["target_pix"].to(dev)
        bb, tt = torch.nonzero(pix >= 0, as_tuple=True)
        vals = batch["target_state"].to(dev, dtype)[bb, tt]  # (M, 7)
        st[bb[:, None], tt[:, None], torch.arange(7, device=dev)[None, :], pix[bb, tt][:, None]] = vals
    if "other" in groups and batch["others_index"].numel():
        ob = batch["others_batch"].to(dev)
        oi = batch["others_index"].to(dev)
        ot, op = oi // hw, oi % hw
        vals = batch["others_state"].to(dev, dtype)
        st[ob[:, None], ot[:, None], torch.arange(7, 14, device=dev)[None, :], op[:, None]] = vals
    # Per-channel flat gathers from 64- and 10-entry tables (cheaper than gathering RGB triples).
    dyn = layers[:, 1:].long()
    road = layers[:, 0].long()
    for c in range(3):
        out[:, :, 14 + c] = torch.take(dl[:, c].to(dtype).contiguous(), dyn)
        out[:, :, 17 + c] = torch.take(rl[:, c].to(dtype).contiguous(), road)[:, None]
    return out


def densify_pooled(batch: dict, channels: tuple[str, ...] | None, device: Any, pool: int) -> Any:
    """``avg_pool2d(rotr_data.torch.densify(batch, channels), pool)`` without building the (B, T, 20, H, W) tensor:
    state values are scatter-added into their pooled pixel (÷ p²), the dynamic layers are expanded through the
    colour tables and pooled per channel, the road layer (the same in every frame) once per event."""
    groups = check_groups(list(channels) if channels else None)
    dev = torch.device(device) if device is not None else batch["layers"].device
    layers = batch["layers"].to(dev)
    b, t1, h, w = layers.shape
    t, p = t1 - 1, int(pool)
    if h % p or w % p:
        raise ValueError(f"raster size {h}x{w} is not divisible by the pool {p}")
    hp, wp = h // p, w // p
    key = (groups, str(dev))
    if key not in _POOL_LUTS:
        _POOL_LUTS[key] = (torch.from_numpy(dynamic_lut(groups).astype(np.float32) / 255.0).to(dev),
                           torch.from_numpy(road_lut(groups).astype(np.float32) / 255.0).to(dev))
    dl, rl = _POOL_LUTS[key]
    out = torch.zeros((b, t, 20, hp * wp), dtype=torch.float32, device=dev)
    inv = 1.0 / (p * p)

    def pooled_index(flat: Any) -> Any:
        return (flat // w // p) * wp + (flat % w) // p

    if "target" in groups:
        pix = batch["target_pix"].to(dev)
        bb, tt = torch.nonzero(pix >= 0, as_tuple=True)
        vals = batch["target_state"].to(dev, torch.float32)[bb, tt] * inv  # (M, 7)
        q = pooled_index(pix[bb, tt])
        out.index_put_((bb[:, None], tt[:, None], torch.arange(7, device=dev)[None, :], q[:, None]), vals,
                       accumulate=True)
    if "other" in groups and batch["others_index"].numel():
        ob = batch["others_batch"].to(dev)
        oi = batch["others_index"].to(dev)
        ot, op = oi // (h * w), oi % (h * w)
        vals = batch["others_state"].to(dev, torch.float32) * inv
        out.index_put_((ob[:, None], ot[:, None], torch.arange(7, 14, device=dev)[None, :],
                        pooled_index(op)[:, None]), vals, accumulate=True)
    out = out.view(b, t, 20, hp, wp)

    def pooled_colours(codes: Any, lut: Any) -> Any:  # (N, H, W) uint8 codes -> (N, 3, H/p, W/p) block means
        n = codes.shape[0]
        blocks = codes.view(n, hp, p, wp, p).permute(0, 1, 3, 2, 4).reshape(-1, p * p).long()
        return torch.nn.functional.embedding_bag(blocks, lut, mode="mean").view(n, hp, wp, 3).permute(0, 3, 1, 2)

    out[:, :, 14:17] = pooled_colours(layers[:, 1:].reshape(b * t, h, w), dl).view(b, t, 3, hp, wp)
    out[:, :, 17:20] = pooled_colours(layers[:, 0], rl)[:, None]
    return out

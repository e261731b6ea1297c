"""The paper's encoder (Hong et al. 2019, §3.2): a VGG16-like 2D CNN applied to every history frame, with two
temporal 3D convolutions, producing a 512-d latent.

Layout (defaults: widths 64-128-256-512-512, depths 2-2-3-3-3 as VGG16's five blocks, 128 px input):

* stage 1, per frame: a full 3×3 CoordConv with stride 2 (128 → 64 px), then ``depths[0] − 1`` depthwise-
  separable convs;
* temporal conv 1: Conv3d with kernel (3, 3, 3) and *no temporal padding* (spatial padding 1): T → T − 2
  (6 → 4);
* stages 2–5, per frame: each opens with a stride-2 depthwise-separable conv (64 → 32 → 16 → 8 → 4 px; VGG's
  max-pools become strided convs) followed by ``depths[i] − 1`` stride-1 depthwise-separable convs;
* temporal conv 2: Conv3d with kernel (T − 2, 3, 3) = (4, 3, 3), no temporal padding: 4 → 1 frame;
* flatten (C × 4 × 4) → Linear → ReLU → latent (512).

Every conv is followed by BatchNorm and ReLU. Every 2D conv is a CoordConv (Liu et al. 2018): two channels
holding the pixel's x and y in [−1, 1] are appended to its input (for a depthwise-separable conv: before the
depthwise and again before the pointwise conv). The temporal kernels are fixed by the config; the frame count
comes from the dataset manifest and must satisfy ``T − k1 + 1 == k2`` so that the second kernel collapses the
sequence to one frame — anything else is refused with a message saying which kernels would fit.

CPU variant (``stem_pool`` = p > 1, the ``cpu`` preset uses p = 2): a p×p average pool of every input frame
before stage 1 (128 → 64 px), so every later map is p× smaller per side (the last one 128 / (p·32) px). An
average pool rather than a stride-4 first conv because the state channels are single pixels, which a strided
3×3 conv would skip. Everything else (CoordConv, depthwise-separable stride-2 stages, BN, the two unpadded
temporal convs) is unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from rotr_model.errors import ModelConfigError


def check_temporal(history_frames: int, kernels: tuple[int, int]) -> None:
    """Raise ``ModelConfigError`` unless the two temporal kernels collapse ``history_frames`` to exactly one."""
    k1, k2 = kernels
    if history_frames < k1 or history_frames - k1 + 1 != k2:
        raise ModelConfigError(
            f"the dataset has history_frames={history_frames} but the temporal kernels ({k1}, {k2}) collapse "
            f"{k1 + k2 - 1} frames to one (T -> T-{k1 - 1} -> 1); rebuild the dataset with {k1 + k2 - 1} frames or "
            f"choose --temporal-kernels {k1},{history_frames - k1 + 1}"
            + ("" if history_frames >= k1 + 1 else f" (at least {k1 + 1} frames are needed with k1={k1})")
        )


_COORDS: dict[tuple[int, int, torch.dtype, torch.device], torch.Tensor] = {}


def coord_maps(h: int, w: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(1, 2, h, w) x and y coordinate channels in [−1, 1] (x grows with the column, y with the row); cached per
    shape, dtype and device (they are constants)."""
    key = (h, w, dtype, device)
    c = _COORDS.get(key)
    if c is None:
        ys = torch.linspace(-1.0, 1.0, h, device=device, dtype=dtype).view(1, 1, h, 1).expand(1, 1, h, w)
        xs = torch.linspace(-1.0, 1.0, w, device=device, dtype=dtype).view(1, 1, 1, w).expand(1, 1, h, w)
        c = _COORDS[key] = torch.cat([xs, ys], 1).contiguous()
    return c


def _layout(x: torch.Tensor) -> torch.memory_format:
    """``torch.channels_last`` for a channels-last (N, C, H, W) tensor, else ``torch.contiguous_format``."""
    return torch.channels_last if not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last) \
        else torch.contiguous_format


class _AddMap(torch.autograd.Function):
    """y (N, C, H, W) + m (1, C, H, W), both channels-last. Autograd's own reduction of the gradient over N
    (``sum_to_size``) runs ~10x slower on channels-last tensors than this sum over the flat (N, H·W·C) memory."""

    @staticmethod
    def forward(ctx: object, y: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
        return y + m

    @staticmethod
    def backward(ctx: object, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n, c, h, w = g.shape
        gm = g.permute(0, 2, 3, 1).reshape(n, h * w * c).sum(0).view(1, h, w, c).permute(0, 3, 1, 2)
        return g, gm


class AddCoords(nn.Module):
    """Append x and y coordinate channels in [−1, 1] (x grows with the column, y with the row)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        return torch.cat([x, coord_maps(h, w, x.dtype, x.device).expand(b, 2, h, w)], 1)


class CoordConv2d(nn.Module):
    """Conv2d over the input plus two coordinate channels. For ``groups > 1`` (depthwise) the coordinate
    channels form their own group members: in = out = channels + 2.

    The result equals ``conv(cat([x, coords]))`` (``AddCoords``), but the coordinate channels are never
    concatenated to the (B·T)-frame input: the weight is split into its input part and its coordinate part,
    and the coordinate part is convolved once over the cached (1, 2, H, W) maps and broadcast-added (full
    conv) or concatenated to the output (depthwise). The parameter (``conv.weight``, shape as for the
    concatenated input) and hence checkpoints are unchanged."""

    def __init__(self, cin: int, cout: int, k: int, stride: int = 1, depthwise: bool = False) -> None:
        super().__init__()
        self.coords = AddCoords()
        self.cin, self.depthwise = cin, depthwise
        if depthwise:
            self.conv = nn.Conv2d(cin + 2, cin + 2, k, stride, k // 2, groups=cin + 2, bias=False)
            self.out_channels = cin + 2
        else:
            self.conv = nn.Conv2d(cin + 2, cout, k, stride, k // 2, bias=False)
            self.out_channels = cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.conv
        w = c.weight
        cm = coord_maps(x.shape[2], x.shape[3], x.dtype, x.device)
        if self.depthwise:
            y = F.conv2d(x, w[: self.cin], None, c.stride, c.padding, groups=self.cin)
            yc = F.conv2d(cm, w[self.cin:], None, c.stride, c.padding, groups=2)
            # Written into one tensor of y's layout: torch.cat of a channels-last y and the broadcast yc
            # would fall back to NCHW, and every later layer with it.
            out = torch.empty((y.shape[0], y.shape[1] + 2, *y.shape[2:]), dtype=y.dtype, device=y.device,
                              memory_format=_layout(y))
            out[:, : self.cin] = y
            out[:, self.cin:] = yc
            return out
        y = F.conv2d(x, w[:, : self.cin], None, c.stride, c.padding)
        yc = F.conv2d(cm, w[:, self.cin:], None, c.stride, c.padding)
        if _layout(y) is torch.channels_last:
            return _AddMap.apply(y, yc.contiguous(memory_format=torch.channels_last))
        return y + yc


class ConvBNReLU(nn.Sequential):
    """Full CoordConv 3×3 + BN + ReLU."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__(CoordConv2d(cin, cout, 3, stride), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class DepthwiseSeparable(nn.Sequential):
    """Depthwise 3×3 CoordConv (stride s) + BN + ReLU, then pointwise 1×1 CoordConv + BN + ReLU."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        dw = CoordConv2d(cin, cin, 3, stride, depthwise=True)
        super().__init__(
            dw, nn.BatchNorm2d(dw.out_channels), nn.ReLU(inplace=True),
            CoordConv2d(dw.out_channels, cout, 1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        )


class Temporal3d(nn.Sequential):
    """Conv3d (k_t, 3, 3) without temporal padding + BN3d + ReLU over (B, C, T, H, W)."""

    def __init__(self, c: int, kt: int) -> None:
        super().__init__(nn.Conv3d(c, c, (kt, 3, 3), 1, (0, 1, 1), bias=False), nn.BatchNorm3d(c),
                         nn.ReLU(inplace=True))


class Encoder(nn.Module):
    """(B, T, C, H, W) float32 rasters -> (B, latent) float32.

    ``widths`` / ``depths``: channels and convs of the five stages; ``temporal_kernels`` (k1, k2).
    """

    def __init__(
        self, in_channels: int = 20, history_frames: int = 6, size_px: int = 128,
        widths: tuple[int, ...] = (64, 128, 256, 512, 512), depths: tuple[int, ...] = (2, 2, 3, 3, 3),
        latent: int = 512, temporal_kernels: tuple[int, int] = (3, 4), stem_pool: int = 1,
    ) -> None:
        super().__init__()
        check_temporal(history_frames, temporal_kernels)
        if len(widths) != len(depths) or len(widths) < 2:
            raise ModelConfigError(f"widths {widths} and depths {depths} must have the same length (>= 2)")
        if stem_pool < 1:
            raise ModelConfigError(f"stem_pool={stem_pool} must be >= 1")
        if size_px % (stem_pool * 2 ** len(widths)):
            raise ModelConfigError(f"size_px={size_px} must be divisible by stem_pool·2^{len(widths)} = "
                                   f"{stem_pool * 2 ** len(widths)} (one stride 2 per stage)")
        self.history_frames = history_frames
        self.stem_pool, self.size_px = stem_pool, size_px
        self.pool = nn.AvgPool2d(stem_pool) if stem_pool > 1 else nn.Identity()
        layers = [ConvBNReLU(in_channels, widths[0], stride=2)]
        layers += [DepthwiseSeparable(widths[0], widths[0]) for _ in range(depths[0] - 1)]
        self.stage1 = nn.Sequential(*layers)
        self.temporal1 = Temporal3d(widths[0], temporal_kernels[0])
        rest: list[nn.Module] = []
        for i in range(1, len(widths)):
            rest.append(DepthwiseSeparable(widths[i - 1], widths[i], stride=2))
            rest += [DepthwiseSeparable(widths[i], widths[i]) for _ in range(depths[i] - 1)]
        self.stages = nn.Sequential(*rest)
        self.temporal2 = Temporal3d(widths[-1], temporal_kernels[1])
        side = size_px // (stem_pool * 2 ** len(widths))
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(widths[-1] * side * side, latent), nn.ReLU(inplace=True))
        self.latent = latent

    @staticmethod
    def _per_frame(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
        """Apply a 2D module to every frame of (B, C, T, H, W); returns (B, C', T, H', W')."""
        b, c, t, h, w = x.shape
        y = module(x.permute(0, 2, 1, 3, 4).reshape(b * t, c, h, w))
        return y.reshape(b, t, *y.shape[1:]).permute(0, 2, 1, 3, 4)

    def prepool(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, C, S, S) → (B, T, C, S/p, S/p) by the stem average pool; input already at S/p (pooled at load
        time, ``rotr_model.data.densify_pooled``) passes unchanged."""
        p = self.stem_pool
        if p == 1 or x.shape[-1] == self.size_px // p:
            return x
        if x.shape[-1] != self.size_px:
            raise ModelConfigError(f"encoder expects {self.size_px} or {self.size_px // p} px, got {tuple(x.shape)}")
        b, t, c, h, w = x.shape
        return self.pool(x.reshape(b * t, c, h, w)).view(b, t, c, h // p, w // p)

    channels_last: bool = True
    """Run the convolutions channels-last (NHWC, and NDHWC for the temporal convs): several times faster than
    NCHW on CPU, same values to float rounding. The frames go in channels-last (a copy unless the input comes
    laid out (B, T, H, W, C), as ``rotr_model.data``'s dense inputs do); every later layout follows from the
    convolutions, with no copies between the per-frame and the temporal layers. False: the NCHW path (the
    reference of bench/bench_model.py's ``base`` rows). A runtime setting, not part of the config or checkpoint."""

    def _channels_last_weights(self) -> None:
        """Store the temporal convs' weights channels-last (NDHWC) once, in place: in the layout of their input,
        else every call reorders them (the paper size's second one is 38 MB) forward and backward. Same values;
        the parameters stay the same objects (optimizer, ``load_state_dict`` and checkpoints unchanged)."""
        for mod in (self.temporal1[0], self.temporal2[0]):
            wt = mod.weight
            if not wt.is_contiguous(memory_format=torch.channels_last_3d):
                wt.data = wt.data.contiguous(memory_format=torch.channels_last_3d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 5 or x.shape[1] != self.history_frames:
            raise ModelConfigError(f"encoder expects (B, {self.history_frames}, C, H, W), got {tuple(x.shape)}")
        x = self.prepool(x)
        b, t, c, h, w = x.shape
        x = x.reshape(b * t, c, h, w)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
            self._channels_last_weights()
        x = self.stage1(x)  # every frame in one call over B·T
        x = x.reshape(b, t, *x.shape[1:]).permute(0, 2, 1, 3, 4)  # (B, C, T, H', W')
        x = self.temporal1(x)
        x = self._per_frame(self.stages, x)
        x = self.temporal2(x)  # (B, C, 1, h, w)
        return self.fc(x[:, :, 0])

"""Output heads (§3.3): Gaussian regression, GMM-CVAE and the occupancy grid map.

Frames and units: positions are raster-frame metres relative to the target's t0 position (the raster origin);
the networks work in units of ``pos_scale_m`` (10 m) internally so that their outputs are O(1).

GMM-CVAE design choices (the paper gives only the outline):

* latent z: a categorical variable with k states (default 6), relaxed with Gumbel-softmax (temperature
  ``tau``, 0.5) during training so the reconstruction term is differentiable;
* prior p(z | X): a 2-layer MLP on the encoder latent → k logits; at test time the k modes are decoded with
  one-hot z and weighted by the prior probabilities softmax(p logits);
* recognition q(z | X, Y): a 2-layer MLP on [latent, Y / pos_scale flattened (F·2, invalid steps zeroed), valid
  mask (F)] → k logits (used only in training);
* generator p(Y | X, z): z is embedded by a Linear(k → L) and *added* to the latent, then the shared decoder
  (one-shot or GRU) and a Gaussian head (μ, σ, ρ per step) follow, so one set of weights serves every mode;
* loss = Gaussian NLL of Y under the generator with z ~ q (one relaxed sample) + KL(q ‖ p) in closed form for
  categoricals.

Grid-map head: each step's embedding (D) → Linear → (c, 4, 4) → ConvTranspose2d(4, stride 2) blocks with BN +
ReLU up to G × G (64) with ``c_out`` channels; steps share these weights (they run as a batch of B·F). The
road tower takes the road channels R (17–19) of the last history frame: CoordConv 3×3 (16, stride size/G, so
128 px → 64 cells) + BN + ReLU, CoordConv 3×3 (16) + BN + ReLU, 1×1 conv (1) — one road feature map at G × G
(adaptive average pooling if size/G is not an integer). For every step the decoder's ``c_out`` maps and the
road map are concatenated (c_out + 1 channels) and mixed by that step's own 1×1 conv (a grouped 1×1 conv with
F groups) into the step's logits; softmax over the G² cells per step. Loss: per-step cross-entropy against
``future_cell``; steps whose truth is outside the grid (cell −1) or invalid are ignored in the CE (they are
counted in the ``outside_share`` metric instead).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from rotr_model.errors import ModelConfigError
from rotr_model.models.encoder import CoordConv2d

LOG_2PI = math.log(2 * math.pi)
RHO_MAX = 0.95
LOG_SIGMA_RANGE = (-4.0, 4.0)


def gaussian_params(raw: torch.Tensor, scale: float) -> dict[str, torch.Tensor]:
    """Raw (…, 5) → μ (…, 2) m, log σ (…, 2) (log m), ρ (…) in (−RHO_MAX, RHO_MAX)."""
    mu = raw[..., :2] * scale
    log_sigma = raw[..., 2:4].clamp(*LOG_SIGMA_RANGE) + math.log(scale)
    rho = RHO_MAX * torch.tanh(raw[..., 4])
    return {"mu": mu, "log_sigma": log_sigma, "rho": rho}


def bivariate_nll(y: torch.Tensor, mu: torch.Tensor, log_sigma: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    """−log N(y | μ, Σ) per step: y, μ, log σ (…, 2); ρ (…). Nats, shape (…)."""
    z = (y - mu) / log_sigma.exp()
    one_m = 1 - rho ** 2
    q = (z[..., 0] ** 2 + z[..., 1] ** 2 - 2 * rho * z[..., 0] * z[..., 1]) / one_m
    return LOG_2PI + log_sigma.sum(-1) + 0.5 * torch.log(one_m) + 0.5 * q


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


class GaussianHead(nn.Module):
    """Per-step embeddings (B, F, D) → μ (B, F, 2), log σ (B, F, 2), ρ (B, F). Shared Linear over steps."""

    def __init__(self, dim: int, scale: float) -> None:
        super().__init__()
        self.fc = nn.Linear(dim, 5)
        self.scale = scale

    def forward(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        return gaussian_params(self.fc(h), self.scale)


def gaussian_loss(out: dict[str, torch.Tensor], y: torch.Tensor, valid: torch.Tensor, *, mse: bool = False,
                  mean_l2: bool = False) -> torch.Tensor:
    """Mean NLL (or MSE in m² for pretraining) over valid steps. y (B, F, 2) m, valid (B, F) bool.

    ``mean_l2``: the means are trained on the Euclidean distance (m, the evaluation's L2) and σ, ρ on the NLL
    around the detached means. The NLL's mean is the conditional mean, which for a target that may stay or go
    lies between the two; the distance's minimiser is the spatial median, the best mean-L2 point."""
    if mse:
        return masked_mean(((out["mu"] - y) ** 2).sum(-1), valid)
    if mean_l2:
        dist = ((out["mu"] - y) ** 2).sum(-1).clamp_min(1e-6).sqrt()
        nll = bivariate_nll(y, out["mu"].detach(), out["log_sigma"], out["rho"])
        return masked_mean(dist + nll, valid)
    return masked_mean(bivariate_nll(y, out["mu"], out["log_sigma"], out["rho"]), valid)


def gumbel_softmax(logits: torch.Tensor, tau: float = 1.0, *, hard: bool = False,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """Relaxed one-hot sample (…, k) from Categorical(softmax(logits)): softmax((logits + g) / τ), g ~ Gumbel(0, 1).
    ``hard``: one-hot of the arg-max in the forward pass, straight-through gradient. The arg-max of
    ``logits + g`` is an exact categorical sample (Gumbel-max), so hard samples have mean softmax(logits)."""
    u = torch.rand(logits.shape, generator=generator, device=logits.device, dtype=logits.dtype)
    g = -torch.log(-torch.log(u.clamp(1e-10, 1.0 - 1e-7)))
    y = F.softmax((logits + g) / tau, -1)
    if hard:
        one = F.one_hot(y.argmax(-1), logits.shape[-1]).to(y.dtype)
        return one - y.detach() + y
    return y


def categorical_kl(q_logits: torch.Tensor, p_logits: torch.Tensor) -> torch.Tensor:
    """KL(q ‖ p) per row for categorical logits (B, k)."""
    lq = F.log_softmax(q_logits, -1)
    lp = F.log_softmax(p_logits, -1)
    return (lq.exp() * (lq - lp)).sum(-1)


class GMMCVAE(nn.Module):
    """Prior, recognition network and the z-embedding of the generator (module docstring). The decoder and
    Gaussian head are owned by the model and passed in."""

    def __init__(self, latent: int, steps: int, modes: int = 6, tau: float = 0.5, hidden: int = 256,
                 scale: float = 10.0) -> None:
        super().__init__()
        self.modes, self.tau, self.scale, self.steps = modes, tau, scale, steps
        self.prior = nn.Sequential(nn.Linear(latent, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, modes))
        self.recog = nn.Sequential(nn.Linear(latent + 3 * steps, hidden), nn.ReLU(inplace=True),
                                   nn.Linear(hidden, modes))
        self.embed = nn.Linear(modes, latent, bias=False)

    def recognition_logits(self, x: torch.Tensor, y: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        yv = torch.where(valid[..., None], y / self.scale, torch.zeros_like(y))
        return self.recog(torch.cat([x, yv.flatten(1), valid.to(x.dtype)], 1))


class GridHead(nn.Module):
    """Per-step embeddings (B, F, D) + road channels (B, 3, H, W) → logits (B, F, G, G)."""

    def __init__(self, dim: int, steps: int, grid_cells: int = 64, size_px: int = 128, channels: int = 32,
                 c_out: int = 8, road_channels: int = 3, prior_maps: int = 0) -> None:
        super().__init__()
        n_up = math.log2(grid_cells / 4)
        if n_up != int(n_up) or n_up < 1:
            raise ModelConfigError(f"grid_cells={grid_cells} must be 4·2^n (n ≥ 1) for the conv-transpose decoder")
        self.steps, self.g, self.channels = steps, grid_cells, channels
        self.fc = nn.Sequential(nn.Linear(dim, channels * 16), nn.ReLU(inplace=True))
        ups: list[nn.Module] = []
        c = channels
        for i in range(int(n_up)):
            co = c_out if i == int(n_up) - 1 else max(c // 2, c_out)
            ups += [nn.ConvTranspose2d(c, co, 4, 2, 1, bias=False), nn.BatchNorm2d(co), nn.ReLU(inplace=True)]
            c = co
        self.up = nn.Sequential(*ups)
        stride = size_px // grid_cells if size_px % grid_cells == 0 else 1
        self.road = nn.Sequential(
            CoordConv2d(road_channels, 16, 3, stride), nn.BatchNorm2d(16), nn.ReLU(inplace=True),
            CoordConv2d(16, 16, 3), nn.BatchNorm2d(16), nn.ReLU(inplace=True), nn.Conv2d(16, 1, 1),
        )
        self.prior_maps = prior_maps
        self.mix = nn.Conv2d(steps * (c_out + 1 + prior_maps), steps, 1, groups=steps)
        self.c_out = c_out
        if prior_maps >= 2:
            # Start at the prior: the point map (a log-density clipped to [-1, 0] after ÷ 8) weighted 8 is the
            # Gaussian's own log-density, the route corridor adds a mild pull; the learned maps start small.
            with torch.no_grad():
                self.mix.weight.mul_(0.1)
                self.mix.weight[:, c_out + 1] = 8.0
                self.mix.weight[:, c_out + 2] = 2.0
                self.mix.bias.zero_()

    def forward(self, h: torch.Tensor, road: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """``prior`` (B, F, prior_maps, G, G): per-step prior maps mixed in with the others (grid_prior). The
        convolutions run in the layout of ``road`` (channels-last from a channels-last encoder input)."""
        b, f, _ = h.shape
        x = self.fc(h.reshape(b * f, -1)).view(b * f, self.channels, 4, 4)
        if _is_channels_last(road):
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.up(x).reshape(b, f, self.c_out, self.g, self.g)
        r = self.road(road)
        if r.shape[-1] != self.g:
            r = F.adaptive_avg_pool2d(r, self.g)
        if self.prior_maps and prior is None:
            raise ValueError("this grid head mixes in prior maps; pass them")
        if not _is_channels_last(road):  # the NCHW path as it was (bench/bench_model.py's base rows)
            parts = [x, r[:, None].expand(b, f, 1, self.g, self.g)] + ([prior.to(x.dtype)] if self.prior_maps else [])
            x = torch.cat(parts, 2)  # (B, F, c_out + 1 + prior_maps, G, G)
            return self.mix(x.reshape(b, f * (self.c_out + 1 + self.prior_maps), self.g, self.g))
        # self.mix (a 1×1 conv per step over [maps, road, priors]) as a weighted sum of the parts: the same
        # products, without concatenating the (B, F, c_out + 1 + prior_maps, G, G) input; the maps' weighted sum is
        # a matmul over their channels-last memory (B, F, G·G, c_out), so that no operand is copied.
        w = self.mix.weight.view(f, -1).to(x.dtype)
        c, gg = self.c_out, self.g * self.g
        maps = x.permute(0, 1, 3, 4, 2).reshape(b, f, gg, c)  # a view: x is channels-last
        out = torch.matmul(maps, w[None, :, :c, None]).view(b, f, self.g, self.g)
        out = out + r.reshape(b, 1, self.g, self.g) * w[None, :, c, None, None]
        if self.prior_maps:
            out = out + torch.einsum("bfchw,fc->bfhw", prior.to(x.dtype), w[:, c + 1:])
        return out + self.mix.bias.to(x.dtype)[None, :, None, None]  # (B, F, G, G)


def _is_channels_last(x: torch.Tensor) -> bool:
    return x.dim() == 4 and not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last)


def grid_loss(logits: torch.Tensor, cell: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean per-step CE over steps with a cell inside the grid. logits (B, F, G, G), cell (B, F) int64."""
    b, f = cell.shape
    tgt = torch.where(valid & (cell >= 0), cell, torch.full_like(cell, -1))
    flat = logits.reshape(b * f, -1).float()
    if (tgt >= 0).sum() == 0:
        return flat.sum() * 0.0
    return F.cross_entropy(flat, tgt.reshape(-1), ignore_index=-1)

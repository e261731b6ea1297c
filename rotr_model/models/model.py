"""``RotrModel``: encoder (§3.2) → decoder (one-shot / GRU) → head (Gaussian, GMM-CVAE, grid map).

Inputs: dense rasters (B, T, 20, H, W) float32 from ``rotr_data.torch.densify``. Targets: ``future_xy``
(B, F, 2) raster-frame metres, ``future_valid`` (B, F), ``future_cell`` (B, F) (−1 outside the grid).
"""

from __future__ import annotations

from typing import Annotated, Any

import torch
import torch.nn.functional as F
from pydantic import BeforeValidator
from torch import nn

from rotr_data.configmodel import StrictConfig, seq_to_tuple
from rotr_data.raster.contract import RasterContract
from rotr_model.context import CONTEXT_FEATURES, ROUTE_STEP_M
from rotr_model.errors import ModelConfigError
from rotr_model.models.decoders import make_decoder
from rotr_model.models.encoder import Encoder, check_temporal
from rotr_model.models.heads import (
    GMMCVAE,
    GaussianHead,
    GridHead,
    categorical_kl,
    gaussian_loss,
    grid_loss,
    gumbel_softmax,
)

HEADS = ("gaussian", "gmm", "grid")
DECODERS = ("oneshot", "gru")
ROAD_CHANNELS = (17, 18, 19)

SIZES: dict[str, dict[str, Any]] = {
    "paper": {"widths": (64, 128, 256, 512, 512), "depths": (2, 2, 3, 3, 3), "latent": 512, "grid_channels": 64},
    "small": {"widths": (16, 24, 32, 48, 64), "depths": (1, 1, 1, 1, 1), "latent": 128, "grid_channels": 32},
    "tiny": {"widths": (4, 8, 8, 16, 16), "depths": (1, 1, 1, 1, 1), "latent": 32, "grid_channels": 8},
    "cpu": {"widths": (16, 24, 32, 48, 64), "depths": (1, 1, 1, 1, 1), "latent": 128, "grid_channels": 16,
            "stem_pool": 2},
    "cpu-lowres": {"widths": (16, 24, 32, 48, 64), "depths": (1, 1, 1, 1, 1), "latent": 128, "grid_channels": 16,
                   "stem_pool": 4},
}
"""Named width/depth presets: ``paper`` (VGG16 widths, 512-d latent), ``small`` (CPU training), ``tiny`` (tests),
``cpu`` (the ``small`` widths after a 2×2 average pool of the 128 px input, ``stem_pool`` = 2: ~4× fewer pixels
per conv; CPU training), ``cpu-lowres`` (departure: the same after a 4×4 pool, 32 px input at 1.56 m per pixel
for the 50 m raster, so ~4× fewer pixels per conv again and a 1 px last map; single-pixel states are averaged
over 16 pixels, which the ``cpu`` results do not cover: an option for a CPU budget, not the ``cpu`` preset's
default)."""


def _ints(value: Any) -> Any:
    """A list or tuple of integers (YAML/JSON lists, numpy integers) -> a tuple of ints."""
    return tuple(int(x) for x in value) if isinstance(value, (list, tuple)) else value


IntTuple = Annotated[tuple[int, ...], BeforeValidator(_ints)]
IntPair = Annotated[tuple[int, int], BeforeValidator(_ints)]
NameTuple = Annotated[tuple[str, ...], BeforeValidator(seq_to_tuple)]

RASTER_FIELDS: dict[str, str] = {"history_frames": "history_frames", "in_channels": "channels",
                                 "size_px": "size_px", "future_steps": "future_steps", "grid_cells": "grid_cells",
                                 "extent_m": "extent_m", "future_dt_s": "future_dt_s"}
"""``ModelConfig`` fields that come from the dataset's raster contract -> the contract's field of each (the
model keeps them as its own fields, so ``config.json`` and checkpoints hold them under these names)."""
_RASTER = RasterContract()


class ModelConfig(StrictConfig):
    """Everything needed to rebuild a model (stored in ``config.json`` and in every checkpoint); a strict model
    (:mod:`rotr_data.configmodel`). An impossible combination is a :class:`ModelConfigError` naming the option."""

    head: str = "gaussian"
    decoder: str = "oneshot"
    history_frames: int = _RASTER.history_frames
    in_channels: int = _RASTER.channels
    size_px: int = _RASTER.size_px
    future_steps: int = _RASTER.future_steps
    grid_cells: int = _RASTER.grid_cells
    extent_m: float = _RASTER.extent_m
    """Raster (and grid) extent (m), for the grid prior maps."""
    widths: IntTuple = (64, 128, 256, 512, 512)
    depths: IntTuple = (2, 2, 3, 3, 3)
    latent: int = 512
    temporal_kernels: IntPair = (3, 4)
    modes: int = 6
    gumbel_tau: float = 0.5
    pos_scale_m: float = 10.0
    grid_channels: int = 64
    stem_pool: int = 1
    channels: NameTuple = ("target", "other", "dynamic", "road")
    kinematics: bool = False
    """Departure from the paper: the target's t0 velocity and acceleration (raster frame; ÷ 10 m/s and
    ÷ 3 m/s², plus the speed) go through a small MLP that is added to the latent before the decoder. The
    paper's model sees them only as single pixels of channels 0–6, which a strided CNN reads poorly."""
    residual: str = "none"
    """Departure from the paper (Gaussian / GMM heads): ``cv`` = the means are offsets from the
    constant-velocity extrapolation ``t0_vel · t`` (``none``: absolute, the paper's); ``route`` = each mean is
    the point of the route prior (``rotr_model.context``: the Rules lane path when the model is given the road,
    else the ray along the target's heading) at the Rules arc length (constant speed, or decelerating to a
    halting stop line: a red light with ``dynamic``, a stop sign; |v₀|·t without the road) plus a learned
    arc-length offset, plus a learned offset in x/y. Both offsets start at zero, so an untrained model predicts
    the Rules baseline (road) or constant velocity. Needs the t0 kinematics (and, for ``route``, the context
    inputs) at run time."""
    context: bool = False
    """Departure from the paper: features of the model's own input groups (``rotr_model.context``: the lead
    vehicle for ``other``, the route's stop line, light state and curvature for ``road``/``dynamic``) go
    through a small MLP that is added to the latent. Groups the model is not given are zeros."""
    grid_prior: bool = False
    """Departure from the paper (grid head): two prior maps per step join the road map in each step's 1×1
    mix: the log-density of a Gaussian (σ = 1 + 0.6·t m) at the route prior's point at |v₀|·t, and the
    distance to the route prior's polyline (both clipped, in [−1, 0])."""
    future_dt_s: float = _RASTER.future_dt_s
    """Time between future steps (s), for the constant-velocity residual."""

    def __init__(self, **data: Any) -> None:
        super().__init__(**data)
        # Checked after validation, outside pydantic: a ModelConfigError (a ValueError) raised in a validator would
        # come out as a ConfigError without the option's name.
        self._check_options()

    def _check_options(self) -> None:
        if self.head not in HEADS:
            raise ModelConfigError(f"--model must be one of {', '.join(HEADS)}, got {self.head!r}")
        if self.decoder not in DECODERS:
            raise ModelConfigError(f"--decoder must be one of {', '.join(DECODERS)}, got {self.decoder!r}")
        check_temporal(self.history_frames, self.temporal_kernels)  # type: ignore[arg-type]
        if self.residual not in ("none", "cv", "route"):
            raise ModelConfigError(f"--residual must be none, cv or route, got {self.residual!r}")
        if self.residual != "none" and self.head == "grid":
            raise ModelConfigError(f"--residual {self.residual} applies to the gaussian and gmm heads, not grid "
                                   "(the grid head's prior is --grid-prior)")
        if self.grid_prior and self.head != "grid":
            raise ModelConfigError("--grid-prior applies to the grid head only")

    @classmethod
    def from_dataset(cls, info: Any, *, size: str = "paper", **kw: Any) -> ModelConfig:
        """Config for a dataset (``DatasetInfo``): frames, channels, size, steps and grid from its raster
        contract (:data:`RASTER_FIELDS`)."""
        if size not in SIZES:
            raise ModelConfigError(f"--size must be one of {', '.join(SIZES)}, got {size!r}")
        base = dict(SIZES[size])
        base.update(kw)
        raster = RasterContract.of(info)
        own = {f: type(getattr(_RASTER, r))(getattr(raster, r)) for f, r in RASTER_FIELDS.items()}
        return cls(**own, **base)

    def raster_fields(self) -> dict[str, Any]:
        """The fields that come from the dataset (:data:`RASTER_FIELDS`), by their ``ModelConfig`` names."""
        return {f: getattr(self, f) for f in RASTER_FIELDS}

    def to_json(self) -> dict[str, Any]:
        return self.model_dump(mode="json")

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> ModelConfig:
        """A config from its :meth:`to_json` (keys of another rotr version that this one lacks are ignored)."""
        return cls(**{k: v for k, v in d.items() if k in cls.model_fields})


class RotrModel(nn.Module):
    """Encoder + decoder + head. ``forward`` returns the head's training outputs; ``predict`` the test-time ones."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg.in_channels, cfg.history_frames, cfg.size_px, cfg.widths, cfg.depths,
                               cfg.latent, cfg.temporal_kernels, cfg.stem_pool)
        self.decoder = make_decoder(cfg.decoder, cfg.latent, cfg.future_steps)
        if cfg.head in ("gaussian", "gmm"):
            self.gauss = GaussianHead(self.decoder.dim, cfg.pos_scale_m)
            if cfg.residual == "route":
                self.arc = nn.Linear(self.decoder.dim, 1)  # arc-length offset along the route (÷ pos_scale)
                with torch.no_grad():  # start exactly at the prior (the Rules path and speed profile)
                    self.arc.weight.zero_()
                    self.arc.bias.zero_()
                    self.gauss.fc.weight[:2].zero_()
                    self.gauss.fc.bias[:2].zero_()
        if cfg.context:
            self.ctx = nn.Sequential(nn.Linear(CONTEXT_FEATURES, 64), nn.ReLU(inplace=True),
                                     nn.Linear(64, cfg.latent))
        if cfg.head == "gmm":
            self.cvae = GMMCVAE(cfg.latent, cfg.future_steps, cfg.modes, cfg.gumbel_tau, scale=cfg.pos_scale_m)
        if cfg.kinematics:
            self.kin = nn.Sequential(nn.Linear(KIN_FEATURES, 64), nn.ReLU(inplace=True), nn.Linear(64, cfg.latent))
        if cfg.head == "grid":
            self.grid = GridHead(self.decoder.dim, cfg.future_steps, cfg.grid_cells, cfg.size_px // cfg.stem_pool,
                                 channels=cfg.grid_channels, prior_maps=2 if cfg.grid_prior else 0)

    # ------------------------------------------------------------------ inputs
    def _road(self, x: torch.Tensor) -> torch.Tensor:
        """The road channels of the last frame (B, 3, H, W), channels-last when the encoder runs so (the grid
        head's convolutions follow)."""
        road = x[:, -1, list(ROAD_CHANNELS)]
        return road.contiguous(memory_format=torch.channels_last) if self.encoder.channels_last else road

    def _latent(self, x: torch.Tensor, kin: torch.Tensor | None, ctx: dict[str, torch.Tensor] | None
                ) -> torch.Tensor:
        lat = self.encoder(x)
        if self.cfg.kinematics:
            if kin is None:
                raise ValueError("this model takes the t0 kinematics (kin) as an input")
            lat = lat + self.kin(kin_features(kin).to(lat.dtype))
        if self.cfg.context:
            lat = lat + self.ctx(_need_ctx(ctx)["feat"].to(lat.dtype))
        return lat

    def _trunk(self, x: torch.Tensor, kin: torch.Tensor | None, ctx: dict[str, torch.Tensor] | None) -> tuple[
            torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
        """What training and test time share: x pooled by ``stem_pool``, the latent, the constant-velocity
        means (``_cv``), the route polyline and its arc lengths (None without ``ctx``)."""
        x = self.encoder.prepool(x)
        lat = self._latent(x, kin, ctx)
        cv = self._cv(kin, lat.dtype)
        route = ctx["route_xy"] if ctx is not None else None
        route_s = ctx.get("route_s") if ctx is not None else None
        return x, lat, cv, route, route_s

    def _cv(self, kin: torch.Tensor | None, dtype: torch.dtype) -> torch.Tensor | None:
        """Constant-velocity means (B, F, 2) m for ``residual: cv`` (None otherwise)."""
        if self.cfg.residual != "cv":
            return None
        if kin is None:
            raise ValueError("a residual model needs the t0 kinematics (kin) as an input")
        ts = torch.arange(1, self.cfg.future_steps + 1, device=kin.device, dtype=dtype) * self.cfg.future_dt_s
        return kin[:, None, :2].to(dtype) * ts[None, :, None]  # (B, F, 2)

    def _gauss(self, h: torch.Tensor, cv: torch.Tensor | None, kin: torch.Tensor | None = None,
               route: torch.Tensor | None = None, route_s: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        o = self.gauss(h)
        if cv is not None:
            o["mu"] = o["mu"] + cv.to(o["mu"].dtype)
        if self.cfg.residual == "route":
            if kin is None or route is None:
                raise ValueError("a route-residual model needs the t0 kinematics and the route prior")
            ts = torch.arange(1, self.cfg.future_steps + 1, device=h.device, dtype=h.dtype) * self.cfg.future_dt_s
            base = route_s.to(h.dtype) if route_s is not None else \
                kin[:, :2].to(h.dtype).norm(dim=1)[:, None] * ts[None]
            s = base + self.arc(h)[..., 0] * self.cfg.pos_scale_m
            o["mu"] = o["mu"] + route_points(route.to(h.dtype), s)
        return o

    # ------------------------------------------------------------------ training
    def forward(self, x: torch.Tensor, future_xy: torch.Tensor | None = None,
                future_valid: torch.Tensor | None = None, kin: torch.Tensor | None = None,
                ctx: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """x (B, T, C, H, W). Gaussian: μ/log σ/ρ (B, F, ...); GMM (needs the future): the same for z ~ q plus
        q/p logits (B, k); grid: logits (B, F, G, G). x may come pooled by ``stem_pool`` already. ``kin``
        (B, 4): t0 velocity and acceleration in the raster frame (m/s, m/s²), for ``kinematics`` /
        ``residual`` models (``rotr_model.data.kinematics``); ``ctx``: ``rotr_model.context.context_inputs`` for
        ``context`` / ``residual: route`` / ``grid_prior`` models."""
        x, lat, cv, route, route_s = self._trunk(x, kin, ctx)
        if self.cfg.head == "gaussian":
            return self._gauss(self.decoder(lat), cv, kin, route, route_s)
        if self.cfg.head == "grid":
            return {"logits": self.grid(self.decoder(lat), self._road(x), self._prior_maps(kin, ctx))}
        p_logits = self.cvae.prior(lat)
        if future_xy is None or future_valid is None:
            raise ValueError("the GMM-CVAE needs future_xy/future_valid in training (use predict at test time)")
        q_logits = self.cvae.recognition_logits(lat, future_xy, future_valid)
        z = gumbel_softmax(q_logits.float(), self.cfg.gumbel_tau).to(lat.dtype)
        out = self._gauss(self.decoder(lat + self.cvae.embed(z)), cv, kin, route, route_s)
        out.update(q_logits=q_logits, p_logits=p_logits)
        return out

    def loss(self, out: dict[str, torch.Tensor], batch: dict[str, Any], *, mse: bool = False,
             mean_loss: str = "nll") -> tuple[torch.Tensor, dict[str, float]]:
        """Scalar loss (float32) and its parts. ``mse``: MSE pretraining of the Gaussian/GMM means.
        ``mean_loss`` (Gaussian/GMM): ``nll`` (the paper's) or ``l2`` (``rotr_model.train.TrainConfig``)."""
        valid = batch["future_valid"]
        if self.cfg.head == "grid":
            loss = grid_loss(out["logits"], batch["future_cell"], valid)
            return loss, {"ce": float(loss.detach())}
        o = {k: v.float() for k, v in out.items()}
        rec = gaussian_loss(o, batch["future_xy"].float(), valid, mse=mse, mean_l2=mean_loss == "l2")
        if self.cfg.head == "gaussian":
            return rec, {("mse" if mse else "nll"): float(rec.detach())}
        kl = categorical_kl(o["q_logits"], o["p_logits"]).mean()
        loss = rec + kl
        return loss, {("mse" if mse else "nll"): float(rec.detach()), "kl": float(kl.detach())}

    # ------------------------------------------------------------------ test time
    def _prior_maps(self, kin: torch.Tensor | None, ctx: dict[str, torch.Tensor] | None) -> torch.Tensor | None:
        if not self.cfg.grid_prior:
            return None
        if kin is None:
            raise ValueError("a grid-prior model needs the t0 kinematics")
        c = _need_ctx(ctx)
        return prior_maps(c["route_xy"].float(), kin.float(), self.cfg, c.get("route_s"))

    @torch.no_grad()
    def predict(self, x: torch.Tensor, kin: torch.Tensor | None = None,
                ctx: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        """Gaussian / GMM: ``mu`` (B, K, F, 2) m, ``sigma`` (B, K, F, 2) m, ``rho`` (B, K, F), ``prob`` (B, K)
        (K = 1 or the k modes weighted by the prior). Grid: ``log_probs`` (B, F, G, G) (per-step log-softmax)."""
        x, lat, cv, route, route_s = self._trunk(x, kin, ctx)
        if self.cfg.head == "grid":
            logits = self.grid(self.decoder(lat), self._road(x), self._prior_maps(kin, ctx)).float()
            b, f, g, _ = logits.shape
            return {"log_probs": F.log_softmax(logits.view(b, f, -1), -1).view(b, f, g, g)}
        if self.cfg.head == "gaussian":
            o = self._gauss(self.decoder(lat), cv, kin, route, route_s)
            prob = torch.ones(lat.shape[0], 1, device=lat.device)
            return {"mu": o["mu"][:, None].float(), "sigma": o["log_sigma"][:, None].float().exp(),
                    "rho": o["rho"][:, None].float(), "prob": prob}
        k = self.cfg.modes
        b = lat.shape[0]
        eye = torch.eye(k, device=lat.device, dtype=lat.dtype)
        lat_k = (lat[:, None] + self.cvae.embed(eye)[None]).reshape(b * k, -1)
        o = self._gauss(self.decoder(lat_k), None if cv is None else cv.repeat_interleave(k, 0),
                        None if kin is None else kin.repeat_interleave(k, 0),
                        None if route is None else route.repeat_interleave(k, 0),
                        None if route_s is None else route_s.repeat_interleave(k, 0))
        f = self.cfg.future_steps
        return {"mu": o["mu"].view(b, k, f, 2).float(), "sigma": o["log_sigma"].view(b, k, f, 2).float().exp(),
                "rho": o["rho"].view(b, k, f).float(), "prob": F.softmax(self.cvae.prior(lat).float(), -1)}


KIN_FEATURES = 5


def kin_features(kin: torch.Tensor) -> torch.Tensor:
    """(B, 4) t0 velocity (m/s) and acceleration (m/s²) -> (B, 5) O(1) features: v / 10, a / 3, |v| / 10."""
    k = kin.float()
    return torch.cat([k[:, :2] / 10.0, k[:, 2:4] / 3.0, k[:, :2].norm(dim=1, keepdim=True) / 10.0], 1)


def _need_ctx(ctx: dict[str, torch.Tensor] | None) -> dict[str, torch.Tensor]:
    if ctx is None:
        raise ValueError("this model takes the context inputs (rotr_model.context.context_inputs)")
    return ctx


def route_points(route: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Points (B, F, 2) of polylines ``route`` (B, P, 2) sampled every ROUTE_STEP_M at arc lengths s (B, F) m,
    linear between samples, clamped to the polyline; differentiable in s."""
    p = route.shape[1]
    u = (s / ROUTE_STEP_M).clamp(0.0, p - 1.0)
    i0 = u.detach().floor().clamp(max=p - 2).long()
    w = (u - i0.to(u.dtype))[..., None]
    a = torch.gather(route, 1, i0[..., None].expand(-1, -1, 2))
    b = torch.gather(route, 1, (i0 + 1)[..., None].expand(-1, -1, 2))
    return a + w * (b - a)


_CELL_CENTRES: dict[tuple[int, float, str], torch.Tensor] = {}


def prior_maps(route: torch.Tensor, kin: torch.Tensor, cfg: ModelConfig, route_s: torch.Tensor | None = None
               ) -> torch.Tensor:
    """(B, F, 2, G, G) grid prior maps (``ModelConfig.grid_prior``): per step, the clipped log-density
    −min(d²/2σ², 8)/8 of the route point at arc length ``route_s`` (the Rules speed profile; default |v₀|·t)
    (σ = 1 + 0.6·t m), and −min(d²/2·1.5², 8)/8 of
    the distance d to the route polyline. Cell centres follow ``rotr_model.gridmap.GridGeometry`` (centred)."""
    g = cfg.grid_cells
    extent = float(cfg.extent_m)
    key = (g, extent, str(route.device))
    if key not in _CELL_CENTRES:
        c = (torch.arange(g, dtype=torch.float32) + 0.5) * (extent / g) - extent / 2
        yy, xx = torch.meshgrid(-c, c, indexing="ij")  # row r: y = extent/2 − (r + 0.5)·cell
        _CELL_CENTRES[key] = torch.stack([xx, yy], -1).reshape(-1, 2).to(route.device)
    cells = _CELL_CENTRES[key]  # (G², 2)
    f = cfg.future_steps
    ts = torch.arange(1, f + 1, device=route.device, dtype=torch.float32) * cfg.future_dt_s
    s = route_s.float() if route_s is not None else kin[:, :2].norm(dim=1)[:, None] * ts[None]
    pt = route_points(route, s)  # (B, F, 2)
    d2 = ((cells[None, None] - pt[:, :, None]) ** 2).sum(-1)  # (B, F, G²)
    sig = 1.0 + 0.6 * ts
    point = -(d2 / (2 * sig[None, :, None] ** 2)).clamp(max=8.0) / 8.0
    dl = torch.cdist(cells[None].expand(route.shape[0], -1, -1), route).min(-1).values  # (B, G²)
    line = -(dl ** 2 / (2 * 1.5 ** 2)).clamp(max=8.0) / 8.0
    b = route.shape[0]
    return torch.stack([point, line[:, None].expand(b, f, -1)], 2).view(b, f, 2, g, g)


def build_model(cfg: ModelConfig) -> RotrModel:
    return RotrModel(cfg)

"""Decoders from the latent (B, L) to per-step embeddings (B, F, D) consumed by the heads (§3.3)."""

from __future__ import annotations

import torch
from torch import nn


class OneShotDecoder(nn.Module):
    """All F steps at once: Linear(L → F·D) + ReLU, reshaped to (B, F, D)."""

    def __init__(self, latent: int, steps: int, dim: int | None = None) -> None:
        super().__init__()
        self.steps, self.dim = steps, dim or latent
        self.fc = nn.Sequential(nn.Linear(latent, steps * self.dim), nn.ReLU(inplace=True))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.fc(z).view(z.shape[0], self.steps, self.dim)


class GRUDecoder(nn.Module):
    """The RNN decoder: one GRU cell (hidden = L, 512 by default) unrolled F times. The hidden state starts at
    the latent; the first input is a learned start vector, and each later input is the cell's previous output
    (fed back). Output: the hidden state after each step, (B, F, L)."""

    def __init__(self, latent: int, steps: int) -> None:
        super().__init__()
        self.steps, self.dim = steps, latent
        self.cell = nn.GRUCell(latent, latent)
        self.start = nn.Parameter(torch.zeros(latent))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = z
        inp = self.start.expand_as(z)
        outs = []
        for _ in range(self.steps):
            h = self.cell(inp, h)
            outs.append(h)
            inp = h
        return torch.stack(outs, 1)


def make_decoder(kind: str, latent: int, steps: int) -> nn.Module:
    if kind == "oneshot":
        return OneShotDecoder(latent, steps)
    if kind == "gru":
        return GRUDecoder(latent, steps)
    raise ValueError(f"unknown decoder {kind!r}: use oneshot or gru")

"""Forward/backward time per batch of every head (and decoder) on synthetic rasters: CPU, and CUDA with and
without AMP when available.

    python bench/bench_model.py [--size paper|small|tiny] [--batch 16] [--steps 5] [--devices cpu,cuda]
"""

from __future__ import annotations

import argparse
import time

import torch

from rotr_model.models import ModelConfig, RotrModel
from rotr_model.models.model import SIZES


def bench(head: str, decoder: str, size: str, batch: int, steps: int, device: str, amp: bool) -> tuple[float, float]:
    torch.manual_seed(0)
    m = RotrModel(ModelConfig(head=head, decoder=decoder, **SIZES[size])).to(device)
    opt = torch.optim.Adam(m.parameters(), 1e-4)
    x = torch.randn(batch, 6, 20, 128, 128, device=device)
    t = {"future_xy": torch.randn(batch, 5, 2, device=device) * 10,
         "future_valid": torch.ones(batch, 5, dtype=torch.bool, device=device),
         "future_cell": torch.randint(0, 4096, (batch, 5), device=device)}
    dt = torch.bfloat16 if device == "cuda" and torch.cuda.is_bf16_supported() else torch.float16

    def ctx():  # noqa: ANN202
        return torch.autocast("cuda", dtype=dt) if amp else torch.autocast("cpu", enabled=False)

    def sync() -> None:
        if device == "cuda":
            torch.cuda.synchronize()

    fw, fb = [], []
    for i in range(steps + 1):
        sync()
        t0 = time.perf_counter()
        with ctx():
            out = m(x, t["future_xy"], t["future_valid"])
        loss, _ = m.loss(out, t)
        sync()
        t1 = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sync()
        t2 = time.perf_counter()
        if i:  # first step is warm-up
            fw.append(t1 - t0)
            fb.append(t2 - t0)
    return 1000 * sum(fw) / len(fw), 1000 * sum(fb) / len(fb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="small", choices=list(SIZES))
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--devices", default="cpu,cuda")
    a = ap.parse_args()
    devs = [d for d in a.devices.split(",") if d == "cpu" or (d == "cuda" and torch.cuda.is_available())]
    print(f"size={a.size} batch={a.batch} torch {torch.__version__}"
          + (f" gpu={torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""))
    print(f"{'head':9s} {'decoder':8s} {'device':10s} {'forward ms':>11s} {'fwd+bwd ms':>11s}")
    for head in ("gaussian", "gmm", "grid"):
        for dec in ("oneshot", "gru"):
            for d in devs:
                for amp in ((False, True) if d == "cuda" else (False,)):
                    f, b = bench(head, dec, a.size, a.batch, a.steps, d, amp)
                    print(f"{head:9s} {dec:8s} {d + ('+amp' if amp else ''):10s} {f:11.1f} {b:11.1f}", flush=True)


if __name__ == "__main__":
    main()

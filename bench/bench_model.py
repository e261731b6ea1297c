"""Training throughput of every head (and decoder): forward and forward+backward+Adam step per batch on synthetic
rasters, as ms per batch and events/s; CPU, and CUDA with and without AMP when available. Presets with
``stem_pool`` p > 1 get (128/p)² input, as in training, where ``rotr_model.data.densify_pooled`` builds it.

    python bench/bench_model.py [--sizes small,cpu] [--heads gaussian,grid] [--batch 16] [--steps 3]
                                [--devices cpu,cuda] [--threads 2] [--data DIR]

``--data DIR`` also times the data path of a real dataset (read + collate of compact batches, densify to
float32) in events/s, so the model numbers can be compared with what the loader can feed.
``--ref PATH``: a folder holding another ``rotr_model`` package (e.g. ``git archive HEAD rotr_model | tar -x -C
/tmp/old``); its models are timed interleaved with the current ones (same load), rows marked ``ref``: the
baseline of a change (without it the table stands alone, beside the data path's events/s).

    python bench/bench_model.py --smoke [--data DIR]   # seconds: the tiny size, batch 2, 1 step, CPU
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import Any

import smoke
import torch


def _models_module(ref: str | None) -> Any:
    if ref is None:
        return importlib.import_module("rotr_model.models.model")
    saved = {k: v for k, v in sys.modules.items() if k == "rotr_model" or k.startswith("rotr_model.")}
    for k in saved:
        del sys.modules[k]
    sys.path.insert(0, ref)
    try:
        mod = importlib.import_module("rotr_model.models.model")
    finally:
        sys.path.remove(ref)
        for k in [k for k in sys.modules if k == "rotr_model" or k.startswith("rotr_model.")]:
            del sys.modules[k]
        sys.modules.update(saved)
    return mod


def bench(mod: Any, head: str, decoder: str, size: str, batch: int, steps: int, device: str, amp: bool
          ) -> tuple[float, float]:
    torch.manual_seed(0)
    m = mod.RotrModel(mod.ModelConfig(head=head, decoder=decoder, **mod.SIZES[size])).to(device)
    opt = torch.optim.Adam(m.parameters(), 1e-4)
    side = 128 // mod.SIZES[size].get("stem_pool", 1)  # pooled presets get their input pooled at load time
    x = torch.randn(batch, 6, 20, side, side, device=device)
    t = {"future_xy": torch.randn(batch, 5, 2, device=device) * 10,
         "future_valid": torch.ones(batch, 5, dtype=torch.bool, device=device),
         "future_cell": torch.randint(0, 4096, (batch, 5), device=device)}
    dt = torch.bfloat16 if device == "cuda" and torch.cuda.is_bf16_supported() else torch.float16

    def ctx() -> Any:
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


def bench_data(path: str, batch: int, n_batches: int, channels: tuple[str, ...] | None) -> tuple[float, float]:
    """events/s of (read + collate) and of densify on the train split."""
    from rotr_model.data import open_dataset

    src = open_dataset(path)
    it = src.batches("train", batch, shuffle=True, seed=0)
    t_read = t_dense = 0.0
    n = 0
    for _ in range(n_batches):
        t0 = time.perf_counter()
        b = next(it)
        t1 = time.perf_counter()
        src.densify(b, channels=channels, device="cpu")
        t2 = time.perf_counter()
        t_read += t1 - t0
        t_dense += t2 - t1
        n += len(b["event_id"])
    return n / t_read, n / t_dense


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default=None, help="One size (kept for compatibility; see --sizes).")
    ap.add_argument("--sizes", default="small,cpu")
    ap.add_argument("--heads", default="gaussian,gmm,grid")
    ap.add_argument("--decoders", default="oneshot,gru")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--devices", default="cpu,cuda")
    ap.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0: torch's default).")
    ap.add_argument("--data", default=None, help="Dataset folder: also time read+collate and densify.")
    ap.add_argument("--ref", default=None, help="Folder with a reference rotr_model package to time alongside.")
    ap.add_argument("--data-batches", type=int, default=8, help="batches read and densified with --data")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.smoke:  # every head and decoder, at the test size; the data path on 2 batches when --data is given
        a.size, a.batch, a.steps, a.devices, a.data_batches = "tiny", 2, 1, "cpu", 2
    if a.threads:
        torch.set_num_threads(a.threads)
    sizes = [a.size] if a.size else a.sizes.split(",")
    devs = [d for d in a.devices.split(",") if d == "cpu" or (d == "cuda" and torch.cuda.is_available())]
    mods = [("", _models_module(None))] + ([("ref", _models_module(a.ref))] if a.ref else [])
    print(f"batch={a.batch} threads={torch.get_num_threads()} torch {torch.__version__}"
          + (f" gpu={torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""))
    if a.data:
        r, d = bench_data(a.data, a.batch, a.data_batches, None)
        print(f"data {a.data}: read+collate {r:.0f} ev/s, densify {d:.0f} ev/s")
    print(f"{'size':6s} {'tree':4s} {'head':9s} {'decoder':8s} {'device':10s} {'fwd ms':>8s} {'fwd+bwd ms':>11s} "
          f"{'train ev/s':>10s}")
    for size in sizes:
        for head in a.heads.split(","):
            for dec in a.decoders.split(","):
                for d in devs:
                    for amp in ((False, True) if d == "cuda" else (False,)):
                        for tag, mod in mods:
                            if size not in mod.SIZES:
                                continue
                            f, b = bench(mod, head, dec, size, a.batch, a.steps, d, amp)
                            print(f"{size:6s} {tag:4s} {head:9s} {dec:8s} {d + ('+amp' if amp else ''):10s} "
                                  f"{f:8.1f} {b:11.1f} {1000 * a.batch / b:10.1f}", flush=True)


if __name__ == "__main__":
    main()

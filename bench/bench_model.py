"""Training throughput of every head (and decoder): forward and forward+backward+Adam step per batch on synthetic
rasters, as the median ms per batch and events/s; CPU, and CUDA with and without AMP when available. Presets with
``stem_pool`` p > 1 get (128/p)² input, as in training, where ``rotr_model.data.densify_pooled`` builds it.

Every row is timed on two paths, in alternating blocks of steps (same load), with their ratio: ``base``, the
code as it was before the channels-last rewrite (contiguous NCHW input, ``Encoder.channels_last`` off, glibc's
settled malloc thresholds; the dense input from bench/baseline_train.py, which takes it from git history at run
time: without the history the data path's ``base`` figures are left out with a note), and ``new``, what training
runs now (input laid out channels-last, NHWC/NDHWC convolutions, ``rotr_model.train.reuse_large_allocations``).
``--paths new`` times one; ``--paths base,new,bf16`` adds ``bf16``: the new path under CPU bf16 autocast, a
measurement of what bf16 would give on a CPU with bf16 instructions (other numerics; training does not use it).
The first line gives the machine's load (``os.getloadavg``): the figures of a shared machine move with it, their
ratio much less. ``--steps``: timed steps per row, in two blocks.

    python bench/bench_model.py --sizes cpu,paper --heads gaussian,gmm,grid --decoders oneshot --batch 32 \
        --threads 2 --data DIR

    python bench/bench_model.py [--sizes small,cpu] [--heads gaussian,grid] [--batch 16] [--steps 3]
                                [--devices cpu,cuda] [--threads 2] [--data DIR]

``--data DIR`` also times the data path of a real dataset (read + collate of compact batches; densify to
float32 at each size's resolution, base and new) in events/s, so the model numbers can be compared with what the
loader can feed.
``--ref PATH``: a folder holding another ``rotr_model`` package (e.g. ``git archive HEAD rotr_model | tar -x -C
/tmp/old``); its models are timed interleaved with the current ones (same load), rows marked ``ref``: the
baseline of a change (without it the table stands alone, beside the data path's events/s).

    python bench/bench_model.py --smoke [--data DIR]   # seconds: the tiny size, batch 2, 1 step, CPU
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
from typing import Any

import baseline_train
import gitref
import smoke
import torch

from rotr_model.train import reuse_large_allocations

PATHS = ("base", "new", "bf16")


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


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    """(B, T, C, H, W) with memory (B, T, H, W, C), as rotr_model.data's dense inputs are laid out."""
    return x.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)


def bench(variants: list[tuple[str, Any, str]], head: str, decoder: str, size: str, batch: int, steps: int,
          device: str, amp: bool) -> dict[str, tuple[float, float]]:
    """Median (fwd ms, fwd+bwd+step ms) of each (tag, models module, path) variant, in alternating blocks."""
    side = 128 // variants[0][1].SIZES[size].get("stem_pool", 1)  # pooled presets get their input pooled at load
    torch.manual_seed(0)
    x0 = torch.randn(batch, 6, 20, side, side, device=device)
    t = {"future_xy": torch.randn(batch, 5, 2, device=device) * 10,
         "future_valid": torch.ones(batch, 5, dtype=torch.bool, device=device),
         "future_cell": torch.randint(0, 4096, (batch, 5), device=device)}
    dt = torch.bfloat16 if device == "cuda" and torch.cuda.is_bf16_supported() else torch.float16
    runs = []
    for tag, mod, path in variants:
        torch.manual_seed(0)
        m = mod.RotrModel(mod.ModelConfig(head=head, decoder=decoder, **mod.SIZES[size])).to(device)
        if hasattr(m.encoder, "channels_last"):  # a --ref tree from before the option runs its own (NCHW) path
            m.encoder.channels_last = path != "base"
        x = _channels_last(x0) if path != "base" else x0
        runs.append((tag, path, m, torch.optim.Adam(m.parameters(), 1e-4), x, [], []))

    def ctx(path: str) -> Any:
        if path == "bf16" and device == "cpu":
            return torch.autocast("cpu", dtype=torch.bfloat16)
        return torch.autocast("cuda", dtype=dt) if amp else torch.autocast("cpu", enabled=False)

    def sync() -> None:
        if device == "cuda":
            torch.cuda.synchronize()

    # Blocks of steps, alternating between the variants twice (same load): each block starts with a warm-up step
    # under its own allocator setting, which a step-by-step alternation would undo (reuse_large_allocations).
    for _round in range(2):
        for _tag, path, m, opt, x, fw, fb in runs:
            reuse_large_allocations(path != "base")
            for i in range(max(1, steps // 2) + 1):
                sync()
                t0 = time.perf_counter()
                with ctx(path):
                    out = m(x, t["future_xy"], t["future_valid"])
                loss, _ = m.loss(out, t)
                sync()
                t1 = time.perf_counter()
                opt.zero_grad()
                loss.backward()
                opt.step()
                sync()
                t2 = time.perf_counter()
                if i:  # the block's first step is its warm-up
                    fw.append(t1 - t0)
                    fb.append(t2 - t0)
    # medians: on a shared machine a step now and then waits for a core
    return {f"{tag}{path}": (1000 * statistics.median(fw), 1000 * statistics.median(fb))
            for tag, path, _m, _o, _x, fw, fb in runs}


def bench_data(path: str, batch: int, n_batches: int, pool: int, paths: list[str]) -> dict[str, float]:
    """events/s of (read + collate) and of densify on the train split (cycled), base and new, alternating."""
    from rotr_model.data import densify_pooled, open_dataset

    src = open_dataset(path)
    n_train = src.num_events("train")
    if n_train == 0:
        return {}
    t_read, n, got = 0.0, 0, []
    while len(got) < n_batches:
        it = src.batches("train", batch, shuffle=True, seed=len(got))
        while len(got) < n_batches:
            t0 = time.perf_counter()
            b = next(it, None)
            if b is None:
                break
            t_read += time.perf_counter() - t0
            n += len(b["event_id"])
            got.append(b)

    def new(b: dict) -> Any:
        return densify_pooled(b, None, "cpu", pool) if pool > 1 else src.densify(b, device="cpu")

    def base(b: dict) -> Any:
        return baseline_train.densify_pooled(b, None, "cpu", pool) if pool > 1 else \
            baseline_train.densify(b, device="cpu")

    fns = {"base": base, "new": new}
    spent = dict.fromkeys(paths, 0.0)
    for _round in range(2):  # blocks, alternating, each after a warm-up under its allocator setting
        for p in paths:
            reuse_large_allocations(p == "new")
            fns[p](got[0])
            for b in got:
                t0 = time.perf_counter()
                fns[p](b)
                spent[p] += time.perf_counter() - t0
    n *= 2
    return {"read+collate": n / t_read, **{f"densify {p}": n / spent[p] for p in paths}}


def _base_input_available() -> bool:
    """Whether bench/baseline_train.py can give the previous input path (it needs the git history); prints a note
    when it cannot."""
    try:
        baseline_train.densify  # noqa: B018 - the lookup loads the previous code from git history
    except gitref.HistoryUnavailableError as exc:
        print(f"note: the data path's base figures are left out: {exc}", flush=True)
        return False
    return True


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
    ap.add_argument("--data-batches", type=int, default=8, help="batches read and densified with --data (the "
                    "train split cycled when it has fewer)")
    ap.add_argument("--paths", default="base,new", help="base (the code before the channels-last rewrite), new "
                    "(what training runs now), bf16 (new under CPU bf16 autocast; a measurement only), comma-separated "
                    "(default base,new), in alternating blocks of steps.")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.smoke:  # every head and decoder, at the test size; the data path on 2 batches when --data is given
        a.size, a.batch, a.steps, a.devices, a.data_batches = "tiny", 2, 1, "cpu", 2
    if a.threads:
        torch.set_num_threads(a.threads)
    sizes = [a.size] if a.size else a.sizes.split(",")
    devs = [d for d in a.devices.split(",") if d == "cpu" or (d == "cuda" and torch.cuda.is_available())]
    paths = [p for p in a.paths.split(",") if p]
    bad = [p for p in paths if p not in PATHS]
    if bad or not paths:
        sys.exit(f"error: --paths: unknown path(s) {bad}; choose from {','.join(PATHS)}")
    mods = [("", _models_module(None))] + ([("ref", _models_module(a.ref))] if a.ref else [])
    variants = [(tag, mod, p) for tag, mod in mods for p in (paths if not tag else ["base"])]
    data_paths = [p for p in paths if p != "bf16"]
    if a.data and "base" in data_paths and not _base_input_available():
        data_paths.remove("base")
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"batch={a.batch} threads={torch.get_num_threads()} torch {torch.__version__} cores={os.cpu_count()} "
          f"load={load[0]:.2f},{load[1]:.2f},{load[2]:.2f}"
          + (f" gpu={torch.cuda.get_device_name()}" if torch.cuda.is_available() else ""))
    if a.data:
        for size in sizes:
            pool = int(mods[0][1].SIZES[size].get("stem_pool", 1))
            r = bench_data(a.data, a.batch, a.data_batches, pool, data_paths)
            ratio = f"  new/base {r['densify new'] / r['densify base']:.2f}x" if len(r) == 3 else ""
            print(f"data {a.data} ({size}, {128 // pool} px): "
                  + ", ".join(f"{k} {v:.0f} ev/s" for k, v in r.items()) + ratio)
    print(f"{'size':6s} {'path':8s} {'head':9s} {'decoder':8s} {'device':10s} {'fwd ms':>8s} {'fwd+bwd ms':>11s} "
          f"{'train ev/s':>10s}")
    for size in sizes:
        for head in a.heads.split(","):
            for dec in a.decoders.split(","):
                for d in devs:
                    for amp in ((False, True) if d == "cuda" else (False,)):
                        vs = [v for v in variants if size in v[1].SIZES]
                        if not vs:
                            continue
                        res = bench(vs, head, dec, size, a.batch, a.steps, d, amp)
                        dev = d + ("+amp" if amp else "")
                        for name, (f, b) in res.items():
                            print(f"{size:6s} {name:8s} {head:9s} {dec:8s} {dev:10s} {f:8.1f} {b:11.1f} "
                                  f"{1000 * a.batch / b:10.1f}", flush=True)
                        for p in ("new", "bf16"):
                            if "base" in res and p in res:
                                print(f"{size:6s} {p + '/base':8s} {head:9s} {dec:8s} {dev:10s} "
                                      f"{res['base'][0] / res[p][0]:7.2f}x {res['base'][1] / res[p][1]:10.2f}x "
                                      f"{res['base'][1] / res[p][1]:9.2f}x", flush=True)

if __name__ == "__main__":
    main()

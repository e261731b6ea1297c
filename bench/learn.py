"""Learning benchmark on CPU: build a sample world of a few hours, evaluate Linear and the rules baseline, train
small Gaussian (all channels), Gaussian (no road) and grid (all channels) models and print Table-2-style results
with 95 % bootstrap intervals over test intersections.

    python bench/learn.py --out /tmp/learn                 # default: 4 h world (~3 min build), ~40 min on 2 cores
    python bench/learn.py --out /tmp/learn-quick --quick   # smoke run (10 min world, a few batches)

The dataset build is not counted in the training budget. Every model is the ``cpu`` preset (``small`` widths
after a 2×2 average pool of the input, ``rotr_model.models.model.SIZES``) trained with Adam for up to
``--epochs`` epochs within ``--train-seconds`` each; the checkpoint of the best validation loss is evaluated.

Channel groups (``rotr_data.raster.spec``): all = target (0–6), other (7–13), dynamic (14–16: entity boxes and
traffic-light lane masks) and road (17–19). "No road" keeps only target and other (0–13): road R *and* dynamic D
are zeroed, because D's traffic-light masks paint the junction lanes and so carry road geometry too.

Expected qualitatively: Gaussian (all channels) beats Linear at 5 s mean L2; removing the road makes 5 s worse;
grid oracle top-5 beats grid top-1. The grid rows are scored on the first ``--grid-eval-events`` test events
(the trajectory DP is the cost), the others on the whole test split.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import yaml


def build(out: Path, hours: float) -> Path:
    data = out / "data"
    if (data / "manifest.json").is_file() and (data / "shards").is_dir():
        return data
    root = Path(__file__).resolve().parents[1]
    recipe = yaml.safe_load((root / "pipelines" / "sample_world.yaml").read_text())
    recipe["name"] = "sample_world_learn"
    recipe["sample_world"]["duration_s"] = int(hours * 3600)
    recipe["sample_world"]["log_duration_s"] = min(600, int(hours * 3600))
    out.mkdir(parents=True, exist_ok=True)
    (out / "recipe.yaml").write_text(yaml.safe_dump(recipe, sort_keys=False))
    exe = [sys.executable, "-m", "rotr_data"]
    subprocess.run([*exe, "build", "--recipe", str(out / "recipe.yaml"), "--out", str(data), "-j", "2", "-q",
                    "--val-fraction", "0.1"], check=True)
    if not (data / "shards").is_dir():  # older rotr_data: build stops before the rasters
        subprocess.run([*exe, "rasterize", str(data), "-j", "2", "-q"], check=True)
    return data


def data_summary(src: object, split: str = "test") -> str:
    """Share of stationary targets and of future steps outside the grid (context for the table)."""
    import numpy as np

    from rotr_model.evaluate import collect_truth

    t = collect_truth(src, split)
    speed = np.linalg.norm(t.t0_vel, axis=-1)
    last = t.future_xy[:, -1]
    disp = np.linalg.norm(last, axis=-1)
    ok = t.future_valid[:, -1]
    return (f"{split}: {len(speed)} events; t0 speed < 0.5 m/s: {np.mean(speed < 0.5):.1%}; 5 s displacement < 1 m: "
            f"{np.mean(disp[ok] < 1.0):.1%}; median 5 s displacement {np.median(disp[ok]):.1f} m; future steps outside "
            f"the grid: {np.mean((t.future_cell < 0)[t.future_valid]):.1%}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--hours", type=float, default=4.0)
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--train-seconds", type=float, default=650.0, help="Training time budget per model (s).")
    ap.add_argument("--size", default="cpu")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2, help="torch threads (2 cores).")
    ap.add_argument("--max-batches", type=int, default=0)
    ap.add_argument("--grid-eval-events", type=int, default=200, help="Cap on test events for the grid DP.")
    ap.add_argument("--lr", type=float, default=1e-3, help="Adam lr (the paper's 1e-4 is slow for short runs).")
    ap.add_argument("--boot", type=int, default=1000)
    ap.add_argument("--mse-pretrain-epochs", type=int, default=3, help="Gaussian: epochs of MSE on the means first.")
    ap.add_argument("--plateau-patience", type=int, default=6, help="Gaussian: epochs without improvement before SGD.")
    ap.add_argument("--only", default="", help="Comma-separated subset of runs: gauss,noroad,grid (default all).")
    ap.add_argument("--quick", action="store_true", help="Smoke run: 10 min world, 1 epoch of 4 batches.")
    a = ap.parse_args()
    if a.quick:
        a.hours, a.epochs, a.max_batches, a.grid_eval_events, a.boot = 1 / 6, 1, 4, 10, 200
    import torch

    from rotr_model.data import open_dataset
    from rotr_model.evaluate import run_eval
    from rotr_model.metrics import table2
    from rotr_model.models import ModelConfig
    from rotr_model.train import TrainConfig, train

    if a.threads:
        torch.set_num_threads(a.threads)
    t_build = time.perf_counter()
    data = build(a.out, a.hours)
    src = open_dataset(data)
    print(f"dataset {data}: {src.info.split_sizes} (build {time.perf_counter() - t_build:.0f} s)", flush=True)
    t0 = time.perf_counter()
    print(data_summary(src), flush=True)
    rows = []
    for b in ("linear", "rules"):
        d = run_eval(src, out_dir=a.out / f"eval-{b}", baseline=b, n_boot=a.boot, name=b)
        rows.append((b.capitalize() if b == "linear" else "Rules (lane follower)", d))
    runs = (("gauss", "Gaussian (all channels)", "gaussian", ("target", "other", "dynamic", "road")),
            ("noroad", "Gaussian (no road: target+other)", "gaussian", ("target", "other")),
            ("grid", "Grid map (all channels)", "grid", ("target", "other", "dynamic", "road")))
    only = set(a.only.split(",")) - {""}
    timings = {}
    for key, label, head, chans in runs:
        if only and key not in only:
            continue
        run_dir = a.out / f"run-{head}-{len(chans)}"
        mcfg = ModelConfig.from_dataset(src.info, size=a.size, head=head, channels=chans)
        # Gaussian runs: MSE pretraining of the means, then the NLL; best checkpoint by validation L2 at 5 s
        # and a patient plateau (a short run otherwise freezes itself with SGD at 1e-5 after a few epochs).
        gauss = head != "grid"
        tcfg = TrainConfig(epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, max_batches=a.max_batches,
                           max_seconds=a.train_seconds, threads=a.threads,
                           plateau_patience=a.plateau_patience if gauss else 3,
                           mse_pretrain_epochs=a.mse_pretrain_epochs if gauss else 0,
                           select_by="l2" if gauss else "loss")
        ts = time.perf_counter()
        train(src, mcfg, tcfg, run_dir, device="cpu", resume=(run_dir / "last.pt").exists(), progress=False)
        timings[label] = round(time.perf_counter() - ts, 1)
        hist = json.loads((run_dir / "epochs.json").read_text())
        print(f"{label}: {len(hist)} epochs in {timings[label]:.0f} s; train/val loss per epoch: "
              + " ".join(f"{h['train_loss']:.3f}/{h['val_loss']:.3f}" for h in hist)
              + ("" if head == "grid" else "; val L2 5 s: " + " ".join(f"{h.get('val_l2_step5', float('nan')):.2f}"
                                                                        for h in hist)), flush=True)
        te = time.perf_counter()
        d = run_eval(src, out_dir=run_dir / "eval-test", checkpoint=run_dir / "best.pt", n_boot=a.boot,
                     top_k=5, name=label, max_events=a.grid_eval_events if head == "grid" else None)
        print(f"{label}: evaluation {time.perf_counter() - te:.0f} s", flush=True)
        rows.append((label + (" top-1" if head == "grid" else ""), d))
        if head == "grid":
            rows.append((label + " oracle top-5", {**d, "metrics": {
                k.replace("oracle5_", ""): v for k, v in d["metrics"].items() if k.startswith("oracle5_")}
                | {k: v for k, v in d["metrics"].items() if k in ("rmse", "outside_share")}}))
    total = time.perf_counter() - t0
    text = table2(rows)
    print(text)
    print(f"\ntraining + evaluation: {total:.0f} s (budget 2700 s); per-model training s: {json.dumps(timings)}")
    (a.out / "learn.md").write_text(text + "\n")


if __name__ == "__main__":
    main()

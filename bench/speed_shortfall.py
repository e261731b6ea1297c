"""How much moving targets slow down against constant velocity, per t0 speed band: the along-track shortfall of
the true position at each future step against ``v0 · t`` (metres; > 0: slower than constant velocity), for a
simulated dataset and a real one side by side.

The learn-world models expect the braking of the dataset they were trained on; where the city's fast cars brake
more than real ones, the models lose to constant velocity on the real pool's fast movers (bench/real.py). This
table is the city's side of that comparison, measured on the data alone (no model).

    python bench/speed_shortfall.py --data LEARN_DIR --real REAL_POOL   # learn world's test split vs every real split
    python bench/speed_shortfall.py --smoke                              # seconds, on the tiny world
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import smoke

from rotr_model.data import open_dataset
from rotr_model.evaluate import collect_truth

BANDS_MPS: tuple[tuple[float, float], ...] = ((0.5, 5.0), (5.0, 10.0), (10.0, np.inf))
"""t0 speed bands (m/s) of the moving targets."""


def shortfall(path: Path, splits: tuple[str, ...]) -> list[dict[str, float]]:
    """One row per speed band: events, and the mean / median shortfall at 5 s and the share slowing > 2 m."""
    src = open_dataset(path)
    truths = [collect_truth(src, s) for s in splits if src.num_events(s)]
    if not truths:
        return []
    fx = np.concatenate([t.future_xy for t in truths])
    v0 = np.concatenate([t.t0_vel for t in truths])
    ok = np.concatenate([t.future_valid for t in truths]).all(1)
    speed = np.hypot(v0[:, 0], v0[:, 1])
    t_s = np.arange(1, fx.shape[1] + 1) * float(src.info.future_dt_s)
    rows = []
    for lo, hi in BANDS_MPS:
        m = ok & (speed >= lo) & (speed < hi)
        u = v0[m] / np.maximum(speed[m, None], 1e-9)
        along = np.einsum("ntk,nk->nt", fx[m], u)
        short = speed[m, None] * t_s[None, :] - along  # (n, steps)
        last = short[:, -1] if len(short) else np.zeros(0)
        rows.append({"lo": lo, "hi": hi, "n": int(m.sum()),
                     "mean_5s": float(last.mean()) if len(last) else float("nan"),
                     "median_5s": float(np.median(last)) if len(last) else float("nan"),
                     "share_over_2m": float((last > 2).mean()) if len(last) else float("nan")})
    return rows


def table(named: list[tuple[str, list[dict[str, float]]]]) -> str:
    lines = ["| t0 speed (m/s) | " + " | ".join(n for n, _ in named) + " |", "|---" * (len(named) + 1) + "|"]
    for k, (lo, hi) in enumerate(BANDS_MPS):
        band = f"{lo:g}–{hi:g}" if np.isfinite(hi) else f"≥ {lo:g}"
        cells = []
        for _, rows in named:
            r = rows[k] if rows else None
            cells.append("—" if not r or not r["n"] else
                         f"mean {r['mean_5s']:+.2f} m, median {r['median_5s']:+.2f} m, slowing > 2 m "
                         f"{r['share_over_2m']:.2f} (n = {r['n']})")
        lines.append(f"| {band} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help="the simulated dataset (its test split; " +
                    smoke.DATA_HELP + ")")
    ap.add_argument("--real", type=Path, default=None, help="a real pool build (bench/real.py): every split pooled")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    data = smoke.dataset(a.data, a.smoke)
    named = [(f"{data.name} (test)", shortfall(data, ("test",)))]
    if a.real is not None:
        named.append((f"{a.real.name} (all splits)", shortfall(a.real, ("train", "val", "test"))))
    print("Along-track shortfall of the true 5 s position against constant velocity (> 0: slower):\n")
    print(table(named))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How much each group's context features (``rotr_model.context``) tell about the speed along the route: a
linear probe, fitted on train and scored on test, of the distance the target travels in the 5 s future.

Feature sets, each a superset of the one before (the Table 1 order):

* target: the t0 kinematics (speed, acceleration along and across the heading);
* + other: the lead-vehicle features (``LEAD_FEATURES``);
* + road (+ dynamic): the route features (``ROUTE_FEATURES``: stop line ahead, its light state, curvature).

Printed: the test RMSE of the predicted 5 s arc length (m) against constant speed, and the test mean L2 at 5 s
of following the route prior (the Rules path where the road is given, the heading ray otherwise) with that
arc length. Ridge regression on the features and their pairwise products with the speed.

The baseline is the first row: constant speed |v₀|·t along the same route prior.

    python bench/context_probe.py --data DIR
    python bench/context_probe.py --smoke [--data DIR]   # seconds, on the tiny world (built when DIR is not given)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import smoke
import torch

from rotr_model.context import LEAD_FEATURES, context_inputs
from rotr_model.data import open_dataset, steps_s
from rotr_model.models import ModelConfig
from rotr_model.models.model import route_points

ALL = ("target", "other", "dynamic", "road")


def collect(src, split: str, chans: tuple[str, ...]) -> dict[str, np.ndarray]:
    cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route", context=True, channels=chans)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("feat", "route", "fut", "ok", "vel", "acc")}
    for b in src.batches(split, 256, shuffle=False):
        c = context_inputs(src, b, cfg, "cpu")
        parts["feat"].append(c["feat"].numpy())
        parts["route"].append(c["route_xy"].numpy())
        parts["fut"].append(b["future_xy"].numpy())
        parts["ok"].append(b["future_valid"].numpy().all(1))
        parts["vel"].append(b["t0_vel"].numpy())
        parts["acc"].append(b["t0_acc"].numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


def design(d: dict[str, np.ndarray], n_feat: int) -> np.ndarray:
    v = d["vel"].astype(np.float64)
    a = np.nan_to_num(d["acc"].astype(np.float64))
    sp = np.hypot(v[:, 0], v[:, 1])
    u = np.where(sp[:, None] > 0.1, v / np.maximum(sp, 1e-9)[:, None], 0.0)
    a_lon = (a * u).sum(1)
    a_lat = a[:, 1] * u[:, 0] - a[:, 0] * u[:, 1]
    base = np.stack([np.ones_like(sp), sp, sp ** 2 / 10, a_lon, a_lat, (sp < 0.5).astype(float)], 1)
    f = d["feat"][:, :n_feat].astype(np.float64)
    return np.concatenate([base, f, f * sp[:, None] / 10], 1) if n_feat else base


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--ridge", type=float, default=1.0, help="ridge penalty of the linear probe")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    args.data = smoke.dataset(args.data, args.smoke)
    src = open_dataset(args.data)
    st = steps_s(src.info)
    print(f"{args.data}: train {src.num_events('train')}, test {src.num_events('test')} events")
    print("| features | arc length 5 s RMSE (m) | L2 5 s along the route prior (m) |")
    print("|---|---|---|")
    t = time.perf_counter()
    for label, chans, n_feat in (("constant speed", ("target",), -1), ("target", ("target",), 0),
                                 ("+ other (lead)", ("target", "other"), LEAD_FEATURES),
                                 ("+ road (+ dynamic)", ALL, None)):
        tr, te = collect(src, "train", chans), collect(src, "test", chans)
        nf = tr["feat"].shape[1] if n_feat is None else max(n_feat, 0)

        def arc(d: dict[str, np.ndarray]) -> np.ndarray:
            steps = np.diff(np.concatenate([np.zeros((len(d["fut"]), 1, 2)), d["fut"]], 1), axis=1)
            return np.nan_to_num(np.cumsum(np.hypot(steps[..., 0], steps[..., 1]), 1))

        y_tr, y_te = arc(tr), arc(te)
        sp_te = np.hypot(te["vel"][:, 0], te["vel"][:, 1]).astype(np.float64)
        if n_feat == -1:
            pred = sp_te[:, None] * st[None]
        else:
            x_tr, x_te = design(tr, nf), design(te, nf)
            ok = tr["ok"]
            w = np.linalg.solve(x_tr[ok].T @ x_tr[ok] + args.ridge * np.eye(x_tr.shape[1]), x_tr[ok].T @ y_tr[ok])
            pred = np.clip(x_te @ w, 0, None)
        ok = te["ok"]
        rmse = float(np.sqrt(np.mean((pred[ok, -1] - y_te[ok, -1]) ** 2)))
        pts = route_points(torch.from_numpy(te["route"]).double(), torch.from_numpy(pred)).numpy()
        l2 = float(np.hypot(*(pts[ok, -1] - te["fut"][ok, -1]).T).mean())
        print(f"| {label} | {rmse:.2f} | {l2:.2f} |", flush=True)
    print(f"\n{time.perf_counter() - t:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""How much of the Rules baseline's error is its path, and how much its speed: the ceiling of a model that
learns only the speed along the Rules path.

For every event of a split whose 5 s future is complete, the L2 error at 5 s of:

* constant velocity (CV) and the Rules lane follower (``rotr_model.baselines``), as in ``bench/learn.py``;
* CV's direction with the *true* future arc length (oracle speed, straight line);
* the Rules path (the matched lane and its successors, joined from the t0 position and heading,
  ``baselines.rules_route``) followed with the *true* future arc length (oracle speed along the route prior);
* the route prior the ``cpu`` recipe's models get (``rotr_model.context``: the same path, also for stopped
  targets, whose heading comes from their history or their box axis) with the true arc length, and at
  constant speed |v₀|·t (what a route-residual model predicts before it learns anything).

Overall and per manoeuvre. Targets slower than 0.5 m/s at t0 keep CV in the first rows (no heading to match a
lane).

    python bench/route_prior_ceiling.py --data DIR [--split test]
    python bench/route_prior_ceiling.py --smoke [--data DIR]   # seconds, on the tiny world (built without DIR)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import smoke

from rotr_data.canonical import read_map
from rotr_model import baselines as B
from rotr_model.data import open_dataset, steps_s
from rotr_model.evaluate import collect_truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=None, help=smoke.DATA_HELP)
    ap.add_argument("--split", default="test", help="train, val or test (default test)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    args.data = smoke.dataset(args.data, args.smoke)
    src = open_dataset(args.data)
    truth = collect_truth(src, args.split)
    st = steps_s(src.info)
    fut = truth.future_xy.astype(np.float64)
    vel = truth.t0_vel.astype(np.float64)
    m = truth.map_from_raster.astype(np.float64)
    ok = truth.future_valid.all(1)
    preds = {"CV": B.constant_velocity(vel, st), "Rules": B.rules(truth, args.data, st)}
    cv_oracle = preds["CV"].copy()
    route_oracle = preds["CV"].copy()
    graphs: dict[str, B.LaneGraph] = {}
    for i in np.flatnonzero(ok):
        # True arc length travelled by each future step (raster frame; the target starts at the origin).
        steps = np.diff(np.vstack([[0.0, 0.0], fut[i]]), axis=0)
        s_true = np.cumsum(np.hypot(steps[:, 0], steps[:, 1]))
        speed = float(np.hypot(*vel[i]))
        if speed < 0.5:
            continue
        cv_oracle[i] = vel[i] / speed * s_true[:, None]
        mid = truth.map_id[i]
        if mid not in graphs:
            vm = read_map(args.data / "canonical" / "maps" / mid)
            graphs[mid] = B.lane_graph(vm.lanes, vm.road_lines, vm.traffic_light_lanes)
        r, t = m[i, :2, :2], m[i, :2, 2]  # raster -> map: p_map = R p + t
        v_map = r @ vel[i]
        res = B.rules_route(graphs[mid], t.copy(), float(np.arctan2(v_map[1], v_map[0])), float(s_true[-1]) + 5.0,
                            speed=speed)
        if res is not None:
            route_oracle[i] = (B.interp_path(res.path, s_true) - t) @ r
    preds["CV direction, oracle speed"] = cv_oracle
    preds["Rules path, oracle speed"] = route_oracle
    import torch

    from rotr_model.context import context_inputs
    from rotr_model.models import ModelConfig
    from rotr_model.models.model import route_points

    cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route")
    routes = [context_inputs(src, b, cfg, "cpu")["route_xy"] for b in src.batches(args.split, 256, shuffle=False)]
    route = torch.cat(routes).double()
    steps_all = np.diff(np.concatenate([np.zeros((len(fut), 1, 2)), fut], 1), axis=1)
    s_true_all = np.nan_to_num(np.cumsum(np.hypot(steps_all[..., 0], steps_all[..., 1]), 1))  # scored: ok only
    s_cv = np.hypot(vel[:, 0], vel[:, 1])[:, None] * st[None]
    preds["Route prior, oracle speed"] = route_points(route, torch.from_numpy(s_true_all)).numpy()
    preds["Route prior, constant speed"] = route_points(route, torch.from_numpy(s_cv)).numpy()
    man = np.asarray(truth.maneuver)[ok]
    kinds = [k for k in ("left", "right", "straight", "lane_change", "stationary") if (man == k).any()]
    print(f"{args.data} {args.split}: {int(ok.sum()):,} events with a complete 5 s future\n")
    print("| method | L2 5 s (m) | " + " | ".join(kinds) + " |")
    print("|---|---|" + "---|" * len(kinds))
    for name, p in preds.items():
        e = np.hypot(*(p[ok, -1] - fut[ok, -1]).T)
        print(f"| {name} | {e.mean():.2f} | " + " | ".join(f"{e[man == k].mean():.2f}" for k in kinds) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The sample city's behaviour figures and generation cost, against the targets and the v0.1 world.

Builds the recipe (default: the built-in 1 h ``sample_world``) with ``rotr-data build`` unless ``--data`` names
an existing build, then prints every figure of ``rotr_data.reporting.behaviour`` beside the v0.1 home-made
traffic model's value (measured on its default build, recorded here because that model is gone) and the
target, with PASS/FAIL; then SUMO's real-time factor and the generation cost per hour of logs.

    python bench/bench_sample_city.py --out /tmp/city             # build the default world and check it
    python bench/bench_sample_city.py --data /tmp/city            # check an existing build
    python bench/bench_sample_city.py --recipe sample_city_learn --out /tmp/learn --min-intersections 88
    python bench/bench_sample_city.py --out /tmp/seeds --seeds 0,1,2,3   # the same recipe over four seeds
    python bench/bench_sample_city.py --smoke [--data DIR]        # seconds: the tiny world's figures (built
                                                                  # when DIR is not given); exit 0 on FAIL rows

Beside the city, the same figures on the real samples (``--real DIR``, a build of them; else built here from
``$ROTR_SHARED_DATA`` with every real sample, skipped when there is none, or with ``--no-real``): one column
per real source and the pooled value, and the realism checks: moving targets' median t0 speed and median
|accel| within 15 % of the pooled real value, the lane-change share within 2x of it, and the perception noise
of ``bench/perception_noise.py`` within 25 % of AV2 Sensor's. The stationary share (``stationary_share``,
parked cars excluded) keeps its own target.

With ``--seeds`` the recipe is built once per seed (``OUT/seed_K``) and the table gives each seed's value, the
mean and the worst seed; a figure holds when it holds for every seed.
"""

from __future__ import annotations

import argparse
import atexit
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import perception_noise
import smoke

from rotr_data.manifest import has_manifest
from rotr_data.realism import source_of
from rotr_data.reporting.behaviour import TARGETS, behaviour_figures, check_targets

EXTRA = ("parked_share", "stationary_share_all", "stopped_move_off_share_all", "turn_share_all", "lane_change_share",
         "lane_change_share_all", "speed_moving_p50_mps",
         "accel_abs_moving_p50_mps2", "events_before_cap")
"""Figures shown without a target of their own (the realism checks compare some with the real samples)."""
REAL_CHECKS: dict[str, tuple[str, float]] = {
    "speed_moving_p50_mps": ("within", 0.15),
    "accel_abs_moving_p50_mps2": ("within", 0.15),
    "lane_change_share": ("factor", 2.0),
}
"""figure -> ("within", relative tolerance) or ("factor", max ratio either way) against the pooled real value."""

V01 = {
    "stationary_share": 0.58, "moving_t0_speed_p50_mps": 1.78, "stopped_move_off_share": 0.21,
    "busiest_intersection_share": 0.42, "turn_share": 0.12, "signal_approach_light_share": None,
    "js_tl_state": 0.42, "js_maneuver": None, "intersections_with_events": 17, "teleports": None,
    "accel_abs_p50_mps2": 0.51,
}
"""The v0.1 world's default build, as measured when this figure set was defined (None: not measured)."""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, help="Folder to build into")
    ap.add_argument("--data", type=Path, help="Existing build to check (no build)")
    ap.add_argument("--recipe", default="sample_world")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--min-intersections", type=int, default=None,
                    help="Override the intersections target (the learn world needs 88)")
    ap.add_argument("--json", type=Path, help="Write the figures as JSON here")
    ap.add_argument("--seeds", default=None, help="Comma-separated seeds: build and check each (needs --out)")
    ap.add_argument("--real", type=Path, help="a build of the real samples (default: built from ROTR_SHARED_DATA)")
    ap.add_argument("--no-real", action="store_true", help="no real columns or realism checks")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        # The same figures and table on the tiny world (which is not sized to meet the targets), one build.
        args.seeds, args.recipe = None, "sample_world_tiny"
        if args.data is None and args.out is None:
            args.data = smoke.dataset(None, True)
    if args.seeds:
        return _seeds(args)
    if args.data is None and args.out is None:
        ap.error("give --out (build) or --data (existing build)")
    root = args.data or args.out
    build_s = None
    if args.data is None:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rotr_data", "build", "--recipe", args.recipe, "--out", str(root),
                        "-j", str(args.workers), "-q"], check=True)
        build_s = time.perf_counter() - t0
    fig = behaviour_figures(root)
    targets = dict(TARGETS)
    if args.min_intersections is not None:
        targets["intersections_with_events"] = (">=", args.min_intersections)
    rows = check_targets(fig, targets)
    real_root = None if args.no_real else _real_build(args.real)
    real = _real_figures(real_root) if real_root is not None else {}
    cols = list(real)
    print(f"events before the cap: {fig['events_before_cap']:,}")
    print("| figure | v0.1 | now | " + "".join(f"{c} | " for c in cols) + "target | holds |")
    print("|---|---|---|" + "---|" * len(cols) + "---|---|")

    def fmt(x: object) -> str:
        return "—" if x is None else (f"{x:.3f}" if isinstance(x, float) else f"{x:,}")

    def reals(name: str) -> str:
        return "".join(f"{fmt(real[c].get(name))} | " for c in cols)

    for name, v, target, ok in rows:
        old = V01.get(name)
        print(f"| {name} | {fmt(old)} | {fmt(v)} | {reals(name)}{target} | {'PASS' if ok else 'FAIL'} |")
    for name in EXTRA:
        print(f"| {name} | — | {fmt(fig.get(name))} | {reals(name)} | |")
    real_ok = True
    if real:
        pooled = real["real pooled"]
        for name, (kind, tol) in REAL_CHECKS.items():
            v, r = fig.get(name), pooled.get(name)
            if v is None or not r:
                ok, text = False, "undefined"
            elif kind == "within":
                ok, text = abs(v / r - 1) <= tol, f"within {tol:.0%} of real {r:.3f}"
            else:
                ok, text = 1 / tol <= v / r <= tol, f"within {tol:g}x of real {r:.3f}"
            real_ok &= bool(ok)
            print(f"| realism: {name} | — | {fmt(v)} | {reals(name)}{text} | {'PASS' if ok else 'FAIL'} |")
        for name, v, r, ok in perception_noise.check_rows(real_root, root):
            real_ok &= ok
            cells = "".join((f"{r:.3g} | " if c == perception_noise.REFERENCE and r is not None else "— | ")
                            for c in cols)
            print(f"| realism: {name} | — | {'—' if v is None else f'{v:.3g}'} | {cells}"
                  f"within {perception_noise.TOLERANCE:.0%} of AV2 sensor | {'PASS' if ok else 'FAIL'} |")
    cps = fig.get("controls_per_split", {})
    controls = sorted({c for d in cps.values() for c in d})
    every = all(cps.get(s, {}).get(c, 0) > 0 for s in ("train", "test") for c in controls)
    print(f"every control type in train and in test: {'PASS' if every else 'FAIL'} {json.dumps(cps)}")
    world = json.loads((root / "raw" / "world.json").read_text()) if (root / "raw" / "world.json").exists() else None
    run = json.loads((root / "run.json").read_text()) if (root / "run.json").exists() else {}
    if world:
        sim_s = sum(n["sim_seconds"] for n in world["networks"])
        hours = sum(len(n["log_ids"]) for n in world["networks"]) * world["log_duration_s"] / 3600.0
        gen_s = run.get("stage_wall_s", {}).get("sample_world")
        print(f"networks: {len(world['networks'])}, intersections in maps: "
              f"{sum(n['intersections'] for n in world['networks'])}, SUMO {world['sumo_version']}")
        if gen_s:
            print(f"generation: {gen_s:.1f} s wall for {hours:.2f} h of logs ({sim_s:,.0f} s simulated) = "
                  f"{gen_s / hours:.1f} s per hour of logs with {args.workers} workers; "
                  f"real-time factor {sim_s / gen_s:.1f}x simulated s per wall s (all networks, incl. perception "
                  "and MCAP writing)")
    if build_s is not None:
        print(f"rotr-data build (every stage): {build_s:.1f} s")
    if args.json:
        args.json.write_text(json.dumps(fig, indent=2, sort_keys=True))
    return 0 if args.smoke or (all(ok for *_, ok in rows) and every and real_ok) else 1


def _real_build(given: Path | None) -> Path | None:
    """The real-sample build: ``given``, else built from ROTR_SHARED_DATA into a temporary folder (None, with a
    note, when there is no real sample)."""
    if given is not None:
        if not has_manifest(given):
            smoke.fail(f"{given}: not a built dataset (no manifest.json)")
        return given
    shared = smoke.shared_data(None)
    if not any((shared / s).exists() for s in perception_noise.REAL_SOURCES):
        print(f"no real samples under {shared}: real columns and realism checks left out")
        return None
    tmp = Path(tempfile.mkdtemp(prefix="rotr_real_"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    return perception_noise.build_real(shared, tmp / "real")


def _real_figures(root: Path) -> dict[str, dict]:
    """Column name -> behaviour figures: one per real source (with events), then the pooled value."""
    by: dict[str, set[str]] = {}
    for log in sorted((root / "canonical" / "logs").iterdir()):
        by.setdefault(source_of(log), set()).add(log.name)
    out = {}
    for s in sorted(by):
        f = behaviour_figures(root, js={}, log_ids=by[s])  # the train/test divergence is build-wide
        if f.get("events_before_cap"):
            out[s] = f
    out["real pooled"] = behaviour_figures(root)
    return out


def _recipe_path(name: str) -> Path:
    p = Path(name)
    if p.exists():
        return p
    return Path(__file__).resolve().parents[1] / "pipelines" / f"{name}.yaml"


def _seeds(args: argparse.Namespace) -> int:
    import yaml

    if args.out is None:
        raise SystemExit("error: --seeds needs --out")
    seeds = [int(s) for s in args.seeds.split(",")]
    base = yaml.safe_load(_recipe_path(args.recipe).read_text())
    targets = dict(TARGETS)
    if args.min_intersections is not None:
        targets["intersections_with_events"] = (">=", args.min_intersections)
    figs = []
    for seed in seeds:
        root = args.out / f"seed_{seed}"
        root.mkdir(parents=True, exist_ok=True)
        recipe = dict(base, sample_world=dict(base.get("sample_world") or {}, seed=seed))
        rp = args.out / f"recipe_seed_{seed}.yaml"
        rp.write_text(yaml.safe_dump(recipe, sort_keys=False))
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rotr_data", "build", "--recipe", str(rp), "--out", str(root),
                        "-j", str(args.workers), "-q"], check=True, stdout=subprocess.DEVNULL)
        print(f"seed {seed}: built in {time.perf_counter() - t0:.0f} s", flush=True)
        figs.append(behaviour_figures(root))
    print("| figure | " + " | ".join(f"seed {s}" for s in seeds) + " | mean | target | holds on every seed |")
    print("|---|" + "---|" * (len(seeds) + 3))
    ok_all = True
    for name, (op, bound) in targets.items():
        vals = [f.get(name) for f in figs]
        oks = [check_targets({name: v}, {name: (op, bound)})[0][3] for v in vals]
        ok_all &= all(oks)
        num = [float(v) for v in vals if v is not None]
        mean = sum(num) / len(num) if num else None
        cells = " | ".join("—" if v is None else (f"{v:.3f}" if isinstance(v, float) else f"{v:,}") for v in vals)
        print(f"| {name} | {cells} | {'—' if mean is None else f'{mean:.3f}'} | {op} {bound} | "
              f"{'PASS' if all(oks) else 'FAIL'} ({sum(oks)}/{len(oks)}) |")
    for extra in ("events_before_cap", "accel_abs_moving_p50_mps2"):
        vals = [f.get(extra) for f in figs]
        print(f"| {extra} | " + " | ".join("—" if v is None else (f"{v:.3f}" if isinstance(v, float) else f"{v:,}")
                                           for v in vals) + " | | | |")
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())

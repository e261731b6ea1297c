"""Perception noise of the sample world against the real AV2 Sensor tracks, measured the same way.

Every figure comes from :func:`rotr_data.realism.noise_figures` (second differences of the canonical tracks;
the module docstring gives the method): ``sigma_white`` = sqrt(var(D)/6) with a MAD variance, the lag-1
autocorrelation ``d2_r1`` of the second difference D, the stationary runs' spread ``stat_sigma`` and lag-1
autocorrelation ``stat_r1``. The real side is a build of the real samples (``--real DIR``, else built here from
``$ROTR_SHARED_DATA``); the sim side a sample-world build (``--data DIR``, else the tiny world built here).
The checks (PASS/FAIL) are the stationary runs' position ``sigma_white`` and ``stat_sigma`` and the heading
``sigma_white`` within 25 % of AV2 Sensor's: on stationary runs the true path is constant, so these are the
sensor model alone; the moving rows also carry each world's own accelerations and are printed for reference.
AV2 Sensor's velocity is a fit of its positions (not measured) and nuScenes positions are interpolated from
2 Hz keyframes (``zero_share`` ~0.8), so neither is a check; the other real sources are printed beside.

    python bench/perception_noise.py --data /tmp/tiny --real /tmp/realpool
    python bench/perception_noise.py --smoke       # builds the tiny world and the real pool (skips without data)

Calibrating the simulator's sensor model on real tracks is not model selection: no predictor is tuned here.
"""

from __future__ import annotations

import argparse
import atexit
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import smoke

from rotr_data.manifest import has_manifest
from rotr_data.realism import dataset_runs, noise_figures, sources_in

REAL_SOURCES = ("av2-sensor", "av2-motion", "waymo-motion", "waymo-scenarionet", "nuscenes-mini-scenarionet",
                "nuscenes-mini-scenarionet-more", "lyft-l5", "interaction")
REFERENCE = "av2_sensor"
TOLERANCE = 0.25
CHECKS = (("stationary", "pos_sigma_white"), ("stationary", "pos_stat_sigma"), ("stationary", "yaw_sigma_white"))
ROWS = [("stationary", q) for q in ("pos_sigma_white", "pos_d2_r1", "pos_rho", "pos_stat_sigma", "pos_stat_r1",
                                    "yaw_sigma_white", "yaw_d2_r1", "yaw_stat_sigma", "yaw_stat_r1",
                                    "vel_sigma_white", "vel_stat_sigma", "pos_zero_share")] + \
    [(g, q) for g in ("moving_slow", "moving_fast", "all")
     for q in ("pos_sigma_white", "pos_d2_r1", "yaw_sigma_white", "vel_sigma_white", "pos_zero_share")] + \
    [(f"range_{a}", "pos_sigma_white") for a in ("0_20", "20_40", "40_70", "70_inf")]


def build_real(shared: Path, out: Path) -> Path:
    """Build every real sample of ``shared`` into ``out`` (the issue's real-pool command)."""
    srcs = [str(shared / s) for s in REAL_SOURCES if (shared / s).exists()]
    if not srcs:
        smoke.fail(f"{shared}: no real sample folder ({', '.join(REAL_SOURCES)})")
    subprocess.run([sys.executable, "-m", "rotr_data", "build", *srcs, "--out", str(out), "-j", "1", "-q"],
                   check=True, stdout=subprocess.DEVNULL)
    return out


def figures_by_source(root: Path) -> dict[str, dict[str, dict[str, float]]]:
    return {s: noise_figures(dataset_runs(root, [s])) for s in sources_in(root)}


def _fmt(v: Any) -> str:
    if v is None or v != v:
        return "—"
    return f"{v:.3g}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help=smoke.DATA_HELP + " (the simulated side)")
    ap.add_argument("--real", type=Path, help="a build of the real samples (default: built from ROTR_SHARED_DATA)")
    ap.add_argument("--shared", type=Path, help="real-sample folder (default: $ROTR_SHARED_DATA)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    real = args.real
    if real is None:
        shared = smoke.shared_data(args.shared)
        if not (shared / "av2-sensor").exists():
            if args.smoke:
                smoke.skipped(f"no AV2 Sensor sample under {shared}")
            smoke.fail(f"{shared}: no av2-sensor folder (give --real DIR or set ROTR_SHARED_DATA)")
        tmp = Path(tempfile.mkdtemp(prefix="rotr_real_"))
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        real = build_real(shared, tmp / "real")
    elif not has_manifest(real):
        smoke.fail(f"{real}: not a built dataset (no manifest.json)")
    sim = smoke.dataset(args.data, True if args.data is None else args.smoke)
    rf = figures_by_source(real)
    if REFERENCE not in rf:
        smoke.fail(f"{real}: no {REFERENCE} log in this build")
    sf = noise_figures(dataset_runs(sim, ["autoware_mcap"]))
    others = [s for s in sorted(rf) if s != REFERENCE]
    print(f"real: {real} ({', '.join(f'{k} {v}' for k, v in sources_in(real).items())}); sim: {sim}")
    print("| group | figure | AV2 sensor | sim | sim / AV2 | " + " | ".join(others) + " |")
    print("|---|---|---|---|---|" + "---|" * len(others))
    for g, q in ROWS:
        r = rf[REFERENCE].get(g, {}).get(q)
        s = sf.get(g, {}).get(q)
        ratio = s / r if r and s is not None and r == r and s == s and r != 0 else None
        cells = " | ".join(_fmt(rf[o].get(g, {}).get(q)) for o in others)
        print(f"| {g} | {q} | {_fmt(r)} | {_fmt(s)} | {_fmt(ratio)} | {cells} |")
    ok_all = True
    for g, q in CHECKS:
        r = rf[REFERENCE].get(g, {}).get(q)
        s = sf.get(g, {}).get(q)
        ok = r is not None and s is not None and r > 0 and abs(s / r - 1) <= TOLERANCE
        ok_all &= ok
        print(f"check {g} {q}: sim {_fmt(s)} vs AV2 sensor {_fmt(r)} within {TOLERANCE:.0%}: "
              f"{'PASS' if ok else 'FAIL'}")
    return 0 if args.smoke or ok_all else 1


def check_rows(real: Path, sim: Path) -> list[tuple[str, float | None, float | None, bool]]:
    """(name, sim, AV2 sensor, within 25 %) per check, for bench_sample_city.py."""
    r = noise_figures(dataset_runs(real, [REFERENCE]))
    s = noise_figures(dataset_runs(sim, ["autoware_mcap"]))
    out = []
    for g, q in CHECKS:
        rv, sv = r.get(g, {}).get(q), s.get(g, {}).get(q)
        ok = rv is not None and sv is not None and rv > 0 and abs(sv / rv - 1) <= TOLERANCE
        out.append((f"noise {g} {q}", sv, rv, bool(ok)))
    return out


if __name__ == "__main__":
    raise SystemExit(main())

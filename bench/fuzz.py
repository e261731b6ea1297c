"""Long fuzz profile: >= 10,000 hypothesis cases per reader of untrusted input (tests/test_fuzz.py).

Runs every reader registered in ``tests/test_fuzz.py:READERS`` (MCAP records and chunks, the CDR codec,
Lanelet2 OSM XML, shard rows + manifest, predictions Parquet, recipe YAML) and prints, per reader, the
cases run, how many were accepted or refused with one of the project's own errors (by type), the crashes
(any other exception: hypothesis shrinks it and the minimal input is printed) and the time. Exit status 1
if any reader crashed. Not a speed benchmark: no baseline; the figure that matters is 0 crashes.

    python bench/fuzz.py                       # 10,000 cases per reader (~10-15 min on 2 cores)
    python bench/fuzz.py --cases 500 --readers mcap,cdr
    python bench/fuzz.py --dataset data/tiny   # shard fuzzer on an existing rasterized dataset
    python bench/fuzz.py --smoke [--data DIR]  # seconds: 5 derandomized cases per reader (DIR: the tiny world)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import smoke  # noqa: E402


def _tiny_dataset(out: Path) -> Path:
    from rotr_data.build import BuildOptions, build
    from rotr_data.config import load_recipe

    build(BuildOptions([], out, load_recipe("sample_world_tiny"), workers=1, quiet=True))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=10_000, help="hypothesis examples per reader (default 10,000)")
    ap.add_argument("--readers", default="", help="comma-separated subset (default: all)")
    ap.add_argument("--data", "--dataset", dest="dataset", type=Path, default=None,
                    help="rasterized dataset for the shard fuzzer (default: the tiny world, built in a temporary "
                         "folder)")
    ap.add_argument("--derandomize", action="store_true", help="the CI's fixed example sequence")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        args.cases, args.derandomize = min(args.cases, 5), True
    warnings.simplefilter("ignore")
    import test_fuzz as F

    names = [n for n in (args.readers.split(",") if args.readers else F.READERS) if n]
    if "shard" in names:
        ds = args.dataset or _tiny_dataset(Path(tempfile.mkdtemp(prefix="rotr-fuzz-ds-")) / "tiny")
        F.set_shard_dataset(ds)
    rows = []
    crashed = 0
    for name in names:
        r = F.READERS[name]
        t0 = time.perf_counter()
        crash = ""
        try:
            F.run_reader(r, args.cases, derandomize=args.derandomize)
        except Exception as exc:  # a crash: report hypothesis' minimal example and go on with the others
            crashed += 1
            crash = f"{type(exc).__name__}: {exc}"[:300]
            traceback.print_exc(limit=-8)
        dt = time.perf_counter() - t0
        refused = sum(r.refused.values())
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(r.refused.items(), key=lambda kv: -kv[1]))
        rows.append((name, r.cases, r.cases - refused, refused, 1 if crash else 0, dt, kinds, crash))
        print(f"{name}: {r.cases} cases, {refused} refused, {'CRASH ' + crash if crash else 'no crash'}, "
              f"{dt:.0f} s", flush=True)
    print()
    print("| reader | cases | accepted | refused (project errors) | crashes | seconds | refusals by type |")
    print("|---|---|---|---|---|---|---|")
    for name, n, ok, ref, cr, dt, kinds, _ in rows:
        print(f"| {name} | {n:,} | {ok:,} | {ref:,} | {cr} | {dt:.0f} | {kinds} |")
    return 1 if crashed else 0


if __name__ == "__main__":
    raise SystemExit(main())

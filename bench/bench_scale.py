"""Scale bench: build 1, 4 and 16 h of sample-world logs and show that cost per hour of logs stays flat.

For each size H, the built-in ``sample_world`` recipe is written with ``duration_s = H x 3600`` and as many
logs as it takes to keep each log 56 s long, as a fleet grows: more logs, not longer ones (1 h: 8 networks x 8
egos, the built-in recipe; 4 h: 8 x 32; 16 h: 32 x 32; the networks beyond Helsinki are generated ones). Each is
built end to end with ``rotr-data build --recipe RECIPE --out DIR -q`` in a subprocess: SUMO generation,
ingest, events, split, normalize, rasterize, stats. (``--grow-logs`` instead keeps the 64 logs and makes them
H x 56 s long: then memory grows with the longest log, which a worker holds whole, and not with the dataset;
``bench/bench_raster_memory.py`` measures that axis.) Printed per size:

* wall seconds, and wall seconds per hour of logs;
* CPU seconds (user + sys of the build and every process it started, from ``wait4``) per hour of logs: the
  per-core cost, which a machine shared with other jobs does not inflate the way it inflates wall time;
* peak RSS: of the whole process tree (the sum over the build's processes, sampled every 0.2 s from
  ``/proc``) and of its largest single process (``ru_maxrss``);
* the dataset's events and bytes on disk.

The baseline is the 1 h build of the same run: each larger size prints its per-hour figures as a ratio to it
(1.0 = linear cost). ``--hours`` takes any list; the largest build made is the last one.

    python bench/bench_scale.py --out /tmp/scale [--hours 1,4,16] [--workers 2]
    python bench/bench_scale.py --smoke [--out DIR]   # seconds: one log of a small tiny-world network, 0.01 and
                                                      # 0.02 h (DIR: a temporary folder when not given)
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import smoke
import yaml

from rotr_data.manifest import read_manifest

REPO = Path(__file__).resolve().parents[1]


def _tree_rss_bytes(root_pid: int) -> int:
    """Sum of VmRSS over ``root_pid`` and its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/status") as fh:
                kb = next((int(x.split()[1]) for x in fh if x.startswith("VmRSS:")), 0)
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(d))
        rss[int(d)] = kb * 1024
    total, stack = 0, [root_pid]
    while stack:
        p = stack.pop()
        total += rss.get(p, 0)
        stack += children.get(p, [])
    return total


def build(hours: float, out: Path, workers: int, grow_logs: bool = False, base: str = "sample_world",
          overrides: dict[str, object] | None = None) -> dict[str, float]:
    """Build ``hours`` of logs of the ``base`` recipe (``pipelines/BASE.yaml``; ``overrides``: more of its
    ``sample_world`` keys) into ``out``."""
    rec = yaml.safe_load((REPO / "pipelines" / f"{base}.yaml").read_text())
    rec["name"] = f"{base}_{hours:g}h"
    sw = rec["sample_world"]
    sw.update(overrides or {})
    sw["duration_s"] = float(hours * 3600)
    if not grow_logs and hours > 1:
        # 64 logs per hour: egos per network up to 32, then more generated networks.
        logs = round(64 * hours)
        egos = min(32, max(8, logs // (1 + sw["generated_networks"])))
        sw["egos_per_network"] = egos
        sw["generated_networks"] = max(sw["generated_networks"], -(-logs // egos) - (1 if sw.get("helsinki") else 0))
    out.mkdir(parents=True, exist_ok=True)
    recipe = out.parent / f"{out.name}.yaml"
    recipe.write_text(yaml.safe_dump(rec, sort_keys=False))
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "rotr_data", "build", "--recipe", str(recipe), "--out", str(out), "-q",
           "-j", str(workers)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak_tree = 0
    while proc.poll() is None:
        peak_tree = max(peak_tree, _tree_rss_bytes(proc.pid))
        time.sleep(0.2)
    wall = time.perf_counter() - t0
    # wait4 through Popen already reaped it; the children's rusage accumulates in RUSAGE_CHILDREN.
    stdout, stderr = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"build of {hours} h failed:\n{stderr[-3000:]}")
    return {"wall_s": wall, "peak_tree_rss_b": peak_tree, "stdout": stdout}  # type: ignore[dict-item]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None,
                    help="work folder (datasets are kept, one per size); required unless --smoke")
    ap.add_argument("--hours", default="1,4,16", help="comma-separated sizes in hours of logs")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--grow-logs", action="store_true", help="keep 64 logs and make them longer instead")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    base, overrides = "sample_world", None
    if args.smoke:  # the same builds and table: one log of the tiny world's network, 36 s and then 72 s long
        base, args.hours = "sample_world_tiny", "0.01,0.02"
        overrides = {"warmup_s": 30.0, "generated_iterations": [15, 15], "egos_per_network": 1}
        if args.out is None:
            args.out = Path(tempfile.mkdtemp(prefix="rotr_bench_scale_"))
            atexit.register(shutil.rmtree, args.out, ignore_errors=True)
    if args.out is None:
        ap.error("the following arguments are required: --out")
    sizes = [float(x) for x in args.hours.split(",")]
    print(f"# Scale bench: sample-world builds of {', '.join(f'{h:g}' for h in sizes)} h of logs, "
          f"{args.workers} workers, {os.cpu_count()} cores\n")
    print("| hours of logs | logs | wall s | wall s per h | CPU s per h (per core) | ratio to 1st (CPU/h) "
          "| peak RSS tree | peak RSS largest process | events | dataset MB |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    base_cpu_h = None
    for h in sizes:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        r = build(h, args.out / f"h{h:g}", args.workers, args.grow_logs, base, overrides)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        largest = after.ru_maxrss * 1024  # max over all children so far (sizes run in increasing order)
        ds = args.out / f"h{h:g}"
        m = read_manifest(ds)
        n_logs = len(m.stages.ingest.logs)
        events = sum(m.stages.split.report.events.values())
        size_b = sum(p.stat().st_size for p in ds.rglob("*") if p.is_file() and "raw" not in p.parts)
        cpu_h = cpu / h
        base_cpu_h = base_cpu_h or cpu_h
        row = {"hours": h, "logs": n_logs, "wall_s": r["wall_s"], "cpu_s": cpu, "cpu_s_per_h": cpu_h,
               "peak_tree_rss_mb": r["peak_tree_rss_b"] / 1e6, "largest_rss_mb": largest / 1e6,
               "events": events, "dataset_mb": size_b / 1e6, "ratio": cpu_h / base_cpu_h}
        rows.append(row)
        print(f"| {h:g} | {n_logs} | {r['wall_s']:.0f} | {r['wall_s'] / h:.0f} | {cpu_h:.0f} | {row['ratio']:.2f} | "
              f"{row['peak_tree_rss_mb']:,.0f} MB | {row['largest_rss_mb']:,.0f} MB | {events:,} | "
              f"{row['dataset_mb']:,.0f} |", flush=True)
    print(f"\nlargest build: {sizes[-1]:g} h of logs ({rows[-1]['events']:,} events, "
          f"{rows[-1]['dataset_mb']:,.0f} MB without raw/) in {args.out / f'h{sizes[-1]:g}'}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

"""Time the whole default build (``rotr-data build --out DIR``: the 1 h sample city, every stage) with this
code and with a previous release's code, alternated in one run, and check that both write the same bytes.

Each build runs as its own process (``python -m rotr_data.cli build --out DIR -q``) with ``PYTHONPATH`` set to
the code under test. The baseline is the tree of a git commit (``--baseline-ref``, default the release before
the shared stage pool and the columnar traffic-light naming), unpacked with ``git archive`` into the work
folder, or a checkout given as ``--baseline-path``. Runs alternate baseline, new, baseline, new, ... so that a
load change on a shared machine hits both. Printed per run: wall time and each stage's wall time (from
``run.json``) and CPU time (user + sys of the build and every process it started, its forkserver's pool
workers included: this process reaps them), which other jobs on a shared machine inflate far less than wall
time; then the range of each and the ratio of the medians; then whether every output file (run.json, the lock
and the journal aside) is byte-identical between the two codes.

    python bench/bench_build.py --out DIR [--repeat 2] [--baseline-ref REF | --baseline-path CHECKOUT]
                                [--require-identical]
    python bench/bench_build.py --smoke    # the tiny world (about 30 s a build), one run each
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gitref
import smoke

REPO = Path(__file__).resolve().parents[1]
BASELINE_REF = "3c2600114a142096395e5659ffeabdb98eef5765"
"""The code just before the build's shared worker pool, columnar traffic-light naming and batched perception
(its outputs are this release's, byte for byte; the previous release, a1508c1, wrote version-1 shards)."""
STAGES = ("sample_world", "ingest", "events", "split", "normalize", "rasterize", "stats")
SKIP = {"run.json", ".rotr.lock"}


def _baseline_tree(ref: str, dest: Path) -> Path | None:
    """The tree of ``ref`` unpacked into ``dest`` (bench/gitref.py: no worktree is registered); None when git
    cannot."""
    try:
        return gitref.tree(ref, dest)
    except gitref.HistoryUnavailableError:
        return None


def _digests(folder: Path) -> dict[str, str]:
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if p.is_file() and p.name not in SKIP and rel.parts[0] != ".journal":
            out[str(rel)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux): a build's forkserver outlives it and
    its pool workers are the forkserver's children, so only thus does their CPU time reach RUSAGE_CHILDREN."""
    try:
        import ctypes

        return ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return False


def _reap_orphans(timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            time.sleep(0.05)


def _cpu_children_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _build(code: Path, out: Path, recipe: str | None, workers: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(code), MPLBACKEND="Agg")
    cmd = [sys.executable, "-m", "rotr_data.cli", "build", "--out", str(out), "-q", "--workers", str(workers)]
    if recipe:
        cmd += ["--recipe", recipe]
    cpu0 = _cpu_children_s()
    t0 = time.perf_counter()
    # Run from the output's parent folder: `python -m` puts the working folder first on sys.path.
    res = subprocess.run(cmd, cwd=out.parent, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    _reap_orphans()
    cpu = _cpu_children_s() - cpu0
    if res.returncode != 0:
        smoke.fail(f"build with the code of {code} failed: {(res.stderr or res.stdout).strip()[-800:]}")
    run = json.loads((out / "run.json").read_text())
    return {"wall": wall, "cpu": cpu, **{s: float(run["stage_wall_s"].get(s, 0.0)) for s in STAGES}}


def _load() -> str:
    try:
        return " / ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:  # pragma: no cover - no load average
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one, removed)")
    ap.add_argument("--recipe", default=None, help="recipe of the builds (default: the built-in sample_world)")
    ap.add_argument("--repeat", type=int, default=2, help="builds per code, alternated (default: 2)")
    ap.add_argument("--workers", type=int, default=2, help="--workers of each build (default: 2)")
    ap.add_argument("--baseline-ref", default=BASELINE_REF,
                    help=f"git commit of the baseline (default: {BASELINE_REF})")
    ap.add_argument("--baseline-path", type=Path, default=None,
                    help="a checkout of the baseline code instead of --baseline-ref")
    ap.add_argument("--require-identical", action="store_true",
                    help="exit 1 when an output file differs from the baseline's (a baseline whose outputs this "
                         "code must reproduce, such as the default)")
    smoke.add_smoke(ap)
    args = ap.parse_args()
    if args.smoke:
        args.recipe, args.repeat = "sample_world_tiny", 1
    if args.repeat < 1:
        smoke.fail("--repeat must be at least 1")
    if args.out is not None and args.out.exists() and any(args.out.iterdir()):
        smoke.fail(f"--out {args.out}: exists and is not empty")
    work = args.out or Path(tempfile.mkdtemp(prefix="rotr_bench_build_"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        base = args.baseline_path or _baseline_tree(args.baseline_ref, work / "baseline_code")
        if base is None:
            if not args.smoke:
                smoke.fail(f"git archive {args.baseline_ref} failed; pass --baseline-path CHECKOUT")
            print(f"smoke: {args.baseline_ref} not in this clone; the current code stands in for the baseline")
            base = REPO
        codes = {"baseline": base.resolve(), "new": REPO}
        times: dict[str, list[dict[str, float]]] = {"baseline": [], "new": []}
        print(f"default build, recipe {args.recipe or 'sample_world'}, {args.workers} workers, {os.cpu_count()} cores; "
              f"baseline {args.baseline_path or args.baseline_ref}")
        counted = _subreaper()
        for i in range(args.repeat):
            for label in ("baseline", "new"):
                out = work / f"{label}{i}"
                load = _load()
                t = _build(codes[label], out, args.recipe, args.workers)
                times[label].append(t)
                stages = "  ".join(f"{s} {t[s]:.1f}" for s in STAGES)
                print(f"{label:8s} run {i}: {t['wall']:6.1f} s, CPU {t['cpu']:6.1f} s  (load before {load})  {stages}",
                      flush=True)
        print()
        for key in ("wall", "cpu", *STAGES):
            b = [t[key] for t in times["baseline"]]
            n = [t[key] for t in times["new"]]
            ratio = statistics.median(b) / max(statistics.median(n), 1e-9)
            print(f"{key:12s} baseline {min(b):6.1f}-{max(b):6.1f} s  new {min(n):6.1f}-{max(n):6.1f} s  "
                  f"ratio of medians {ratio:.2f}x")
        if not counted:
            print("(CPU: the build and the processes it waited for; pool workers of a forkserver are not counted here)")
        ref, new = _digests(work / "baseline0"), _digests(work / f"new{args.repeat - 1}")
        diff = sorted(k for k in ref.keys() | new.keys() if ref.get(k) != new.get(k))
        print(f"outputs: {len(new)} files, " + ("all byte-identical to the baseline's" if not diff else
                                               f"{len(diff)} differ: {', '.join(diff[:10])}"))
        if diff and args.require_identical:
            raise SystemExit(1)
    finally:
        if args.out is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()

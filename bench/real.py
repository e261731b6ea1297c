"""Real-data benchmark: the learn-world models and the baselines on every real sample, all splits pooled.

    python bench/real.py --runs LEARN_OUT --out /tmp/real            # checkpoints of a bench/learn.py run
    python bench/real.py --runs LEARN_OUT --out /tmp/real --pool DIR # an existing real-pool build
    python bench/real.py --runs LEARN_OUT --out /tmp/real --shared /data/samples --boot 2000
    python bench/real.py --smoke [--data TINY] [--out OUT]           # seconds: 1-batch tiny-world checkpoints,
                                                                     # the test split only, 20 replicates

The pool: one ``rotr-data build`` of every real-sample folder of ``--shared`` (default ``$ROTR_SHARED_DATA``, else
``../shared/data`` beside the repository): AV2 sensor logs and motion scenarios, WOMD (TFRecord and ScenarioNet),
the nuScenes scenes (both folders), Lyft and INTERACTION. It is built into ``OUT/real`` (reused when
``OUT/real/manifest.json`` exists) unless ``--pool`` names a build. No real sample is used for training or for
choosing any constant: the pool is a test set, so every split is evaluated.

Every source is listed with its logs and events; a source that yields no event is listed with the reason read
from the build (the events stage's errors and per-log funnel: Lyft's sample has no map, so its candidates are
rejected as ``no_map``; INTERACTION's sample map has no intersections), and a folder missing from ``--shared``
is listed as absent. Nothing is dropped silently.

Rows: Linear, constant velocity (CV), Rules (lane follower); the learn-world checkpoints of ``--runs``
(``run-<key>/best.pt`` as bench/learn.py writes them), each with its own training normalization
(``rotr_model.evaluate.for_checkpoint``): Gaussian target only / + other / + road (all channels), GMM-CVAE
top-1 and oracle top-5, grid top-1 and oracle top-5. A missing or refused checkpoint is listed, not fatal.

Tables (mean L2 at 1/2/5 s and hit rate at 5 s, 95 % bootstrap intervals): pooled and per source (av2-sensor,
av2-motion, waymo = WOMD TFRecord + ScenarioNet, nuscenes); L2 at 5 s per manoeuvre and per difficulty bin
(terciles of a constant-velocity Kalman filter's 5 s error over the evaluated events, ``rotr_model.difficulty``);
paired bootstrap comparisons (``rotr_model.metrics.paired_difference``). The bootstrap resamples intersections;
an event without an intersection id is resampled by its scene (log) instead (``rotr_model.metrics.
resampling_units``). The issue's must-hold checks are printed as PASS/FAIL lines (SKIP when a row is missing).

Outputs in ``--out``: ``real_results.json`` (everything) and ``real.md`` (the tables). bench/learn.py runs this
as its cross-source section on its own output folder.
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
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rotr_data.manifest import has_manifest, read_manifest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import learn  # noqa: E402
import smoke  # noqa: E402

INPUTS: tuple[str, ...] = ("av2-sensor", "av2-motion", "waymo-motion", "waymo-scenarionet",
                           "nuscenes-mini-scenarionet", "nuscenes-mini-scenarionet-more", "lyft-l5", "interaction")
"""The real-sample folders of the shared data that the pool is built from."""
SOURCES: tuple[str, ...] = ("av2-sensor", "av2-motion", "waymo", "nuscenes", "lyft", "interaction")
"""Source families (adapter / dataset), in table order."""
FAMILY_OF_TYPE = {"av2_sensor": "av2-sensor", "av2_motion": "av2-motion", "waymo_motion": "waymo",
                  "lyft_l5": "lyft", "interaction": "interaction"}
GROUPS: dict[str, tuple[str, ...]] = {"AV2": ("av2-sensor", "av2-motion"), "nuScenes": ("nuscenes",)}
"""Source groups of the per-source must-hold checks."""
MODEL_KEYS: tuple[str, ...] = ("gauss_target", "gauss_other", "gauss_all", "gmm_all", "grid_all")
BASELINES: tuple[tuple[str, str], ...] = (("linear", "Linear"), ("cv", "Constant velocity"),
                                         ("rules", "Rules (lane follower)"))


# ------------------------------------------------------------------------------------------- pool
def absent_inputs(pool: Path) -> list[str]:
    """The folders of ``INPUTS`` that no input of the pool's build came from (its manifest's ``inputs``)."""
    man = read_manifest(pool)
    parts = {p for i in man.inputs for p in Path(str(i.path or "")).parts}
    return [n for n in INPUTS if n not in parts]


def build_pool(dest: Path, shared: Path, log: Any = print) -> tuple[Path, list[str]]:
    """The real pool in ``dest`` (reused when built) -> (its folder, the input folders it lacks)."""
    if has_manifest(dest) and (dest / "shards").is_dir():
        return dest, absent_inputs(dest)
    absent = [n for n in INPUTS if not (shared / n).is_dir()]
    present = [str(shared / n) for n in INPUTS if n not in absent]
    if not present:
        raise SystemExit(f"error: {shared}: none of the real-sample folders {', '.join(INPUTS)}")
    log(f"building the real pool into {dest} from {len(present)} folders of {shared} (~15 s)")
    res = subprocess.run([sys.executable, "-m", "rotr_data", "build", *present, "--out", str(dest), "-j", "2", "-q"],
                         capture_output=True, text=True)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SystemExit(f"error: {dest}: the real-pool build failed: {last}")
    return dest, absent


def log_family(log_json: dict[str, Any]) -> str:
    """The source family of a canonical log (``canonical/logs/<id>/log.json``): its adapter, and for ScenarioNet
    conversions the converted dataset named in the provenance (``dataset=waymo`` / ``dataset=nuscenes``)."""
    st = str(log_json.get("source_type") or "")
    if st == "scenarionet":
        prov = str(log_json.get("provenance") or "")
        for part in prov.replace(";", " ").split():
            if part.startswith("dataset="):
                return part.split("=", 1)[1]
        return "scenarionet"
    return FAMILY_OF_TYPE.get(st, st.replace("_", "-") or "unknown")


def log_families(pool: Path) -> dict[str, str]:
    """log id -> source family, for every log the build ingested."""
    out: dict[str, str] = {}
    for p in sorted((pool / "canonical" / "logs").glob("*/log.json")):
        d = json.loads(p.read_text())
        out[str(d.get("log_id") or p.parent.name)] = log_family(d)
    return out


def _no_event_reason(log_id: str, entry: dict[str, Any] | None, errors: list[str]) -> str:
    """Why a log yields no event, from the events stage (its errors, else the log's funnel)."""
    said = [e for e in errors if log_id in e]
    if said:
        return "; ".join(said)
    if entry is None:
        return f"log {log_id}: not in the events stage"
    if entry.get("error"):
        return f"log {log_id}: {entry['error']}"
    f = {k: v for k, v in (entry.get("funnel") or {}).items() if k not in ("accepted", "candidates") and v}
    rejects = ", ".join(f"{k} {v}" for k, v in sorted(f.items(), key=lambda kv: -kv[1]))
    lead = ""
    if f.get("no_map"):
        lead = (f"no map (map id {entry.get('map_id')!r}): its {f['no_map']} vehicle candidates with complete "
                "windows are rejected as no_map; ") if not entry.get("map_id") else \
            f"{f['no_map']} candidates rejected as no_map; "
    return (f"log {log_id}: {lead}0 of {(entry.get('funnel') or {}).get('candidates', 0)} candidates accepted"
            + (f" (rejected: {rejects})" if rejects else ""))


def source_listing(pool: Path, event_logs: list[str], absent: list[str] = ()) -> list[dict[str, Any]]:
    """Every source family of the pool with its logs, events (evaluated, all splits) and, when it yields no
    event, the reason; plus the input folders absent from the shared data."""
    ev = read_manifest(pool).stages.entry_json("events") or {}
    errors = [str(e) for e in ev.get("errors") or []]
    entries = {str(e.get("log_id")): e for e in ev.get("logs") or []}
    fam = log_families(pool)
    per_log = Counter(event_logs)
    out: list[dict[str, Any]] = []
    names = [s for s in SOURCES if s in fam.values()] + sorted(set(fam.values()) - set(SOURCES))
    for s in names:
        logs = sorted(k for k, v in fam.items() if v == s)
        n = sum(per_log[k] for k in logs)
        rec: dict[str, Any] = {"source": s, "logs": len(logs), "events": int(n),
                               "events_per_log": {k: int(per_log[k]) for k in logs}}
        if not n:
            rec["reason"] = "; ".join(_no_event_reason(k, entries.get(k), errors) for k in logs)
        out.append(rec)
    for name in absent:
        out.append({"source": name, "logs": 0, "events": 0,
                    "reason": f"folder {name}: not an input of this build (absent from the shared data)"})
    return out


# ------------------------------------------------------------------------------------------- evaluation
@dataclass
class Pool:
    """Per-event facts of the pooled events, in the order ``learn.score_method`` evaluates them."""

    event_ids: list[str]
    log_id: list[str]
    source: np.ndarray
    units: np.ndarray
    maneuver: np.ndarray
    difficulty: np.ndarray
    bins: np.ndarray
    edges: list[float]
    splits: tuple[str, ...]


def pool_facts(src: Any, pool_dir: Path, splits: tuple[str, ...] | None = None) -> Pool:
    """Collect the pooled truth (``splits``, default all): each event's source family, resampling unit and
    difficulty bin."""
    from rotr_model import evaluate as E
    from rotr_model.difficulty import event_difficulty
    from rotr_model.metrics import resampling_units

    splits = tuple(s for s in (splits or ("train", "val", "test")) if src.num_events(s))
    truth = learn._concat([E.collect_truth(src, s) for s in splits])
    fam = log_families(pool_dir)
    diff = event_difficulty(truth, src.info)
    if diff is None:
        raise SystemExit(f"error: {pool_dir}: the events carry no history or no 5 s step (difficulty undefined)")
    return Pool(list(truth.event_id), list(truth.log_id), np.asarray([fam.get(x, "unknown") for x in truth.log_id]),
                resampling_units(truth.intersection_id, truth.log_id), np.asarray(truth.maneuver).astype(str),
                diff[0], diff[1], diff[2], splits)


def regroup(s: learn.Scored, pool: Pool, boot: int, mask: np.ndarray | None = None, name: str | None = None
            ) -> learn.Scored:
    """``s`` re-summarised over ``pool``'s resampling units (intersections, else scenes), per manoeuvre and per
    difficulty bin, on the events of ``mask`` (default all)."""
    from rotr_model import metrics as M

    if s.event_ids != pool.event_ids:
        raise RuntimeError(f"{s.name}: not the pool's events in the pool's order")
    m = np.ones(len(pool.event_ids), bool) if mask is None else np.asarray(mask, bool)
    comps = {k: (n[m], d[m]) for k, (n, d) in s.comps.items()}
    summary = M.summarize(comps, pool.units[m], maneuvers=pool.maneuver[m], groups={"difficulty": pool.bins[m]},
                          n_boot=boot)
    ids = [e for e, k in zip(s.event_ids, m, strict=True) if k]
    return learn.Scored(name or s.name, summary, comps, pool.units[m], ids, s.extra)


def run_labels() -> dict[str, str]:
    return {r.key: r.label for r in learn.RUNS}


def evaluate_rows(src: Any, pool: Pool, runs: Path | None, *, boot: int, device: str = "cpu", log: Any = print
                  ) -> tuple[dict[str, learn.Scored], list[dict[str, str]], dict[str, float]]:
    """Every row on the pooled events -> (rows by key, missing checkpoints with their reason, seconds per row).
    Keys: the baselines, the model keys, and ``<key>_top5`` for the oracle top-5 of the multi-modal heads."""
    rows: dict[str, learn.Scored] = {}
    missing: list[dict[str, str]] = []
    secs: dict[str, float] = {}
    for key, label in BASELINES:
        t = time.perf_counter()
        rows[key] = regroup(learn.score_method(label, src, pool.splits, baseline=key, n_boot=10), pool, boot)
        secs[key] = round(time.perf_counter() - t, 1)
    labels = run_labels()
    for key in MODEL_KEYS:
        ck = runs / f"run-{key}" / "best.pt" if runs is not None else None
        if ck is None or not ck.is_file():
            missing.append({"key": key, "reason": f"no checkpoint {ck}" if ck else "no --runs folder"})
            continue
        t = time.perf_counter()
        try:
            raw = learn.score_method(labels[key] + " (learn-world model)", src, pool.splits, checkpoint=ck,
                                     device=device, n_boot=10, log=log)
        except Exception as exc:  # a refused raster config or an unreadable checkpoint: a result to report
            missing.append({"key": key, "reason": f"{ck}: {type(exc).__name__}: {exc}"})
            log(f"{key}: not evaluated ({exc})")
            continue
        if key.startswith(("gmm", "grid")):
            rows[key] = regroup(raw, pool, boot, name=raw.name + " top-1")
            rows[f"{key}_top5"] = regroup(learn.oracle_view(raw), pool, boot)
        else:
            rows[key] = regroup(raw, pool, boot)
        secs[key] = round(time.perf_counter() - t, 1)
        log(f"{rows[key].name}: L2 5 s {learn.value(rows[key], 'l2_5s'):.2f} m ({secs[key]:.0f} s)")
    return rows, missing, secs


def per_source(rows: dict[str, learn.Scored], pool: Pool, boot: int) -> dict[str, dict[str, learn.Scored]]:
    """The rows restricted to each source family with events, and to each group of ``GROUPS``."""
    out: dict[str, dict[str, learn.Scored]] = {}
    sets = {s: (s,) for s in SOURCES if (pool.source == s).any()}
    sets |= {g: fams for g, fams in GROUPS.items() if len(fams) > 1 and np.isin(pool.source, fams).any()}
    for name, fams in sets.items():
        m = np.isin(pool.source, fams)
        out[name] = {k: regroup(s, pool, boot, m) for k, s in rows.items()}
    return out


def unit_note(pool: Pool, mask: np.ndarray | None = None) -> str:
    """Which resampling unit the events of ``mask`` use."""
    u = pool.units if mask is None else pool.units[mask]
    scenes = np.char.startswith(u.astype(str), "scene:")
    n_i, n_s = len(set(u[~scenes].tolist())), len(set(u[scenes].tolist()))
    if n_s and not n_i:
        return f"{n_s} scenes (no intersection ids: resampled by scene)"
    if n_s:
        return f"{n_i} intersections + {n_s} scenes (events without an intersection id: by scene)"
    return f"{n_i} intersections"


# ------------------------------------------------------------------------------------------- checks
def must_hold(rows: dict[str, learn.Scored], by_source: dict[str, dict[str, learn.Scored]], boot: int
              ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The issue's must-hold rows on real data -> (checks, paired comparisons). A check whose rows are missing
    is recorded with ``pass: None`` (printed SKIP)."""
    checks: list[dict[str, Any]] = []
    comps: list[dict[str, Any]] = []

    def check(name: str, need: tuple[str, ...], fn: Any, where: dict[str, learn.Scored] = rows) -> None:
        lack = [k for k in need if k not in where]
        if lack:
            checks.append({"check": name, "pass": None, "detail": "not evaluated: missing " + ", ".join(lack)})
            return
        ok, detail = fn(where)
        checks.append({"check": name, "pass": bool(ok), "detail": detail})

    def pr(c: dict[str, Any]) -> str:
        return f"ratio {c['ratio']:.2f} [{c['ratio_lo']:.2f}, {c['ratio_hi']:.2f}] (paired)"

    def gauss_vs_best(r: dict[str, learn.Scored]) -> tuple[bool, str]:
        best = min(("cv", "rules"), key=lambda k: learn.value(r[k], "l2_5s"))
        c = learn.paired(r["gauss_all"], r[best], "l2_5s", boot)
        comps.append(c)
        return c["ratio"] <= 0.9 and c["ratio_hi"] < 1, f"vs {r[best].name}: {pr(c)}"

    def ratio_at(a: str, b: str, metric: str, limit: float) -> Any:
        def fn(r: dict[str, learn.Scored]) -> tuple[bool, str]:
            c = learn.paired(r[a], r[b], metric, boot)
            comps.append(c)
            return c["ratio"] <= limit, pr(c)
        return fn

    def road_step(r: dict[str, learn.Scored]) -> tuple[bool, str]:
        c = learn.paired(r["gauss_all"], r["gauss_target"], "l2_5s", boot)
        comps.append(c)
        return c["diff"] < 0 and c["diff_hi"] < 0, \
            f"{c['diff']:+.2f} m [{c['diff_lo']:+.2f}, {c['diff_hi']:+.2f}] (paired)"

    check("Gaussian (all) vs the best of CV and Rules, L2 5 s: ratio <= 0.9, paired interval excludes 1",
          ("gauss_all", "cv", "rules"), gauss_vs_best)
    check("Gaussian (all) vs CV, L2 1 s: <= 1.1 x CV", ("gauss_all", "cv"), ratio_at("gauss_all", "cv", "l2_1s", 1.1))
    check("Table 1 order, Gaussian: + road lowers the 5 s L2 against target only, paired interval excludes 0",
          ("gauss_all", "gauss_target"), road_step)
    check("GMM oracle top-5 vs CV, L2 5 s: <= 0.7 x CV", ("gmm_all_top5", "cv"),
          ratio_at("gmm_all_top5", "cv", "l2_5s", 0.7))
    check("Rules vs CV, L2 1 s: <= 1.1 x CV", ("rules", "cv"), ratio_at("rules", "cv", "l2_1s", 1.1))
    for group, fams in GROUPS.items():
        key = group if group in by_source else fams[0]
        where = by_source.get(key)
        if where is None:
            checks.append({"check": f"per source: Gaussian (all) below CV at 5 s on {group}", "pass": None,
                           "detail": f"not evaluated: no {group} events"})
            continue

        def below(r: dict[str, learn.Scored], group: str = group) -> tuple[bool, str]:
            c = learn.paired(r["gauss_all"], r["cv"], "l2_5s", boot)
            comps.append({**c, "a": f"{group}: {c['a']}", "b": f"{group}: {c['b']}"})
            return c["diff"] < 0, (f"Gaussian {c['value_a']:.2f} m, CV {c['value_b']:.2f} m: {c['diff']:+.2f} m "
                                   f"[{c['diff_lo']:+.2f}, {c['diff_hi']:+.2f}] (paired)")
        check(f"per source: Gaussian (all) below CV at 5 s on {group}", ("gauss_all", "cv"), below, where)
    return checks, comps


def status(c: dict[str, Any]) -> str:
    return "SKIP" if c["pass"] is None else "PASS" if c["pass"] else "FAIL"


# ------------------------------------------------------------------------------------------- tables
def group_table(rows: list[learn.Scored], group: str, labels: tuple[str, ...], metric: str = "l2_5s") -> str:
    """One column per label of ``by_<group>``: the metric with its bootstrap interval."""
    from rotr_model.metrics import format_value

    def cell(s: learn.Scored, lab: str) -> str:
        m = ((s.summary.get(f"by_{group}") or {}).get(lab) or {}).get("metrics", {}).get(metric)
        return format_value(m) if m else "–"

    n = {lab: (rows[0].summary.get(f"by_{group}") or {}).get(lab, {}).get("n_events", 0) for lab in labels} \
        if rows else {}
    lines = ["| method | " + " | ".join(f"{lab} ({n.get(lab, 0)})" for lab in labels) + " |",
             "|---|" + "---|" * len(labels)]
    lines += [f"| {s.name} | " + " | ".join(cell(s, lab) for lab in labels) + " |" for s in rows]
    return "\n".join(lines)


def sources_table(listing: list[dict[str, Any]]) -> str:
    lines = ["| source | logs | events | note |", "|---|---|---|---|"]
    for r in listing:
        lines.append(f"| {r['source']} | {r['logs']} | {r['events']} | {r.get('reason', '')} |")
    return "\n".join(lines)


def row_json(s: learn.Scored) -> dict[str, Any]:
    return {**learn.summary_json(s),
            "by_difficulty": {b: v.get("metrics", {}) | {"n_events": v.get("n_events")}
                              for b, v in (s.summary.get("by_difficulty") or {}).items()}}


def report(pool_dir: Path, runs: Path | None, *, boot: int, device: str = "cpu", absent: list[str] = (),
           splits: tuple[str, ...] | None = None, log: Any = print) -> tuple[dict[str, Any], str]:
    """The whole benchmark on a built pool (``splits``: default all, pooled) -> (the JSON document, the
    Markdown text)."""
    from rotr_model.data import open_dataset
    from rotr_model.difficulty import BINS, difficulty_record

    t0 = time.perf_counter()
    src = open_dataset(pool_dir)
    pool = pool_facts(src, pool_dir, splits)
    listing = source_listing(pool_dir, pool.log_id, absent)
    rows, missing, secs = evaluate_rows(src, pool, runs, boot=boot, device=device, log=log)
    by_source = per_source(rows, pool, boot)
    checks, comps = must_hold(rows, by_source, boot)
    for name, r in by_source.items():
        for a in ("gauss_all", "rules", "gmm_all_top5"):
            if a in r and "cv" in r and not (name in GROUPS and a == "gauss_all"):
                c = learn.paired(r[a], r["cv"], "l2_5s", boot)
                comps.append({**c, "a": f"{name}: {c['a']}", "b": f"{name}: {c['b']}"})
    ordered = list(rows.values())
    mans = sorted(set(pool.maneuver.tolist()))
    rec = difficulty_record(pool.difficulty, pool.bins, pool.edges)
    e1, e2 = [*pool.edges, np.nan, np.nan][:2]
    text = (f"### Real-data benchmark ({pool_dir}: {len(pool.event_ids)} events, splits "
            + ", ".join(pool.splits) + f" pooled; {unit_note(pool)})\n\n"
            "Sources (events per source; a source without events is listed with the build's reason):\n\n"
            + sources_table(listing)
            + ("\n\nNot evaluated (missing or refused checkpoints):\n\n"
               + "\n".join(f"- {m['key']}: {m['reason']}" for m in missing) if missing else "")
            + "\n\nPooled: mean L2 (m) and hit rate (< 1 m) with 95 % bootstrap intervals:\n\n"
            + learn.table(ordered))
    for name, r in by_source.items():
        fams = GROUPS.get(name, (name,))
        m = np.isin(pool.source, fams)
        text += (f"\n\nSource {name}" + (f" ({' + '.join(fams)})" if name in GROUPS else "")
                 + f": {int(m.sum())} events, {unit_note(pool, m)}:\n\n" + learn.table(list(r.values())))
    text += ("\n\nL2 at 5 s per manoeuvre (pooled; events per manoeuvre in brackets):\n\n"
             + group_table(ordered, "maneuver", tuple(mans))
             + f"\n\nL2 at 5 s per difficulty bin (terciles of a constant-velocity Kalman filter's 5 s error over "
               f"the pooled events: easy <= {e1:.2f} m < medium <= {e2:.2f} m < hard; rotr_model.difficulty):\n\n"
             + group_table(ordered, "difficulty", tuple(b for b in BINS if (pool.bins == b).any()))
             + "\n\nPaired comparisons (same bootstrap resamples for both methods):\n\n"
             + learn.comparisons_table(comps)
             + "\n\nMust hold:\n\n" + "\n".join(f"- {status(c)}: {c['check']} ({c['detail']})" for c in checks)
             + f"\n\nEvaluation: {time.perf_counter() - t0:.0f} s.\n")
    doc = {"pool": str(pool_dir), "runs": str(runs) if runs else None, "splits": list(pool.splits),
           "n_events": len(pool.event_ids), "resampling": unit_note(pool), "sources": listing, "missing": missing,
           "difficulty": rec, "rows": [row_json(s) for s in ordered],
           "per_source": {k: [row_json(s) for s in r.values()] for k, r in by_source.items()},
           "comparisons": comps, "checks": checks, "seconds": secs,
           "total_s": round(time.perf_counter() - t0, 1)}
    return doc, text


def write(out: Path, doc: dict[str, Any], text: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "real.md").write_text(text)
    tmp = out / "real_results.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    tmp.replace(out / "real_results.json")


def cross_source(out: Path, shared: Path, runs: Path, *, boot: int, device: str = "cpu", log: Any = print
                 ) -> tuple[dict[str, Any], str] | None:
    """bench/learn.py's cross-source section: the pool built into ``out/real`` (reused), ``runs``' checkpoints;
    writes ``real_results.json`` and ``real.md`` into ``out``. None (with a note) when ``shared`` has no real
    sample."""
    if not any((shared / n).is_dir() for n in INPUTS):
        log(f"note: {shared} holds no real sample ({', '.join(INPUTS)}); no cross-source rows")
        return None
    pool, absent = build_pool(out / "real", shared, log)
    doc, text = report(pool, runs, boot=boot, device=device, absent=absent, log=log)
    write(out, doc, text)
    return doc, text


# ------------------------------------------------------------------------------------------- main
def smoke_runs(out: Path, data: Path | None) -> Path:
    """1-batch tiny checkpoints trained on the tiny *sample* world (never on real data) by bench/learn.py --smoke;
    ``gauss_other`` and ``grid_all`` are left out (the grid decoder would take most of the smoke's time; the
    grid path is bench/learn.py's smoke), so the smoke run also lists missing checkpoints."""
    runs = out / "learn-smoke"
    cmd = [sys.executable, str(Path(__file__).resolve().parent / "learn.py"), "--smoke", "--out", str(runs),
           "--only", "gauss_target,gauss_all,gmm_all"] + (["--data", str(data)] if data else [])
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"error: bench/learn.py --smoke failed: {(res.stderr.strip().splitlines() or [''])[-1]}")
    return runs


def zero_acceleration_inputs() -> None:
    """Make rotr_model.evaluate hand every checkpoint a zero t0 acceleration of the target: the kinematics input
    and, when the model is given the target group (its channels first), raster channels 2-3 (ax, ay) of every
    frame. A probe of how much a model's error comes from trusting the acceleration."""
    import rotr_model.evaluate as ev

    kin0, dense0 = ev.kinematics, ev.dense_input

    def kinematics(batch: dict, device: Any) -> Any:
        k = kin0(batch, device).clone()
        k[:, 2:] = 0
        return k

    def dense_input(source: Any, batch: dict, cfg: Any, device: Any) -> Any:
        x = dense0(source, batch, cfg, device)
        if cfg.channels and cfg.channels[0] == "target":
            x = x.clone()
            x[:, :, 2:4] = 0
        return x

    ev.kinematics, ev.dense_input = kinematics, dense_input


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="results (and the pool build); required unless --smoke")
    ap.add_argument("--runs", type=Path, default=None,
                    help="a bench/learn.py output folder holding run-<key>/best.pt (keys: " + ", ".join(MODEL_KEYS)
                    + "); --smoke: 1-batch tiny-world checkpoints when not given")
    ap.add_argument("--pool", type=Path, default=None, help="an existing real-pool build (default: OUT/real)")
    ap.add_argument("--shared", type=Path, default=None,
                    help="the real-sample folder (default: $ROTR_SHARED_DATA, else ../shared/data)")
    ap.add_argument("--data", type=Path, default=None,
                    help="--smoke only: the tiny sample world to train the smoke checkpoints on (built when "
                         "not given); never real data")
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--boot", type=int, default=1000, help="bootstrap replicates (--smoke: 20)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--zero-acceleration", action="store_true",
                    help="a probe: the checkpoints see the target's t0 acceleration as zero (the kinematics input "
                         "and raster channels 2-3 of every frame); the baselines are unchanged")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    shared = smoke.shared_data(a.shared)
    if a.zero_acceleration:
        zero_acceleration_inputs()
    if a.smoke:
        a.boot, a.device = 20, "cpu"
        if a.pool is None and not any((shared / n).is_dir() for n in INPUTS):
            smoke.skipped(f"no real sample in {shared} (ROTR_SHARED_DATA)")
        if a.out is None:
            a.out = Path(tempfile.mkdtemp(prefix="rotr_real_smoke_"))
            atexit.register(shutil.rmtree, a.out, ignore_errors=True)
    if a.out is None:
        ap.error("the following arguments are required: --out")
    if a.pool is not None and not has_manifest(a.pool):
        smoke.fail(f"{a.pool}: not a built dataset (no manifest.json)")
    if a.runs is not None and not a.runs.is_dir():
        smoke.fail(f"{a.runs}: no such folder (--runs: a bench/learn.py output folder)")
    import torch

    if a.device == "cuda" and not torch.cuda.is_available():
        smoke.fail("--device cuda: CUDA is not available on this machine")
    if a.threads:
        torch.set_num_threads(a.threads)
    t0 = time.perf_counter()
    log = lambda m: print(m, flush=True)  # noqa: E731
    pool, absent = (a.pool, absent_inputs(a.pool)) if a.pool else build_pool(a.out / "real", shared, log)
    runs = a.runs
    if runs is None and a.smoke:
        runs = smoke_runs(a.out, a.data)
    if runs is None:
        log("note: no --runs folder: the baselines only")
    # smoke: the test split only (an eighth of the events), so that it runs in seconds; its figures mean nothing
    doc, text = report(pool, runs, boot=a.boot, device=a.device, absent=absent, log=log,
                       splits=("test",) if a.smoke else None)
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    doc["zero_acceleration"] = a.zero_acceleration
    if a.zero_acceleration:
        text = "**Probe (--zero-acceleration): the checkpoints saw the target's t0 acceleration as zero.**\n\n" + text
    write(a.out, doc, text)
    print("\n" + text, flush=True)
    for c in doc["checks"]:
        print(f"{status(c)}: {c['check']} -- {c['detail']}")
    print(f"wrote {a.out / 'real_results.json'} and {a.out / 'real.md'} ({doc['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()

"""Learning benchmark: the paper's comparisons (Tables 1-2) on the learn world, within a time budget.

    python bench/learn.py --out /tmp/learn                           # the learn world, cpu profile, <= 90 min
    python bench/learn.py --out /tmp/learn --data DIR                # an existing built dataset (with val)
    python bench/learn.py --out /tmp/learn-q --data DIR --quick      # smoke run: every row, a few batches each
    python bench/learn.py --out /tmp/learn-gpu --device cuda         # paper-sized networks on a GPU
    python bench/learn.py --out /tmp/learn-gpu --device cuda --budget-minutes 9   # the same in 9 minutes
    python bench/learn.py --smoke --profile cuda                     # the GPU profile's code path on a CPU
    python bench/learn.py --smoke [--data DIR] [--out OUT]           # seconds: the baselines and one model per
                                                                     # head (tiny size, 1 batch) on the tiny world

Recipe: ``--recipe`` (default ``pipelines/sample_city_learn.yaml``, falling back to ``sample_world.yaml`` with a
note while that recipe does not exist). The dataset build is not counted in the budget.

Rows (every figure with a 95 % bootstrap interval over test intersections; the whole test split is decoded):

* baselines: Linear, constant velocity (CV), Rules (lane follower);
* Table 1, Gaussian head: target only; + other; + road (road + dynamic: all channels);
* Table 1, grid head: the same three rows; grid top-1 and oracle top-5 (N-best, pruned decoder) of the last;
* GMM-CVAE (all channels): top-1 and oracle top-5, with its mode usage on test;
* departures ablation (Gaussian, all channels): the ``paper`` training recipe at the same network size, and the
  ``cpu`` recipe with one departure switched back at a time (``--no-kinematics``, ``--residual cv`` instead of
  the route prior, ``--no-context``, ``--mean-loss nll``, ``--augment none``; ``rotr_model.train_config.PRESETS``);
  for the grid head (all channels), ``--no-grid-prior``;
* cross-source: bench/real.py on this run's output folder: every real sample of ``--shared`` (default
  ``$ROTR_SHARED_DATA``) built into one pool (``OUT/real``; every split pooled), the baselines and this run's
  checkpoints (each with its own normalization scales), pooled and per source, per manoeuvre and per
  difficulty bin, with the real-data must-hold checks; written to ``OUT/real_results.json`` and
  ``OUT/real.md`` too. (``--av2 DIR``, the former AV2-only rows, is deprecated: DIR's parent folder is taken as
  ``--shared``.)

Comparisons use a *paired* bootstrap over test intersections (the same resamples for both methods,
``rotr_model.metrics.paired_difference``). The issue's must-hold checks are printed as PASS/FAIL lines.
Outputs in ``--out``: ``learn_results.json`` (everything) and ``learn.md`` (the tables; docs/learn-benchmark.md pastes
its table from it).

Profiles: ``cpu`` (default; ``cpu`` size and recipe, 2 threads, training seconds per model from
``--budget-minutes`` (90) minus an evaluation reserve, main rows weighted 1, ablation rows 0.3), ``cuda``
(``paper`` size, batch 64, the ``cpu`` recipe's departures, 30 epochs per model, no time budget unless given)
and ``--quick`` (a few batches per model, 200 bootstrap replicates, for checking the pipeline end to end; its
numbers mean nothing). ``--smoke`` is ``--quick`` cut to seconds: the tiny world (``--data`` or built in a
temporary folder), the ``tiny`` network size, one batch per model, one model per head, 20 bootstrap replicates,
no cross-source rows.
"""

from __future__ import annotations

import argparse
import atexit
import itertools
import json
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

import smoke  # noqa: E402

from rotr_data.manifest import has_manifest  # noqa: E402

LEARN_RECIPE = ROOT / "pipelines" / "sample_city_learn.yaml"
FALLBACK_RECIPE = ROOT / "pipelines" / "sample_world.yaml"
ALL = ("target", "other", "dynamic", "road")


@dataclass
class Run:
    key: str
    label: str
    head: str
    channels: tuple[str, ...]
    weight: float = 1.0
    preset: str = "cpu"
    overrides: dict[str, Any] = field(default_factory=dict)
    group: str = "main"


RUNS: tuple[Run, ...] = (
    Run("gauss_target", "Gaussian: target only", "gaussian", ("target",)),
    Run("gauss_other", "Gaussian: + other", "gaussian", ("target", "other")),
    Run("gauss_all", "Gaussian: + road (+ dynamic)", "gaussian", ALL),
    Run("grid_target", "Grid: target only", "grid", ("target",)),
    Run("grid_other", "Grid: + other", "grid", ("target", "other")),
    Run("grid_all", "Grid: + road (+ dynamic)", "grid", ALL),
    Run("gmm_all", "GMM-CVAE (all channels)", "gmm", ALL),
    Run("abl_paper", "Gaussian, paper recipe (departures off)", "gaussian", ALL, 0.3, "paper", group="ablation"),
    Run("abl_nokin", "Gaussian, cpu recipe without t0 kinematics", "gaussian", ALL, 0.3,
        overrides={"kinematics": False}, group="ablation"),
    Run("abl_cvresid", "Gaussian, cpu recipe with the CV residual instead of the route prior", "gaussian", ALL,
        0.3, overrides={"residual": "cv"}, group="ablation"),
    Run("abl_noctx", "Gaussian, cpu recipe without the context features", "gaussian", ALL, 0.3,
        overrides={"context": False}, group="ablation"),
    Run("abl_nllmean", "Gaussian, cpu recipe with the means trained on the NLL", "gaussian", ALL, 0.3,
        overrides={"mean_loss": "nll"}, group="ablation"),
    Run("abl_noaug", "Gaussian, cpu recipe without augmentation (rot90 + mirror)", "gaussian", ALL, 0.3,
        overrides={"augment": "none"}, group="ablation"),
    Run("abl_grid_noprior", "Grid: + road (+ dynamic), cpu recipe without the prior maps", "grid", ALL, 0.3,
        overrides={"grid_prior": False}, group="ablation"),
)


# ------------------------------------------------------------------------------------------- data
def default_recipe() -> Path:
    if LEARN_RECIPE.is_file():
        return LEARN_RECIPE
    print(f"note: {LEARN_RECIPE.relative_to(ROOT)} does not exist yet; using {FALLBACK_RECIPE.relative_to(ROOT)} "
          "(today's sample world: not the learn world the issue's checks are defined on)", flush=True)
    return FALLBACK_RECIPE


def build(out: Path, recipe: Path, hours: float | None) -> Path:
    data = out / "data"
    if has_manifest(data) and (data / "shards").is_dir():
        return data
    r = yaml.safe_load(recipe.read_text())
    if hours:
        if "sample_world" not in r:
            raise SystemExit(f"error: --hours: recipe {recipe} has no sample_world section")
        r["sample_world"]["duration_s"] = int(hours * 3600)
    out.mkdir(parents=True, exist_ok=True)
    (out / "recipe.yaml").write_text(yaml.safe_dump(r, sort_keys=False))
    cmd = [sys.executable, "-m", "rotr_data", "build", "--recipe", str(out / "recipe.yaml"), "--out", str(data),
           "-j", "2", "-q"]
    if not (r.get("split") or {}).get("val_fraction"):
        cmd += ["--val-fraction", "0.1"]  # selection needs an intersection-disjoint val split
    subprocess.run(cmd, check=True)
    return data


# ------------------------------------------------------------------------------------------- evaluation
@dataclass
class Scored:
    """One method on one dataset: its summary (``rotr_model.metrics.summarize``) and per-event terms."""

    name: str
    summary: dict[str, Any]
    comps: dict[str, tuple[np.ndarray, np.ndarray]]
    intersections: np.ndarray
    event_ids: list[str]
    extra: dict[str, Any] = field(default_factory=dict)


def _concat(truths: list[Any]) -> Any:
    from rotr_model.evaluate import Truth

    t = Truth()
    for k, v in vars(truths[0]).items():
        if isinstance(v, list):
            setattr(t, k, [x for tr in truths for x in getattr(tr, k)])
        elif v is not None:
            setattr(t, k, np.concatenate([getattr(tr, k) for tr in truths]))
    return t


def score_method(name: str, src: Any, splits: tuple[str, ...], *, baseline: str | None = None,
                 checkpoint: Path | None = None, device: str = "cpu", n_boot: int = 1000, top_k: int = 5,
                 log: Any = print, dp_backend: str | None = None) -> Scored:
    from rotr_model import evaluate as E
    from rotr_model import metrics as M
    from rotr_model.data import steps_s

    preds, truths, extra = [], [], {}
    model = None
    if checkpoint is not None:
        from rotr_model.train import load_checkpoint

        model, ck = load_checkpoint(checkpoint, map_location=device)
        model.to(device)
        src = E.for_checkpoint(src, ck, checkpoint)
    for split in splits:
        if not src.num_events(split):
            continue
        if model is None:
            truth = E.collect_truth(src, split)
            pred = E.baseline_predictions(baseline, truth, src)
        else:
            pred, truth, ex = E.model_predictions(model, src, split, device=device, top_k=top_k, log=log,
                                                  dp_backend=dp_backend or ("torch" if device == "cuda" else "numpy"))
            for k, v in ex.items():
                extra.setdefault(k, v)
        preds.append(pred)
        truths.append(truth)
    truth = _concat(truths)
    pred = {k: np.concatenate([p[k] for p in preds]) for k in preds[0]}
    comps = M.components(pred["pred"], pred["prob"], truth.future_xy, truth.future_valid, steps_s(src.info),
                         sigma=pred.get("sigma"), rho=pred.get("rho"), outside=truth.future_cell < 0, top_k=top_k)
    summary = M.summarize(comps, np.asarray(truth.intersection_id), maneuvers=np.asarray(truth.maneuver),
                          n_boot=n_boot)
    return Scored(name, summary, comps, np.asarray(truth.intersection_id), list(truth.event_id), extra)


def oracle_view(s: Scored, k: int = 5) -> Scored:
    """The oracle top-k figures of a multi-modal method under the plain metric names (for tables/checks)."""
    def rename(mets: dict[str, Any]) -> dict[str, Any]:
        out = {key.replace(f"oracle{k}_", ""): v for key, v in mets.items() if key.startswith(f"oracle{k}_")}
        return out | {key: v for key, v in mets.items() if key in ("rmse", "outside_share")}

    summ = {**s.summary, "metrics": rename(s.summary["metrics"]),
            "by_maneuver": {m: {**v, "metrics": rename(v.get("metrics", {}))}
                            for m, v in (s.summary.get("by_maneuver") or {}).items()}}
    comps = {key.replace(f"oracle{k}_", ""): v for key, v in s.comps.items() if key.startswith(f"oracle{k}_")}
    return Scored(s.name + f" oracle top-{k}", summ, comps, s.intersections, s.event_ids, s.extra)


def value(s: Scored, metric: str, maneuver: str | None = None) -> float:
    summ = s.summary if maneuver is None else (s.summary.get("by_maneuver") or {}).get(maneuver, {})
    return float((summ.get("metrics") or {}).get(metric, {}).get("value", np.nan))


def paired(a: Scored, b: Scored, metric: str, n_boot: int) -> dict[str, Any]:
    from rotr_model.metrics import paired_difference

    if a.event_ids != b.event_ids:
        raise RuntimeError(f"paired comparison of {a.name} and {b.name}: not the same events")
    return {"a": a.name, "b": b.name, "metric": metric,
            **paired_difference(a.comps[metric], b.comps[metric], a.intersections, n_boot=n_boot)}


# ------------------------------------------------------------------------------------------- checks
def must_hold(rows: dict[str, Scored], n_boot: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The issue's "must hold" table, evaluated: (checks, paired comparisons)."""
    checks: list[dict[str, Any]] = []
    comps: list[dict[str, Any]] = []

    def check(name: str, ok: bool, detail: str) -> None:
        checks.append({"check": name, "pass": bool(ok), "detail": detail})

    lin, rules = rows.get("linear"), rows.get("rules")
    g = rows.get("gauss_all")
    if g and lin:
        c5 = paired(g, lin, "l2_5s", n_boot)
        c1 = paired(g, lin, "l2_1s", n_boot)
        comps += [c5, c1]
        r5 = value(rules, "l2_5s") if rules else np.nan
        check("Gaussian (all) vs Linear, L2 5 s: ratio <= 0.75 and below Rules",
              c5["ratio"] <= 0.75 and value(g, "l2_5s") < r5,
              f"ratio {c5['ratio']:.2f} [{c5['ratio_lo']:.2f}, {c5['ratio_hi']:.2f}] (paired); Gaussian "
              f"{value(g, 'l2_5s'):.2f} m, Rules {r5:.2f} m")
        check("Gaussian vs Linear, L2 1 s: <= 1.25 x Linear", c1["ratio"] <= 1.25,
              f"ratio {c1['ratio']:.2f} [{c1['ratio_lo']:.2f}, {c1['ratio_hi']:.2f}] (paired)")
    for head in ("gauss", "grid"):
        keys = [f"{head}_target", f"{head}_other", f"{head}_all"]
        if all(k in rows for k in keys):
            steps = [paired(rows[b], rows[a], "l2_5s", n_boot) for a, b in itertools.pairwise(keys)]
            comps += steps
            ok = all(s["diff"] < 0 for s in steps)
            detail = "; ".join(f"{s['a']} − {s['b']}: {s['diff']:+.2f} m [{s['diff_lo']:+.2f}, {s['diff_hi']:+.2f}]"
                               for s in steps)
            if head == "gauss":
                last = steps[-1]
                ok = ok and last["diff_hi"] < 0
                check("Table 1 order, Gaussian: each step lowers the 5 s L2; last step's paired interval excludes 0",
                      ok, detail)
            else:
                check("Table 1 order, grid: each step lowers the 5 s L2", ok, detail)
    for key, name in (("grid_all", "grid"), ("gmm_all", "GMM")):
        if key in rows:
            s = rows[key]
            o = oracle_view(s)
            c = paired(o, s, "l2_5s", n_boot)
            comps.append(c)
            check(f"{name}: oracle top-5 below top-1 (5 s L2)", c["diff"] < 0,
                  f"top-5 {c['value_a']:.2f} m, top-1 {c['value_b']:.2f} m: {c['diff']:+.2f} m "
                  f"[{c['diff_lo']:+.2f}, {c['diff_hi']:+.2f}] (paired)")
    if g and lin:
        gains = {m: value(lin, "l2_5s", m) - value(g, "l2_5s", m) for m in ("left", "right", "straight")}
        check("per maneuver: gain over Linear at 5 s larger on left and right turns than on straight",
              gains["left"] > gains["straight"] and gains["right"] > gains["straight"],
              "; ".join(f"{m} {v:+.2f} m" for m, v in gains.items()))
    if "gmm_all" in rows and rows["gmm_all"].extra.get("mode_usage"):
        mu = rows["gmm_all"].extra["mode_usage"]
        check("GMM mode usage: >= 3 of 6 modes carry >= 5 % mean probability on test", not mu["collapsed"],
              " ".join(f"{p:.1%}" for p in mu["mean_prob"]))
    return checks, comps


# ------------------------------------------------------------------------------------------- tables
def table(rows: list[Scored]) -> str:
    from rotr_model.metrics import format_value

    cols = (("l2_1s", "L2 1 s"), ("l2_2s", "L2 2 s"), ("l2_5s", "L2 5 s"), ("hit_5s", "HR 5 s"))
    lines = ["| method | " + " | ".join(c for _, c in cols) + " | events |", "|---|" + "---|" * (len(cols) + 1)]
    for s in rows:
        m = s.summary["metrics"]
        lines.append(f"| {s.name} | " + " | ".join(format_value(m[k]) if k in m else "–" for k, _ in cols)
                     + f" | {s.summary['n_events']} |")
    return "\n".join(lines)


def maneuver_table(rows: list[Scored]) -> str:
    mans = sorted({m for s in rows for m in (s.summary.get("by_maneuver") or {})})
    lines = ["| method | " + " | ".join(mans) + " |", "|---|" + "---|" * len(mans)]
    for s in rows:
        lines.append(f"| {s.name} | " + " | ".join(
            (f"{value(s, 'l2_5s', m):.2f}" if np.isfinite(value(s, "l2_5s", m)) else "–") for m in mans) + " |")
    return "\n".join(lines)


def comparisons_table(comps: list[dict[str, Any]]) -> str:
    lines = ["| A | B | metric | A − B (m) [95 % paired] | A / B [95 % paired] |", "|---|---|---|---|---|"]
    for c in comps:
        lines.append(f"| {c['a']} | {c['b']} | {c['metric']} | {c['diff']:+.2f} [{c['diff_lo']:+.2f}, "
                     f"{c['diff_hi']:+.2f}] | {c['ratio']:.2f} [{c['ratio_lo']:.2f}, {c['ratio_hi']:.2f}] |")
    return "\n".join(lines)


def summary_json(s: Scored) -> dict[str, Any]:
    return {"name": s.name, "n_events": s.summary["n_events"], "n_intersections": s.summary["n_intersections"],
            "metrics": s.summary["metrics"],
            "l2_5s_by_maneuver": {m: v.get("metrics", {}).get("l2_5s") for m, v in
                                  (s.summary.get("by_maneuver") or {}).items()},
            "extra": s.extra}


BATCHES_PER_S = {"gaussian": 2.5, "gmm": 2.2, "grid": 1.9}
"""Training throughput of the ``cpu`` network per head (batches of 32 on this 2-core machine, validation and the
context inputs included), measured in a learn-world run; sizes the epochs of a budgeted run."""


def epoch_batches(a: argparse.Namespace, seconds: float, head: str) -> int:
    """Batches per "epoch" for a time-budgeted run: a learn-world epoch can exceed a model's whole budget, and an
    epoch is never cut (every checkpoint is a whole epoch, selected on val; no epoch starts that would overrun
    the budget), so a budgeted run uses epochs of about a sixth of its budget at the head's expected throughput
    (``--batches-per-s`` overrides it, ``--epoch-batches`` the whole rule; 0 = whole epochs)."""
    if a.epoch_batches is not None:
        return a.epoch_batches
    if not seconds:
        return 0
    rate = a.batches_per_s if a.batches_per_s else BATCHES_PER_S.get(head, 2.5)
    return max(10, round(seconds * rate / 6))


def warm_route_prior(src: Any) -> float:
    """Compute every event's route prior once (``rotr_model.context``; cached for all models). Seconds."""
    from rotr_model.context import context_inputs
    from rotr_model.models import ModelConfig

    t = time.perf_counter()
    cfg = ModelConfig.from_dataset(src.info, size="tiny", residual="route", context=True, channels=ALL)
    for split in ("train", "val", "test"):
        for b in src.batches(split, 256, shuffle=False):
            context_inputs(src, b, cfg, "cpu")
    return time.perf_counter() - t


# ------------------------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None,
                    help="results, checkpoints and the built dataset; required unless --smoke")
    ap.add_argument("--recipe", type=Path, default=None, help="Build recipe (default: the learn world's).")
    ap.add_argument("--data", type=Path, default=None,
                    help="An existing built dataset instead of building (--smoke: the tiny world when not given).")
    ap.add_argument("--hours", type=float, default=None, help="Override the recipe's sample-world duration.")
    ap.add_argument("--shared", type=Path, default=None,
                    help="Real-sample folder for the cross-source section (bench/real.py; default: "
                         "$ROTR_SHARED_DATA, else ../shared/data).")
    ap.add_argument("--av2", type=Path, default=None,
                    help="Deprecated (the cross-source section covers every real sample): DIR/.. is used as --shared.")
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    ap.add_argument("--profile", choices=["cpu", "cuda"], default=None,
                    help="Training profile (default: the device's): cuda = paper size, batch 64, 30 epochs, the "
                         "torch grid decoder. '--profile cuda --device cpu --smoke' runs the GPU profile's code "
                         "path on a CPU, at the tiny size.")
    ap.add_argument("--budget-minutes", type=float, default=None, help="All training + evaluation (cpu: 90).")
    ap.add_argument("--eval-reserve-s", type=float, default=None, help="Evaluation share of the budget (s).")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--epoch-batches", type=int, default=None,
                    help="Training batches per epoch (default: a sixth of each model's budget; 0: whole epochs).")
    ap.add_argument("--batches-per-s", type=float, default=None,
                    help="Expected training throughput (batches/s) used to size the epochs of a budgeted run "
                         "(default: BATCHES_PER_S per head).")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--boot", type=int, default=1000)
    ap.add_argument("--only", default="", help="Comma-separated run keys (default: all).")
    ap.add_argument("--quick", action="store_true", help="Quick profile: a few batches per model.")
    smoke.add_smoke(ap)
    a = ap.parse_args()
    if a.smoke:
        a.quick, a.device, a.boot = True, "cpu", 20
        a.only = a.only or "gauss_all,grid_all,gmm_all"  # one model per head (the rest differ by settings only)
        if a.out is None:
            a.out = Path(tempfile.mkdtemp(prefix="rotr_learn_smoke_"))
            atexit.register(shutil.rmtree, a.out, ignore_errors=True)
        a.data = smoke.dataset(a.data, True)
    if a.out is None:
        ap.error("the following arguments are required: --out")
    import torch

    from rotr_model.cli import _configs
    from rotr_model.data import open_dataset
    from rotr_model.train import train

    if a.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("error: --device cuda: CUDA is not available on this machine")
    if a.threads:
        torch.set_num_threads(a.threads)
    hw = a.profile or a.device  # the recipe profile: what a GPU run would train, wherever this runs
    profile = "quick" if a.quick else hw
    budget_s = 60 * (a.budget_minutes if a.budget_minutes is not None else
                     {"quick": 6, "cpu": 90, "cuda": 0}[profile])
    dp_backend = "torch" if hw == "cuda" else "numpy"
    epochs = a.epochs or {"quick": 1, "cpu": 60, "cuda": 30}[profile]
    boot = a.boot if a.smoke else 200 if a.quick else a.boot
    size = "tiny" if a.smoke else "paper" if hw == "cuda" else "cpu"
    t_build = time.perf_counter()
    data = a.data or build(a.out, a.recipe or default_recipe(), a.hours)
    src = open_dataset(data)
    print(f"dataset {data}: {src.info.split_sizes} (build/open {time.perf_counter() - t_build:.0f} s)", flush=True)
    if not src.num_events("val"):
        print("WARNING: the dataset has no val split; checkpoints cannot be selected on validation", flush=True)
    if a.av2 is not None:
        print(f"note: --av2 is deprecated (the cross-source section is bench/real.py on every real sample); "
              f"using {a.av2.resolve().parent} as --shared", flush=True)
    shared = a.shared or (a.av2.resolve().parent if a.av2 is not None else smoke.shared_data(None))
    only = set(a.only.split(",")) - {""}
    runs = [r for r in RUNS if not only or r.key in only]
    n_test = src.num_events("test")
    reserve = a.eval_reserve_s if a.eval_reserve_s is not None else (
        0 if not budget_s else min(0.25 * budget_s, 60 + n_test * 0.02 * sum(r.head != "grid" for r in runs)
                                   + n_test * 0.12 * sum(r.head == "grid" for r in runs)))
    t0 = time.perf_counter()
    t_route = warm_route_prior(src)
    print(f"route prior of every event: {t_route:.0f} s (counted in the budget)", flush=True)
    per_weight = (budget_s - reserve - t_route) / sum(r.weight for r in runs) if budget_s else 0.0
    print(f"profile {profile}: {len(runs)} models, size {size}, budget {budget_s:.0f} s "
          f"({reserve:.0f} s reserved for evaluation, {per_weight:.0f} s of training per main model)", flush=True)
    log = lambda m: print(m, flush=True)  # noqa: E731
    rows: dict[str, Scored] = {}
    for b, label in (("linear", "Linear"), ("cv", "Constant velocity"), ("rules", "Rules (lane follower)")):
        rows[b] = score_method(label, src, ("test",), baseline=b, n_boot=boot)
    timings: dict[str, Any] = {}
    for r in runs:
        run_dir = a.out / f"run-{r.key}"
        kw = {"epochs": epochs, "batch_size": 64 if hw == "cuda" else None, "lr": None, "sgd_lr": 1e-5,
              "plateau_patience": None, "mse_pretrain_epochs": None, "select_by": None, "schedule": None,
              "mean_loss": None,
              "augment": None,
              "max_batches": 1 if a.smoke else 3 if a.quick else epoch_batches(a, r.weight * per_weight, r.head),
              "max_seconds": r.weight * per_weight,
              "threads": a.threads, "seed": 0, "no_amp": False, "tensorboard": False}
        kin, res = r.overrides.get("kinematics"), r.overrides.get("residual")
        ctx_on, gp = r.overrides.get("context"), r.overrides.get("grid_prior")
        for k, v in r.overrides.items():
            if k in kw:
                kw[k] = v
        mcfg, tcfg = _configs(src, r.head, "oneshot", ",".join(r.channels), size, "3,4", 6, preset=r.preset,
                              kinematics=kin, residual=res, context=ctx_on, grid_prior=gp, **kw)
        ts = time.perf_counter()
        # resume: a run folder of an earlier (or killed) invocation continues; a fresh one starts afresh.
        train(src, mcfg, tcfg, run_dir, device=a.device, resume=True, progress=False, log=log)
        hist = json.loads((run_dir / "epochs.json").read_text())
        tt = time.perf_counter() - ts
        te = time.perf_counter()
        rows[r.key] = score_method(r.label, src, ("test",), checkpoint=run_dir / "best.pt", device=a.device,
                                   n_boot=boot, log=log, dp_backend=dp_backend)
        timings[r.key] = {"train_s": round(tt, 1), "eval_s": round(time.perf_counter() - te, 1),
                          "epochs": len(hist), "curve": [{k: h.get(k) for k in ("epoch", "train_loss", "val_loss",
                                                                               "val_l2_step5", "lr")} for h in hist]}
        print(f"{r.label}: {len(hist)} epochs, train {tt:.0f} s, eval {timings[r.key]['eval_s']:.0f} s; "
              f"L2 5 s {value(rows[r.key], 'l2_5s'):.2f} m", flush=True)
    total = time.perf_counter() - t0
    # --- cross-source (bench/real.py on this output folder; not in --smoke: real.py has its own smoke)
    cross = None
    if not a.smoke:
        import real

        cross = real.cross_source(a.out, shared, a.out, boot=boot, device=a.device, log=log)
    # --- tables, checks
    ordered: list[Scored] = [rows[k] for k in ("linear", "cv", "rules") if k in rows]
    for r in runs:
        s = rows[r.key]
        if r.head in ("grid", "gmm"):
            ordered += [Scored(s.name + " top-1", s.summary, s.comps, s.intersections, s.event_ids, s.extra),
                        oracle_view(s)]
        else:
            ordered.append(s)
    checks, comps = must_hold(rows, boot)
    for r in runs:
        ref = "grid_all" if r.head == "grid" else "gauss_all"
        if r.group == "ablation" and ref in rows:
            comps.append(paired(rows[r.key], rows[ref], "l2_5s", boot))
    text = (f"### Learn benchmark ({profile} profile; {data.name}: "
            + ", ".join(f"{k} {v}" for k, v in sorted(src.info.split_sizes.items()))
            + f" events; {rows['linear'].summary['n_intersections']} test intersections)\n\n"
            "Mean L2 (m) and hit rate (< 1 m) with 95 % bootstrap intervals over test intersections:\n\n"
            + table(ordered) + "\n\nL2 at 5 s per maneuver:\n\n" + maneuver_table(ordered[:3] + [rows[k] for k in (
                "gauss_target", "gauss_other", "gauss_all", "grid_all", "gmm_all") if k in rows])
            + "\n\nPaired comparisons (same bootstrap resamples of test intersections for both methods):\n\n"
            + comparisons_table(comps)
            + ("\n\nCross-source (bench/real.py: every real sample, every split; learn-world checkpoints with "
               "their own normalization):\n\n" + cross[1].replace("### ", "#### ", 1) if cross else "")
            + "\n\nMust hold:\n\n" + "\n".join(f"- {'PASS' if c['pass'] else 'FAIL'}: {c['check']} ({c['detail']})"
                                                for c in checks)
            + f"\n\nTraining + evaluation: {total:.0f} s (budget {budget_s:.0f} s).\n")
    print("\n" + text, flush=True)
    for c in checks:
        print(f"{'PASS' if c['pass'] else 'FAIL'}: {c['check']} -- {c['detail']}")
    for c in (cross[0]["checks"] if cross else []):
        print(f"{real.status(c)}: real data: {c['check']} -- {c['detail']}")
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "learn.md").write_text(text)
    doc = {"profile": profile, "recipe_profile": hw, "device": a.device, "dp_backend": dp_backend,
           "batch_size": 64 if hw == "cuda" else None, "data": str(data),
           "split_sizes": src.info.split_sizes, "size": size,
           "budget_s": budget_s, "total_s": round(total, 1), "timings": timings,
           "rows": [summary_json(s) for s in ordered], "cross_source": cross[0] if cross else None,
           "comparisons": comps, "checks": checks}
    tmp = a.out / "learn_results.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    tmp.replace(a.out / "learn_results.json")
    print(f"wrote {a.out / 'learn_results.json'} and {a.out / 'learn.md'}")


if __name__ == "__main__":
    main()

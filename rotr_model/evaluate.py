"""Evaluation: predictions from a checkpoint, a baseline or a file, scored against a dataset split.

Outputs of ``run_eval`` in ``out_dir``: ``metrics.json`` (overall, per-maneuver and per-difficulty metrics, each
with its bootstrap 95 % interval over test intersections, plus the share of future steps outside the grid) and
``predictions.parquet`` (``rotr_model.predictions``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from tqdm import tqdm

from rotr_data.canonical.io import atomic_write_bytes
from rotr_model import baselines as B
from rotr_model import metrics as M
from rotr_model import predictions as P
from rotr_model.context import context_inputs
from rotr_model.data import META_KEYS, Source, dense_input, grid_geometry, kinematics, steps_s, to_numpy
from rotr_model.difficulty import BINS, UNKNOWN, difficulty_record, event_difficulty
from rotr_model.errors import UserError
from rotr_model.gridmap import n_best_trajectories
from rotr_model.runs import EVAL_FILES, check_is_folder, refuse_another_run, remove_run, run_folder


@dataclass
class Truth:
    """Ground truth and event metadata of one split, in dataset order (E events)."""

    event_id: list[str] = field(default_factory=list)
    intersection_id: list[str] = field(default_factory=list)
    maneuver: list[str] = field(default_factory=list)
    map_id: list[str] = field(default_factory=list)
    log_id: list[str] = field(default_factory=list)
    future_xy: np.ndarray | None = None
    future_valid: np.ndarray | None = None
    future_cell: np.ndarray | None = None
    t0_vel: np.ndarray | None = None
    t0_acc: np.ndarray | None = None
    map_from_raster: np.ndarray | None = None
    history_xy: np.ndarray | None = None
    history_valid: np.ndarray | None = None

    @classmethod
    def from_batches(cls, batches: list[dict]) -> Truth:
        t = cls()
        for k in ("event_id", "intersection_id", "maneuver", "map_id", "log_id"):
            setattr(t, k, [x for b in batches for x in b.get(k, [""] * len(b["event_id"]))])
        for k in ARRAYS:
            if all(k in b for b in batches):
                setattr(t, k, np.concatenate([to_numpy(b[k]) for b in batches]) if batches else None)
        return t


ARRAYS = ("future_xy", "future_valid", "future_cell", "t0_vel", "t0_acc", "map_from_raster", "history_xy",
          "history_valid")
"""The per-event arrays a ``Truth`` keeps from a batch (the history: for the difficulty bins)."""


def collect_truth(source: Source, split: str, batch_size: int = 64, max_events: int | None = None) -> Truth:
    batches = []
    n = 0
    for b in source.batches(split, batch_size, shuffle=False):
        batches.append({k: b[k] for k in (*META_KEYS, *ARRAYS) if k in b})
        n += len(b["event_id"])
        if max_events and n >= max_events:
            break
    t = Truth.from_batches(batches)
    if max_events:
        _truncate(t, max_events)
    return t


def _truncate(t: Truth, n: int) -> None:
    for k, v in list(vars(t).items()):
        if v is not None:
            setattr(t, k, v[:n])


def baseline_predictions(name: str, truth: Truth, source: Source) -> dict[str, Any]:
    ts = steps_s(source.info)
    vel = truth.t0_vel.astype(np.float64)
    if name == "linear":
        xy = B.linear(vel, truth.t0_acc.astype(np.float64), ts)
    elif name == "cv":
        xy = B.constant_velocity(vel, ts)
    elif name == "rules":
        xy = B.rules(truth, source.dataset_dir, ts)
    else:
        raise UserError(f"--baseline must be one of {', '.join(B.BASELINES)}, got {name!r}")
    return {"pred": xy[:, None], "prob": np.ones((len(xy), 1))}


def _grid_batch(lp: Any, b: dict, geo: Any, dt: float, future_steps: int, *, top_k: int, dp_lambda: float,
                dp_backend: str, dp_method: str) -> tuple[dict[str, np.ndarray], float, int]:
    """The ``top_k`` trajectories of each event of a batch from its grid log-probabilities ``lp`` (B, F, G, G),
    and the batch's summed cross-entropy of the true cells and their count."""
    import torch  # local: torch is optional in this module (scoring a predictions file needs no model)

    cell = torch.as_tensor(to_numpy(b["future_cell"])).to(lp.device)
    ok = torch.as_tensor(to_numpy(b["future_valid"])).to(lp.device) & (cell >= 0)
    flat = lp.flatten(2)
    picked = flat.gather(2, cell.clamp_min(0)[..., None])[..., 0]
    ce = float(-(picked * ok).sum())
    xi0 = geo.xy_to_rc(np.zeros(2))
    vel = to_numpy(b["t0_vel"]).astype(np.float64)
    bs = lp.shape[0]
    pr = np.full((bs, top_k, future_steps, 2), np.nan)
    pb = np.zeros((bs, top_k))
    for i in range(bs):
        src = lp[i] if dp_backend == "torch" else lp[i].cpu().numpy()
        trajs, _, w = n_best_trajectories(src, xi0, geo.vel_to_rc(vel[i], dt), n=top_k, lam=dp_lambda,
                                          backend=dp_backend, method=dp_method)
        if len(trajs):
            pr[i, : len(trajs)] = geo.rc_to_xy(trajs)
            pb[i, : len(trajs)] = w
        else:  # no feasible trajectory: constant velocity
            pr[i, 0] = vel[i][None] * (np.arange(1, future_steps + 1) * dt)[:, None]
            pb[i, 0] = 1.0
    return {"pred": pr, "prob": pb}, ce, int(ok.sum())


def _mode_batch(out: dict[str, Any], top_k: int) -> dict[str, np.ndarray]:
    """The ``top_k`` most probable modes of a Gaussian / GMM head's predictions, most probable first."""
    import torch  # local: torch is optional in this module (scoring a predictions file needs no model)

    prob = out["prob"]
    k = min(top_k, prob.shape[1])
    order = torch.argsort(prob, 1, descending=True)[:, :k]
    return {"pred": _take_modes(out["mu"], order), "prob": _take_modes(prob, order),
            "sigma": _take_modes(out["sigma"], order), "rho": _take_modes(out["rho"], order)}


def model_predictions(model: Any, source: Source, split: str, *, device: Any = "cpu", top_k: int = 5,
                      batch_size: int = 16, max_events: int | None = None, dp_lambda: float = 0.1,
                      dp_backend: str = "numpy", dp_method: str = "pruned", progress: bool = False,
                      log: Any = None) -> tuple[dict[str, Any], Truth, dict]:
    """Run a ``RotrModel`` over a split -> (prediction arrays, truth, extra metrics such as the grid CE, the GMM
    mode usage). Grid heads: the trajectory decoder (``dp_method``: ``pruned`` default, ``exact``) runs per
    event; on more than ``GRID_ETA_EVENTS`` events the expected decoding time, measured on the first batch, is
    printed through ``log`` first (stderr in the CLI)."""
    model.eval()
    cfg = model.cfg
    geo = grid_geometry(source.info)
    dt = float(source.info.future_dt_s)
    preds: list[dict[str, np.ndarray]] = []
    batches: list[dict] = []
    ce_sum, ce_n = 0.0, 0
    n = 0
    total = source.num_events(split) if not max_events else min(max_events, source.num_events(split))
    bar = tqdm(total=total, desc=f"predict {split}", unit="ev", disable=not progress)
    t_first = time.perf_counter()
    prior_sum, prior_n = None, 0
    for b in source.batches(split, batch_size, shuffle=False):
        x = dense_input(source, b, cfg, device)
        out = model.predict(x, kin=kinematics(b, device), ctx=context_inputs(source, b, cfg, device))
        keep = {k: b[k] for k in (*META_KEYS, *ARRAYS) if k in b}
        batches.append(keep)
        if cfg.head == "grid":
            pred, ce, ok_n = _grid_batch(out["log_probs"], b, geo, dt, cfg.future_steps, top_k=top_k,
                                         dp_lambda=dp_lambda, dp_backend=dp_backend, dp_method=dp_method)
            ce_sum += ce
            ce_n += ok_n
            preds.append(pred)
            if n == 0 and log is not None and total > GRID_ETA_EVENTS:
                per = (time.perf_counter() - t_first) / max(len(pred["prob"]), 1)
                log(f"grid decoding: {total} events at ~{1 / per:.1f} events/s ({top_k}-best, {dp_method} DP, "
                    f"measured on the first batch): expected {per * total / 60:.1f} min; --max-events N caps it")
        else:
            if cfg.head == "gmm":
                pp = to_numpy(out["prob"]).astype(np.float64)
                prior_sum = pp.sum(0) if prior_sum is None else prior_sum + pp.sum(0)
                prior_n += len(pp)
            preds.append(_mode_batch(out, top_k if cfg.head == "gmm" else 1))
        n += len(b["event_id"])
        bar.update(len(b["event_id"]))
        if max_events and n >= max_events:
            break
    bar.close()
    truth = Truth.from_batches(batches)
    res = {k: np.concatenate([p[k] for p in preds]) for k in preds[0]} if preds else {}
    if max_events:
        _truncate(truth, max_events)
        res = {k: v[:max_events] for k, v in res.items()}
    extra: dict[str, Any] = {"grid_nll": ce_sum / ce_n} if ce_n else {}
    if prior_sum is not None and prior_n:
        extra["mode_usage"] = M.mode_usage(prior_sum / prior_n)
    return res, truth, extra


GRID_ETA_EVENTS = 200
"""Grid evaluation on more events than this prints its expected decoding time first."""


def _take_modes(t: Any, order: Any) -> np.ndarray:
    """Select modes ``order`` (B, k) along dim 1 of t (B, K, ...) -> float64 numpy (B, k, ...)."""
    import torch  # local: torch is optional in this module (scoring a predictions file needs no model)

    idx = order.view(*order.shape, *([1] * (t.dim() - 2)))
    return to_numpy(torch.take_along_dim(t, idx, 1)).astype(np.float64)


def score(pred: dict[str, Any], truth: Truth, info: Any, *, top_k: int = 5, n_boot: int = 1000, seed: int = 0
          ) -> dict[str, Any]:
    """Metrics with bootstrap intervals, overall, per maneuver and per difficulty bin (``by_difficulty``: terciles
    of the constant-velocity Kalman filter's 5 s error over the evaluated events, ``rotr_model.difficulty``; the
    binning itself under ``difficulty``) (``rotr_model.metrics``)."""
    if not truth.event_id:
        raise UserError("the split has no events to evaluate")
    comps = M.components(pred["pred"], pred["prob"], truth.future_xy, truth.future_valid, steps_s(info),
                         sigma=pred.get("sigma"), rho=pred.get("rho"), outside=truth.future_cell < 0, top_k=top_k)
    diff = event_difficulty(truth, info)
    summary = M.summarize(comps, np.asarray(truth.intersection_id), maneuvers=np.asarray(truth.maneuver),
                          n_boot=n_boot, seed=seed, groups={"difficulty": diff[1]} if diff else None)
    if diff:
        summary["difficulty"] = difficulty_record(*diff)
    return summary


def run_eval(source: Source, *, split: str = "test", out_dir: Path, checkpoint: Path | None = None,
             baseline: str | None = None, predictions: Path | None = None, top_k: int = 5, n_boot: int = 1000,
             device: str = "cpu", max_events: int | None = None, batch_size: int = 16, progress: bool = False,
             name: str | None = None, dp_backend: str = "numpy", dp_method: str = "pruned",
             log: Any = None, allow_missing: bool = False, overwrite: bool = False) -> dict[str, Any]:
    """Evaluate one method; writes ``metrics.json`` and (except for ``predictions``) ``predictions.parquet``.

    A ``predictions`` file is validated first (:func:`rotr_model.predictions.validate_predictions`); events
    of the split without a prediction are an error unless ``allow_missing``. ``metrics.json`` is strict
    JSON: undefined values (NaN, e.g. an NLL without covariances) are ``null``.

    ``out_dir`` is locked while the evaluation runs; one that holds another run
    (:data:`rotr_model.runs.RUN_FILES`) is refused unless ``overwrite``, which replaces ``metrics.json`` and
    ``predictions.parquet`` there (a ``predictions`` input among them is kept) and leaves the other files."""
    if sum(x is not None for x in (checkpoint, baseline, predictions)) != 1:
        raise UserError("give exactly one of --checkpoint, --baseline or --predictions")
    check_split(source, split)
    out_dir = Path(out_dir)
    check_is_folder(out_dir)
    with run_folder(out_dir):
        refuse_another_run(out_dir, overwrite=overwrite)
        if overwrite:
            keep = Path(predictions).resolve() if predictions is not None else None
            remove_run(out_dir, [n for n in EVAL_FILES if (out_dir / n).resolve() != keep])
        return _run_eval(source, split=split, out_dir=out_dir, checkpoint=checkpoint, baseline=baseline,
                         predictions=predictions, top_k=top_k, n_boot=n_boot, device=device,
                         max_events=max_events, batch_size=batch_size, progress=progress, name=name,
                         dp_backend=dp_backend, dp_method=dp_method, log=log, allow_missing=allow_missing)


def _run_eval(source: Source, *, split: str, out_dir: Path, checkpoint: Path | None, baseline: str | None,
              predictions: Path | None, top_k: int, n_boot: int, device: str, max_events: int | None,
              batch_size: int, progress: bool, name: str | None, dp_backend: str, dp_method: str, log: Any,
              allow_missing: bool) -> dict[str, Any]:
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if baseline is not None:
        truth = collect_truth(source, split, max_events=max_events)
        pred = baseline_predictions(baseline, truth, source)
        method = {"kind": "baseline", "name": baseline}
    elif checkpoint is not None:
        from rotr_model.checkpoint import load_checkpoint  # local: it imports torch (a model is optional here)

        model, ck = load_checkpoint(checkpoint, map_location=device)
        model.to(device)
        source = for_checkpoint(source, ck, checkpoint)
        pred, truth, extra = model_predictions(model, source, split, device=device, top_k=top_k,
                                               batch_size=batch_size, max_events=max_events, progress=progress,
                                               dp_backend=dp_backend, dp_method=dp_method, log=log)
        method = {"kind": "model", "checkpoint": str(checkpoint), "model_config": ck["model_config"],
                  "epoch": ck["epoch"]}
    else:
        truth = collect_truth(source, split, max_events=max_events)
        tab = P.read_predictions(predictions)
        if max_events:
            # Only the first max_events events are evaluated: rows of the later ones are not "unknown events".
            inside = pc.fill_null(pc.is_in(tab.column("event_id"), value_set=pa.array(truth.event_id, pa.string())),
                                  True)
            extra["rows_beyond_max_events"] = int(tab.num_rows - pc.sum(inside).as_py())
            tab = tab.filter(inside)
        pred = P.validate_predictions(tab, truth.event_id, int(source.info.future_steps), source=str(predictions),
                                      allow_missing=allow_missing, map_from_raster=truth.map_from_raster)
        present = pred.pop("present")
        counts = pred.pop("counts")
        if counts["duplicate_rows"]:
            extra["identical_duplicate_rows"] = counts["duplicate_rows"]
        if not present.any():
            raise UserError(f"{predictions}: no prediction matches an event of split {split!r}")
        if not present.all():
            extra["events_without_predictions"] = int((~present).sum())
            keep = np.flatnonzero(present)
            for k, v in list(vars(truth).items()):
                if v is not None:
                    setattr(truth, k, [v[i] for i in keep] if isinstance(v, list) else v[keep])
            pred = {k: v[keep] for k, v in pred.items()}
        method = {"kind": "predictions", "path": str(predictions)}
    if not truth.event_id:
        raise UserError(f"split {split!r} has no events")
    summary = score(pred, truth, source.info, top_k=top_k, n_boot=n_boot)
    summary["extra"] = extra
    out_dir.mkdir(parents=True, exist_ok=True)
    if predictions is None:
        tab = P.build_table(truth.event_id, pred["pred"], pred["prob"], truth.map_from_raster,
                            sigma=pred.get("sigma"), rho=pred.get("rho"))
        P.write_predictions(out_dir / "predictions.parquet", tab, method)
    label = name or (baseline if baseline else (Path(checkpoint).parent.name if checkpoint else "predictions"))
    doc = {"method": method, "name": label, "split": split, "top_k": top_k, "n_boot": n_boot,
           "seconds": round(time.perf_counter() - t0, 3), **summary}
    atomic_write_bytes(out_dir / "metrics.json",
                       (json.dumps(strict_json(doc), indent=1, sort_keys=True, allow_nan=False) + "\n").encode())
    return doc


def strict_json(obj: Any) -> Any:
    """A JSON-able copy of ``obj``: NaN and ±inf become ``None`` (JSON ``null``), numpy scalars and arrays
    become Python numbers and lists, tuples become lists."""
    if isinstance(obj, dict):
        return {str(k): strict_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [strict_json(v) for v in obj.tolist()]
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if np.isfinite(v) else None
    return obj


def check_split(source: Source, split: str) -> None:
    """A split that the dataset does not have is a named error (for every method, baselines included)."""
    if source.num_events(split) > 0:
        return
    sizes = getattr(source.info, "split_sizes", {}) or {}
    have = ", ".join(f"{k} ({v})" for k, v in sorted(sizes.items()) if v) or "none"
    where = getattr(source, "dataset_dir", None) or "the dataset"
    raise UserError(f"{where}: split {split!r} has no events (splits with events: {have})"
                    + ("; rebuild with `rotr-data split DIR --val-fraction 0.1`" if split == "val" else ""))


def for_checkpoint(source: Source, ck: dict[str, Any], path: Any) -> Source:
    """The source as the checkpoint's model must see it: raster settings checked (``RasterConfigMismatchError``)
    and the state channels divided by the *training* dataset's normalization scales
    (:func:`rotr_model.checkpoint.checkpoint_view`)."""
    from rotr_model.checkpoint import checkpoint_view  # local: it imports torch (a model is optional here)

    return checkpoint_view(source, ck, path)


def table2_text(docs: list[dict[str, Any]], top_k: int | None = None) -> str:
    """Table 2 rows: top-1 for every method, plus an oracle top-k row for multi-modal ones."""
    rows: list[tuple[str, dict[str, Any]]] = []
    for d in docs:
        rows.append((f"{d['name']} (top-1)" if _multimodal(d) else d["name"], d))
    text = M.table2(rows)
    mm = [d for d in docs if _multimodal(d)]
    if mm:
        k = top_k or mm[0].get("top_k", 5)
        text += "\n\n" + M.table2([(f"{d['name']} (oracle top-{k})", d) for d in mm], oracle_k=k)
    return text


def _multimodal(d: dict[str, Any]) -> bool:
    cfg = (d.get("method") or {}).get("model_config") or {}
    return cfg.get("head") in ("gmm", "grid")


def difficulty_text(doc: dict[str, Any]) -> str:
    """Markdown: the method's L2 at 1/2/5 s per difficulty bin (``by_difficulty`` of ``score``), with each bin's
    range of the constant-velocity Kalman filter's 5 s error. Empty when the summary has no bins."""
    by = doc.get("by_difficulty") or {}
    rec = doc.get("difficulty") or {}
    if not by:
        return ""
    edges = list(rec.get("edges_m") or [])
    ranges = {BINS[0]: f"≤ {edges[0]:.2f}" if len(edges) > 0 else "",
              BINS[1]: f"{edges[0]:.2f}–{edges[1]:.2f}" if len(edges) > 1 else "",
              BINS[2]: f"> {edges[1]:.2f}" if len(edges) > 1 else "", UNKNOWN: "no history / no 5 s truth"}
    cols = ("l2_1s", "l2_2s", "l2_5s")
    lines = [f"Per difficulty (terciles of a constant-velocity Kalman filter's {rec.get('horizon_s', 5):g} s "
             f"error, m; rotr_model.difficulty), {doc.get('name', '')}:", "",
             "| bin | KF 5 s error (m) | " + " | ".join(f"L2 {c[3:-1]} s (m)" for c in cols) + " | events |",
             "|---|---|" + "---|" * (len(cols) + 1)]
    for b in (*BINS, UNKNOWN):
        if b not in by:
            continue
        m = by[b].get("metrics", {})
        lines.append(f"| {b} | {ranges[b]} | " + " | ".join(M.format_value(m[c]) if c in m else "–" for c in cols)
                     + f" | {by[b].get('n_events', 0)} |")
    return "\n".join(lines)

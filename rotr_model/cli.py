"""The ``rotr-model`` command line: train, eval and ablation over rotr datasets.

User mistakes (bad path, bad option, incompatible dataset or checkpoint) print one ``error:`` line and exit
with status 2; ``rotr-model --verbose …`` adds the traceback.
"""

from __future__ import annotations

import json
import sys
import traceback
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from rotr_data.cli_options import run_click
from rotr_data.cli_paths import absolute_paths
from rotr_data.errors import RotrError, os_error_line
from rotr_model import __version__
from rotr_model.data import open_dataset, parse_channels
from rotr_model.errors import UserError
from rotr_model.evaluate import difficulty_text, run_eval, table2_text
from rotr_model.metrics import format_value
from rotr_model.runs import run_folder, write_text
from rotr_model.train_config import TrainConfig, check_train_config, resolve_preset

EXIT_USER_ERROR = 2
_VERBOSE = {"on": False}


def _user_errors() -> tuple[type[BaseException], ...]:
    return (UserError, RotrError)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rotr-model")
@click.option("--verbose", is_flag=True, help="Print tracebacks of errors.")
def cli(verbose: bool) -> None:
    """rotr-model: the models, baselines and metrics of "Rules of the Road" (CVPR 2019), trained from
    rotr shards.

    \b
    Examples:
      rotr-model train data/sample --model gaussian --size small --epochs 5 --out runs/gauss
      rotr-model eval data/sample --checkpoint runs/gauss/best.pt --split test
      rotr-model eval data/sample --baseline linear
      rotr-model ablation data/sample --size small --epochs 3 --out runs/ablation
    """
    _VERBOSE["on"] = verbose


@cli.command()
def info() -> None:
    """Print the torch build and device that training would use.

    \b
    Examples:
      rotr-model info
    """
    try:
        import torch  # local: this command reports whether torch is installed
    except ImportError:
        click.echo("error: torch is not installed; pip install 'rotr[torch]'", err=True)
        sys.exit(2)
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    click.echo(f"torch {torch.__version__}, device {dev}")


def _kernels(text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"--temporal-kernels: expected two integers like 3,4, got {text!r}") from None
    return a, b


SIZE_HELP: dict[str, str] = {
    "paper": "VGG16 widths 64-512, depths 2-2-3-3-3, 512-d latent (the paper's)",
    "small": "widths 16-64, one conv per stage, 128-d latent",
    "tiny": "widths 4-16, 32-d latent (tests)",
    "cpu": "the small widths after a 2x2 average pool of the input (~4x fewer pixels per conv; CPU training)",
    "cpu-lowres": "departure: the cpu size after a 4x4 pool (32 px input, 1.6 m per pixel; ~4x fewer pixels per "
                  "conv than cpu)",
}
"""One line per ``rotr_model.models.model.SIZES`` preset (kept here so --help needs no torch; a test checks both
name the same presets)."""


def _size_help() -> str:
    return "Network width/depth preset (default: the --preset's): " + "; ".join(
        f"{k}: {v}" for k, v in SIZE_HELP.items()) + "."


def _model_options(f: Any) -> Any:
    opts = [
        click.option("--preset", default="paper", show_default=True,
                     help="Training recipe: paper (the paper's configuration) or cpu (learns on a 2-core CPU in "
                          "budget; each departure is a flag below). Explicit options override it."),
        click.option("--decoder", type=click.Choice(["oneshot", "gru"]), default="oneshot", show_default=True,
                     help="One-shot (all steps at once) or GRU (one 512 cell, output fed back)."),
        click.option("--channels", default="target,other,dynamic,road", show_default=True,
                     help="Input channel groups; disabled groups are zeros."),
        click.option("--size", default=None, help=_size_help()),
        click.option("--temporal-kernels", default="3,4", show_default=True,
                     help="Temporal kernel sizes k1,k2; T - k1 + 1 must equal k2."),
        click.option("--modes", type=int, default=6, show_default=True, help="GMM-CVAE modes k."),
        click.option("--kinematics/--no-kinematics", default=None,
                     help="Feed the t0 velocity/acceleration to the head (departure; cpu preset: on)."),
        click.option("--residual", type=click.Choice(["none", "cv", "route"]), default=None,
                     help="Gaussian/GMM means as offsets from constant velocity (cv) or as points of the route "
                          "prior at a learned arc length (route; the lane path when the road group is given) "
                          "(departure; cpu preset: route)."),
        click.option("--context/--no-context", default=None,
                     help="Feed features of the model's own groups to the head: the lead vehicle (other), the "
                          "route's stop line, light and curvature (road, dynamic) (departure; cpu preset: on)."),
        click.option("--grid-prior/--no-grid-prior", default=None,
                     help="Grid head: mix route-prior maps into each step's logits (departure; cpu preset: on)."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _train_options(f: Any) -> Any:
    opts = [
        click.option("--epochs", type=click.IntRange(1), default=10, show_default=True),
        click.option("--batch-size", type=click.IntRange(2), default=None, help="Default: the preset's (16 / 32)."),
        click.option("--lr", type=float, default=None, help="Adam learning rate (paper 1e-4, cpu preset 1e-3); > 0."),
        click.option("--sgd-lr", type=float, default=1e-5, show_default=True,
                     help="SGD learning rate after the validation plateau (schedule plateau)."),
        click.option("--schedule", type=click.Choice(["plateau", "cosine"]), default=None,
                     help="plateau: Adam then SGD on the validation plateau (paper); cosine: Adam annealed over "
                          "the run or --max-seconds (cpu preset)."),
        click.option("--augment", type=click.Choice(["none", "rot90", "mirror", "rot90-mirror"]), default=None,
                     help="rot90: random quarter-turn rotations of each batch; mirror: half the batches mirrored "
                          "(x -> -x: left-hand traffic); rot90-mirror: both (departures; cpu preset: rot90)."),
        click.option("--plateau-patience", type=click.IntRange(1), default=None,
                     help="Epochs without validation improvement before switching Adam -> SGD."),
        click.option("--mse-pretrain-epochs", type=click.IntRange(0), default=None,
                     help="Gaussian/GMM: first epochs train the mean with MSE."),
        click.option("--select-by", type=click.Choice(["loss", "l2"]), default=None,
                     help="Best checkpoint and plateau by validation loss (paper) or validation L2 at the last "
                          "step (cpu preset)."),
        click.option("--mean-loss", type=click.Choice(["nll", "l2"]), default=None,
                     help="Gaussian/GMM means trained on the NLL (paper) or on the Euclidean distance, the "
                          "covariances on the NLL (departure; cpu preset: l2)."),
        click.option("--max-batches", type=click.IntRange(0), default=0, help="Cap training batches per epoch."),
        click.option("--max-seconds", type=float, default=0.0,
                     help="Wall-time budget of the run in seconds (0: none); no epoch starts that would overrun."),
        click.option("--threads", type=click.IntRange(0), default=0, help="torch threads (0: one per core)."),
        click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True),
        click.option("--seed", type=int, default=0, show_default=True),
        click.option("--no-amp", is_flag=True, help="Disable mixed precision on CUDA."),
        click.option("--tensorboard", is_flag=True, help="Write TensorBoard logs (if installed)."),
        click.option("--quiet", is_flag=True, help="No progress bars."),
    ]
    for o in reversed(opts):
        f = o(f)
    return f


def _run(fn: Any) -> Any:
    try:
        return fn()
    except _user_errors() as exc:
        if _VERBOSE["on"]:
            traceback.print_exc()
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USER_ERROR)


def _configs(source: Any, model: str, decoder: str, channels: str, size: str | None, temporal_kernels: str,
             modes: int, preset: str = "paper", kinematics: bool | None = None, residual: str | None = None,
             context: bool | None = None, grid_prior: bool | None = None, log: Any = None, **kw: Any
             ) -> tuple[Any, Any]:
    """Model and training configs from the preset, overridden by every option given explicitly."""
    from rotr_model.models import ModelConfig  # local: it imports torch (rotr-model info runs without it)

    p = resolve_preset(preset)

    def pick(name: str, value: Any) -> Any:
        return p[name] if value is None else value

    res = pick("residual", residual)
    if model == "grid" and res != "none":
        if residual is not None:
            raise UserError(f"--residual {res} applies to the gaussian and gmm heads, not grid")
        res = "none"
    gp = bool(pick("grid_prior", grid_prior))
    if model != "grid" and gp:
        if grid_prior is not None:
            raise UserError("--grid-prior applies to the grid head only")
        gp = False
    mcfg = ModelConfig.from_dataset(source.info, size=pick("size", size), head=model, decoder=decoder,
                                    channels=parse_channels(channels), temporal_kernels=_kernels(temporal_kernels),
                                    modes=modes, kinematics=bool(pick("kinematics", kinematics)), residual=res,
                                    context=bool(pick("context", context)), grid_prior=gp)
    tcfg = TrainConfig(epochs=kw["epochs"], batch_size=pick("batch_size", kw["batch_size"]),
                       lr=pick("lr", kw["lr"]), sgd_lr=kw["sgd_lr"],
                       plateau_patience=pick("plateau_patience", kw["plateau_patience"]),
                       mse_pretrain_epochs=pick("mse_pretrain_epochs", kw["mse_pretrain_epochs"]),
                       select_by=pick("select_by", kw["select_by"]), schedule=pick("schedule", kw["schedule"]),
                       mean_loss=pick("mean_loss", kw.get("mean_loss")),
                       augment=pick("augment", kw["augment"]), max_batches=kw["max_batches"],
                       max_seconds=kw["max_seconds"], threads=kw["threads"], seed=kw["seed"], amp=not kw["no_amp"],
                       tensorboard=kw["tensorboard"])
    check_train_config(tcfg)
    return mcfg, tcfg


@cli.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path), callback=absolute_paths)
@click.option("--model", "model", type=click.Choice(["gaussian", "gmm", "grid"]), required=True,
              help="Head: Gaussian regression, GMM-CVAE or occupancy grid map.")
@_model_options
@_train_options
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last checkpoint.")
@click.option("--init", "init", type=click.Path(path_type=Path), callback=absolute_paths, default=None,
              help="Fine-tune this checkpoint (e.g. a sim-trained best.pt) on DATASET_DIR: its head, architecture "
                   "and normalization scales are kept (model options left out take its values; one that asks "
                   "for another is an error), the optimizer and schedule start afresh.")
@click.option("--overwrite", is_flag=True,
              help="--out holds another run: delete its files (those named below, tensorboard/, eval-*/) and "
                   "train afresh.")
@click.option("--out", "out", type=click.Path(path_type=Path), required=True, callback=absolute_paths,
              help="Run folder.")
def train(dataset_dir: Path, model: str, out: Path, resume: bool, overwrite: bool, quiet: bool, device: str,
          init: Path | None, **kw: Any) -> None:
    """Train a model on DATASET_DIR's train split (validation: its val split).

    Writes RUN_DIR/config.json, last.pt and best.pt (load with torch.load(..., weights_only=True)),
    epochs.csv and epochs.json. RUN_DIR is locked while training (a second run into it fails at once), may not
    hold a symlink, and must not hold another run unless --resume or --overwrite is given: a folder holds a
    run when it has any of config.json, last.pt, best.pt, epochs.csv, epochs.json, metrics.json,
    predictions.parquet. Other files in it are left alone.

    \b
    Examples:
      rotr-model train data/sample --model gaussian --size small --epochs 5 --out runs/gauss
      rotr-model train data/sample --model gaussian --preset cpu --max-seconds 600 --out runs/gauss-cpu
      rotr-model train data/sample --model gaussian --preset cpu --no-kinematics --out runs/abl-kin
      rotr-model train data/sample --model grid --decoder gru --channels target,other --out runs/grid
      rotr-model train data/sample --model gmm --device cuda --epochs 30 --out runs/gmm
      rotr-model train data/sample --model gaussian --out runs/gauss --epochs 10 --resume
      rotr-model train data/fleet --model gaussian --init runs/gauss-cpu/best.pt --preset cpu --lr 1e-4 \
          --epochs 5 --out runs/gauss-fleet        # fine-tune a sim-trained model on your own logs
    """
    ctx = click.get_current_context()
    explicit = {n for n in ("model", "decoder", "channels", "size", "temporal_kernels", "modes", "kinematics",
                            "residual", "context", "grid_prior")
                if ctx.get_parameter_source(n) == ParameterSource.COMMANDLINE}

    def go() -> None:
        source = open_dataset(dataset_dir)  # first: a bad folder is said before torch is imported
        from rotr_model.checkpoint import fine_tune_config, load_checkpoint  # local: it imports torch
        from rotr_model.train import train as run_train  # local: it imports torch

        mcfg, tcfg = _configs(source, model, **kw)
        if init is not None and not (resume and (out / "last.pt").is_file()):
            _, ck = load_checkpoint(init)
            mcfg = fine_tune_config(ck["model_config"], mcfg, explicit, str(init))
        rec = run_train(source, mcfg, tcfg, out, device=device, resume=resume, overwrite=overwrite,
                        progress=not quiet, log=lambda m: click.echo(m, err=True), init=init)
        click.echo(json.dumps(rec, default=float))

    _run(go)


@cli.command("eval")
@click.argument("dataset_dir", type=click.Path(path_type=Path), callback=absolute_paths)
@click.option("--checkpoint", type=click.Path(path_type=Path), callback=absolute_paths,
              help="A checkpoint written by train.")
@click.option("--baseline", type=click.Choice(["linear", "cv", "rules"]), help="A baseline without learning.")
@click.option("--predictions", "predictions", type=click.Path(path_type=Path), callback=absolute_paths,
              help="Score an external predictions Parquet file (format: rotr_model.predictions).")
@click.option("--split", default="test", show_default=True)
@click.option("--top-k", type=click.IntRange(1), default=5, show_default=True,
              help="Modes for the oracle / minADE metrics (grid: N-best trajectories).")
@click.option("--out", "out", type=click.Path(path_type=Path), callback=absolute_paths,
              help="Output folder (default: next to the checkpoint, else ./eval-<method>).")
@click.option("--boot", type=click.IntRange(10), default=1000, show_default=True, help="Bootstrap replicates.")
@click.option("--max-events", type=click.IntRange(1), default=None, help="Evaluate only the first N events.")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto", show_default=True)
@click.option("--dp", "dp_method", type=click.Choice(["pruned", "exact"]), default="pruned", show_default=True,
              help="Grid trajectory decoder: pruned (candidate prefixes, certified exact) or the exact DP.")
@click.option("--name", help="Method name in the table.")
@click.option("--quiet", is_flag=True, help="No progress bars.")
@click.option("--allow-missing", is_flag=True,
              help="With --predictions: score the events that have predictions (the others are counted).")
@click.option("--overwrite", is_flag=True,
              help="OUT holds another run: replace its metrics.json and predictions.parquet (other files stay).")
def eval_cmd(dataset_dir: Path, checkpoint: Path | None, baseline: str | None, predictions: Path | None, split: str,
             top_k: int, out: Path | None, boot: int, max_events: int | None, device: str, dp_method: str,
             name: str | None, quiet: bool, allow_missing: bool = False, overwrite: bool = False) -> None:
    """Evaluate a checkpoint, a baseline or a predictions file on a split of DATASET_DIR.

    Writes OUT/metrics.json (overall, per maneuver and per difficulty bin, each metric with a bootstrap 95 %
    interval over intersections) and OUT/predictions.parquet, and prints the paper's Table 2 layout and the L2
    per difficulty bin (terciles of a constant-velocity Kalman filter's 5 s error; rotr_model.difficulty). OUT is
    locked while evaluating, may not hold a symlink, and must not hold another run unless --overwrite is given: a folder
    holds a run when it has any of config.json, last.pt, best.pt, epochs.csv, epochs.json, metrics.json,
    predictions.parquet (so a second evaluation into the same OUT needs --overwrite).

    \b
    Examples:
      rotr-model eval data/sample --baseline linear
      rotr-model eval data/sample --baseline rules --split val --out runs/rules
      rotr-model eval data/sample --checkpoint runs/grid/best.pt --top-k 5
      rotr-model eval data/sample --predictions other_team.parquet --out runs/other
    """

    def go() -> None:
        source = open_dataset(dataset_dir)  # first: a bad folder is said before torch is imported
        from rotr_model.train import resolve_device  # local: it imports torch

        dev = str(resolve_device(device))
        method = baseline or (checkpoint.parent.name if checkpoint else "predictions")
        out_dir = out or ((checkpoint.parent / f"eval-{split}") if checkpoint else Path(f"eval-{method}").absolute())
        doc = run_eval(source, split=split, out_dir=out_dir, checkpoint=checkpoint, baseline=baseline,
                       predictions=predictions, top_k=top_k, n_boot=boot, device=dev, max_events=max_events,
                       progress=not quiet, name=name, dp_method=dp_method,
                       dp_backend="torch" if dev == "cuda" else "numpy", log=lambda m: click.echo(m, err=True),
                       allow_missing=allow_missing, overwrite=overwrite)
        click.echo(table2_text([doc], top_k))
        dtext = difficulty_text(doc)
        if dtext:
            click.echo("\n" + dtext)
        mu = (doc.get("extra") or {}).get("mode_usage")
        if mu:
            click.echo("\nmode usage (mean prior probability per mode on " + split + "): "
                       + " ".join(f"{p:.1%}" for p in mu["mean_prob"]) + f"; {mu['modes_carrying']} modes carry "
                       f">= {mu['carry_threshold']:.0%}" + ("  COLLAPSED (fewer than 3)" if mu["collapsed"] else ""))
        click.echo(f"\nwrote {out_dir / 'metrics.json'}")

    _run(go)


ABLATION_ROWS: tuple[tuple[str, str, str], ...] = (
    ("target", "target", "oneshot"),
    ("+ other", "target,other", "oneshot"),
    ("+ road", "target,other,dynamic,road", "oneshot"),
    ("+ road, GRU decoder", "target,other,dynamic,road", "gru"),
)


@cli.command()
@click.argument("dataset_dir", type=click.Path(path_type=Path), callback=absolute_paths)
@click.option("--heads", default="gaussian,grid", show_default=True, help="Heads to ablate.")
@click.option("--split", default="test", show_default=True)
@click.option("--top-k", type=click.IntRange(1), default=5, show_default=True)
@click.option("--boot", type=click.IntRange(10), default=1000, show_default=True)
@click.option("--max-events", type=click.IntRange(1), default=None, help="Evaluate only the first N events.")
@click.option("--size", default="small", show_default=True, help="Width/depth preset (see train --help).")
@click.option("--preset", default="paper", show_default=True, help="Training recipe: paper or cpu (train --help).")
@click.option("--temporal-kernels", default="3,4", show_default=True)
@click.option("--modes", type=int, default=6, show_default=True)
@_train_options
@click.option("--out", "out", type=click.Path(path_type=Path), required=True, callback=absolute_paths)
def ablation(dataset_dir: Path, heads: str, split: str, top_k: int, boot: int, max_events: int | None, size: str,
             preset: str, temporal_kernels: str, modes: int, out: Path, quiet: bool, device: str, **kw: Any) -> None:
    """The paper's Table 1: for each head, four cumulative rows — target; + other; + road (road + dynamic);
    + road with the GRU decoder. Trains and evaluates each and writes OUT/ablation.md (+ ablation.json).

    Each row trains into its own folder OUT/<head>-<row> (locked while written); a row folder that holds a run
    is continued (train --resume) and evaluated again into its eval-<split>/.

    \b
    Examples:
      rotr-model ablation data/sample --size small --epochs 3 --out runs/ablation
      rotr-model ablation data/sample --heads gaussian --epochs 1 --max-batches 20 --out runs/abl-quick
    """

    def go() -> None:
        source = open_dataset(dataset_dir)  # first: a bad folder is said before torch is imported
        from rotr_model.train import resolve_device  # local: it imports torch
        from rotr_model.train import train as run_train  # local: it imports torch

        dev = str(resolve_device(device))
        results: list[dict[str, Any]] = []
        for head in [h.strip() for h in heads.split(",") if h.strip()]:
            if head not in ("gaussian", "gmm", "grid"):
                raise UserError(f"--heads: unknown head {head!r}")
            for label, chans, dec in ABLATION_ROWS:
                run_dir = out / f"{head}-{label.strip('+ ').replace(', ', '-').replace(' ', '_')}"
                mcfg, tcfg = _configs(source, head, dec, chans, size, temporal_kernels, modes, preset=preset, **kw)
                click.echo(f"== {head}: {label}", err=True)
                # resume: a row folder from an earlier (or killed) ablation continues where it stopped.
                run_train(source, mcfg, tcfg, run_dir, device=dev, resume=True,
                          progress=not quiet, log=lambda m: click.echo(m, err=True))
                doc = run_eval(source, split=split, out_dir=run_dir / f"eval-{split}",
                               checkpoint=run_dir / "best.pt", top_k=top_k, n_boot=boot, device=dev,
                               max_events=max_events, progress=not quiet, name=f"{head}: {label}", overwrite=True)
                results.append({"head": head, "row": label, "channels": chans, "decoder": dec, "doc": doc})
        cols = [("l2_1s", "L2 1s"), ("l2_2s", "L2 2s"), ("l2_5s", "L2 5s"), ("hit_5s", "HR 5s"), ("rmse", "RMSE")]
        lines = ["| head | input | " + " | ".join(c[1] for c in cols) + " |",
                 "|---|---|" + "---|" * len(cols)]
        for r in results:
            mets = r["doc"]["metrics"]
            lines.append(f"| {r['head']} | {r['row']} | " + " | ".join(
                format_value(mets[k]) if k in mets else "–" for k, _ in cols) + " |")
        text = ("# Ablation (Table 1 layout): top-1 metrics on the " + split + " split, 95 % bootstrap "
                "intervals over intersections\n\n" + "\n".join(lines) + "\n")
        write_text(out / "ablation.md", text)
        write_text(out / "ablation.json", json.dumps(
            [{k: v for k, v in r.items() if k != "doc"} | {"metrics": r["doc"]["metrics"]} for r in results],
            indent=1) + "\n")
        click.echo(text)

    _run(lambda: _in_run_folder(out, go))


def _in_run_folder(out: Path, fn: Any) -> Any:
    """``fn()`` holding the lock of the folder ``out`` (checked for links first; rotr_model.runs)."""
    with run_folder(out):
        return fn()


def _interrupted_line(args: list[str]) -> str:
    """What Ctrl-C stopped (the command) and what a rerun does: train resumes from its last checkpoint (written
    each epoch) with --resume, ablation resumes each of its runs, eval starts over."""
    cmd = next((a for a in args if a in cli.commands), None)  # type: ignore[attr-defined]
    if cmd is None:
        return "error: interrupted"
    if cmd == "train":
        how = ("rerun the same command with --resume to continue from the last checkpoint" if "--resume" not in args
               else "rerun the same command to continue from the last checkpoint")
    elif cmd == "ablation":  # each run resumes from its own last.pt
        how = "rerun the same command to continue from each run's last checkpoint"
    else:
        how = "rerun the same command to start it again"
    return f"error: interrupted during 'rotr-model {cmd}'; {how}"


def main(argv: list[str] | None = None) -> None:
    """Console entry point: click's usage errors and operating-system errors (a full disk, a file that cannot be
    read) as one ``error:`` line with exit status 2, Ctrl-C as one line with status 130."""
    args = sys.argv[1:] if argv is None else argv
    verbose = "--verbose" in args
    try:
        run_click(cli, args, "rotr-model")
    except (click.exceptions.Abort, KeyboardInterrupt):
        click.echo(_interrupted_line(args), err=True)
        sys.exit(130)
    except click.exceptions.NoArgsIsHelpError as exc:
        exc.show()
        sys.exit(EXIT_USER_ERROR)
    except click.UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx is not None else "rotr-model"
        click.echo(f"error: {' '.join(exc.format_message().split())} (see '{cmd} --help')", err=True)
        sys.exit(EXIT_USER_ERROR)
    except click.ClickException as exc:
        click.echo(f"error: {' '.join(exc.format_message().split())}", err=True)
        sys.exit(EXIT_USER_ERROR)
    except _user_errors() as exc:
        if verbose or _VERBOSE["on"]:
            traceback.print_exc()
        click.echo(f"error: {exc}", err=True)
        sys.exit(EXIT_USER_ERROR)
    except OSError as exc:
        line = os_error_line(exc, resume="with --resume, training continues from its last checkpoint" if "train" in args
                            else "")
        if line is None:
            raise
        if verbose or _VERBOSE["on"]:
            traceback.print_exc()
        click.echo(f"error: {line}", err=True)
        sys.exit(EXIT_USER_ERROR)


if __name__ == "__main__":  # pragma: no cover
    main()

"""The ``rotr-model`` command line (train / eval / ablation arrive with the model package)."""

from __future__ import annotations

import sys

import click

from rotr_model import __version__


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rotr-model")
def cli() -> None:
    """rotr-model: the models, baselines and metrics of "Rules of the Road" (CVPR 2019), trained from
    rotr shards.

    \b
    Examples:
      rotr-model --help
    """


@cli.command()
def info() -> None:
    """Print the torch build and device that training would use.

    \b
    Examples:
      rotr-model info
    """
    try:
        import torch
    except ImportError:
        click.echo("error: torch is not installed; pip install 'rotr[torch]'", err=True)
        sys.exit(2)
    dev = "cuda" if torch.cuda.is_available() else "cpu"
    click.echo(f"torch {torch.__version__}, device {dev}")


def main() -> None:
    cli(prog_name="rotr-model")

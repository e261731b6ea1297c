"""Click options shared by the ``rotr-data`` command modules (imported by each; imports none of them), and the
click runner of the ``rotr-data`` and ``rotr-model`` entry points."""

from __future__ import annotations

import sys

import click


def run_click(group: click.Group, args: list[str], prog_name: str) -> None:
    """Run ``group`` outside click's standalone mode (so the entry point maps its errors to one line): an
    exit code, raised or returned, leaves by ``sys.exit``; every other exception propagates."""
    try:
        rv = group.main(args=args, prog_name=prog_name, standalone_mode=False)
        if isinstance(rv, int) and rv:  # a ctx.exit(code) is returned, not raised, outside standalone mode
            sys.exit(rv)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)


def executor_options(f):  # type: ignore[no-untyped-def]
    f = click.option("--executor", "executor_kind", type=click.Choice(["local", "ray"]), default="local",
                     show_default=True, help="Run the stage tasks in a local process pool or as Ray tasks "
                                             "(pip install 'rotr[ray]').")(f)
    f = click.option("--ray-address", default=None, metavar="ADDR",
                     help="With --executor ray: the running cluster to use (HOST:PORT of its head node, or "
                          "'auto'); default: start a local Ray instance with --workers CPUs.")(f)
    return f

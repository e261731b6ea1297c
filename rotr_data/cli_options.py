"""Click options shared by the ``rotr-data`` command modules (imported by each; imports none of them)."""

from __future__ import annotations

import click


def executor_options(f):  # type: ignore[no-untyped-def]
    f = click.option("--executor", "executor_kind", type=click.Choice(["local", "ray"]), default="local",
                     show_default=True, help="Run the stage tasks in a local process pool or as Ray tasks "
                                             "(pip install 'rotr[ray]').")(f)
    f = click.option("--ray-address", default=None, metavar="ADDR",
                     help="With --executor ray: the running cluster to use (HOST:PORT of its head node, or "
                          "'auto'); default: start a local Ray instance with --workers CPUs.")(f)
    return f

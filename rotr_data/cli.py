"""The ``rotr-data`` command line.

User mistakes (bad paths, bad options, unreadable or malformed input) print one ``error:`` line and
exit with status 2; ``--verbose`` adds the traceback. Anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import importlib
import os
import sys
import traceback

import click

from rotr_data import __version__
from rotr_data.cli_options import run_click
from rotr_data.errors import PartialInputError, RotrError, os_error_line
from rotr_data.stages.current import CURRENT_STAGE

# Every command, by name, and the module that defines it. A command's module is imported only when that command
# runs (or when help lists them all): `rotr-data validate` need not import the build's stack, which is most of a
# CLI call's start-up.
COMMANDS: dict[str, str] = {
    "build": "rotr_data.cli_pipeline:build",
    "ingest": "rotr_data.cli_pipeline:ingest",
    "events": "rotr_data.cli_pipeline:events",
    "split": "rotr_data.cli_pipeline:split",
    "stats": "rotr_data.cli_pipeline:stats",
    "check": "rotr_data.cli_pipeline:check",
    "normalize": "rotr_data.cli_raster:normalize",
    "rasterize": "rotr_data.cli_raster:rasterize",
    "sample-world": "rotr_data.cli_world:sample_world",
    "schemas": "rotr_data.cli_canonical:schemas",
    "validate": "rotr_data.cli_canonical:validate",
    "show": "rotr_data.cli_viz:show",
    "export-mcap": "rotr_data.cli_viz:export_mcap",
    "export-hf": "rotr_data.cli_hf:export_hf",
}


class LazyGroup(click.Group):
    """A click group whose commands are imported by name from :data:`COMMANDS` when first asked for."""

    def __init__(self, *args: object, lazy_commands: dict[str, str], **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.lazy_commands = lazy_commands

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *self.lazy_commands})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy_commands and cmd_name not in self.commands:
            module_name, attr = self.lazy_commands[cmd_name].split(":")
            cmd = getattr(importlib.import_module(module_name), attr)
            if not isinstance(cmd, click.Command) or cmd.name != cmd_name:
                raise RuntimeError(f"{self.lazy_commands[cmd_name]} is not the command {cmd_name!r}")
            self.add_command(cmd)
        return super().get_command(ctx, cmd_name)


EXIT_USER_ERROR = 2


def _echo_err(msg: str) -> None:
    click.echo(msg, err=True)


class _Ctx:
    verbose: bool = False


pass_ctx = click.make_pass_decorator(_Ctx, ensure=True)


@click.group(cls=LazyGroup, lazy_commands=COMMANDS,
             context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(__version__, prog_name="rotr-data")
@click.option("--verbose", "-v", is_flag=True, help="Show details and tracebacks of errors.")
@click.pass_context
def cli(ctx: click.Context, verbose: bool) -> None:
    """rotr-data: driving logs and vector maps to leakage-free behaviour-prediction datasets.

    \b
    Examples:
      rotr-data build --out data/sample            # sample world, end to end
      rotr-data build logs/*.mcap --out data/fleet  # your Autoware MCAP logs
      rotr-data ingest av2-sensor ../shared/data/av2-sensor --out data/av2
      rotr-data sample-world raw/ --seed 3 --duration 10m
    """
    ctx.ensure_object(_Ctx).verbose = verbose
    if verbose:
        os.environ["ROTR_VERBOSE"] = "1"




def _usage_line(exc: click.UsageError, prog: str) -> str:
    """A click usage error (unknown option, bad value, missing argument) as one line naming the help to read."""
    cmd = exc.ctx.command_path if exc.ctx is not None else prog
    return f"error: {' '.join(exc.format_message().split())} (see '{cmd} --help')"


def _interrupted_line() -> str:
    """What Ctrl-C stopped: the stage the runner had started (journaled tasks survive, so a rerun resumes)."""

    stage = CURRENT_STAGE["name"]
    if stage is None:
        return "error: interrupted"
    return f"error: interrupted during stage {stage!r}; rerun the same command to resume"


def main(argv: list[str] | None = None) -> None:
    """Console entry point: maps user errors to one line and exit status 2 (Ctrl-C: 130)."""

    args = sys.argv[1:] if argv is None else argv
    verbose = "--verbose" in args or "-v" in args or os.environ.get("ROTR_VERBOSE") == "1"
    CURRENT_STAGE["name"] = None
    try:
        run_click(cli, args, "rotr-data")
    except (click.exceptions.Abort, KeyboardInterrupt):
        # click turns Ctrl-C inside a command into Abort.
        _echo_err(_interrupted_line())
        sys.exit(130)
    except click.exceptions.NoArgsIsHelpError as exc:
        exc.show()  # no arguments at all: the help text, as before
        sys.exit(EXIT_USER_ERROR)
    except click.UsageError as exc:
        _echo_err(_usage_line(exc, "rotr-data"))
        sys.exit(EXIT_USER_ERROR)
    except click.ClickException as exc:
        _echo_err(f"error: {' '.join(exc.format_message().split())}")
        sys.exit(EXIT_USER_ERROR)
    except PartialInputError as exc:
        if verbose:
            traceback.print_exc()
        _echo_err(f"error: {exc} (use --allow-partial to keep what was recovered)")
        sys.exit(EXIT_USER_ERROR)
    except RotrError as exc:
        if verbose:
            traceback.print_exc()
        _echo_err(f"error: {exc}")
        sys.exit(EXIT_USER_ERROR)
    except OSError as exc:
        stage = CURRENT_STAGE["name"]
        line = os_error_line(exc, context=f"stage {stage!r}" if stage else None)
        if line is None:
            raise
        if verbose:
            traceback.print_exc()
        _echo_err(f"error: {line}")
        sys.exit(EXIT_USER_ERROR)


if __name__ == "__main__":  # pragma: no cover
    main()

"""The ``daq`` command line: ``daq run``, ``daq report`` and friends.

Every command raises :class:`~daq.errors.DaqError` for anything the user can fix; ``main``
prints it as one ``error: …`` line and exits with its ``exit_code`` (1; 130 for Ctrl-C and
143 for SIGTERM). Usage errors (unknown options, a choice not offered) are one such line
too, and exit 2. Status and
warnings go through :mod:`logging` to stderr (``-v`` for more); results go to stdout.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Annotated, Any

import typer

from daq.cli import (
    controllers,
    export,
    golden,
    importing,
    links,
    model,
    report,
    run,
    schedule,
    stability,
)
from daq.cli.plot import plot as plot_command
from daq.cli.sweep import sweep as sweep_command
from daq.errors import DaqError

_CliError: type[Exception]
try:  # recent typer carries its own copy of click; older typer uses click's
    from typer import TyperException as _CliError
except ImportError:  # pragma: no cover
    from click import ClickException as _CliError

app = typer.Typer(
    name="daq",
    help="Run, record and compare controllers on SMA-driven soft robot limbs.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"daq {version('daq')}")
        raise typer.Exit()


@app.callback()
def _options(
    verbose: Annotated[
        int,
        typer.Option(
            "--verbose", "-v", count=True, help="More detail on stderr (-vv: everything)."
        ),
    ] = 0,
    _show_version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Run, record and compare controllers on SMA-driven soft robot limbs."""
    from daq.console import setup_logging

    setup_logging(verbose)


app.command("run")(run.run)
app.command("report")(report.report)
app.command("plot")(plot_command)
app.command("schedule")(schedule.schedule)
app.command("sweep")(sweep_command)
app.command("import")(importing.import_log)
app.command("import-paper")(importing.import_paper)
app.command("stability")(stability.stability)
app.command("controllers")(controllers.controllers)
app.command("scan")(links.scan)
app.command("emulate")(links.emulate)
app.add_typer(golden.app, name="golden")
app.add_typer(model.app, name="model")
app.add_typer(export.app, name="export")


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: every failure is one ``error: …`` line and an exit code."""
    try:
        code = app(
            args=list(argv) if argv is not None else None, prog_name="daq", standalone_mode=False
        )
    except DaqError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except _CliError as exc:  # typer's (click's) usage errors: a bad option or choice
        error: Any = exc
        context = getattr(error, "ctx", None)
        if type(error).__name__ == "NoArgsIsHelpError" and context is not None:
            print(context.get_help())  # a bare group prints its help, as for -h
        else:
            command = getattr(context, "command_path", None)
            hint = f" (see '{command} --help')" if command else ""
            print(f"error: {error.format_message()}{hint}", file=sys.stderr)
        raise SystemExit(getattr(error, "exit_code", 2)) from None
    except typer.Abort:
        print("error: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    if isinstance(code, int) and code:
        raise SystemExit(code)

"""The ``daq`` command line: ``daq run``, ``daq report`` and friends.

Every command raises :class:`~daq.core.errors.DaqError` for anything the user can fix; ``main``
prints it as one ``error: …`` line and exits with its ``exit_code`` (1; 130 for Ctrl-C and
143 for SIGTERM). Usage errors (unknown options, a choice not offered) are one such line
too, and exit 2. Status and
warnings go through :mod:`logging` to stderr (``-v`` for more); results go to stdout.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Sequence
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
from daq.core.errors import DaqError

_CliError: type[Exception]
try:  # recent typer carries its own copy of click; older typer uses click's
    from typer import TyperException as _CliError
except ImportError:  # pragma: no cover
    from click import ClickException as _CliError


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        print(f"daq {version('daq')}")
        raise typer.Exit()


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
    from daq.cli.console import setup_logging

    setup_logging(verbose)


COMMANDS: dict[str, Callable[..., Any]] = {
    "run": run.run,
    "report": report.report,
    "plot": plot_command,
    "schedule": schedule.schedule,
    "sweep": sweep_command,
    "import": importing.import_log,
    "import-paper": importing.import_paper,
    "stability": stability.stability,
    "controllers": controllers.controllers,
    "scan": links.scan,
    "emulate": links.emulate,
}
GROUPS: dict[str, typer.Typer] = {"golden": golden.app, "model": model.app, "export": export.app}


HELP_OPTIONS = ["-h", "--help"]


def make_app(only: str | None = None) -> typer.Typer:
    """The ``daq`` command line; with ``only``, the same with just that command or group.

    typer builds every registered command's options before it parses the arguments, so a
    command run by name is given an app of its own: ``daq run`` does not build the options
    of ``daq sweep``. What it parses and prints is the same (a test checks ``--help``)."""
    app = typer.Typer(
        name="daq",
        help="Run, record and compare controllers on SMA-driven soft robot limbs.",
        no_args_is_help=True,
        pretty_exceptions_enable=False,
        context_settings={"help_option_names": HELP_OPTIONS},
    )
    app.callback()(_options)
    for name, command in COMMANDS.items():
        if only in (None, name):
            app.command(name)(command)
    for name, group in GROUPS.items():
        if only in (None, name):
            app.add_typer(group, name=name)
    return app


app = make_app()


def _command_named(args: Sequence[str]) -> str | None:
    """The command or group ``args`` run, if it is one: the first argument, unless it is an
    option (``daq -v run`` is parsed by the whole app)."""
    if args and (args[0] in COMMANDS or args[0] in GROUPS):
        return args[0]
    return None


_VALIDATION_PREFIX = "Value error, "
"""What typer's validation (pydantic's) puts before a refused choice: not ours to show."""


def _flags_take_no_value(command: Any) -> None:
    """An on/off flag's ``--help`` row shows no value type: typer's rich help gives every
    option one, flags ``<bool>`` too, as if ``--quiet`` took a value."""
    context = command.context_class(command, help_option_names=HELP_OPTIONS)
    for param in [*command.params, command.get_help_option(context)]:
        if getattr(param, "is_flag", False) and not getattr(param, "count", False):
            param.metavar = ""
    for child in getattr(command, "commands", {}).values():
        _flags_take_no_value(child)


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point: every failure is one ``error: …`` line and an exit code."""
    args = list(argv) if argv is not None else sys.argv[1:]
    name = _command_named(args)
    try:
        click_command = typer.main.get_command(make_app(name) if name else app)
        _flags_take_no_value(click_command)
        code = click_command(args=args, prog_name="daq", standalone_mode=False)
    except DaqError as exc:
        with contextlib.suppress(OSError):  # a terminal that hung up: the exit code still says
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
            message = error.format_message().replace(_VALIDATION_PREFIX, "")
            print(f"error: {message}{hint}", file=sys.stderr)
        raise SystemExit(getattr(error, "exit_code", 2)) from None
    except typer.Abort:
        print("error: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except SystemExit as exc:
        # click exits 1 when stdout is a closed pipe (daq report | head): not an error.
        if isinstance(exc.__context__, BrokenPipeError):
            raise SystemExit(0) from None
        raise
    if isinstance(code, int) and code:
        raise SystemExit(code)

"""The ``daq`` command line: ``daq run``, ``daq report`` and friends.

Every command raises :class:`~daq.errors.DaqError` for anything the user can fix; ``main``
prints it as one ``error: …`` line and exits with its ``exit_code`` (1; 130 for Ctrl-C and
143 for SIGTERM). Usage errors (unknown options, a choice not offered) exit 2. Status and
warnings go through :mod:`logging` to stderr (``-v`` for more); results go to stdout.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Annotated

import typer

from daq.cli import golden, importing, links, model, report, run, schedule, stability
from daq.errors import DaqError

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
app.command("schedule")(schedule.schedule)
app.command("import")(importing.import_log)
app.command("import-paper")(importing.import_paper)
app.command("stability")(stability.stability)
app.command("scan")(links.scan)
app.command("emulate")(links.emulate)
app.add_typer(golden.app, name="golden")
app.add_typer(model.app, name="model")


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    try:
        app(args=list(argv) if argv is not None else None, prog_name="daq")
    except DaqError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None

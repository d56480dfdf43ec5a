"""The ``daq`` command line: ``daq run``, ``daq report`` and friends.

Every command raises :class:`~daq.errors.DaqError` for anything the user can fix; ``main``
prints it as one line and exits 1. Usage errors (unknown options) exit 2, Ctrl-C 130, SIGTERM 143.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import typer

from daq.cli import export, golden, importing, links, model, report, run, schedule, stability
from daq.cli.plot import plot as plot_command
from daq.errors import DaqError

app = typer.Typer(
    name="daq",
    help="Run, record and compare controllers on SMA-driven soft robot limbs.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
app.command("run")(run.run)
app.command("report")(report.report)
app.command("plot")(plot_command)
app.command("schedule")(schedule.schedule)
app.command("import")(importing.import_log)
app.command("import-paper")(importing.import_paper)
app.command("stability")(stability.stability)
app.command("scan")(links.scan)
app.command("emulate")(links.emulate)
app.add_typer(golden.app, name="golden")
app.add_typer(model.app, name="model")
app.add_typer(export.app, name="export")


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    try:
        app(args=list(argv) if argv is not None else None, prog_name="daq")
    except DaqError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(getattr(exc, "exit_code", 1)) from None

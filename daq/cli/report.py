"""``daq report``: the error table of one or more recordings."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from daq.cli.choices import ReportFormat
from daq.core.errors import ConfigError, ReportError

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)


def report(
    paths: Annotated[
        list[Path] | None,
        typer.Argument(help="Recordings or folders of recordings.", show_default="runs/"),
    ] = None,
    fmt: Annotated[
        ReportFormat, typer.Option("--format", "-f", help="How to print the table.")
    ] = ReportFormat.TABLE,
    paper: Annotated[
        bool,
        typer.Option(
            "--paper",
            help="Only the runs comparable to the paper's, beside its published values: "
            "Table 1 (K_P, duration) and the steps.",
        ),
    ] = False,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare",
            help="Rank controllers per reference over repeated trials (seeds): mean and "
            "spread of each group's errors, saturation and step response.",
        ),
    ] = False,
) -> None:
    """One row per recording: what ran, its yaw and pitch error, saturation, overruns.

    With --compare, one row per group of repeated trials instead (same recorded reference,
    controller, gains and settings; seeds differ), ranked per reference.

    Recordings that cannot be read are listed after the table with their reasons, and the
    command then exits 1.
    """
    from daq.analysis.paper import comparison
    from daq.analysis.report import (
        PAPER_COLUMNS,
        SUMMARY_COLUMNS,
        comparison_row,
        coverage_warnings,
        read_reports,
        render,
        report_row,
        row_warnings,
    )

    if paper and compare:
        raise ConfigError("--paper and --compare are two different tables; choose one")
    frame, unreadable = read_reports(
        paths or [Path("runs")], comparison_row if compare else report_row
    )
    for row in frame.to_dict(orient="records"):
        record = {str(key): value for key, value in row.items()}
        for message in coverage_warnings(record) + row_warnings(record):
            log.warning(message)
    if compare:
        _print_comparison(frame, fmt)
    elif paper:
        table = comparison(frame)
        left_out = len(frame) - len(table)
        if left_out:
            log.info("%d recording(s) not comparable to the paper's runs left out", left_out)
        print(render(table, fmt.value, PAPER_COLUMNS))
    elif not frame.empty:
        print(render(frame, fmt.value, SUMMARY_COLUMNS))
    if not unreadable:
        return
    readable = len(frame)
    rest = f"; reported the other {readable}" if readable else ""
    if len(unreadable) == 1:
        raise ReportError(f"{unreadable[0].path}: {unreadable[0].reason}{rest}")
    for entry in unreadable:
        log.warning("%s: %s", entry.path, entry.reason)
    raise ReportError(
        f"{len(unreadable)} of {readable + len(unreadable)} recordings could not be read "
        f"(listed above){rest}"
    )


def _print_comparison(frame: pd.DataFrame, fmt: ReportFormat) -> None:
    """The ranking of ``frame``'s recordings, or an error if there is nothing to rank."""
    from rich.console import Console

    from daq.analysis.compare import no_completed_trials, rank
    from daq.analysis.report import comparison_notes, comparison_tables, render_comparison

    if frame.empty:
        return  # nothing was readable: the unreadable ones are the error
    result = rank(frame)
    if result.table.empty:
        raise ReportError(no_completed_trials(result))
    for entry in result.left_out:
        log.warning("%s: did not complete, left out of the ranking", entry)
    if fmt is not ReportFormat.TABLE:
        print(render_comparison(result, fmt.value))
        return
    # A terminal's own width; piped or redirected, wide enough that no line wraps.
    console = Console(width=None if sys.stdout.isatty() else 200)
    before, after = comparison_notes(result)
    console.print(before, highlight=False)
    for table in comparison_tables(result):
        console.print(table)
    if after:
        console.print(after, highlight=False)

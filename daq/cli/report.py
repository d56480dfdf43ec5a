"""``daq report``: the error table of one or more recordings."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from daq.cli.choices import ReportFormat
from daq.errors import ReportError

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
) -> None:
    """One row per recording: what ran, its yaw and pitch error, saturation, overruns.

    Recordings that cannot be read are listed after the table with their reasons, and the
    command then exits 1.
    """
    from daq.paper import comparison
    from daq.report import (
        PAPER_COLUMNS,
        SUMMARY_COLUMNS,
        coverage_warnings,
        read_reports,
        render,
        row_warnings,
    )

    frame, unreadable = read_reports(paths or [Path("runs")])
    for row in frame.to_dict(orient="records"):
        record = {str(key): value for key, value in row.items()}
        for message in coverage_warnings(record) + row_warnings(record):
            log.warning(message)
    if paper:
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

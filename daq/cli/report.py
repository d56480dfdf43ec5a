"""``daq report``: the error table of one or more recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from daq.errors import ConfigError


def report(
    paths: Annotated[
        list[Path] | None,
        typer.Argument(help="Recordings or folders of recordings.", show_default="runs/"),
    ] = None,
    fmt: Annotated[
        str, typer.Option("--format", "-f", help="table, csv, markdown or json.")
    ] = "table",
    paper: Annotated[
        bool,
        typer.Option(
            "--paper",
            help="Beside the paper's published values: Table 1 (K_P, duration) and the steps.",
        ),
    ] = False,
) -> None:
    """One row per recording: what ran, its yaw and pitch error, saturation, overruns."""
    from daq.paper import comparison
    from daq.report import FORMATS, PAPER_COLUMNS, SUMMARY_COLUMNS, render, report_frame

    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}; choose one of: {', '.join(FORMATS)}")
    frame = report_frame(paths or [Path("runs")])
    if paper:
        print(render(comparison(frame), fmt, PAPER_COLUMNS))
    else:
        print(render(frame, fmt, SUMMARY_COLUMNS))

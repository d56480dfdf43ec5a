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
) -> None:
    """One row per recording: what ran, its yaw and pitch error, saturation, overruns."""
    from daq.report import FORMATS, render, report_frame

    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}; choose one of: {', '.join(FORMATS)}")
    print(render(report_frame(paths or [Path("runs")]), fmt))

"""``daq report``: the error table of one or more recordings."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from daq.cli.choices import ReportFormat, ReportMetric
from daq.core.errors import ConfigError, ReportError

if TYPE_CHECKING:
    import pandas as pd

    from daq.analysis.report import Unreadable

log = logging.getLogger(__name__)


Metric = Annotated[
    ReportMetric,
    typer.Option(
        help="summary: one row per recording; disturbance: per hold, disturbance event and "
        "axis, the peak deviation, recovery time, residual and the lab's mean "
        "(docs/disturbance.md).",
    ),
]
Band = Annotated[
    float, typer.Option(help="--metric disturbance: recovered means within ± this, degrees.")
]
Last = Annotated[
    float, typer.Option(help="--metric disturbance: the residual's window, the hold's last s.")
]
Skip = Annotated[
    float,
    typer.Option(help="--metric disturbance: the lab's mean starts this long into a hold, s."),
]


def report(
    paths: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Recordings, folders of recordings (a campaign's: as its manifest lists "
            "them), or a sweep folder.",
            show_default="runs/",
        ),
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
    metric: Metric = ReportMetric.SUMMARY,
    band: Band = 5.0,
    last: Last = 3.0,
    skip: Skip = 5.0,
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

    A campaign folder (daq schedule) lists its runs from its manifest: grouped by
    controller, in run order, each with its label (-r2: a repetition) and seed. A sweep
    folder (daq sweep) gives its table: a row per point.

    With --compare, one row per group of repeated trials instead (same recorded reference,
    controller, gains and settings; seeds differ), ranked per reference.

    Recordings that cannot be read are listed after the table with their reasons, and the
    command then exits 1.
    """
    from daq.analysis.report import (
        SUMMARY_COLUMNS,
        comparison_row,
        read_reports,
        render,
        report_row,
    )
    from daq.campaign.manifest import read_manifest

    if paper and compare:
        raise ConfigError("--paper and --compare are two different tables; choose one")
    if metric is ReportMetric.DISTURBANCE:
        _print_disturbance(paths or [Path("runs")], fmt, (band, last, skip), paper or compare)
        return
    given = paths or [Path("runs")]
    if _is_sweep_report(given, "--compare" if compare else "--paper" if paper else None):
        _print_sweep(given[0], fmt)
        return
    row = comparison_row if compare else report_row
    frame, unreadable = read_reports(given, row, manifest=read_manifest)
    _log_warnings(frame)
    if compare:
        _print_comparison(frame, fmt)
    elif paper:
        _print_paper(frame, fmt)
    elif not frame.empty:
        campaign = "run" in frame.columns  # a campaign's runs: a blank line between controllers
        print(
            render(frame, fmt.value, SUMMARY_COLUMNS, break_on="controller" if campaign else None)
        )
    _raise_for_unreadable(len(frame), unreadable)


def _log_warnings(frame: pd.DataFrame) -> None:
    """What each row says that its numbers alone do not (a trial too short, a stall, …)."""
    from daq.analysis.report import coverage_warnings, row_warnings

    for record in frame.to_dict(orient="records"):
        named = {str(key): value for key, value in record.items()}
        for message in coverage_warnings(named) + row_warnings(named):
            log.warning(message)


def _print_paper(frame: pd.DataFrame, fmt: ReportFormat) -> None:
    """The recordings comparable to the paper's runs, beside its published values."""
    from daq.analysis.paper import comparison
    from daq.analysis.report import PAPER_COLUMNS, render

    table = comparison(frame)
    left_out = len(frame) - len(table)
    if left_out:
        log.info("%d recording(s) not comparable to the paper's runs left out", left_out)
    print(render(table, fmt.value, PAPER_COLUMNS))


def _is_sweep_report(paths: list[Path], option: str | None) -> bool:
    """Whether ``paths`` ask for a sweep's table: a sweep folder, alone. With ``option``
    (``--compare``, ``--paper``), a sweep folder's kept recordings are read instead, like
    any folder's, and one that kept none is refused."""
    from daq.campaign.sweep import is_sweep

    sweeps = [path for path in paths if path.is_dir() and is_sweep(path)]
    if not sweeps:
        return False
    if option is not None:
        for sweep in sweeps:
            if not any(sweep.rglob("*.mcap")):
                raise ConfigError(
                    f"{sweep} is a sweep folder that kept no recordings, and {option} reads "
                    f"recordings (daq sweep --keep-recordings keeps them); "
                    f"daq report {sweep} shows its table"
                )
        return False
    if len(paths) > 1:
        raise ConfigError(
            f"{sweeps[0]} is a sweep folder: report it on its own (daq report {sweeps[0]}); "
            "its table has columns of its own"
        )
    return True


def _print_sweep(folder: Path, fmt: ReportFormat) -> None:
    from daq.analysis.sweep_report import not_completed, render_sweep, sweep_table
    from daq.campaign.sweep import load_sweep

    table = sweep_table(load_sweep(folder))
    if table.empty:
        log.warning("%s: no point of this sweep has finished yet", folder)
        if fmt is ReportFormat.JSON:
            print("[]")
        return
    note = not_completed(table)
    if note:
        log.warning("%s: %s", folder, note)
    print(render_sweep(table, fmt.value))


def _raise_for_unreadable(readable: int, unreadable: list[Unreadable]) -> None:
    """Nothing if every recording was read; else the one, or the count (each one logged)."""
    if not unreadable:
        return
    rest = f"; reported the other {readable}" if readable else ""
    if len(unreadable) == 1:
        raise ReportError(f"{unreadable[0].path}: {unreadable[0].reason}{rest}")
    for entry in unreadable:
        log.warning("%s: %s", entry.path, entry.reason)
    raise ReportError(
        f"{len(unreadable)} of {readable + len(unreadable)} recordings could not be read "
        f"(listed above){rest}"
    )


def _print_disturbance(
    paths: list[Path], fmt: ReportFormat, windows: tuple[float, float, float], other: bool
) -> None:
    import math

    from daq.analysis.rejection import Settings, describe_settings
    from daq.analysis.report import DISTURBANCE_COLUMNS, disturbance_report, render

    if other:
        raise ConfigError("--metric disturbance is a table of its own: not with --paper")
    band, last, skip = windows
    for name, value in (("--band", band), ("--last", last), ("--skip", skip)):
        if not math.isfinite(value) or value < 0 or (name != "--skip" and value == 0):
            raise ConfigError(f"{name} must be a positive number, got {value:g}")
    settings = Settings(band, last, skip)
    frame, unreadable, notes = disturbance_report(paths, settings)
    if not frame.empty:
        print(render(frame, fmt.value, DISTURBANCE_COLUMNS))
    if fmt is ReportFormat.TABLE:
        for note in [describe_settings(settings), *notes]:
            print(f"note: {note}")
    if unreadable:
        for entry in unreadable[1:]:
            log.warning("%s: %s", entry.path, entry.reason)
        raise ReportError(f"{unreadable[0].path}: {unreadable[0].reason}")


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

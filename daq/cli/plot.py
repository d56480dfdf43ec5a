"""``daq plot``: a figure of a recording, or a grid of a campaign's trials."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from daq.core.errors import ConfigError, RecordingError

log = logging.getLogger(__name__)


def plot(
    paths: Annotated[
        list[Path],
        typer.Argument(
            help="One recording (a detailed figure), or folders or several recordings (a grid).",
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="The figure to write: a .png, .svg or .pdf file (replaced)."
        ),
    ],
    title: Annotated[
        str | None, typer.Option(help="A title instead of the one made from the recordings.")
    ] = None,
    axes: Annotated[
        str | None,
        typer.Option(
            help="A sweep folder: the swept axes to plot against, e.g. kp,ki (a heat map) or kp.",
            show_default="its first two grid axes",
        ),
    ] = None,
    compare: Annotated[
        bool,
        typer.Option(
            "--compare",
            help="The ranking of daq report --compare as bars: per reference and controller, "
            "each axis's error with its spread over the repetitions.",
        ),
    ] = False,
) -> None:
    """Plot recordings: one trial in detail, a campaign folder as a grid of its trials, a
    sweep folder (daq sweep) as error over its swept axes, or (--compare) the ranking of
    repeated trials.

    A campaign folder (daq schedule) gives its runs as its manifest lists them: a row of
    panels per controller, each panel headed with its run, label (-r2) and seed.

    Example: daq plot runs/trial.mcap --out trial.png; daq plot runs/campaign --out grid.pdf
    """
    from daq.analysis.plot import output_format
    from daq.core.files import check_output_file

    output_format(out)  # a wrong suffix or a missing folder fails before anything is read
    check_output_file(out)
    if compare:
        if axes is not None:
            raise ConfigError("--axes is for a sweep folder, not for --compare")
        _plot_ranking(paths, out, title)
        return
    from daq.campaign.sweep import is_sweep

    if len(paths) == 1 and is_sweep(paths[0]):
        _plot_sweep(paths[0], out, title, axes)
        return
    if axes is not None:
        raise ConfigError("--axes is for a sweep folder (written by daq sweep)")
    _plot_recordings(paths, out, title)


def _plot_recordings(paths: list[Path], out: Path, title: str | None) -> None:
    """One recording in detail, or a grid: a campaign folder's runs as its manifest lists
    them (grouped by controller, each panel headed with its run, label and seed)."""
    from daq import load

    # Here, not at module level: matplotlib loads only when a plot is asked for.
    from daq.analysis.campaign_plot import campaign_figure
    from daq.analysis.listing import MISSING, listed_recordings
    from daq.analysis.plot import missing_panels, recording_figure, save_figure
    from daq.campaign.manifest import read_manifest

    listed = listed_recordings(paths, read_manifest)
    for entry in listed:
        if entry.run is not None and not entry.path.exists():
            raise RecordingError(entry.path, f"run {entry.run} ({entry.label}): {MISSING}")
    frames = [load(entry.path) for entry in listed]
    single = len(paths) == 1 and not paths[0].is_dir()
    if single:
        figure = recording_figure(frames[0], title=title)
        what = "trial"
    else:
        default = paths[0].name if len(paths) == 1 else None
        heading = title or (f"{default}: {len(frames)} trials" if default else None)
        campaign = any(entry.run is not None for entry in listed)
        figure = campaign_figure(
            frames,
            title=heading,
            labels=[entry.caption for entry in listed] if campaign else None,
            groups=[entry.controller for entry in listed] if campaign else None,
        )
        what = f"grid of {len(frames)} trial{'s' if len(frames) != 1 else ''}"
    save_figure(figure, out)
    print(f"wrote {out} ({what})")
    if single:
        note = missing_panels(frames[0])
        if note:
            print(f"note: {note}")


def _plot_sweep(folder: Path, out: Path, title: str | None, axes: str | None) -> None:
    from daq.analysis.campaign_plot import sweep_axes, sweep_figure
    from daq.analysis.plot import save_figure
    from daq.campaign.sweep import load_sweep

    frame = load_sweep(folder)
    chosen = sweep_axes(frame, [a.strip() for a in axes.split(",")] if axes else None)
    save_figure(sweep_figure(frame, axes=chosen, title=title), out)
    kind = "heat map" if len(chosen) == 2 else "lines"
    print(f"wrote {out} ({kind} of {len(frame)} trials over {', '.join(chosen)})")


def _plot_ranking(paths: list[Path], out: Path, title: str | None) -> None:
    from daq.analysis.campaign_plot import ranking_figure
    from daq.analysis.compare import no_completed_trials, rank
    from daq.analysis.plot import save_figure
    from daq.analysis.report import comparison_row, read_reports
    from daq.campaign.manifest import read_manifest

    frame, unreadable = read_reports(paths, comparison_row, manifest=read_manifest)
    if unreadable:
        raise RecordingError(unreadable[0].path, unreadable[0].reason)
    result = rank(frame)
    if result.table.empty:
        raise ConfigError(no_completed_trials(result))
    for entry in result.left_out:
        log.warning("%s: did not complete, left out of the ranking", entry)
    save_figure(ranking_figure(result, title=title), out)
    groups, trials = len(result.table), int(result.table["repetitions"].sum())
    references = result.table["reference_key"].nunique()
    plural = "s" if references != 1 else ""
    print(
        f"wrote {out} (ranking of {groups} groups, {trials} trials, {references} reference{plural})"
    )

"""Figures of many trials for ``daq plot``: a campaign as a grid, a ranking, a sweep.

* :func:`campaign_figure` — one panel per trial, reference and measurement on both axes,
  titled with controller, gains, reference and errors, like the paper's results figure.
* :func:`ranking_figure` — the ranking of ``daq report --compare`` as bars: per reference,
  per controller in rank order, the mean |r − y| of each axis with the spread over the
  repetitions as error bars.
* :func:`sweep_figure` — tracking error over a sweep's axes: a heat map with the β = 1
  contour over two, the median and spread over one.

The figures share :mod:`daq.analysis.plot`'s style, and are written with its
:func:`~daq.analysis.plot.save_figure`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from daq.analysis.compare import RANKED_BY, Comparison
from daq.analysis.plot import (
    END_COLOUR,
    PITCH_COLOUR,
    YAW_COLOUR,
    TrialView,
    describe,
    mark_end,
    new_figure,
    percent,
    short_number,
    style_context,
)
from daq.core.errors import ConfigError


def campaign_figure(
    frames: Sequence[pd.DataFrame],
    *,
    title: str | None = None,
    labels: Sequence[str] | None = None,
    groups: Sequence[str] | None = None,
) -> Figure:
    """A grid of trials, one panel each: reference (dashed) and measurement for both axes.

    ``labels`` heads each trial's panel (a campaign's run, label and seed); with ``groups``
    (a campaign's controllers, the frames in group order) each group starts a row of its own
    unless every group is a single trial."""
    if not frames:
        raise ValueError("a campaign figure needs at least one recording")
    if labels is not None and len(labels) != len(frames):
        raise ValueError("a campaign figure needs one label per recording")
    views = [describe(frame) for frame in frames]
    columns, cells = grid_cells(groups if groups is not None else [""] * len(frames))
    rows = len(cells) // columns
    with style_context():
        figure = new_figure((3.5 * columns + 0.3, 2.55 * rows + (1.05 if labels else 0.9)))
        grid = figure.subplots(rows, columns, squeeze=False)
        for cell, ax in enumerate(grid.flat):
            index = cells[cell]
            if index is None:
                ax.set_visible(False)
                continue
            label = labels[index] if labels is not None else None
            _trial_panel(ax, frames[index], views[index], gid=str(index), label=label)
            if cell % columns == 0:
                ax.set_ylabel("bend angle (°)")
            if cell + columns >= len(cells) or cells[cell + columns] is None:
                ax.set_xlabel("time (s)")
        handles: list[Artist] = [
            Line2D([], [], color=YAW_COLOUR, label="yaw measured"),
            Line2D([], [], color=YAW_COLOUR, ls="--", alpha=0.75, label="yaw reference"),
            Line2D([], [], color=PITCH_COLOUR, label="pitch measured"),
            Line2D([], [], color=PITCH_COLOUR, ls="--", alpha=0.75, label="pitch reference"),
        ]
        if any(view.ended_early for view in views):
            handles.append(Line2D([], [], color=END_COLOUR, lw=1.2, label="ended early"))
        if any(view.step_window_s for view in views):
            handles.append(Patch(color="0.5", alpha=0.15, lw=0, label="step-error window"))
        figure.legend(handles=handles, loc="outside lower center", ncols=len(handles))
        figure.suptitle(title or f"{len(frames)} trials", fontsize=10)
    return figure


def _trial_panel(
    ax: Axes, frame: pd.DataFrame, view: TrialView, *, gid: str, label: str | None
) -> None:
    """One trial of a grid: both axes' reference and measurement, titled with ``label``
    and what ran."""
    t = frame["time_s"].to_numpy()
    for axis, colour in (("yaw", YAW_COLOUR), ("pitch", PITCH_COLOUR)):
        ax.plot(t, frame[f"reference_{axis}_deg"], color=colour, lw=0.9, ls="--", alpha=0.75)
        ax.plot(t, frame[f"{axis}_deg"], color=colour, lw=1.0)
    if view.step_window_s is not None:
        ax.axvspan(*view.step_window_s, color="0.5", alpha=0.08, lw=0)
    mark_end(ax, view, label=False, gid=gid)
    ax.set_xlim(0.0, max(view.planned_s, float(t[-1]) if len(t) else 0.0, 1e-3))
    source = " (imported)" if view.imported else ""
    head = f"{view.controller}  {view.gains}\n{view.reference}{source}\n{view.errors}"
    if label:
        head = f"{label}\n{head}"
    if view.ended_early:
        head += f"\n{view.status} at {view.end_s:.1f} s"
    ax.set_title(head, fontsize=7.5, color=END_COLOUR if view.ended_early else "black")


def grid_cells(groups: Sequence[str]) -> tuple[int, list[int | None]]:
    """The grid for trials of ``groups`` (one entry per trial, a group's trials together):
    its columns, and per cell, row by row, the trial in it or None. One group, or groups of
    one trial each, fill the grid in turn (:func:`grid_columns`); otherwise each group
    starts a row, at the columns its largest group fits best."""
    sizes = [len(list(members)) for _, members in itertools.groupby(groups)]
    if len(sizes) <= 1 or max(sizes) == 1:
        columns = grid_columns(len(groups))
        cells: list[int | None] = list(range(len(groups)))
    else:
        columns = grid_columns(max(sizes))
        cells, start = [], 0
        for size in sizes:
            padded = math.ceil(size / columns) * columns
            cells += [start + i if i < size else None for i in range(padded)]
            start += size
    cells += [None] * (-len(cells) % columns)
    return columns, cells


RANKING_BAR_WIDTH = 0.38


def ranking_figure(comparison: Comparison, *, title: str | None = None) -> Figure:
    """The ranking as bars: a panel per reference, a pair of bars per group (controller and
    gains) in rank order, yaw and pitch mean |r − y| with error bars of ± one sample standard
    deviation over the repetitions (none for a single repetition)."""
    table = comparison.table
    if table.empty:
        raise ValueError("a ranking figure needs at least one group")
    references = [group for _, group in table.groupby("reference_key", sort=False)]
    columns = grid_columns(len(references))
    rows = math.ceil(len(references) / columns)
    widest = max(len(group) for group in references)
    with style_context():
        figure = new_figure((max(3.6, 0.95 * widest + 1.2) * columns + 0.3, 3.3 * rows + 0.9))
        grid = figure.subplots(rows, columns, squeeze=False)
        for index, ax in enumerate(grid.flat):
            if index >= len(references):
                ax.set_visible(False)
                continue
            groups = references[index]
            x = np.arange(len(groups))
            for offset, axis, colour in ((-0.5, "yaw", YAW_COLOUR), (0.5, "pitch", PITCH_COLOUR)):
                means = groups[f"{axis}_mae_deg_mean"].to_numpy(dtype=float)
                spread = np.nan_to_num(groups[f"{axis}_mae_deg_std"].to_numpy(dtype=float))
                bars = ax.bar(
                    x + offset * RANKING_BAR_WIDTH,
                    means,
                    RANKING_BAR_WIDTH,
                    yerr=spread,
                    capsize=2.5,
                    color=colour,
                    error_kw={"elinewidth": 0.9, "ecolor": "0.15"},
                    label=axis,
                )
                for bar in bars.patches:
                    bar.set_gid(f"bar-{axis}-{index}")
            labels = [
                f"{rank}. {controller}\n{gains}\nsat {percent(share)}, n = {n}"
                for rank, controller, gains, share, n in zip(
                    groups["rank"],
                    groups["controller"],
                    groups["gains"],
                    groups["saturation_share_mean"],
                    groups["repetitions"],
                    strict=True,
                )
            ]
            ax.set_xticks(x, labels, fontsize=6.5)
            ax.set_xlim(-0.6, len(groups) - 0.4)
            ax.set_title(str(groups["reference"].iloc[0]))
            ax.set_ylabel("mean |r − y| (°)")
            ax.grid(axis="x", visible=False)
        handles: list[Artist] = [
            Patch(color=YAW_COLOUR, label="yaw"),
            Patch(color=PITCH_COLOUR, label="pitch"),
            Line2D([], [], color="0.15", lw=0.9, label="± 1 sample std over the repetitions"),
        ]
        figure.legend(handles=handles, loc="outside lower center", ncols=len(handles))
        trials = int(table["repetitions"].sum())
        heading = title or f"{trials} trials, ranked per reference by the {RANKED_BY}"
        figure.suptitle(heading, fontsize=10)
    return figure


def grid_columns(count: int) -> int:
    """Columns for ``count`` panels: at most four, a landscape grid (about 1.5 columns a
    row) with few empty cells."""

    def badness(columns: int) -> float:
        rows = math.ceil(count / columns)
        return abs(columns - 1.5 * rows) + (rows * columns - count)

    return min(range(min(max(count, 1), 4), 0, -1), key=badness)


# --- sweeps -----------------------------------------------------------------------------

SWEEP_ERRORS = (("yaw", "yaw_error_deg"), ("pitch", "pitch_error_deg"))
BETA_COLOUR = "#111111"
MAX_FACETS = 6


def sweep_axes(frame: pd.DataFrame, requested: Sequence[str] | None = None) -> list[str]:
    """The one or two swept axes to plot against: ``requested``, checked, or the first two
    numeric grid axes with more than one value."""
    manifest = frame.attrs.get("sweep", {})
    swept = [str(axis) for axis in manifest.get("axes", [])]
    grid = [str(axis) for axis in manifest.get("grid_axes", [])]
    if requested:
        if len(requested) > 2:
            raise ConfigError(f"--axes takes one or two swept axes, got {len(requested)}")
        for axis in requested:
            if axis not in swept:
                raise ConfigError(
                    f"--axes {axis}: not a swept axis of this sweep; "
                    f"choose from: {', '.join(swept) or 'none'}"
                )
            if not _numeric(frame, axis):
                raise ConfigError(f"--axes {axis}: its values are not numbers")
        return list(requested)
    varied = [a for a in grid if _numeric(frame, a) and frame[a].nunique() > 1]
    if not varied:
        raise ConfigError("this sweep has no numeric grid axis with more than one value to plot")
    return varied[:2]


def sweep_figure(
    frame: pd.DataFrame, *, axes: Sequence[str] | None = None, title: str | None = None
) -> Figure:
    """Tracking error over a sweep: over two axes a heat map per error axis with the β = 1
    contour of the robust-stability test; over one axis the median with the spread (min to
    max) across the draws (seeds, plausible limbs). One row of panels per combination of
    the other grid axes. Only trials that completed count; the rest are counted in the title."""
    chosen = sweep_axes(frame, axes)
    manifest = frame.attrs.get("sweep", {})
    others = [
        a
        for a in manifest.get("grid_axes", [])
        if a not in chosen and a in frame.columns and frame[a].nunique() > 1
    ]
    ok = frame[frame["outcome"] == "success"] if len(frame) else frame
    facets: list[tuple[Any, ...]] = (
        sorted({tuple(row) for row in frame[others].itertuples(index=False)}) if others else [()]
    )
    if len(facets) > MAX_FACETS:
        raise ConfigError(
            f"{len(facets)} combinations of {', '.join(others)} make too many panels; "
            "plot fewer with --axes, or sweep fewer values"
        )
    with style_context():
        two = len(chosen) == 2
        figure = new_figure((9.2, (3.2 if two else 2.7) * len(facets) + 1.0))
        grid = figure.subplots(len(facets), 2, squeeze=False)
        for row, facet in enumerate(facets):
            subset = ok
            full = frame
            for axis, value in zip(others, facet, strict=True):
                subset = subset[subset[axis] == value]
                full = full[full[axis] == value]
            where = ", ".join(
                f"{_axis_label(a)} = {short_number(v)}" for a, v in zip(others, facet, strict=True)
            )
            for column, (name, metric) in enumerate(SWEEP_ERRORS):
                ax = grid[row, column]
                if two:
                    _heat_map(ax, subset, full, chosen[0], chosen[1], metric, figure)
                else:
                    _error_lines(ax, subset, full, chosen[0], metric)
                ax.set_title(f"{name} error" + (f" · {where}" if where else ""))
        failed = int((frame["outcome"] != "success").sum()) if len(frame) else 0
        heading = title or (
            f"{manifest.get('plan', {}).get('name', 'sweep')}: {len(frame)} trials"
            + (f", {failed} did not complete (left out)" if failed else "")
        )
        figure.suptitle(heading, fontsize=10)
    return figure


def beta_crossing(values: Sequence[float], betas: Sequence[float]) -> float | None:
    """Where β first crosses 1 between grid points (linear between neighbours), or None."""
    pairs = [(x, b) for x, b in zip(values, betas, strict=True) if math.isfinite(b)]
    for (x0, b0), (x1, b1) in itertools.pairwise(pairs):
        if (b0 - 1.0) * (b1 - 1.0) <= 0 and b0 != b1:
            return float(x0 + (1.0 - b0) * (x1 - x0) / (b1 - b0))
    return None


def _heat_map(
    ax: Axes,
    ok: pd.DataFrame,
    full: pd.DataFrame,
    x: str,
    y: str,
    metric: str,
    figure: Figure,
) -> None:
    xs = sorted(full[x].dropna().unique())
    ys = sorted(full[y].dropna().unique())
    values = ok.groupby([y, x])[metric].median().unstack(x).reindex(index=ys, columns=xs)
    image = ax.imshow(values.to_numpy(dtype=float), origin="lower", aspect="auto", cmap="viridis_r")
    norm = image.norm
    for (i, j), value in np.ndenumerate(values.to_numpy(dtype=float)):
        text = "—" if not math.isfinite(value) else f"{value:.1f}"
        light = (
            math.isfinite(value) and float(np.asarray(norm(value))) < 0.55
        )  # viridis_r: yellow end
        ax.text(
            j, i, text, ha="center", va="center", fontsize=6.5, color="black" if light else "white"
        )
    figure.colorbar(image, ax=ax, label="median |r − y| (°)", shrink=0.9)
    ax.set_xticks(range(len(xs)), [short_number(v) for v in xs])
    ax.set_yticks(range(len(ys)), [short_number(v) for v in ys])
    ax.set_xlabel(_axis_label(x))
    ax.set_ylabel(_axis_label(y))
    ax.grid(False)
    if "beta" in full.columns and full["beta"].notna().any():
        beta = full.groupby([y, x])["beta"].median().unstack(x).reindex(index=ys, columns=xs)
        grid = beta.to_numpy(dtype=float)
        finite = grid[np.isfinite(grid)]
        if len(xs) > 1 and len(ys) > 1 and finite.min() < 1.0 < finite.max():
            contour = ax.contour(
                np.arange(len(xs)),
                np.arange(len(ys)),
                np.where(np.isfinite(grid), grid, finite.max()),
                levels=[1.0],
                colors=BETA_COLOUR,
                linewidths=1.6,
                linestyles="--",
            )
            contour.set_gid("beta-contour")
            ax.plot([], [], color=BETA_COLOUR, ls="--", label="β = 1 (robust-stability bound)")
            ax.legend(loc="upper left", fontsize=6.5)
        else:
            side = "below" if finite.max() < 1.0 else "above" if finite.min() > 1.0 else "at"
            ax.annotate(
                f"β {side} 1 everywhere here",
                (0.01, 0.01),
                xycoords="axes fraction",
                fontsize=6.5,
                color="0.3",
            )


def _error_lines(ax: Axes, ok: pd.DataFrame, full: pd.DataFrame, x: str, metric: str) -> None:
    grouped = ok.groupby(x)[metric]
    xs = np.array(sorted(full[x].dropna().unique()), dtype=float)
    median = grouped.median().reindex(xs).to_numpy(dtype=float)
    low = grouped.min().reindex(xs).to_numpy(dtype=float)
    high = grouped.max().reindex(xs).to_numpy(dtype=float)
    draws = int(ok.groupby(x).size().max()) if len(ok) else 0
    ax.fill_between(
        xs, low, high, color=YAW_COLOUR, alpha=0.2, lw=0, label=f"min–max of {draws} draws"
    )
    ax.plot(xs, median, color=YAW_COLOUR, marker="o", ms=3, label="median")
    if len(xs) > 2 and xs.min() > 0 and xs.max() / xs.min() >= 8:
        ax.set_xscale("log")
        ax.set_xticks(xs, [short_number(v) for v in xs])
        ax.minorticks_off()
    if "beta" in full.columns and full["beta"].notna().any():
        betas = full.groupby(x)["beta"].median().reindex(xs).to_numpy(dtype=float)
        crossing = beta_crossing(list(xs), list(betas))
        if crossing is not None:
            ax.axvline(
                crossing,
                color=BETA_COLOUR,
                ls="--",
                lw=1.2,
                label=f"β = 1 at {_axis_label(x)} ≈ {crossing:.3g}",
                gid="beta-bound",
            )
    ax.set_xlabel(_axis_label(x))
    ax.set_ylabel("|r − y| (°)")
    ax.legend(loc="upper right", fontsize=6.5)


def _axis_label(axis: str) -> str:
    return {"kp": "$K_P$", "ki": "$K_I$", "period_s": "period (s)"}.get(axis, axis)


def _numeric(frame: pd.DataFrame, axis: str) -> bool:
    return (
        axis in frame.columns
        and bool(pd.api.types.is_numeric_dtype(frame[axis]))
        and not bool(pd.api.types.is_bool_dtype(frame[axis]))
    )

"""Figures of recordings for ``daq plot``: one trial in detail, or a campaign as a grid.

Every function takes frames from :func:`daq.load` and returns a matplotlib
:class:`~matplotlib.figure.Figure`; :func:`save_figure` writes one atomically.

* :func:`recording_figure` — reference and measurement per axis, tracking error, both PWM
  commands with the duty limit and the ticks where the controller saturated, and tick
  lateness against the overrun threshold. Panels a recording has no data for (an imported
  lab log has no commands and no lateness) are left out; :func:`missing_panels` says which.
* :func:`campaign_figure` — one panel per trial, reference and measurement on both axes,
  titled with controller, gains, reference and errors, like the paper's results figure.
* :func:`ranking_figure` — the ranking of ``daq report --compare`` as bars: per reference,
  per controller in rank order, the mean |r − y| of each axis with the spread over the
  repetitions as error bars.

A trial that ended early (any exit status but ``success``, or a recording cut short
without an outcome) is drawn with its end marked and the part that never ran shaded, and
its outcome is in the title.

Only matplotlib's object-oriented API is used (a ``Figure`` on the Agg canvas): no pyplot,
no global backend, never a window. Matplotlib is imported when this module is, so the CLI
imports this module only inside ``daq plot``.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from daq.analysis.compare import RANKED_BY, Comparison, reference_label
from daq.analysis.metrics import summary
from daq.core.errors import ConfigError
from daq.core.files import create_temporary

FORMATS: dict[str, str] = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
"""File suffixes ``daq plot --out`` writes, and matplotlib's name for each format."""

PNG_DPI = 150

YAW_COLOUR = "#1f5fa8"
PITCH_COLOUR = "#d0641e"
U1_COLOUR = "#2a7f62"
U2_COLOUR = "#8e44ad"
END_COLOUR = "#c0392b"
SATURATION_COLOUR = "#f1c40f"
THERMAL_COLOUR = "#e74c3c"
LIMB_CUT_COLOUR = "#d35400"

STYLE: dict[str, Any] = {
    "font.size": 8.5,
    "axes.titlesize": 9,
    "axes.labelsize": 8.5,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 7.5,
    "ytick.labelsize": 7.5,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.color": "#dddddd",
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.1,
    "legend.frameon": False,
    "svg.hashsalt": "daq",  # the same figure gives the same SVG
    "pdf.fonttype": 42,  # TrueType text, editable in a vector editor
    "svg.fonttype": "none",
}

END_MARKER = "ended-early"
"""The ``gid`` prefix of the line marking where a trial that ended early stopped."""

THERMAL_FLAG = 2
"""``limit_flags`` bit set where the thermal budget cut a command (see the recording schema)."""
LIMB_FLAG = 4
"""``limit_flags`` bit set where the limb itself had cut the command in force."""


@dataclass(frozen=True)
class TrialView:
    """What the figures say about one trial, taken from its frame's ``attrs``."""

    name: str
    controller: str
    gains: str
    reference: str
    errors: str
    status: str
    ended_early: bool
    end_s: float
    planned_s: float
    imported: bool
    ending: str = ""
    step_window_s: tuple[float, float] | None = None


def describe(frame: pd.DataFrame) -> TrialView:
    """The titles, errors and ending of one recording."""
    trial: Mapping[str, Any] = frame.attrs.get("trial", {})
    spec: Mapping[str, Any] = trial.get("spec", {})
    reference: Mapping[str, Any] = trial.get("reference", {})
    outcome: Mapping[str, str] | None = frame.attrs.get("outcome")
    row = summary(frame)
    last_s = float(frame["time_s"].iloc[-1]) if len(frame) else 0.0
    planned = _number(trial.get("loop", {}).get("duration_s"), spec.get("duration_s"))
    planned_s = planned if math.isfinite(planned) else last_s
    if outcome is None:
        ended_early = True
        end_s = last_s
        status = "cut short"
        ending = f"cut short at {end_s:.2f} s: the recording has no outcome (a crash?)"
    else:
        status = outcome.get("exit_status", "unknown")
        ended_early = status != "success"
        end = _number(outcome.get("end_time_s"))
        end_s = end if math.isfinite(end) else last_s
        ending = f"{status} at {end_s:.2f} s: {outcome.get('reason', '')}" if ended_early else ""
    metric = "mean |r − y|" if row["metric"] == "trajectory" else "step error"
    errors = f"{metric}: yaw {_deg(row['yaw_error_deg'])}, pitch {_deg(row['pitch_error_deg'])}"
    window = reference.get("window_s") if reference.get("kind") == "step" else None
    return TrialView(
        name=Path(str(frame.attrs.get("path", ""))).name,
        controller=str(spec.get("controller", "?")),
        gains=_gains(spec),
        reference=_reference_text(reference, spec),
        errors=errors,
        status=status,
        ended_early=ended_early,
        end_s=end_s,
        planned_s=max(planned_s, last_s),
        imported=bool(trial.get("imported", False)),
        ending=ending,
        step_window_s=(float(window[0]), float(window[1])) if window else None,
    )


def missing_panels(frame: pd.DataFrame) -> str:
    """What :func:`recording_figure` leaves out for want of data, and why, in one
    sentence; empty if nothing is left out."""
    absent = []
    if len(frame) and _all_nan(frame, "u1", "u2"):
        absent.append("PWM commands")
    if len(frame) and _all_nan(frame, "lateness_s"):
        absent.append("tick lateness")
    if not absent:
        return ""
    imported = bool(frame.attrs.get("trial", {}).get("imported", False))
    source = "this imported lab log has" if imported else "this recording has"
    what = " or ".join(absent)
    panels = "that panel is" if len(absent) == 1 else "those panels are"
    return f"{source} no {what} (not logged), so {panels} left out"


def recording_figure(frame: pd.DataFrame, *, title: str | None = None) -> Figure:
    """One trial in detail: a panel per quantity, sharing the time axis."""
    view = describe(frame)
    has_commands = not (len(frame) and _all_nan(frame, "u1", "u2"))
    has_lateness = not (len(frame) and _all_nan(frame, "lateness_s"))
    kinds = ["yaw", "pitch", "error"]
    if has_commands:
        kinds.append("command")
    if has_lateness:
        kinds.append("lateness")
    with _style():
        heights = {"yaw": 1.25, "pitch": 1.25, "error": 1.0, "command": 1.0, "lateness": 0.75}
        figure = _figure((8.6, 1.55 * sum(heights[k] for k in kinds) + 1.0))
        axes = figure.subplots(
            len(kinds), 1, sharex=True, height_ratios=[heights[k] for k in kinds], squeeze=False
        )[:, 0]
        t = frame["time_s"].to_numpy()
        for ax, kind in zip(axes, kinds, strict=True):
            if kind in ("yaw", "pitch"):
                _axis_panel(ax, frame, kind, view)
            elif kind == "error":
                _error_panel(ax, frame)
            elif kind == "command":
                _command_panel(ax, frame)
            else:
                _lateness_panel(ax, frame)
            _mark_end(ax, view, label=ax is axes[0], gid=kind)
        axes[-1].set_xlabel("time (s)")
        axes[-1].set_xlim(0.0, max(view.planned_s, float(t[-1]) if len(t) else 0.0, 1e-3))
        if not len(frame):
            axes[0].text(
                0.5,
                0.5,
                "no samples recorded",
                transform=axes[0].transAxes,
                ha="center",
                va="center",
                color="0.4",
            )
        figure.suptitle(title or _recording_title(view), fontsize=10, x=0.01, ha="left")
        note = missing_panels(frame)
        footer = view.name + (f" · {note}" if note else "")
        _footer(figure, footer)
    return figure


def campaign_figure(frames: Sequence[pd.DataFrame], *, title: str | None = None) -> Figure:
    """A grid of trials, one panel each: reference (dashed) and measurement for both axes."""
    if not frames:
        raise ValueError("a campaign figure needs at least one recording")
    views = [describe(frame) for frame in frames]
    columns = grid_columns(len(frames))
    rows = math.ceil(len(frames) / columns)
    with _style():
        figure = _figure((3.5 * columns + 0.3, 2.55 * rows + 0.9))
        grid = figure.subplots(rows, columns, squeeze=False)
        for index, ax in enumerate(grid.flat):
            if index >= len(frames):
                ax.set_visible(False)
                continue
            frame, view = frames[index], views[index]
            t = frame["time_s"].to_numpy()
            for axis, colour in (("yaw", YAW_COLOUR), ("pitch", PITCH_COLOUR)):
                ax.plot(
                    t, frame[f"reference_{axis}_deg"], color=colour, lw=0.9, ls="--", alpha=0.75
                )
                ax.plot(t, frame[f"{axis}_deg"], color=colour, lw=1.0)
            if view.step_window_s is not None:
                ax.axvspan(*view.step_window_s, color="0.5", alpha=0.08, lw=0)
            _mark_end(ax, view, label=False, gid=str(index))
            ax.set_xlim(0.0, max(view.planned_s, float(t[-1]) if len(t) else 0.0, 1e-3))
            source = " (imported)" if view.imported else ""
            head = f"{view.controller}  {view.gains}\n{view.reference}{source}\n{view.errors}"
            if view.ended_early:
                head += f"\n{view.status} at {view.end_s:.1f} s"
            ax.set_title(head, fontsize=7.5, color=END_COLOUR if view.ended_early else "black")
            if index % columns == 0:
                ax.set_ylabel("bend angle (°)")
            if index >= len(frames) - columns:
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
    with _style():
        figure = _figure((max(3.6, 0.95 * widest + 1.2) * columns + 0.3, 3.3 * rows + 0.9))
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
                f"{rank}. {controller}\n{gains}\nsat {_percent(share)}, n = {n}"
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


def output_format(path: Path) -> str:
    """Matplotlib's format for ``path``, from its suffix; a :class:`ConfigError` otherwise."""
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        problem = f"unknown format '{path.suffix}'" if path.suffix else "no format suffix"
        raise ConfigError(f"--out {path}: {problem}; name a .png, .svg or .pdf file")
    return fmt


def save_figure(figure: Figure, path: Path) -> Path:
    """Write ``figure`` to ``path`` (format from its suffix) through a temporary file in the
    same folder, renamed into place: a failure leaves no file, not a half-written one."""
    fmt = output_format(path)
    if path.is_dir():
        raise ConfigError(f"--out {path} is a folder; name a .png, .svg or .pdf file")
    folder = path.parent
    for above in (folder, *folder.parents):
        if above.exists():
            if not above.is_dir():
                raise ConfigError(f"--out {path}: {above} is a file, not a folder")
            break
    try:
        fd, temporary = create_temporary(folder, f".{path.name}.", ".part")  # mode as umask
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "wb") as stream:
            metadata: dict[str, Any] = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}.get(
                fmt, {}
            )
            with _style():
                figure.savefig(stream, format=fmt, dpi=PNG_DPI, metadata=metadata)
        os.replace(temporary, path)
    except OSError as exc:
        Path(temporary).unlink(missing_ok=True)
        raise ConfigError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


# --- panels -----------------------------------------------------------------------------


def _axis_panel(ax: Axes, frame: pd.DataFrame, axis: str, view: TrialView) -> None:
    colour = YAW_COLOUR if axis == "yaw" else PITCH_COLOUR
    t = frame["time_s"].to_numpy()
    if view.step_window_s is not None:
        ax.axvspan(*view.step_window_s, color="0.5", alpha=0.08, lw=0, label="step-error window")
    ax.plot(t, frame[f"reference_{axis}_deg"], color="0.15", lw=1.0, ls="--", label="reference")
    ax.plot(t, frame[f"{axis}_deg"], color=colour, label="measured")
    ax.set_ylabel(f"{axis} (°)")
    _legend(ax)


def _error_panel(ax: Axes, frame: pd.DataFrame) -> None:
    t = frame["time_s"].to_numpy()
    for axis, colour in (("yaw", YAW_COLOUR), ("pitch", PITCH_COLOUR)):
        error = (frame[f"reference_{axis}_deg"] - frame[f"{axis}_deg"]).to_numpy()
        mean = float(np.nanmean(np.abs(error))) if np.isfinite(error).any() else math.nan
        ax.plot(t, error, color=colour, lw=0.9, label=f"{axis}: mean |e| {_deg(mean)}")
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set_ylabel("error r − y (°)")
    _legend(ax)


def _flagged_spans(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """(start, width) of each run of flagged ticks, each tick held until the next one (the
    last for one median period): a single flagged tick shows, a one-tick gap stays open."""
    if not mask.any():
        return []
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    until = np.append(t[1:], t[-1] + period)
    return [(float(t[a]), float(until[b - 1] - t[a])) for a, b in zip(starts, ends, strict=True)]


def _command_panel(ax: Axes, frame: pd.DataFrame) -> None:
    t = frame["time_s"].to_numpy()
    limit = _duty_limit(frame)
    saturated = frame["saturated"].to_numpy(dtype=bool)
    thermal = (frame["limit_flags"].to_numpy() & THERMAL_FLAG).astype(bool)
    transform = ax.get_xaxis_transform()
    share = float(saturated.mean()) if len(saturated) else math.nan
    # A command is held until the next tick: a flagged tick shades [t_k, t_k+1), so that a
    # single flagged tick shows and a run of n ticks spans n periods.
    ax.broken_barh(
        _flagged_spans(t, saturated),
        (0, 1),
        transform=transform,
        color=SATURATION_COLOUR,
        alpha=0.25,
        lw=0,
        label=f"saturated ({_percent(share)} of ticks)" if len(saturated) else "saturated",
    )
    limb_cut = (frame["limit_flags"].to_numpy() & LIMB_FLAG).astype(bool)
    # Thin bands at the foot: the host's thermal budget cut, and the limb's own cut above it.
    for flagged, foot, colour, label in (
        (thermal, 0.0, THERMAL_COLOUR, "thermal budget cut"),
        (limb_cut, 0.06, LIMB_CUT_COLOUR, "the limb cut"),
    ):
        if flagged.any():
            ax.broken_barh(
                _flagged_spans(t, flagged),
                (foot, 0.06),
                transform=transform,
                color=colour,
                alpha=0.7,
                lw=0,
                label=label,
            )
    # What the coils got: the duties the limb reported where it does, else the commands.
    for name, colour, label in (("u1", U1_COLOUR, "u₁"), ("u2", U2_COLOUR, "u₂")):
        commanded = frame[name].to_numpy()
        applied = frame[f"{name}_applied"].to_numpy() if f"{name}_applied" in frame else commanded
        differs = not np.array_equal(applied, commanded, equal_nan=True)
        if differs:
            ax.plot(
                t,
                commanded,
                color=colour,
                lw=0.6,
                ls="--",
                alpha=0.6,
                drawstyle="steps-post",
                label=f"{label} commanded",
            )
        ax.plot(
            t,
            applied,
            color=colour,
            lw=0.9,
            drawstyle="steps-post",
            label=f"{label} applied" if differs else label,
        )
    for sign in (1, -1):
        ax.axhline(
            sign * limit,
            color="0.3",
            lw=0.8,
            ls=":",
            label=f"duty limit ±{limit:g}" if sign > 0 else None,
        )
    ax.set_ylim(-1.15 * limit, 1.15 * limit)
    ax.set_ylabel("PWM duty (fraction)")
    _legend(ax)


def _lateness_panel(ax: Axes, frame: pd.DataFrame) -> None:
    t = frame["time_s"].to_numpy()
    rate = _number(frame.attrs.get("trial", {}).get("loop", {}).get("rate_hz"))
    lateness_ms = 1e3 * frame["lateness_s"].to_numpy()
    known = bool(np.isfinite(lateness_ms).any())
    worst = float(np.nanmax(lateness_ms)) if known else 0.0
    # A tick late enough to be skipped is not in the samples; the outcome counts it.
    outcome = frame.attrs.get("outcome") or {}
    worst = max(worst, 1e3 * _number(outcome.get("max_lateness_s"), 0.0)) if known else worst
    clock = str(frame.attrs.get("trial", {}).get("loop", {}).get("clock", ""))
    on = {"VirtualClock": "virtual clock", "WallClock": "wall clock"}.get(clock, clock)
    label = (f"lateness, worst {worst:.2f} ms" if known else "lateness") + (
        f"\n({on})" if on else ""
    )
    ax.plot(t, lateness_ms, color="0.25", lw=0.8, label=label)
    top = worst
    if math.isfinite(rate) and rate > 0:
        period_ms = 1e3 / rate
        ax.axhline(
            period_ms,
            color=END_COLOUR,
            lw=0.8,
            ls=":",
            label=f"overrun threshold\n(one period, {period_ms:g} ms)",
        )
        top = max(top, period_ms)
        ticks = frame["tick"].to_numpy().astype(np.int64)
        if len(ticks) > 1:
            expected = np.arange(ticks[0], ticks[-1] + 1)
            skipped = np.setdiff1d(expected, ticks) / rate
            if len(skipped):
                ax.plot(
                    skipped,
                    np.full(len(skipped), period_ms),
                    ls="none",
                    marker="|",
                    color=END_COLOUR,
                    ms=8,
                    label=f"{len(skipped)} skipped tick{'s' if len(skipped) > 1 else ''} (overrun)",
                )
    ax.set_ylim(0.0, 1.2 * top if top > 0 else 1.0)
    ax.set_ylabel("lateness (ms)")
    _legend(ax)


def _mark_end(ax: Axes, view: TrialView, *, label: bool, gid: str) -> None:
    """A line where the trial stopped and the part that never ran shaded; ``gid`` names
    them (``ended-early-GID``, ``not-run-GID``: SVG element ids)."""
    if not view.ended_early:
        return
    ax.axvline(
        view.end_s,
        color=END_COLOUR,
        lw=1.2,
        label=f"ended early: {view.status}" if label else None,
        gid=f"{END_MARKER}-{gid}",
    )
    if view.planned_s > view.end_s:
        ax.axvspan(
            view.end_s,
            view.planned_s,
            facecolor="0.92",
            edgecolor="0.8",
            hatch="///",
            lw=0,
            zorder=0,
            label="not run" if label else None,
            gid=f"not-run-{gid}",
        )
    if label:
        _legend(ax)


# --- text -------------------------------------------------------------------------------


def _recording_title(view: TrialView) -> str:
    first = f"{view.controller}, {view.gains} · {view.reference}"
    if view.imported:
        first += " · imported lab log"
    second = view.errors
    if view.ended_early:
        second += f"\nended early — {view.ending}"
    else:
        second += f" · {view.status}"
    return f"{first}\n{second}"


def _gains(spec: Mapping[str, Any]) -> str:
    if spec.get("controller") == "open-loop":
        return "open loop"
    kp, ki = spec.get("kp"), spec.get("ki")
    text = f"$K_P$ = {_g(kp)}, $K_I$ = {_g(ki)}"
    if spec.get("pi_form") == "parallel":
        text += " (parallel)"
    return text


def _reference_text(reference: Mapping[str, Any], spec: Mapping[str, Any]) -> str:
    return reference_label(reference, str(spec.get("reference", "?")))


def _deg(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.2f}°"


def _percent(share: float) -> str:
    return "n/a" if not math.isfinite(share) else f"{100 * share:.1f} %"


def _g(value: Any) -> str:
    try:
        return f"{float(value):g}"
    except (TypeError, ValueError):
        return "?"


def _number(*candidates: Any) -> float:
    """The first candidate that is a number (metadata values may be strings), else NaN."""
    for candidate in candidates:
        try:
            return float(candidate)
        except (TypeError, ValueError):
            continue
    return math.nan


def _all_nan(frame: pd.DataFrame, *columns: str) -> bool:
    return all(bool(frame[column].isna().all()) for column in columns)


def _duty_limit(frame: pd.DataFrame) -> float:
    trial = frame.attrs.get("trial", {})
    limit = _number(trial.get("safety", {}).get("input_limit"))
    return limit if math.isfinite(limit) and limit > 0 else 1.0


def _footer(figure: Figure, text: str) -> None:
    """A small grey line under the panels, with room made for it in the layout."""
    height = 0.22 / figure.get_figheight()
    engine = figure.get_layout_engine()
    if isinstance(engine, ConstrainedLayoutEngine):
        engine.set(rect=(0.0, height, 1.0, 1.0 - height))
    figure.text(0.01, 0.25 * height, text, fontsize=6.5, color="0.35", ha="left", va="bottom")


def _legend(ax: Axes) -> None:
    """Beside the panel, never over the data."""
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), borderaxespad=0.0)


def _style() -> contextlib.AbstractContextManager[None]:
    return mpl.rc_context(cast(Any, STYLE))


def _figure(size: tuple[float, float]) -> Figure:
    figure = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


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
    with _style():
        two = len(chosen) == 2
        figure = _figure((9.2, (3.2 if two else 2.7) * len(facets) + 1.0))
        grid = figure.subplots(len(facets), 2, squeeze=False)
        for row, facet in enumerate(facets):
            subset = ok
            full = frame
            for axis, value in zip(others, facet, strict=True):
                subset = subset[subset[axis] == value]
                full = full[full[axis] == value]
            where = ", ".join(
                f"{_axis_label(a)} = {_g(v)}" for a, v in zip(others, facet, strict=True)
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
    ax.set_xticks(range(len(xs)), [_g(v) for v in xs])
    ax.set_yticks(range(len(ys)), [_g(v) for v in ys])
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
        ax.set_xticks(xs, [_g(v) for v in xs])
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

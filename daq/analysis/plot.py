"""Figures of a recording for ``daq plot``: one trial in detail, and the style, the titles
and the writing that every figure of daq shares (the figures of many trials are in
:mod:`daq.analysis.campaign_plot`).

Every function takes frames from :func:`daq.load` and returns a matplotlib
:class:`~matplotlib.figure.Figure`; :func:`save_figure` writes one atomically.

* :func:`recording_figure` — reference and measurement per axis, tracking error, both PWM
  commands with the duty limit and the ticks where the controller saturated, and tick
  lateness against the overrun threshold. Panels a recording has no data for (an imported
  lab log has no commands and no lateness) are left out; :func:`missing_panels` says which.

A trial that ended early (any exit status but ``success``, or a recording cut short
without an outcome) is drawn with its end marked and the part that never ran shaded, and
its outcome is in the title.

Only matplotlib's object-oriented API is used (a ``Figure`` on the Agg canvas): no pyplot,
no global backend, never a window. Matplotlib is imported when this module is, so the CLI
imports these modules only inside ``daq plot``.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine

from daq.analysis.compare import reference_label
from daq.analysis.metrics import summary
from daq.analysis.plot_disturbance import has_moment, mark_rejection, moment_panel, shows_rejection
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
    if has_moment(frame):
        kinds.append("disturbance")
    if has_commands:
        kinds.append("command")
    if has_lateness:
        kinds.append("lateness")
    with style_context():
        heights = {"yaw": 1.25, "pitch": 1.25, "error": 1.0, "command": 1.0, "lateness": 0.75}
        heights["disturbance"] = 0.9
        figure = new_figure((8.6, 1.55 * sum(heights[k] for k in kinds) + 1.0))
        axes = figure.subplots(
            len(kinds), 1, sharex=True, height_ratios=[heights[k] for k in kinds], squeeze=False
        )[:, 0]
        t = frame["time_s"].to_numpy()
        for ax, kind in zip(axes, kinds, strict=True):
            if kind in ("yaw", "pitch"):
                if shows_rejection(frame):
                    mark_rejection(ax, frame, kind, legend=kind == "yaw")
                _axis_panel(ax, frame, kind, view)
            elif kind == "disturbance":
                moment_panel(ax, frame, (YAW_COLOUR, PITCH_COLOUR))
                _legend(ax)
            elif kind == "error":
                _error_panel(ax, frame)
            elif kind == "command":
                _command_panel(ax, frame)
            else:
                _lateness_panel(ax, frame)
            mark_end(ax, view, label=ax is axes[0], gid=kind)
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
            with style_context():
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
        label=f"saturated ({percent(share)} of ticks)" if len(saturated) else "saturated",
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


def mark_end(ax: Axes, view: TrialView, *, label: bool, gid: str) -> None:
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
    text = f"$K_P$ = {short_number(kp)}, $K_I$ = {short_number(ki)}"
    if spec.get("pi_form") == "parallel":
        text += " (parallel)"
    return text


def _reference_text(reference: Mapping[str, Any], spec: Mapping[str, Any]) -> str:
    return reference_label(reference, str(spec.get("reference", "?")))


def _deg(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.2f}°"


def percent(share: float) -> str:
    return "n/a" if not math.isfinite(share) else f"{100 * share:.1f} %"


def short_number(value: Any) -> str:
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


def style_context() -> contextlib.AbstractContextManager[None]:
    return mpl.rc_context(cast(Any, STYLE))


def new_figure(size: tuple[float, float]) -> Figure:
    figure = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(figure)
    return figure

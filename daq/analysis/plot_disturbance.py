"""What ``daq plot`` adds to a trial's figure for disturbance rejection: the band around each
hold's setpoint and the disturbance events on the yaw and pitch panels, stretches left out
shaded, and a panel of the external moment (a disturbed simulated trial's channel)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from daq.analysis.rejection import (
    BAND_DEG,
    detect_onsets,
    find_holds,
    left_out_spans,
    recorded_onsets,
)

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes

DISTURBANCE_COLUMNS = ("disturbance_yaw_deg", "disturbance_pitch_deg")
EVENT_COLOUR = "#b2182b"
LEFT_OUT_COLOUR = "0.55"


def has_moment(frame: pd.DataFrame) -> bool:
    return all(column in frame.columns for column in DISTURBANCE_COLUMNS)


def shows_rejection(frame: pd.DataFrame) -> bool:
    """A figure of this recording gets the band and events: a disturbed trial, a hold or
    setpoints, or an imported log with stretches left out."""
    trial = frame.attrs.get("trial", {})
    kind = trial.get("reference", {}).get("kind")
    return has_moment(frame) or kind in ("hold", "setpoints") or bool(left_out_spans(frame))


def mark_rejection(ax: Axes, frame: pd.DataFrame, axis: str, *, legend: bool) -> None:
    """On a yaw or pitch panel: ±band around each hold's setpoint, each event's onset,
    stretches left out."""
    t = frame["time_s"].to_numpy()
    reference = frame[["reference_yaw_deg", "reference_pitch_deg"]].to_numpy()
    index = 0 if axis == "yaw" else 1
    end = float(t[-1]) if len(t) else 0.0
    recorded = recorded_onsets(frame)
    first = legend
    for hold in find_holds(t, reference, end):
        target = hold.target[index]
        ax.fill_between(
            [hold.start_s, hold.end_s],
            target - BAND_DEG,
            target + BAND_DEG,
            color="#4d9221",
            alpha=0.12,
            lw=0,
            label=f"±{BAND_DEG:g}° band" if first else None,
        )
        if recorded is None:
            inside = (t >= hold.start_s) & (t < hold.end_s)
            deviation = frame[["yaw_deg", "pitch_deg"]].to_numpy()[inside] - reference[inside]
            onsets = detect_onsets(t[inside], deviation)
        else:
            onsets = [at for at in recorded if hold.start_s <= at < hold.end_s]
        for k, onset in enumerate(onsets):
            label = "push (recorded)" if recorded is not None else "push (detected)"
            ax.axvline(onset, color=EVENT_COLOUR, lw=0.8, ls=":",
                       label=label if first and k == 0 else None)  # fmt: skip
        first = False
    for k, span in enumerate(left_out_spans(frame)):
        ax.axvspan(span.from_s, span.to_s, color=LEFT_OUT_COLOUR, alpha=0.25, lw=0,
                   label="left out (gap, freeze)" if legend and k == 0 else None)  # fmt: skip


def moment_panel(ax: Axes, frame: pd.DataFrame, colours: tuple[str, str]) -> None:
    """The external moment on each axis, degrees of passive deflection."""
    t = frame["time_s"].to_numpy()
    for column, colour, axis in zip(DISTURBANCE_COLUMNS, colours, ("yaw", "pitch"), strict=True):
        ax.plot(t, frame[column].to_numpy(), color=colour, lw=0.9, label=axis)
    ax.axhline(0.0, color="0.3", lw=0.6)
    ax.set_ylabel("load (° deflection)")

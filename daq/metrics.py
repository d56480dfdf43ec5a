"""Error metrics as plain functions of a recording's DataFrame (see :func:`daq.load`).

* Trajectory error: the mean absolute error over the whole recording, against the
  reference in force at each sample (Table 1 of the paper).
* Step error: the *signed* mean shortfall over the hold window, (target − y)·sign(target),
  so a limb that stops short of the target has a positive error whichever way it steps
  (the paper's "average error"; for its logs, stepping to −30°, this is mean(y + 30)).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

AXES = ("yaw", "pitch")


def tracking_error(frame: pd.DataFrame) -> tuple[float, float]:
    """Mean |y − r| per axis, in degrees."""
    if frame.empty:
        return (math.nan, math.nan)
    yaw = float((frame["yaw_deg"] - frame["reference_yaw_deg"]).abs().mean())
    pitch = float((frame["pitch_deg"] - frame["reference_pitch_deg"]).abs().mean())
    return (yaw, pitch)


def step_error(
    frame: pd.DataFrame, target_deg: tuple[float, float], window_s: tuple[float, float]
) -> tuple[float, float]:
    """Signed mean shortfall per axis over ``window_s`` (both ends included), in degrees."""
    start, end = window_s
    held = frame[(frame["time_s"] >= start) & (frame["time_s"] <= end)]
    if held.empty:
        return (math.nan, math.nan)
    errors = []
    for axis, target in zip(AXES, target_deg, strict=True):
        errors.append(float(((target - held[f"{axis}_deg"]) * np.sign(target)).mean()))
    return (errors[0], errors[1])


def saturation_share(frame: pd.DataFrame) -> float:
    """Fraction of ticks in which the controller's saturation changed its command; NaN
    where the commands are unknown (imported logs)."""
    if frame.empty or frame["u1"].isna().all():
        return math.nan
    return float(frame["saturated"].mean())


def trial_errors(frame: pd.DataFrame) -> tuple[str, float, float]:
    """("step" or "trajectory", yaw, pitch): the metric the recording's reference calls for."""
    reference: Mapping[str, Any] = frame.attrs.get("trial", {}).get("reference", {})
    if reference.get("kind") == "step":
        target = reference["target_deg"]
        window = reference["window_s"]
        return ("step", *step_error(frame, (target[0], target[1]), (window[0], window[1])))
    return ("trajectory", *tracking_error(frame))


def summary(frame: pd.DataFrame) -> dict[str, Any]:
    """One report row: what ran, how well it tracked, and how the run went."""
    trial: Mapping[str, Any] = frame.attrs.get("trial", {})
    spec: Mapping[str, Any] = trial.get("spec", {})
    reference: Mapping[str, Any] = trial.get("reference", {})
    outcome: Mapping[str, str] | None = frame.attrs.get("outcome")
    kind, yaw, pitch = trial_errors(frame)
    rate = float(spec.get("rate_hz") or trial.get("loop", {}).get("rate_hz") or math.nan)
    if outcome is not None:
        overruns = int(outcome.get("overruns", 0))
        status = outcome.get("exit_status", "unknown")
    else:
        # Cut short, so no outcome: the skipped ticks are the gaps in the tick column.
        ticks = frame["tick"].to_numpy().astype(np.int64)
        overruns = int(ticks[-1] - ticks[0] + 1 - len(ticks)) if len(ticks) else 0
        status = "incomplete"
    duration = float(frame["time_s"].iloc[-1] - frame["time_s"].iloc[0]) if len(frame) else 0.0
    if math.isfinite(rate) and len(frame):
        duration += 1.0 / rate
    return {
        "recording": str(frame.attrs.get("path", "")),
        "source": trial.get("source", ""),
        "controller": spec.get("controller", ""),
        "kp": spec.get("kp"),
        "ki": spec.get("ki"),
        "reference": reference.get("kind", spec.get("reference", "")),
        "period_s": reference.get("period_s"),
        "amplitude_deg": reference.get("amplitude_deg"),
        "pi_form": spec.get("pi_form", ""),
        "duration_s": round(duration, 3),
        "metric": kind,
        "yaw_error_deg": yaw,
        "pitch_error_deg": pitch,
        "samples": len(frame),
        "saturation_share": saturation_share(frame),
        "overruns": overruns,
        "exit_status": status,
    }

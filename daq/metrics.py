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


def _columns(frame: pd.DataFrame, *names: str) -> list[np.ndarray[Any, Any]]:
    """The columns as numpy arrays. pandas deep-copies ``attrs`` (the whole trial
    description) into every Series it derives, which costs more than the arithmetic, so
    they are set aside while the columns are taken."""
    attrs = frame.attrs
    frame.attrs = {}
    try:
        return [frame[name].to_numpy() for name in names]
    finally:
        frame.attrs = attrs


def _mean(values: np.ndarray[Any, Any]) -> float:
    """The mean of the values that are not NaN, as pandas' ``Series.mean`` takes it."""
    missing = np.isnan(values)
    count = len(values) - int(missing.sum())
    if count == 0:
        return math.nan
    return float(np.where(missing, 0.0, values).sum() / count)


def tracking_error(frame: pd.DataFrame) -> tuple[float, float]:
    """Mean |y − r| per axis, in degrees."""
    if frame.empty:
        return (math.nan, math.nan)
    yaw, pitch, ref_yaw, ref_pitch = _columns(
        frame, "yaw_deg", "pitch_deg", "reference_yaw_deg", "reference_pitch_deg"
    )
    return (_mean(np.abs(yaw - ref_yaw)), _mean(np.abs(pitch - ref_pitch)))


def step_error(
    frame: pd.DataFrame, target_deg: tuple[float, float], window_s: tuple[float, float]
) -> tuple[float, float]:
    """Signed mean shortfall per axis over ``window_s`` (both ends included), in degrees."""
    start, end = window_s
    time_s, yaw, pitch = _columns(frame, "time_s", "yaw_deg", "pitch_deg")
    held = (time_s >= start) & (time_s <= end)
    if not held.any():
        return (math.nan, math.nan)
    errors = []
    for values, target in zip((yaw, pitch), target_deg, strict=True):
        errors.append(_mean((target - values[held]) * np.sign(target)))
    return (errors[0], errors[1])


def saturation_share(frame: pd.DataFrame) -> float:
    """Fraction of ticks in which the controller's saturation changed its command; NaN
    where the commands are unknown (imported logs)."""
    if frame.empty:
        return math.nan
    u1, saturated = _columns(frame, "u1", "saturated")
    if np.isnan(u1).all():
        return math.nan
    return float(saturated.mean())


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
        ticks = _columns(frame, "tick")[0].astype(np.int64)
        overruns = int(ticks[-1] - ticks[0] + 1 - len(ticks)) if len(ticks) else 0
        status = "incomplete"
    (time_s,) = _columns(frame, "time_s")
    duration = float(time_s[-1] - time_s[0]) if len(time_s) else 0.0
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

"""Error metrics as plain functions of a recording's DataFrame (see :func:`daq.load`).

* Trajectory error: the mean absolute error over the whole recording, against the
  reference in force at each sample (Table 1 of the paper).
* Step error: the *signed* mean shortfall over the hold window, (target − y)·sign(target),
  so a limb that stops short of the target has a positive error whichever way it steps
  (the paper's "average error"; for its logs, stepping to −30°, this is mean(y + 30)).
* Step response (:func:`step_response`, for ``daq report --compare``): 10–90 % rise time,
  overshoot as a percentage of the step, settling time into a band of ±5 % of the step,
  and the steady-state error, the signed mean shortfall over the hold's last 2 s. Each is
  also a function of its own (:func:`rise_time`, :func:`overshoot`, :func:`settling_time`,
  :func:`steady_state_error`) of one axis's samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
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


def scored_samples(frame: pd.DataFrame) -> np.ndarray[Any, Any] | None:
    """False for the samples of the stretches an imported log's gaps and sensor freezes
    left out (``daq import`` records them); None where nothing is left out."""
    spans = frame.attrs.get("trial", {}).get("import", {}).get("left_out")
    if not spans:
        return None
    (time_s,) = _columns(frame, "time_s")
    keep = np.ones(len(time_s), dtype=bool)
    for span in spans:
        keep &= ~((time_s >= float(span["from_s"])) & (time_s <= float(span["to_s"])))
    return keep


def tracking_error(frame: pd.DataFrame) -> tuple[float, float]:
    """Mean |y − r| per axis, in degrees (left-out stretches not counted)."""
    if frame.empty:
        return (math.nan, math.nan)
    yaw, pitch, ref_yaw, ref_pitch = _columns(
        frame, "yaw_deg", "pitch_deg", "reference_yaw_deg", "reference_pitch_deg"
    )
    keep = scored_samples(frame)
    if keep is not None:
        yaw, pitch, ref_yaw, ref_pitch = yaw[keep], pitch[keep], ref_yaw[keep], ref_pitch[keep]
    return (_mean(np.abs(yaw - ref_yaw)), _mean(np.abs(pitch - ref_pitch)))


def step_error(
    frame: pd.DataFrame, target_deg: tuple[float, float], window_s: tuple[float, float]
) -> tuple[float, float]:
    """Signed mean shortfall per axis over ``window_s`` (both ends included), in degrees."""
    start, end = window_s
    time_s, yaw, pitch = _columns(frame, "time_s", "yaw_deg", "pitch_deg")
    held = (time_s >= start) & (time_s <= end)
    keep = scored_samples(frame)
    if keep is not None:
        held &= keep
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


def applied_duties(frame: pd.DataFrame) -> dict[str, float]:
    """The mean duty magnitude each pair's coils got (``u1_duty``, ``u2_duty``): as the limb
    reported it where it does (``u1_applied``), else as commanded; NaN where unknown."""
    found = {}
    for name in ("u1", "u2"):
        column = f"{name}_applied" if f"{name}_applied" in frame else name
        (values,) = _columns(frame, column) if len(frame) else (np.zeros(0),)
        found[f"{name}_duty"] = _mean(np.abs(values)) if len(values) else math.nan
    return found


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
        **applied_duties(frame),
        "overruns": overruns,
        "exit_status": status,
    }


def worst_window_duties(
    frame: pd.DataFrame, window_s: float | None = None, hold_s: float | None = None
) -> np.ndarray[Any, Any]:
    """The largest mean duty of each coil (u1+, u1−, u2+, u2−) over any ``window_s`` of the
    trial, from the commands it recorded: each held from its tick's start (its deadline plus
    its lateness) until the next, but no longer than ``hold_s``, the longest the limb holds
    a command (its watchdog). Both default to what the recording says: the safety limits'
    window and the driver's ``command_hold_s`` (without one, each command is held until the
    next). NaN per coil where there are no commands."""
    trial: Mapping[str, Any] = frame.attrs.get("trial", {})
    if window_s is None:
        window_s = float(trial.get("safety", {}).get("thermal_window_s", 20.0))
    if hold_s is None:
        hold_s = trial.get("driver", {}).get("command_hold_s")
    if frame.empty:
        return np.full(4, math.nan)
    time_s, lateness, u1, u2 = _columns(frame, "time_s", "lateness_s", "u1", "u2")
    rate = float(trial.get("spec", {}).get("rate_hz") or trial.get("loop", {}).get("rate_hz"))
    start = time_s + lateness
    end = np.append(start[1:], start[-1] + 1.0 / rate)
    if hold_s is not None:
        end = np.minimum(end, start + float(hold_s))
    duties = np.stack(
        [np.maximum(u1, 0), np.maximum(-u1, 0), np.maximum(u2, 0), np.maximum(-u2, 0)]
    )
    # The energy so far is piecewise linear: rising through each hold, flat after it.
    knots = np.stack([start, end], axis=1).ravel()
    energy = np.cumsum(duties * (end - start), axis=1)
    before = np.hstack([np.zeros((4, 1)), energy[:, :-1]])
    at_knots = np.stack([before, energy], axis=2).reshape(4, -1)
    # A window's energy is largest where one of its ends meets a knot.
    ends = np.concatenate([knots, knots + window_s])
    worst = np.empty(4)
    for coil in range(4):
        total = np.interp(ends, knots, at_knots[coil], left=0.0)
        earlier = np.interp(ends - window_s, knots, at_knots[coil], left=0.0)
        worst[coil] = float(np.max(total - earlier)) / window_s
    return worst


# --- step response ----------------------------------------------------------------------

SETTLING_BAND = 0.05
"""Settled means within ±5 % of the step of the target (a common control-textbook band;
the sensor's noise, 0.3–1.7° here, is well inside 5 % of a 30° step)."""

STEADY_WINDOW_S = 2.0
"""The steady-state error averages over the hold's last 2 s: past the SMA's heating
transient (about 1 s), short enough to fit the shortest hold worth scoring."""

Samples = np.ndarray[Any, Any]


def _first_crossing(t: Samples, x: Samples, level: float) -> float:
    """The first time the rising, normalised response ``x`` reaches ``level``, linearly
    interpolated between samples; NaN if it never does."""
    reached = np.flatnonzero(x >= level)
    if not len(reached):
        return math.nan
    k = int(reached[0])
    if k == 0:
        return float(t[0])
    fraction = (level - x[k - 1]) / (x[k] - x[k - 1])
    return float(t[k - 1] + fraction * (t[k] - t[k - 1]))


def _normalised(y: Samples, initial: float, target: float) -> Samples:
    """0 at the value before the step, 1 at its target, whichever way it steps."""
    if target == initial:
        raise ValueError("a step needs a target other than its initial value")
    normalised: Samples = (np.asarray(y, dtype=float) - initial) / (target - initial)
    return normalised


def rise_time(t: Samples, y: Samples, initial: float, target: float) -> float:
    """Seconds from first reaching 10 % of the step to first reaching 90 % (linearly
    interpolated between samples). ``t`` and ``y`` cover the hold, from the step on;
    NaN if the response never reaches 90 %. A first-order lag of time constant τ rises
    in τ·ln 9."""
    x = _normalised(y, initial, target)
    return _first_crossing(t, x, 0.9) - _first_crossing(t, x, 0.1)


def overshoot(y: Samples, initial: float, target: float) -> float:
    """How far the response went past the target during the hold, in % of the step
    (0 if it never passed it)."""
    x = _normalised(y, initial, target)
    finite = x[np.isfinite(x)]
    if not len(finite):
        return math.nan
    return 100.0 * max(0.0, float(finite.max()) - 1.0)


def settling_time(
    t: Samples, y: Samples, initial: float, target: float, band: float = SETTLING_BAND
) -> float:
    """Seconds from ``t[0]`` (the step on) until the response enters, for good, the band of
    ±``band`` of the step around the target: the crossing after the last sample outside
    it, linearly interpolated. 0 if it never leaves the band; NaN if it is outside the band
    at the end (it did not settle within the hold). A first-order lag settles into ±5 % in
    τ·ln 20."""
    x = _normalised(y, initial, target)
    distance = np.abs(x - 1.0)
    outside = np.flatnonzero(~(distance <= band))
    if not len(outside):
        return 0.0
    k = int(outside[-1])
    if k == len(x) - 1:
        return math.nan
    fraction = (distance[k] - band) / (distance[k] - distance[k + 1])
    return float(t[k] + fraction * (t[k + 1] - t[k]) - t[0])


def steady_state_error(
    t: Samples,
    y: Samples,
    target: float,
    direction: float,
    *,
    end_s: float | None = None,
    window_s: float = STEADY_WINDOW_S,
) -> float:
    """The signed mean shortfall (target − y)·sign(direction) over the final window
    [``end_s`` − ``window_s``, ``end_s``) of the hold, in degrees: positive when the limb
    stops short, as the paper's step error. ``end_s`` is the end of the hold (the step
    off); without it the window ends with, and includes, the last sample."""
    t = np.asarray(t, dtype=float)
    if not len(t):
        return math.nan
    end = t[-1] if end_s is None else end_s
    final = (t >= end - window_s) & ((t < end) if end_s is not None else (t <= end))
    return _mean((target - np.asarray(y, dtype=float)[final]) * np.sign(direction))


@dataclass(frozen=True)
class StepResponse:
    """One axis's response to a step, over the hold (step on to step off)."""

    rise_time_s: float
    overshoot_pct: float
    settling_time_s: float
    steady_state_error_deg: float


def step_response(frame: pd.DataFrame) -> dict[str, StepResponse] | None:
    """Per axis, the response to the recording's step over its hold (from the step on
    until it goes off, or the recording ends); None for a recording of another reference,
    or one that ended before the step came on. The step starts from the reference in force
    before it (zero for the built-in step)."""
    reference: Mapping[str, Any] = frame.attrs.get("trial", {}).get("reference", {})
    if reference.get("kind") != "step" or frame.empty:
        return None
    on_s, off_s = float(reference["on_s"]), float(reference["off_s"])
    time_s, *columns = _columns(
        frame, "time_s", "yaw_deg", "pitch_deg", "reference_yaw_deg", "reference_pitch_deg"
    )
    held = (time_s >= on_s) & (time_s < off_s)
    if held.sum() < 2:
        return None
    before = time_s < on_s
    found = {}
    for index, (axis, target) in enumerate(zip(AXES, reference["target_deg"], strict=True)):
        y, r = columns[index], columns[index + 2]
        initial = float(r[before][-1]) if before.any() else 0.0
        t, values = time_s[held], y[held]
        found[axis] = StepResponse(
            rise_time_s=rise_time(t, values, initial, float(target)),
            overshoot_pct=overshoot(values, initial, float(target)),
            settling_time_s=settling_time(t, values, initial, float(target)),
            steady_state_error_deg=steady_state_error(
                t, values, float(target), float(target) - initial, end_s=off_s
            ),
        )
    return found

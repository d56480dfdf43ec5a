"""Disturbance rejection: how a limb held at its setpoints answers a push or a load
(``daq report --metric disturbance``), as plain functions of a recording's DataFrame.

* A *hold* is a stretch of at least :data:`MIN_HOLD_S` over which the reference stays the
  same on both axes (a ``hold``, each of ``setpoints``, a step's on and off).
* Its *disturbance events* are the onsets of the loads the simulated limb was given
  (recorded with the trial), or, where nothing was recorded (the lab's logs, whose pushes
  were not logged), *detected*: the first of two or more samples in a row outside the band
  after the limb had been within it on both axes for :data:`SETTLED_S`. An event's window
  runs from its onset to the next event, the hold's end or the first stretch left out,
  whichever comes first.
* Per event and axis: the *peak deviation* (the largest |y − setpoint| in the window,
  signed), the *recovery time* (from the peak until the deviation enters the band for good
  within the window, linearly interpolated; 0 if it never left it; NaN if it was still out
  at the window's end: a first-order recovery e = P·exp(−t/τ) recovers in τ·ln(P/band)),
  and the mean |y − setpoint| over the window (what the ranking scores).
* Per hold and axis: the *residual* (mean |y − setpoint| over the last :data:`LAST_S` of
  the hold's scored samples) and the lab's own number (``grav_dist.m``): the signed mean of
  (y − setpoint) over the hold from :data:`SKIP_S` after it starts.

Samples in stretches *left out* — logging gaps and sensor freezes that ``daq import`` found
and recorded (:func:`find_left_out`) — count in none of these.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from daq.analysis.metrics import AXES, scored_samples

if TYPE_CHECKING:
    import pandas as pd

Samples = np.ndarray[Any, Any]

BAND_DEG = 5.0
"""Recovered means back within ±5° of the setpoint (the sensor's noise, 0.3–1.7°, and the
lab's hold ripple, about ±3°, stay inside it)."""
LAST_S = 3.0
"""The residual averages over the hold's last 3 s."""
SKIP_S = 5.0
"""The lab's mean starts 5 s after the setpoint changes: past the move to it."""
SETTLED_S = 1.0
"""Detecting a push: the limb must first have been within the band this long."""
MIN_HOLD_S = 2.0
"""A reference held for less is a move, not a hold."""
GAP_S = 1.0
"""Consecutive log rows further apart than this are a logging gap (the lab logged at 10 Hz)."""
FREEZE_S = 1.0
"""Both axes bit-identical for longer than this: the sensor froze (as ``daq model fit``)."""
FREEZE_GUARD_S = 1.0
"""Also left out before and after a freeze: the sensor's ramp to its fault value and back
(up to 0.9 s in ``disturbance-rejection.csv``, rows 771–778)."""


@dataclass(frozen=True)
class Span:
    """A stretch of a log left out of every metric."""

    kind: str
    """``gap`` or ``freeze``."""
    from_s: float
    to_s: float

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "from_s": self.from_s, "to_s": self.to_s}


def find_left_out(time_s: Samples, values: Samples) -> list[Span]:
    """The logging gaps and sensor freezes of a log (``values``: N × 2 degrees), in time
    order. A gap is the time between two rows more than :data:`GAP_S` apart; a freeze, a
    run of bit-identical rows lasting more than :data:`FREEZE_S` (across gaps too), widened
    by :data:`FREEZE_GUARD_S` each side."""
    spans = [
        Span("gap", float(a), float(b)) for a, b in itertools.pairwise(time_s) if b - a > GAP_S
    ]
    same = np.all(values[1:] == values[:-1], axis=1)
    start = 0
    for k in range(1, len(time_s) + 1):
        if k == len(time_s) or not same[k - 1]:
            if time_s[k - 1] - time_s[start] > FREEZE_S:
                spans.append(
                    Span(
                        "freeze",
                        float(time_s[start] - FREEZE_GUARD_S),
                        float(time_s[k - 1] + FREEZE_GUARD_S),
                    )
                )
            start = k
    return sorted(spans, key=lambda span: (span.from_s, span.kind))


def left_out_spans(frame: pd.DataFrame) -> list[Span]:
    """The stretches a recording says to leave out (an imported log's gaps and freezes;
    :func:`daq.metrics.scored_samples` leaves the same out of the tracking errors)."""
    found = frame.attrs.get("trial", {}).get("import", {}).get("left_out") or []
    return [Span(str(s["kind"]), float(s["from_s"]), float(s["to_s"])) for s in found]


def left_out_seconds(spans: Sequence[Span], start: float, end: float) -> float:
    """How much of [start, end) the spans cover (overlaps counted once)."""
    covered = 0.0
    reach = start
    for span in sorted(spans, key=lambda s: s.from_s):
        lo, hi = max(span.from_s, reach), min(span.to_s, end)
        if hi > lo:
            covered += hi - lo
            reach = hi
    return covered


@dataclass(frozen=True)
class Hold:
    number: int
    """From 1, in time order."""
    start_s: float
    end_s: float
    target: tuple[float, float]


def find_holds(time_s: Samples, reference: Samples, end_s: float) -> list[Hold]:
    """Stretches of one finite reference (N × 2) lasting at least :data:`MIN_HOLD_S`; each
    ends where the next reference starts (the last at ``end_s``)."""
    if not len(time_s):
        return []
    change = np.flatnonzero(np.any(reference[1:] != reference[:-1], axis=1)) + 1
    starts = np.concatenate([[0], change])
    ends = [*time_s[change], end_s]
    holds: list[Hold] = []
    for first, end in zip(starts, ends, strict=True):
        target = reference[first]
        if np.all(np.isfinite(target)) and end - time_s[first] >= MIN_HOLD_S:
            holds.append(
                Hold(len(holds) + 1, float(time_s[first]), float(end), (target[0], target[1]))
            )
    return holds


def recovery(t: Samples, deviation: Samples, band: float = BAND_DEG) -> tuple[float, float]:
    """(peak deviation, signed; seconds from the peak until |deviation| enters ±``band``
    for good, linearly interpolated; 0 if the peak is within it, NaN if the deviation is
    out of it at the end)."""
    size = np.abs(deviation)
    if not len(size) or not np.isfinite(size).any():
        return (math.nan, math.nan)
    k = int(np.nanargmax(size))
    peak = float(deviation[k])
    if size[k] <= band:
        return (peak, 0.0)
    outside = np.flatnonzero(~(size[k:] <= band)) + k
    last = int(outside[-1])
    if last == len(size) - 1:
        return (peak, math.nan)
    fraction = (size[last] - band) / (size[last] - size[last + 1])
    return (peak, float(t[last] + fraction * (t[last + 1] - t[last]) - t[k]))


def detect_onsets(
    t: Samples, deviation: Samples, band: float = BAND_DEG, settled_s: float = SETTLED_S
) -> list[float]:
    """Onsets of unrecorded disturbances in a hold (``deviation``: N × 2, live samples): the
    first sample outside the band once both axes have been within it for ``settled_s``."""
    onsets: list[float] = []
    inside_since: float | None = None
    armed = False
    first_out: float | None = None
    for time, within in zip(t, np.all(np.abs(deviation) <= band, axis=1), strict=True):
        if within:
            inside_since = time if inside_since is None else inside_since
            armed = armed or time - inside_since >= settled_s
            first_out = None
        elif first_out is None:
            first_out = float(time)  # one sample out may be the sensor's noise: wait for two
        elif armed:
            onsets.append(first_out)
            armed, inside_since = False, None
    return onsets


def recorded_onsets(frame: pd.DataFrame) -> list[float] | None:
    """Onsets of the loads a simulated trial was given; None if it recorded no disturbance."""
    described = frame.attrs.get("trial", {}).get("driver", {}).get("disturbance")
    if not described:
        return None
    return sorted(float(load["at_s"]) for load in described.get("loads", []))


@dataclass(frozen=True)
class Settings:
    band_deg: float = BAND_DEG
    last_s: float = LAST_S
    skip_s: float = SKIP_S


def disturbance_rows(frame: pd.DataFrame, settings: Settings = Settings()) -> list[dict[str, Any]]:
    """One row per hold, disturbance event and axis (a hold without events: one per axis,
    its event columns empty)."""
    attrs = frame.attrs
    frame.attrs = {}  # pandas would deep-copy them into every column taken
    try:
        t = frame["time_s"].to_numpy()
        y = frame[["yaw_deg", "pitch_deg"]].to_numpy()
        r = frame[["reference_yaw_deg", "reference_pitch_deg"]].to_numpy()
    finally:
        frame.attrs = attrs
    spans = left_out_spans(frame)
    scored = scored_samples(frame)
    live = np.ones(len(t), dtype=bool) if scored is None else scored
    rate = frame.attrs.get("trial", {}).get("spec", {}).get("rate_hz") or math.nan
    end = float(t[-1]) + (1.0 / rate if rate and math.isfinite(rate) else 0.0) if len(t) else 0.0
    recorded = recorded_onsets(frame)
    rows = []
    for hold in find_holds(t, r, end):
        rows += _hold_rows(hold, t, y - r, live, spans, recorded, settings)
    return rows


def _hold_rows(
    hold: Hold,
    t: Samples,
    deviation: Samples,
    live: Samples,
    spans: Sequence[Span],
    recorded: list[float] | None,
    settings: Settings,
) -> list[dict[str, Any]]:
    inside = (t >= hold.start_s) & (t < hold.end_s) & live
    th, dh = t[inside], deviation[inside]
    if recorded is None:
        onsets, source = detect_onsets(th, dh, settings.band_deg), "detected"
    else:
        onsets = [at for at in recorded if hold.start_s <= at < hold.end_s]
        source = "recorded"
    # The last seconds of what was scored: a hold may end in a gap.
    last = th >= (th[-1] if len(th) else hold.end_s) - settings.last_s
    lab = th >= hold.start_s + settings.skip_s
    common = {
        "hold": hold.number,
        "hold_from_s": hold.start_s,
        "hold_to_s": hold.end_s,
        "left_out_s": left_out_seconds(spans, hold.start_s, hold.end_s),
        "scored_samples": len(th),
    }
    rows = []
    for axis_index, axis in enumerate(AXES):
        e = dh[:, axis_index]
        per_axis = common | {
            "axis": axis,
            "setpoint_deg": hold.target[axis_index],
            "residual_deg": _mean(np.abs(e[last])),
            "lab_mean_deg": _mean(e[lab]),
        }
        if not onsets:
            rows.append(per_axis | _no_event())
        for k, onset in enumerate(onsets):
            stop = min(
                [hold.end_s, *onsets[k + 1 :], *(s.from_s for s in spans if s.from_s > onset)]
            )
            window = (th >= onset) & (th < stop)
            peak, recovered = recovery(th[window], e[window], settings.band_deg)
            rows.append(
                per_axis
                | {
                    "event": k + 1,
                    "source": source,
                    "event_s": onset,
                    "window_s": stop - onset,
                    "peak_deg": peak,
                    "recovery_s": recovered,
                    "event_mae_deg": _mean(np.abs(e[window])),
                    "event_samples": int(window.sum()),
                }
            )
    return rows


def _no_event() -> dict[str, Any]:
    return {
        "event": None,
        "source": None,
        "event_s": math.nan,
        "window_s": math.nan,
        "peak_deg": math.nan,
        "recovery_s": math.nan,
        "event_mae_deg": math.nan,
        "event_samples": 0,
    }


def _mean(values: Samples) -> float:
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if len(finite) else math.nan


REJECTION_FIELDS = ("peak_deg", "recovery_s", "recovered_share", "residual_deg", "lab_mean_deg")
"""Per axis, what a recording adds to the comparison (means over its events and holds)."""


def rejection_summary(frame: pd.DataFrame, settings: Settings = Settings()) -> dict[str, float]:
    """A recording's rejection in a few numbers for ``daq report --compare``: per axis the
    mean |peak| over its events, the mean recovery time of those that recovered within
    their window and the share that did, the mean residual and lab mean over its holds;
    ``rejection_deg``, the mean |y − setpoint| over every event window, both axes (what the
    ranking scores); and ``events``. All NaN for a recording without disturbance events."""
    rows = disturbance_rows(frame, settings)
    found: dict[str, float] = {}
    events = [row for row in rows if row["event"] is not None]
    for axis in AXES:
        mine = [row for row in events if row["axis"] == axis]
        holds = {row["hold"]: row for row in rows if row["axis"] == axis}
        peaks = [abs(row["peak_deg"]) for row in mine]
        recoveries = np.array([row["recovery_s"] for row in mine], dtype=float)
        found[f"{axis}_peak_deg"] = float(np.mean(peaks)) if peaks else math.nan
        found[f"{axis}_recovery_s"] = _mean(recoveries)
        found[f"{axis}_recovered_share"] = (
            float(np.isfinite(recoveries).mean()) if len(recoveries) else math.nan
        )
        found[f"{axis}_residual_deg"] = _mean(np.array([h["residual_deg"] for h in holds.values()]))
        found[f"{axis}_lab_mean_deg"] = _mean(np.array([h["lab_mean_deg"] for h in holds.values()]))
    weights = np.array([row["event_samples"] for row in events], dtype=float)
    errors = np.array([row["event_mae_deg"] for row in events])
    ok = np.isfinite(errors) & (weights > 0)
    found["rejection_deg"] = (
        float((errors[ok] * weights[ok]).sum() / weights[ok].sum()) if ok.any() else math.nan
    )
    found["events"] = float(len(events) // len(AXES))
    return found


def describe_settings(settings: Mapping[str, Any] | Settings) -> str:
    """How the numbers were taken, in one line (for the report and the docs)."""
    s = settings if isinstance(settings, Settings) else Settings(**settings)
    return (
        f"band ±{s.band_deg:g}°; residual: mean |y − setpoint| over the hold's last "
        f"{s.last_s:g} s; lab mean: mean (y − setpoint) from {s.skip_s:g} s into the hold; "
        "recovery: from the peak back into the band for good"
    )

"""Controllers ranked per reference over repeated trials (``daq report --compare``).

A recording is one repetition of a *group*: the settings it recorded — its reference as
described in the recording (kind and every parameter, defaults resolved), the controller,
its gains and every other setting of the trial — except the two that only repeat a trial:
``seed`` (sensor noise, link jitter) and ``plant_sample`` (which plausible limb). Labels
and file names play no part. Only trials that completed (exit status ``success``) count.

Per group, over its repetitions, the mean and the *sample standard deviation* (n − 1; none
for a single repetition) of

* mean |r − y| per axis over the whole trial: the paper's Table 1 measure, for every
  reference, so that steps and trajectories are ranked by the same thing;
* the share of saturated ticks;
* for steps, the paper's signed step error (:func:`daq.analysis.metrics.step_error`) and the step
  response (:func:`daq.analysis.metrics.step_response`: rise time, overshoot, settling time,
  steady-state error).

A mean is undefined (NaN) if any repetition's value is: a step that never reached 90 % or
never settled in one of its repetitions has no mean rise or settling time.

Within each reference the groups are ranked by the *score*: the mean of the yaw and pitch
mean |r − y|, lowest first; for trials with disturbance events (:mod:`daq.rejection`), their
rejection instead: the mean |r − y| over the events' windows, both axes.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from daq.analysis.metrics import AXES, StepResponse, step_response, tracking_error, trial_errors
from daq.analysis.rejection import REJECTION_FIELDS, rejection_summary

if TYPE_CHECKING:
    import pandas as pd

RANKED_BY = "mean of yaw and pitch mean |r - y| over the whole trial, lowest first"
REJECTION_RANKED_BY = (
    "groups with disturbance events by their rejection instead: mean |r - y| over the "
    "events' windows, both axes, lowest first"
)
SPREAD = "sample standard deviation over the repetitions (n - 1)"

REPETITION_SETTINGS = ("seed", "label")
"""Trial settings that make a recording a repetition of its group, not a group of its own
(``plant_sample``, among the driver's options, is the other)."""

REFERENCE_SETTINGS = (
    "reference",
    "amplitude_deg",
    "period_s",
    "step_on_s",
    "step_off_s",
    "step_window_start_s",
    "hold_deg",
    "setpoints",
)
"""Trial settings that the recorded reference description holds resolved (a step given
no amplitude and one given 30° are the same step)."""

STEP_FIELDS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_deg")
"""The :class:`~daq.analysis.metrics.StepResponse` fields, per axis."""

METRICS: tuple[str, ...] = (
    *(f"{axis}_mae_deg" for axis in AXES),
    "saturation_share",
    *(f"{axis}_step_error_deg" for axis in AXES),
    *(f"{axis}_{name}" for name in STEP_FIELDS for axis in AXES),
    "rejection_deg",
    *(f"{axis}_{name}" for name in REJECTION_FIELDS for axis in AXES),
)
"""Every per-recording number a group's mean and spread are taken of."""


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def group_settings(frame: pd.DataFrame) -> dict[str, Any]:
    """The recorded settings that define a recording's group (see the module's docstring)."""
    trial: Mapping[str, Any] = frame.attrs.get("trial", {})
    spec = {
        key: value
        for key, value in trial.get("spec", {}).items()
        if key not in REPETITION_SETTINGS and key not in REFERENCE_SETTINGS
    }
    options = spec.get("driver_options")
    if isinstance(options, Mapping):
        # An option left unset is recorded as null by daq run and left out by a schedule.
        spec["driver_options"] = {
            k: v for k, v in options.items() if k != "plant_sample" and v is not None
        }
    return {"reference": dict(trial.get("reference", {})), "spec": spec}


def comparison_fields(frame: pd.DataFrame) -> dict[str, Any]:
    """What a recording adds to its report row for the comparison: its group, how it
    repeats it, and the numbers the group's statistics are taken of."""
    settings = group_settings(frame)
    spec: Mapping[str, Any] = frame.attrs.get("trial", {}).get("spec", {})
    options = spec.get("driver_options") or {}
    fields: dict[str, Any] = {
        "group": _canonical(settings),
        "reference_key": _canonical(settings["reference"]),
        "reference_label": reference_label(settings["reference"]),
        "settings": settings["spec"],
        "seed": spec.get("seed"),
        "plant_sample": options.get("plant_sample") if isinstance(options, Mapping) else None,
    }
    yaw, pitch = tracking_error(frame)
    fields |= {"yaw_mae_deg": yaw, "pitch_mae_deg": pitch}
    kind, *step_errors = trial_errors(frame)
    response = step_response(frame)
    for axis, error in zip(AXES, step_errors, strict=True):
        fields[f"{axis}_step_error_deg"] = error if kind == "step" else math.nan
        found: StepResponse | None = response[axis] if response else None
        for name in STEP_FIELDS:
            fields[f"{axis}_{name}"] = getattr(found, name) if found else math.nan
    return fields | _rejection(frame)


def _rejection(frame: pd.DataFrame) -> dict[str, float]:
    """Disturbance rejection (:func:`daq.rejection.rejection_summary`) of a disturbed trial
    or a hold; NaN for the others (their tables stay as they were)."""
    trial: Mapping[str, Any] = frame.attrs.get("trial", {})
    disturbed = bool(trial.get("driver", {}).get("disturbance"))
    if disturbed or trial.get("reference", {}).get("kind") in ("hold", "setpoints"):
        found = rejection_summary(frame)
        return {key: found[key] for key in METRICS if key in found}
    names = ["rejection_deg", *(f"{a}_{n}" for n in REJECTION_FIELDS for a in AXES)]
    return dict.fromkeys(names, math.nan)


@dataclass(frozen=True)
class Comparison:
    """The ranking (one row per group, references in turn) and what was left out of it."""

    table: pd.DataFrame
    left_out: list[str] = field(default_factory=list)
    """Recordings of trials that did not complete, with their exit status."""


def rank(rows: pd.DataFrame) -> Comparison:
    """Groups of ``rows`` (report rows with :func:`comparison_fields`) ranked per reference.

    Columns: ``reference`` (its label), ``reference_settings``, ``rank`` (1 = best),
    ``controller``, ``gains`` (what tells the groups of one reference apart, beyond the
    controller), ``repetitions``, ``seeds``, ``recordings``, ``score_deg``, and for each of
    :data:`METRICS` its ``_mean`` and ``_std``.
    """
    import pandas as pd

    if rows.empty:
        return Comparison(pd.DataFrame())
    completed = rows["exit_status"] == "success"
    left_out = [
        f"{record}: {status}"
        for record, status in zip(
            rows.loc[~completed, "recording"], rows.loc[~completed, "exit_status"], strict=True
        )
    ]
    ok = rows[completed]
    groups = []
    for group_key, members in ok.groupby("group", sort=False):
        first = members.iloc[0]
        row: dict[str, Any] = {
            "reference": first["reference_label"],
            "reference_key": first["reference_key"],
            "reference_settings": json.loads(first["reference_key"]),
            "controller": first["controller"],
            "settings": first["settings"],
            "group": group_key,
            "repetitions": len(members),
            "seeds": sorted(int(s) for s in members["seed"].dropna()),
            "recordings": sorted(str(r) for r in members["recording"]),
        }
        for metric in METRICS:
            values = members[metric].astype(float)
            row[f"{metric}_mean"] = float(values.mean(skipna=False))
            row[f"{metric}_std"] = float(values.std(ddof=1, skipna=False))
        rejection = row["rejection_deg_mean"]
        row["score_deg"] = (
            rejection
            if math.isfinite(rejection)
            else (row["yaw_mae_deg_mean"] + row["pitch_mae_deg_mean"]) / 2
        )
        groups.append(row)
    if not groups:
        return Comparison(pd.DataFrame(), left_out)
    table = pd.DataFrame(groups)
    table["gains"] = _gains_labels(table)
    table = table.sort_values(
        ["reference", "reference_key", "score_deg", "controller", "gains"],
        kind="stable",
        na_position="last",
    )
    table["rank"] = table.groupby("reference_key", sort=False).cumcount() + 1
    ordered = [
        "reference",
        "rank",
        "controller",
        "gains",
        "repetitions",
        "score_deg",
        *(f"{metric}_{stat}" for metric in METRICS for stat in ("mean", "std")),
        "seeds",
        "recordings",
        "reference_settings",
        "settings",
        "reference_key",
        "group",
    ]
    return Comparison(table.loc[:, ordered].reset_index(drop=True), left_out)


def no_completed_trials(comparison: Comparison) -> str:
    """Why an empty ranking is empty, in one line naming the first trial left out."""
    count = len(comparison.left_out)
    first = comparison.left_out[0] if count else "none"
    more = f" and {count - 1} more" if count > 1 else ""
    return (
        f"nothing to rank: none of the {count} recordings is of a trial that completed "
        f"({first}{more})"
    )


def _gains_labels(table: pd.DataFrame) -> list[str]:
    """Per group: its gains, and any other setting that differs between the groups of its
    reference (so two rows never look the same)."""
    labels = []
    for _, row in table.iterrows():
        settings: Mapping[str, Any] = row["settings"]
        same_reference = table[table["reference_key"] == row["reference_key"]]
        varying = sorted(
            key
            for key in settings
            if key not in ("controller", "kp", "ki", "pi_form")
            and len({_canonical(s.get(key)) for s in same_reference["settings"]}) > 1
        )
        if settings.get("controller") == "open-loop":
            parts = ["none"]  # u = N(G⁻¹·r): its K_P and K_I are recorded, never used
        else:
            parts = [f"K_P {_g(settings.get('kp'))}, K_I {_g(settings.get('ki'))}"]
            if settings.get("pi_form") == "parallel":
                parts.append("parallel")
        parts += [f"{key}={_short(settings.get(key))}" for key in varying]
        labels.append(", ".join(parts))
    return labels


def reference_label(reference: Mapping[str, Any], kind: str = "?") -> str:
    """A reference in a few words: ``step to 30° 1–11 s``, ``paper 90° 15 s``."""
    kind = str(reference.get("kind", kind))
    parts = [kind]
    if kind == "step":
        target = reference.get("target_deg")
        if target and _g(target[0]) == _g(target[1]):
            parts.append(f"to {_g(target[0])}°")
        elif target:
            parts.append(f"to ({_g(target[0])}°, {_g(target[1])}°)")
        on, off = reference.get("on_s"), reference.get("off_s")
        if on is not None and off is not None:
            parts.append(f"{_g(on)}–{_g(off)} s")
    elif kind == "hold":
        target = reference.get("target_deg") or ["?", "?"]
        parts.append(f"at ({_g(target[0])}°, {_g(target[1])}°)")
    elif kind == "setpoints":
        rows = reference.get("setpoints") or []
        parts.append(" → ".join(f"({_g(r[1])}°, {_g(r[2])}°)@{_g(r[0])}s" for r in rows))
    elif kind == "csv":
        parts = [str(reference.get("source", "command file"))]
        if reference.get("period_s"):
            parts.append(f"{_g(reference['period_s'])} s")
    else:
        if reference.get("amplitude_deg") is not None:
            parts.append(f"{_g(reference['amplitude_deg'])}°")
        if reference.get("period_s") is not None:
            parts.append(f"{_g(reference['period_s'])} s")
    return " ".join(parts)


def _g(value: Any) -> str:
    try:
        return f"{float(value):g}"
    except (TypeError, ValueError):
        return "?"


def _short(value: Any) -> str:
    return _g(value) if isinstance(value, int | float) else str(value)

"""Strict scoring of a prediction on an open-loop run: where a run's rest offset comes from
(:data:`OFFSET_RULES`), how it relaxes, and the RMS errors on the samples that are scored."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from daq.core.errors import ConfigError
from daq.model.runs import Array, Mask, Run
from daq.sim.params import LimbParams

FIT_DT_S = 0.02
"""Simulation step of the fit and the check; results change < 0.1° at half of it."""


# -- errors -------------------------------------------------------------------------------
OFFSET_RULES = {
    "rest": "each run's rest offset is the mean of its samples logged before its first "
    "non-zero command (its first sample if there are none); those samples are not scored",
    "first": "each run's rest offset is its first sample, which is not scored",
}
"""Honest scoring: the offset comes from samples that are not scored, nothing else is
estimated from the scored outputs."""


def offset_rule(rule: str, relax_per_s: float = 0.0) -> str:
    """The words for how a run's rest offset is placed: ``rule`` (OFFSET_RULES), and how
    it relaxes (``bend.offset_relax_per_s``; 0 holds it for the whole run)."""
    if relax_per_s == 0.0:
        return OFFSET_RULES[rule]
    return (
        f"{OFFSET_RULES[rule]}; the offset relaxes towards 0 as exp(-{relax_per_s:.4g}/s x "
        "the time since that sample)"
    )


def first_command_time(run: Run) -> float:
    """When the run's first non-zero command was sent (inf if it never commands anything)."""
    moving = np.flatnonzero(np.any(run.commands != 0.0, axis=1))
    return float(run.command_times[moving[0]]) if moving.size else math.inf


def rest_samples(run: Run, rule: str = "rest") -> Mask:
    """The samples a run's rest offset is taken from, under ``rule`` (see OFFSET_RULES)."""
    if rule not in OFFSET_RULES:
        raise ConfigError(f"unknown offset {rule!r}; choose one of: {', '.join(OFFSET_RULES)}")
    rest = np.zeros(len(run.output_times), dtype=bool)
    if rule == "rest":
        rest = run.valid & (run.output_times < first_command_time(run))
    if not rest.any():
        valid = np.flatnonzero(run.valid)
        rest[valid[0] if valid.size else 0] = True
    return rest


@dataclass(frozen=True)
class Scored:
    """A prediction placed on a run's logged outputs by the offset rule, and what is scored."""

    predicted: Array
    """(M, 2) simulated angles at every log time, with the run's rest offset added."""
    offset: Array
    rule: str
    scored: Mask
    """Samples scored: not stalled and not used for the offset."""
    dropped: dict[str, int]

    def residual(self, run: Run) -> Array:
        out: Array = self.predicted[self.scored] - run.outputs[self.scored]
        return out


def relaxation(run: Run, rest: Mask, relax_per_s: float) -> Array:
    """How much of the rest offset is left at each log time: 1 throughout when
    ``relax_per_s`` is 0 (held), else exp(-relax_per_s x the time since the last rest sample)."""
    if relax_per_s == 0.0:
        return np.ones(len(run.output_times))
    since = np.maximum(run.output_times - run.output_times[rest].max(), 0.0)
    out: Array = np.exp(-relax_per_s * since)
    return out


def place(predicted: Array, run: Run, rule: str = "rest", relax_per_s: float = 0.0) -> Scored:
    """``predicted`` (from rest, no offset) shifted by the run's rest offset under ``rule``,
    the offset relaxing towards 0 at ``relax_per_s`` (``bend.offset_relax_per_s``; 0 holds
    it for the whole run)."""
    rest = rest_samples(run, rule)
    offset = np.mean(run.outputs[rest] - predicted[rest], axis=0)
    scored = run.valid & ~rest
    dropped = {
        "stalled": int((~run.valid).sum()),
        "rest": int((rest & run.valid).sum()),
    }
    left = relaxation(run, rest, relax_per_s)
    return Scored(predicted + offset * left[:, None], offset, rule, scored, dropped)


def residuals(predicted: Array, run: Run, offset: str = "mean", relax_per_s: float = 0.0) -> Array:
    """Valid-sample residuals after a per-run offset. ``mean`` estimates it as the mean
    residual — for training only, never for scoring; ``rest`` and ``first`` are the
    honest rules of :data:`OFFSET_RULES`, the offset relaxing at ``relax_per_s``."""
    if offset == "mean":
        error = predicted[run.valid] - run.outputs[run.valid]
        out: Array = error - error.mean(axis=0)
        return out
    return place(predicted, run, offset, relax_per_s).residual(run)


def rms(values: Array) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values.size else math.nan


@dataclass(frozen=True)
class Score:
    rms_yaw_deg: float
    rms_pitch_deg: float
    samples: int
    """Samples scored."""
    rows: int = 0
    """Rows in the output log."""
    dropped: dict[str, int] = field(default_factory=dict)
    """Rows not scored, by reason."""

    @property
    def rms_deg(self) -> float:
        return math.sqrt((self.rms_yaw_deg**2 + self.rms_pitch_deg**2) / 2)

    def to_dict(self) -> dict[str, Any]:
        return {
            "rms_yaw_deg": round(self.rms_yaw_deg, 3),
            "rms_pitch_deg": round(self.rms_pitch_deg, 3),
            "rows": self.rows,
            "samples": self.samples,
            "dropped": dict(self.dropped),
        }


def score(residual: Array, rows: int = 0, dropped: dict[str, int] | None = None) -> Score:
    return Score(rms(residual[:, 0]), rms(residual[:, 1]), len(residual), rows, dropped or {})


def score_prediction(
    predicted: Array, run: Run, rule: str = "rest", relax_per_s: float = 0.0
) -> Score:
    """The strict score of a prediction from rest: offset by ``rule``, nothing else fitted."""
    placed = place(predicted, run, rule, relax_per_s)
    return score(placed.residual(run), len(run.output_times), placed.dropped)


def pooled(scores: Sequence[Score]) -> Score:
    n = sum(s.samples for s in scores)
    yaw = math.sqrt(sum(s.rms_yaw_deg**2 * s.samples for s in scores) / n)
    pitch = math.sqrt(sum(s.rms_pitch_deg**2 * s.samples for s in scores) / n)
    dropped: dict[str, int] = {}
    for s in scores:
        for reason, count in s.dropped.items():
            dropped[reason] = dropped.get(reason, 0) + count
    return Score(yaw, pitch, n, sum(s.rows for s in scores), dropped)


def simulate_run(params: LimbParams, run: Run) -> Array:
    """:func:`daq.sim.model.simulate` on the run's commands at its output times (the
    coils' fractions kept between calls that change only the bend: :mod:`daq.model.staged`)."""
    from daq.model import staged

    return staged.simulate(params, run, FIT_DT_S)


def check(params: LimbParams, run: Run, offset: str = "rest") -> Score:
    """The model's open-loop error on one run, scored strictly (see OFFSET_RULES), the
    offset relaxing as the plant's ``bend.offset_relax_per_s`` says."""
    return score_prediction(simulate_run(params, run), run, offset, params.bend.offset_relax_per_s)


def hold_first(run: Run) -> Array:
    """The do-nothing baseline: the limb stays at rest (the offset rule places it there)."""
    return np.zeros_like(run.outputs)


def write_angles(path: Path, times: Array, angles: Array) -> None:
    """``time_s,yaw_deg,pitch_deg`` at every time, written whole or not at all."""
    from daq.core.files import write_text_whole

    rows = (
        f"{t:.6f},{yaw:.6f},{pitch:.6f}\n" for t, (yaw, pitch) in zip(times, angles, strict=True)
    )
    write_text_whole(path, "time_s,yaw_deg,pitch_deg\n" + "".join(rows))

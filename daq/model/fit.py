"""Calibrating the simulated limb on open-loop logs (``daq model fit`` / ``daq model check``).

A run is commands held from their times (``time_s,u1,u2``) and the bend the host logged
(``time_s,yaw_deg,pitch_deg``): the lab's babble CSV pairs, or our own MCAP recordings.

Conventions, the same for the model and the first-order baseline:

* Stalled sensor segments — both outputs exactly constant for more than 1 s — are left out,
  with the ``STALL_RAMP_S`` before them: the real sensor ramps to its fault value first.
* The limb's rest angle at the start of a log is unknown (it drifts by 5-35° between runs).
  Scoring is strict: the offset is the mean of the samples logged before the run's first
  non-zero command (its first sample if none), and those samples are not scored
  (:data:`OFFSET_RULES`). The offset relaxes towards 0 as exp(-t x the plant's
  ``bend.offset_relax_per_s``), fitted last and alone on the training runs
  (:func:`fit_offset_relax`; 0 holds it). Only the fit's training objective estimates a
  per-run offset (the mean residual) on the runs it trains on. Everything else is
  simulated open loop from rest on the logged commands.
* Runs whose outputs line up with their inputs only under a stretched time axis (babble
  set 7, FACTS) are flagged as misaligned and left out of the fit unless asked.

The fit is bounded least squares (scipy) from two fixed physical starting points; the
bounds are physical (e.g. passive cooling 1-6 s), not tuned to the result.

What the fit stands on has its own modules, each name re-exported here: :mod:`daq.model.runs`
(reading runs), :mod:`daq.model.scoring` (the offset rules and the strict scores) and
:mod:`daq.model.baseline` (the first-order baseline and the alignment check).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from daq.core.errors import ConfigError
from daq.model.baseline import ALIGNMENT_MIN_SAMPLES as ALIGNMENT_MIN_SAMPLES
from daq.model.baseline import BASELINE_DELAYS as BASELINE_DELAYS
from daq.model.baseline import BASELINE_TAUS as BASELINE_TAUS
from daq.model.baseline import MISALIGNED_GAIN as MISALIGNED_GAIN
from daq.model.baseline import TIME_SCALES as TIME_SCALES
from daq.model.baseline import Baseline as Baseline
from daq.model.baseline import check_baseline as check_baseline
from daq.model.baseline import fit_baseline as fit_baseline
from daq.model.baseline import fit_baseline_quick as fit_baseline_quick
from daq.model.baseline import time_scale as time_scale
from daq.model.runs import STALL_RAMP_S as STALL_RAMP_S
from daq.model.runs import STALL_S as STALL_S
from daq.model.runs import Array as Array
from daq.model.runs import Mask as Mask
from daq.model.runs import Run as Run
from daq.model.runs import load_csv_pair as load_csv_pair
from daq.model.runs import load_recording as load_recording
from daq.model.runs import pair_files as pair_files
from daq.model.runs import valid_samples as valid_samples
from daq.model.scoring import FIT_DT_S as FIT_DT_S
from daq.model.scoring import OFFSET_RULES as OFFSET_RULES
from daq.model.scoring import Score as Score
from daq.model.scoring import Scored as Scored
from daq.model.scoring import check as check
from daq.model.scoring import first_command_time as first_command_time
from daq.model.scoring import hold_first as hold_first
from daq.model.scoring import offset_rule as offset_rule
from daq.model.scoring import place as place
from daq.model.scoring import pooled as pooled
from daq.model.scoring import relaxation as relaxation
from daq.model.scoring import residuals as residuals
from daq.model.scoring import rest_samples as rest_samples
from daq.model.scoring import rms as rms
from daq.model.scoring import score as score
from daq.model.scoring import score_prediction as score_prediction
from daq.model.scoring import simulate_run as simulate_run
from daq.model.scoring import write_angles as write_angles
from daq.sim.params import LimbParams, with_overrides


# -- the model fit ------------------------------------------------------------------------
@dataclass(frozen=True)
class Free:
    group: str
    name: str
    index: int | None
    low: float
    high: float
    starts: tuple[float, float]
    """The two starting points: a narrow-hysteresis coil and a slow, wide-hysteresis one."""

    @property
    def dotted(self) -> str:
        """``group.name``, with ``[index]`` for a list entry."""
        return f"{self.group}.{self.name}" + ("" if self.index is None else f"[{self.index}]")


FREE: tuple[Free, ...] = (
    Free("link", "command_delay_s", None, 0.0, 0.6, (0.13, 0.13)),
    Free("actuators", "heating_time_s", None, 0.05, 20.0, (0.5, 1.0)),
    Free("actuators", "cooling_time_s", None, 1.0, 6.0, (3.0, 4.0)),
    Free("actuators", "supply_share", None, 0.0, 5.0, (0.5, 1.0)),
    *(Free("actuators", "strength", i, 0.2, 3.0, (1.0, 1.0)) for i in range(4)),
    Free("transformation", "austenite_start", None, 0.05, 0.99, (0.5, 0.6)),
    Free("transformation", "martensite_start", None, 0.3, 0.95, (0.4, 0.3)),
    Free("transformation", "martensite_finish", None, -0.3, 0.9, (0.1, 0.05)),
    Free("bend", "gain_deg", 0, -400.0, 400.0, (40.0, 100.0)),
    Free("bend", "gain_deg", 1, -400.0, 400.0, (60.0, 150.0)),
    Free("bend", "stiffening", None, 0.0, 5.0, (0.5, 2.0)),
    Free("bend", "lag_s", None, 0.02, 2.0, (0.15, 0.15)),
)
CREEP: tuple[Free, ...] = (
    Free("bend", "creep_gain", None, 0.0, 20.0, (0.5, 2.0)),
    Free("bend", "creep_time_s", None, 1.0, 60.0, (10.0, 20.0)),
)
"""The slow creep, fitted when the model structure includes it."""
THERMAL_TIME_SCALE: tuple[Free, ...] = (
    Free("actuators", "thermal_time_scale", None, 0.05, 2.0, (1.0, 1.0)),
)
"""How much quicker the closed-loop logs' limb heats and cools than the babble runs' (the
babble alone cannot tell it): fitted in the joint fit only, from 1."""
JOINT: tuple[Free, ...] = FREE + CREEP + THERMAL_TIME_SCALE
"""What the joint fit on open-loop runs and closed-loop logs frees by default."""
ANTAGONIST_COOLING: tuple[Free, ...] = (
    Free("actuators", "antagonist_cooling", None, 0.0, 10.0, (0.5, 0.5)),
)
"""Faster heat loss while the antagonist contracts: tried and validated held out
(benchmarks/README.md, *Simulated limb fidelity*), not part of the shipped structure."""
OFFSET_RELAX: tuple[Free, ...] = (Free("bend", "offset_relax_per_s", None, 0.0, 1.0, (0.02, 0.02)),)
"""The run's rest offset relaxing towards 0 (1/tau). The shipped fits fit it last and alone
(:func:`fit_offset_relax`, on the final plant, strict offset). Fitting it with the others
needs a strict training offset (``fit_model(..., offset="rest")``), as a mean offset absorbs
it: tried and validated held out (benchmarks/README.md), not the shipped procedure."""
SCALE_BOUNDS = (0.01, 100.0)
"""Search range of the lab loop's controller-model scale (x the limb's identified gain)."""


def to_params(
    vector: Sequence[float] | Array, base: LimbParams, free_set: Sequence[Free] = FREE
) -> LimbParams:
    groups: dict[str, dict[str, Any]] = {}
    for free, value in zip(free_set, vector, strict=True):
        values = groups.setdefault(free.group, {})
        if free.index is None:
            values[free.name] = float(value)
        else:
            current = list(values.get(free.name, getattr(getattr(base, free.group), free.name)))
            current[free.index] = float(value)
            values[free.name] = tuple(current)
    if "transformation" in groups:
        tr = {
            "martensite_start": base.transformation.martensite_start,
            "martensite_finish": base.transformation.martensite_finish,
            **groups["transformation"],
        }
        # Keep the branches ordered (finish < start) however the optimiser probes.
        groups["transformation"]["martensite_finish"] = min(
            tr["martensite_finish"], tr["martensite_start"] - 1e-3
        )
    return with_overrides(base, **groups)


def normalised(params: LimbParams) -> LimbParams:
    """The same model with the coil strengths scaled to mean 1 (the bend gains take the scale)."""
    strength = np.array(params.actuators.strength)
    mean = float(strength.mean())
    return with_overrides(
        params,
        actuators={"strength": tuple(float(s) for s in strength / mean)},
        bend={"gain_deg": tuple(float(g) * mean for g in params.bend.gain_deg)},
    )


@dataclass
class FitResult:
    params: LimbParams
    cost: float
    evaluations: int


def fit_model(
    runs: Sequence[Run],
    base: LimbParams | None = None,
    *,
    free_set: Sequence[Free] = FREE,
    offset: str = "mean",
    max_nfev: int = 200,
) -> FitResult:
    """Least-squares fit of the model's free parameters to ``runs``; ``offset`` is the
    per-run offset of the training objective (``mean``, or a strict rule)."""
    from scipy.optimize import least_squares

    base = base or LimbParams()

    def objective(vector: Array) -> Array:
        params = to_params(vector, base, free_set)
        relax = params.bend.offset_relax_per_s
        return np.concatenate(
            [residuals(simulate_run(params, r), r, offset, relax).ravel() for r in runs]
        )

    low = np.array([f.low for f in free_set])
    high = np.array([f.high for f in free_set])
    best = None
    evaluations = 0
    for start in range(2):
        x0 = np.array([f.starts[start] for f in free_set])
        # Scaled by the bounds: the Jacobian's own scaling stalls in shallow valleys here.
        result = least_squares(
            objective, x0, bounds=(low, high), x_scale=(high - low) / 20, max_nfev=max_nfev
        )
        evaluations += int(result.nfev)
        if best is None or result.cost < best.cost:
            best = result
    assert best is not None
    params = normalised(to_params(best.x, base, free_set))
    return FitResult(params, float(best.cost), evaluations)


def fit_offset_relax(params: LimbParams, runs: Sequence[Run], rule: str = "rest") -> LimbParams:
    """``params`` with ``bend.offset_relax_per_s`` fitted alone to ``runs`` under the strict
    offset ``rule`` (everything else held: the runs are simulated once)."""
    from scipy.optimize import least_squares

    (free,) = OFFSET_RELAX
    predicted = [simulate_run(params, r) for r in runs]

    def objective(vector: Array) -> Array:
        return np.concatenate(
            [
                residuals(p, r, rule, float(vector[0])).ravel()
                for p, r in zip(predicted, runs, strict=True)
            ]
        )

    result = least_squares(
        objective,
        [free.starts[0]],
        bounds=([free.low], [free.high]),
        x_scale=(free.high - free.low) / 20,
    )
    relax = float(result.x[0])
    if np.sum(objective(np.array([0.0])) ** 2) <= 2 * result.cost:
        relax = 0.0  # holding the offset explains the runs as well
    return with_overrides(params, bend={"offset_relax_per_s": relax})


# -- the whole procedure ------------------------------------------------------------------
@dataclass
class RunReport:
    name: str
    samples: int
    time_scale: float
    used: bool
    model: Score
    baseline: Score
    loo_model: Score | None = None
    loo_baseline: Score | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "run": self.name,
            "samples": self.samples,
            "time_scale": self.time_scale,
            "used_in_fit": self.used,
            "model": self.model.to_dict(),
            "baseline": self.baseline.to_dict(),
        }
        if self.loo_model is not None and self.loo_baseline is not None:
            out["leave_one_out_model"] = self.loo_model.to_dict()
            out["leave_one_out_baseline"] = self.loo_baseline.to_dict()
        return out


@dataclass
class Calibration:
    params: LimbParams
    baseline: Baseline
    runs: list[RunReport]
    evaluations: int


def a_priori() -> LimbParams:
    """The shipped limb with what the fits estimate from closed-loop logs switched off (no
    creep, the babble runs' thermal speed): the base of every fit, so that no fold starts
    from what the shipped fit saw."""
    return with_overrides(
        LimbParams(),
        actuators={"thermal_time_scale": 1.0},
        bend={"creep_gain": 0.0, "creep_time_s": 10.0},
    )


def calibrate(
    runs: Sequence[Run],
    *,
    include_misaligned: bool = False,
    leave_one_out: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Calibration:
    """Fit the model and the baseline on ``runs`` and score both on every run."""
    say = progress or (lambda _: None)
    scales = [time_scale(r) for r in runs]
    used = [include_misaligned or s == 1.0 for s in scales]
    fitted = [r for r, u in zip(runs, used, strict=True) if u]
    if not fitted:
        raise ConfigError("every run looks misaligned; pass --include-misaligned to fit anyway")
    say(f"fitting on {len(fitted)} of {len(runs)} runs")
    result = fit_model(fitted, a_priori())
    result = replace(result, params=fit_offset_relax(result.params, fitted))
    baseline = fit_baseline(fitted)
    reports = [
        RunReport(r.name, r.samples, s, u, check(result.params, r), check_baseline(baseline, r))
        for r, s, u in zip(runs, scales, used, strict=True)
    ]
    if leave_one_out:
        for report, run in zip(reports, runs, strict=True):
            if not report.used:
                continue
            say(f"leaving out {run.name}")
            rest = [r for r in fitted if r is not run]
            stage = fit_model(rest, a_priori()).params
            report.loo_model = check(fit_offset_relax(stage, rest), run)
            report.loo_baseline = check_baseline(fit_baseline(rest), run)
    source = "daq model fit on " + ", ".join(r.name for r in fitted)
    return Calibration(replace(result.params, source=source), baseline, reports, result.evaluations)

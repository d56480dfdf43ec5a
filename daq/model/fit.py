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
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daq.core.csvfile import read_numeric_csv
from daq.core.errors import ConfigError, InputFileError
from daq.sim import model
from daq.sim.params import LimbParams, with_overrides

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

STALL_S = 1.0
"""Both outputs bit-identical for longer than this: the sensor has stalled."""
STALL_RAMP_S = 0.7
"""Also dropped before a stall: the ramp to the fault value and its settling (FACTS)."""
FIT_DT_S = 0.02
"""Simulation step of the fit and the check; results change < 0.1° at half of it."""
TIME_SCALES = tuple(np.round(np.arange(0.5, 2.01, 0.05), 2))
MISALIGNED_GAIN = 0.9
"""A stretched time axis must cut the baseline's error by 10 % to call a run misaligned."""
ALIGNMENT_MIN_SAMPLES = 100
"""Shorter runs are too short to tell a stretched time axis from a lucky fit: scale 1."""


@dataclass
class Run:
    """One open-loop log."""

    name: str
    command_times: Array
    commands: Array
    """(N, 2) pair commands u1, u2, each held until the next."""
    output_times: Array
    outputs: Array
    """(M, 2) logged yaw, pitch in degrees."""
    valid: Mask = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """Samples used: not stalled."""
    source: str = ""
    lab_babble: bool = False
    """One of the lab's babble logs (a CSV pair): simulated with the babble runs' own
    heating and cooling (``actuators.thermal_time_scale`` not applied)."""

    def __post_init__(self) -> None:
        if self.valid.size == 0:
            self.valid = valid_samples(self.output_times, self.outputs)

    @property
    def samples(self) -> int:
        return int(self.valid.sum())

    def scaled(self, time_scale: float) -> Run:
        """The same run with the command times stretched by ``time_scale``."""
        return replace(self, command_times=self.command_times * time_scale)


def valid_samples(times: Array, outputs: Array) -> Mask:
    """False for stalled samples (both outputs unchanged for > STALL_S) and the ramp before."""
    ok = np.ones(len(times), dtype=bool)
    same = np.all(outputs[1:] == outputs[:-1], axis=1)
    start = 0
    for k in range(1, len(times) + 1):
        if k == len(times) or not same[k - 1]:
            if times[k - 1] - times[start] > STALL_S:
                ok[start:k] = False
                ok[(times >= times[start] - STALL_RAMP_S) & (times < times[start])] = False
            start = k
    return ok


# -- loading ------------------------------------------------------------------------------
def load_csv_pair(inputs: Path | str, outputs: Path | str) -> Run:
    """A run from the lab's files: commands ``time_s,u1,u2``, outputs ``time_s,yaw,pitch``."""
    u = read_numeric_csv(inputs, ("time_s", "u1", "u2"))
    y = read_numeric_csv(outputs, ("time_s", "yaw_deg", "pitch_deg"))
    if np.any(np.abs(u[:, 1:]) > 1.0 + 1e-9):
        raise InputFileError(inputs, "commands u1, u2 must be PWM duties within [-1, 1]")
    if y[0, 0] >= u[-1, 0]:
        raise InputFileError(
            outputs,
            f"starts at {y[0, 0]:g} s, after the last command of {inputs} ({u[-1, 0]:g} s): "
            "not a matching input/output pair",
        )
    if np.max(np.abs(y[:, 1:])) > 360.0:
        raise InputFileError(outputs, "holds bends beyond 360 deg: is this an output log?")
    run = Run(
        Path(outputs).stem, u[:, 0], u[:, 1:], y[:, 0], y[:, 1:], source=f"{inputs}",
        lab_babble=True,
    )  # fmt: skip
    if run.samples < 5:
        raise InputFileError(outputs, "has fewer than 5 samples that are not stalled")
    return run


def load_recording(path: Path | str) -> Run:
    """A run from one of our MCAP recordings: applied commands in, new sensor samples out."""
    from daq.recording.reader import load

    frame = load(path)
    if len(frame) < 10:
        raise InputFileError(path, "holds fewer than 10 ticks: too short to fit or check")
    if frame["u1"].isna().any() or frame["u2"].isna().any():
        raise InputFileError(
            path, "holds no commands (an imported log): nothing to fit the limb to"
        )
    controller = frame.attrs["trial"].get("spec", {}).get("controller")
    if controller != "open-loop":
        # In closed loop the commands depend on the output: fitting to them biases the model.
        raise InputFileError(path, f"is a closed-loop trial ({controller}); fit on open-loop runs")
    t = frame["time_s"].to_numpy(dtype=float)
    u = frame[["u1", "u2"]].to_numpy(dtype=float)
    fresh = np.concatenate([[True], np.diff(frame["sensor_sequence"].to_numpy()) != 0])
    y = frame[["yaw_deg", "pitch_deg"]].to_numpy(dtype=float)[fresh]
    return Run(Path(path).stem, t, u, t[fresh], y, source=str(path))


_NUMBER = re.compile(r"(\d+)$")


def pair_files(paths: Sequence[Path]) -> list[Run]:
    """Runs from files and folders: ``.mcap`` recordings, and CSVs paired by the number their
    name ends in, an output log being the one with ``output`` in its name."""
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            files += sorted(p for p in path.iterdir() if p.suffix in (".csv", ".mcap"))
        elif not path.exists():
            raise InputFileError(path, "no such file")
        else:
            files.append(path)
    runs: list[Run] = []
    inputs: dict[str, Path] = {}
    outputs: dict[str, Path] = {}
    for file in files:
        if file.suffix == ".mcap":
            runs.append(load_recording(file))
            continue
        if file.suffix != ".csv":
            raise InputFileError(file, "is neither a CSV log nor an MCAP recording")
        match = _NUMBER.search(file.stem)
        if match is None:
            raise InputFileError(
                file, "cannot be paired: its name must end in the run's number (pwm_babble3.csv)"
            )
        side = outputs if "output" in file.stem.lower() else inputs
        if match.group(1) in side:
            raise InputFileError(file, f"is a second log for run {match.group(1)}")
        side[match.group(1)] = file
    for number in sorted(set(inputs) | set(outputs), key=int):
        if number not in outputs:
            raise InputFileError(inputs[number], f"has no output log for run {number}")
        if number not in inputs:
            raise InputFileError(outputs[number], f"has no input log for run {number}")
        runs.append(load_csv_pair(inputs[number], outputs[number]))
    if not runs:
        raise ConfigError("no runs given: pass input/output CSV pairs, folders or .mcap files")
    return runs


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
    return model.simulate(
        params, run.command_times, run.commands, run.output_times, dt=FIT_DT_S,
        babble=run.lab_babble,
    )  # fmt: skip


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


# -- the first-order baseline -------------------------------------------------------------
BASELINE_TAUS = tuple(float(t) for t in np.geomspace(0.05, 50.0, 30))
BASELINE_DELAYS = tuple(float(d) for d in np.arange(0.0, 0.61, 0.04))


@dataclass(frozen=True)
class Baseline:
    """Per axis y = offset + g·u(t − delay) through 1/(τs + 1), g a row over (u1, u2)."""

    delay_s: tuple[float, float]
    tau_s: tuple[float, float]
    gains: tuple[tuple[float, float], tuple[float, float]]

    def predict(self, run: Run) -> Array:
        columns = []
        for axis in (0, 1):
            features = _lag_features(run, self.delay_s[axis], self.tau_s[axis])
            columns.append(features @ np.array(self.gains[axis]))
        return np.stack(columns, axis=1)


def _lag_features(run: Run, delay: float, tau: float) -> Array:
    """Each command held, delayed and passed through 1/(τs + 1), at the output times."""
    dt = FIT_DT_S
    grid = np.arange(0.0, run.output_times.max() + 2 * dt, dt)
    edges = np.concatenate([grid, [grid[-1] + dt]])
    held = model.held_average(run.command_times + delay, run.commands, edges)
    a = math.exp(-dt / tau)
    from scipy.signal import lfilter

    lagged = np.zeros_like(held)
    lagged[1:] = lfilter([1.0 - a], [1.0, -a], held[:-1], axis=0)
    out: Array = np.stack([np.interp(run.output_times, grid, lagged[:, j]) for j in (0, 1)], 1)
    return out


def fit_baseline(
    runs: Sequence[Run],
    *,
    delays: Sequence[float] = BASELINE_DELAYS,
    taus: Sequence[float] = BASELINE_TAUS,
) -> Baseline:
    """The global least-squares optimum over a (delay, τ) grid; gains are linear."""
    best: list[tuple[float, float, float, Array]] = []
    cache = {(d, t): [_lag_features(r, d, t) for r in runs] for d in delays for t in taus}
    for axis in (0, 1):
        winner: tuple[float, float, float, Array] | None = None
        for (delay, tau), features in cache.items():
            x = np.concatenate(
                [(f - f[r.valid].mean(0))[r.valid] for f, r in zip(features, runs, strict=True)]
            )
            y = np.concatenate(
                [r.outputs[r.valid, axis] - r.outputs[r.valid, axis].mean() for r in runs]
            )
            gains, *_ = np.linalg.lstsq(x, y, rcond=None)
            cost = float(np.sum((x @ gains - y) ** 2))
            if winner is None or cost < winner[0]:
                winner = (cost, delay, tau, gains)
        assert winner is not None
        best.append(winner)
    return Baseline(
        (best[0][1], best[1][1]),
        (best[0][2], best[1][2]),
        (
            (float(best[0][3][0]), float(best[0][3][1])),
            (float(best[1][3][0]), float(best[1][3][1])),
        ),
    )


def check_baseline(baseline: Baseline, run: Run, offset: str = "rest") -> Score:
    return score_prediction(baseline.predict(run), run, offset)


# -- alignment ----------------------------------------------------------------------------
def time_scale(run: Run) -> float:
    """The stretch of the command times under which a first-order lag, fitted to this run
    alone, explains it best; 1 unless another scale cuts its error by 10 %."""
    if run.samples < ALIGNMENT_MIN_SAMPLES:
        return 1.0
    errors = {}
    for scale in TIME_SCALES:
        stretched = run.scaled(float(scale))
        quick = fit_baseline_quick(stretched)
        errors[float(scale)] = score(residuals(quick.predict(stretched), stretched)).rms_deg
    best = min(errors, key=errors.__getitem__)
    return best if errors[best] < MISALIGNED_GAIN * errors[1.0] else 1.0


def fit_baseline_quick(run: Run) -> Baseline:
    """A coarse baseline for alignment: a few delays and time constants."""
    return fit_baseline([run], delays=(0.1, 0.2, 0.3), taus=(0.3, 1.0, 3.0, 10.0, 30.0))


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

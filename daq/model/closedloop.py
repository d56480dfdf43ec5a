"""The simulated limb in closed loop: how strong the loop is with each controller model.

The simulator (:mod:`daq.sim`) knows nothing of controllers; this module brings the two
together for ``daq model show`` and the closed-loop calibration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from controllers import PlantModel
from daq.core.errors import ConfigError
from daq.model import fit as fit_module
from daq.model.fit import Free, Run, Score
from daq.sim.batch import LinearLaw
from daq.sim.model import identified_gain_matrix
from daq.sim.params import LimbParams, Uncertainty

if TYPE_CHECKING:
    from daq.trial.spec import TrialSpec

Array = NDArray[np.float64]


def loop_gains(params: LimbParams) -> dict[str, Any]:
    """The identified matrix and, per controller model, the singular values of G_sim·G_model⁻¹:
    how much stronger (or weaker) the loop is than the controller's design assumes."""
    identified = identified_gain_matrix(params)
    g_sim = np.array(identified)
    out: dict[str, Any] = {}
    calibrated = tuple(
        (float(a) * params.lab_loop.model_scale, float(b) * params.lab_loop.model_scale)
        for a, b in identified
    )
    for units in ("si", "lab-mm", "identified", "calibrated"):
        model = PlantModel(
            units="identified" if units == "calibrated" else units,  # type: ignore[arg-type]
            matrix_deg={"identified": identified, "calibrated": calibrated}.get(units),  # type: ignore[arg-type]
        )
        ratio = g_sim @ np.linalg.inv(model.gain_matrix())
        sv = np.linalg.svd(ratio, compute_uv=False)
        out[units] = {
            "matrix_deg": model.gain_matrix().round(4).tolist(),
            "singular_values": [float(sv.min()), float(sv.max())],
        }
    return {
        "identified_matrix_deg": [list(row) for row in identified],
        "identified_note": "bend after 20 s of +-0.2 duty on one pair",
        "loop_gain": out,
    }


# -- re-running recorded closed-loop trials in simulation -----------------------------------
@dataclass(frozen=True)
class LoopUnknowns:
    """What is not known about how a closed-loop log was made: fitted, never assumed.

    * ``model_scale``: the controller's gain model G is this times the limb's identified
      gain (so the loop is 1/this as strong as designed). The firmware's scaling of eq. 2
      is unknown (FACTS), so it is fitted to the closed-loop logs.
    * ``rate_hz``: the firmware control loop's rate.
    * ``pi_form``: the PI law the firmware ran (the paper's or the lab scripts').
    """

    model_scale: float = 1.0
    rate_hz: float = 100.0
    pi_form: str = "standard"

    def to_dict(self) -> dict[str, Any]:
        return {
            "model_scale": self.model_scale,
            "model_scale_unit": "1 (controller model G / limb's identified gain)",
            "rate_hz": self.rate_hz,
            "pi_form": self.pi_form,
        }


@dataclass(frozen=True)
class ClosedLoopLog:
    """A closed-loop recording (imported from the lab, or ours): what ran and what was seen."""

    name: str
    path: Path
    controller: str
    kp: float
    ki: float
    times: Array
    outputs: Array
    """(M, 2) logged yaw, pitch."""
    reference: Array
    """(M, 2) the reference in force at each log time (the paper's rule for imported logs)."""
    reference_info: dict[str, Any]
    imported: bool

    @property
    def duration_s(self) -> float:
        return float(self.times[-1])

    def mae(self) -> tuple[float, float]:
        """The log's own tracking error: mean absolute error per axis over the whole log."""
        error = np.abs(self.reference - self.outputs).mean(axis=0)
        return float(error[0]), float(error[1])


def load_closed_loop(path: Path | str) -> ClosedLoopLog:
    from daq.core.errors import InputFileError
    from daq.recording.reader import load

    path = Path(path)
    frame = load(path)
    trial = frame.attrs.get("trial", {})
    spec = trial.get("spec", {})
    controller = str(spec.get("controller", ""))
    if controller in ("", "open-loop"):
        raise InputFileError(path, "is not a closed-loop trial: fit it as an open-loop run")
    if len(frame) < 10:
        raise InputFileError(path, "holds fewer than 10 samples: too short to calibrate on")
    return ClosedLoopLog(
        name=path.stem,
        path=path,
        controller=controller,
        kp=float(spec.get("kp", 2.0)),
        ki=float(spec.get("ki", 1.5)),
        times=frame["time_s"].to_numpy(dtype=float),
        outputs=frame[["yaw_deg", "pitch_deg"]].to_numpy(dtype=float),
        reference=frame[["reference_yaw_deg", "reference_pitch_deg"]].to_numpy(dtype=float),
        reference_info=dict(trial.get("reference", {})),
        imported=bool(trial.get("imported", False)),
    )


def rerun_spec(
    log: ClosedLoopLog,
    params: LimbParams,
    unknowns: LoopUnknowns,
    gain: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> TrialSpec:
    """The recorded trial as a spec for the simulated limb, with the unknowns filled in
    (``gain``: the limb's identified gain matrix, if already known)."""
    from daq.core.safety import SafetyLimits
    from daq.trial.spec import TrialSpec

    g = np.array(gain or identified_gain_matrix(params)) * unknowns.model_scale
    return TrialSpec(
        controller=log.controller,
        kp=log.kp,
        ki=log.ki,
        pi_form=unknowns.pi_form,
        plant_units="identified",
        plant_matrix_deg=((g[0, 0], g[0, 1]), (g[1, 0], g[1, 1])),
        reference=str(log.path),
        duration_s=log.duration_s + 1.0 / unknowns.rate_hz,
        rate_hz=unknowns.rate_hz,
        # The lab ran no host-side thermal budget nor a frozen-sensor check (a noiseless
        # simulated limb at rest reads the same for seconds); the angle limits stay.
        safety=SafetyLimits(thermal_max_mean_duty=1.0, stall_s=1e6),
        label="rerun",
    )


def rerun(
    log: ClosedLoopLog, params: LimbParams, unknowns: LoopUnknowns, *, seed: int = 0
) -> Array:
    """Re-run ``log``'s trial on the simulated limb through the timing loop, with the same
    controller code as ``daq run``; the simulated sensor reading at each log time (the
    newest tick at or before it)."""
    import asyncio

    from daq.core.clock import VirtualClock
    from daq.core.loop import TimingLoop
    from daq.core.safety import SafetyMonitor
    from daq.drivers.replay import RecordedReference
    from daq.drivers.sim import SimDriver
    from daq.recording.memory import MemoryRecording

    spec = rerun_spec(log, params, unknowns)
    clock = VirtualClock()
    collector = MemoryRecording()
    loop = TimingLoop(
        SimDriver(clock, params, seed=seed),
        spec.make_controller(),
        RecordedReference(log.path),
        clock,
        spec.loop_settings(),
        SafetyMonitor(spec.safety, spec.loop_settings().period_s),
        [collector],
    )
    outcome = asyncio.run(loop.run({}))
    times = np.array(collector.times)
    angles = np.array(collector.angles).reshape(-1, 2)
    index = np.searchsorted(times, log.times + 1e-9, side="right") - 1
    out = np.full((len(log.times), 2), np.nan)
    known = index >= 0
    out[known] = angles[index[known]]
    if not outcome.ok:
        # An aborted re-run (e.g. beyond the angle limit) holds its last reading: scored
        # as it is, not dropped.
        out[~known] = 0.0
    return out


def law_of(controller: Any) -> LinearLaw:
    """A :class:`~controllers.linear.DiscretePI`'s matrices, for the batch path."""
    from controllers.linear import DiscretePI

    if not isinstance(controller, DiscretePI):
        raise ConfigError(f"the batch path runs the linear controllers, not {controller.name}")
    return LinearLaw(
        controller.a,
        controller.b,
        controller.c,
        controller.d,
        controller.h,
        controller._saturation.__name__,
        controller.settings.input_limit,
    )


def tick_reference(reference: Any, rate_hz: float, ticks: int) -> Array:
    """A reference evaluated at every tick time, as the timing loop evaluates it."""
    period = 1.0 / rate_hz
    return np.array([reference(k * period) for k in range(ticks)], dtype=float).reshape(ticks, 2)


def noiseless(params: LimbParams) -> LimbParams:
    """The limb without sensor noise and link jitter: what the batch path simulates."""
    from daq.sim.params import with_overrides

    return with_overrides(params, sensor={"noise_deg": 0.0}, link={"jitter_s": 0.0})


def rerun_batch(
    log: ClosedLoopLog,
    params: LimbParams,
    unknowns: LoopUnknowns,
    *,
    gain: tuple[tuple[float, float], tuple[float, float]] | None = None,
    laws: dict[tuple[Any, ...], tuple[TrialSpec, LinearLaw]] | None = None,
) -> Array:
    """:func:`rerun` on the batch path (noiseless limb): the reading at each log time.
    ``gain`` and ``laws`` let a caller re-running many logs with one limb build the
    identified gain and each controller once."""
    from daq.drivers.replay import RecordedReference
    from daq.sim.batch import run_closed_loop

    key = (log.controller, log.kp, log.ki, log.duration_s)
    built = None if laws is None else laws.get(key)
    if built is None:
        spec = rerun_spec(log, params, unknowns, gain)
        built = (spec, law_of(spec.make_controller()))
        if laws is not None:
            laws[key] = built
    spec, law = built
    settings = spec.loop_settings()
    reference = _reference_cache(log, unknowns.rate_hz, settings.ticks)
    if reference is None:
        reference = tick_reference(RecordedReference(log.path), unknowns.rate_hz, settings.ticks)
        _REFERENCES[(str(log.path), unknowns.rate_hz, settings.ticks)] = reference
    result = run_closed_loop(
        noiseless(params),
        law,
        reference,
        rate_hz=unknowns.rate_hz,
        ticks=settings.ticks,
        angle_limit_deg=spec.safety.angle_limit_deg,
        sensor_range_deg=spec.safety.sensor_range_deg,
        stall_s=spec.safety.stall_s,
        silence_s=spec.safety.silence_s,
    )
    return at_log_times(log, result.times, result.measured)


_REFERENCES: dict[tuple[str, float, int], Array] = {}


def _reference_cache(log: ClosedLoopLog, rate_hz: float, ticks: int) -> Array | None:
    return _REFERENCES.get((str(log.path), rate_hz, ticks))


def at_log_times(log: ClosedLoopLog, times: Array, angles: Array) -> Array:
    """The newest simulated reading at or before each log time; an aborted re-run holds its
    last reading to the end (scored as it is, never dropped)."""
    out = np.zeros((len(log.times), 2))
    if len(times) == 0:
        return out
    index = np.clip(np.searchsorted(times, log.times + 1e-9, side="right") - 1, 0, None)
    out[:] = angles[np.minimum(index, len(times) - 1)]
    return out


# -- the joint fit: open-loop runs and closed-loop logs ------------------------------------
SCALE_BOUNDS = fit_module.SCALE_BOUNDS


@dataclass
class JointFit:
    params: LimbParams
    """The fitted limb, with the fitted lab loop and the fit's uncertainty recorded."""
    unknowns: LoopUnknowns
    cost: float
    evaluations: int


def closed_loop_residuals(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> Array:
    """Simulated minus logged angles at every log time of every log, one array."""
    return np.concatenate(closed_loop_parts(logs, params, unknowns))


def closed_loop_parts(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> list[Array]:
    """Simulated minus logged angles at every log time, one array per log."""
    gain = identified_gain_matrix(params)
    laws: dict[tuple[Any, ...], tuple[TrialSpec, LinearLaw]] = {}
    return [
        (rerun_batch(log, params, unknowns, gain=gain, laws=laws) - log.outputs).ravel()
        for log in logs
    ]


WEIGHTINGS = {
    "sample": "each closed-loop sample weighs the same (long, slow logs dominate)",
    "log": "each closed-loop log weighs the same, whatever its length (a 15 s trajectory "
    "as much as a 120 s one)",
}
"""How the joint fit weighs the closed-loop logs against each other. The shipped limb is
fitted with ``sample``; ``log`` gives the short, fast trajectories as much say as the slow
ones (held-out comparison: benchmarks/README.md, *Simulated limb fidelity*)."""


def closed_loop_divisors(lengths: Sequence[int], weighting: str = "sample") -> list[float]:
    """What each closed-loop log's residuals are divided by in the joint fit, for logs of
    ``lengths`` samples: the group's squared residuals weigh 1 in all, shared out per
    sample (``sample``: the root of the group's sample count) or per log (``log``: the
    root of the number of logs times the log's own count), see :data:`WEIGHTINGS`."""
    if weighting not in WEIGHTINGS:
        raise ConfigError(
            f"unknown weighting {weighting!r}; choose one of: {', '.join(WEIGHTINGS)}"
        )
    if weighting == "sample":
        return [math.sqrt(max(sum(lengths), 1)) for _ in lengths]
    return [math.sqrt(len(lengths) * max(n, 1)) for n in lengths]


def fit_joint(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    base: LimbParams | None = None,
    *,
    free_set: Sequence[Free] | None = None,
    rate_hz: float = 100.0,
    pi_form: str = "standard",
    start_scale: float = 1.0,
    max_nfev: int = 40,
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> JointFit:
    """Least squares over the plant's free parameters and the controller-model scale, on
    open-loop runs (per-run mean offset, training only) and closed-loop logs (simulated
    minus logged angles) together, each group weighted by its own sample count so that
    neither swamps the other; within the closed-loop group, ``weighting`` (one of
    :data:`WEIGHTINGS`) weighs the logs."""
    from scipy.optimize import least_squares

    from daq.model import fit

    base = base or LimbParams()
    free = tuple(free_set if free_set is not None else fit.JOINT)
    n_open = max(sum(r.samples for r in runs), 1)
    divisors = closed_loop_divisors([len(log.times) for log in logs], weighting)
    calls = [0]

    def split(vector: Array) -> tuple[LimbParams, LoopUnknowns]:
        params = fit.to_params(vector[:-1], base, free)
        return params, LoopUnknowns(float(10.0 ** vector[-1]), rate_hz, pi_form)

    def objective(vector: Array) -> Array:
        calls[0] += 1
        params, unknowns = split(vector)
        parts = [
            fit.residuals(fit.simulate_run(params, r), r, "mean").ravel() / np.sqrt(n_open)
            for r in runs
        ]
        if logs:
            closed = closed_loop_parts(logs, params, unknowns)
            parts += [r / d for r, d in zip(closed, divisors, strict=True)]
        return np.concatenate(parts)

    start = [_current(base, f) for f in free]
    x0 = np.array([*start, np.log10(start_scale)])
    low = np.array([f.low for f in free] + [np.log10(SCALE_BOUNDS[0])])
    high = np.array([f.high for f in free] + [np.log10(SCALE_BOUNDS[1])])
    x0 = np.clip(x0, low + 1e-9 * (high - low), high - 1e-9 * (high - low))
    if progress is not None:
        progress(f"joint fit: {len(runs)} open-loop runs, {len(logs)} closed-loop logs")
    # Finite differences of 0.1 % of each parameter: the sensor's 1/32 deg steps make the
    # closed-loop residuals piecewise constant at the default (1e-8) steps.
    result = least_squares(
        objective,
        x0,
        bounds=(low, high),
        x_scale=(high - low) / 20,
        diff_step=1e-3,
        max_nfev=max_nfev,
    )
    params, unknowns = split(result.x)
    names = [f.dotted for f in free] + ["lab_loop.log10_model_scale"]
    params = replace(
        params,
        lab_loop=replace(
            params.lab_loop,
            model_scale=unknowns.model_scale,
            rate_hz=unknowns.rate_hz,
            pi_form=unknowns.pi_form,
        ),
        uncertainty=gauss_newton_uncertainty(names, result.x, result.jac, result.fun),
    )
    return JointFit(params, unknowns, float(result.cost), calls[0])


def gauss_newton_uncertainty(
    names: Sequence[str], x: Array, jac: Array, residual: Array
) -> Uncertainty:
    """Means, standard deviations and correlations from s²·(JᵀJ)⁻¹ at the optimum (a
    pseudo-inverse: directions the data do not pin get the widest spread they allow).

    The residuals of a log are strongly autocorrelated (a sample 0.1 s after another says
    little new), which the plain formula ignores; the covariance is inflated by the AR(1)
    variance factor (1 + ρ)/(1 − ρ) of the residuals' lag-one autocorrelation ρ."""
    m, n = jac.shape
    s2 = float(residual @ residual) / max(m - n, 1)
    cov = np.linalg.pinv(jac.T @ jac) * s2 * autocorrelation_factor(residual)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.where(np.outer(std, std) > 0, cov / np.outer(std, std), 0.0)
    np.fill_diagonal(corr, 1.0)
    return Uncertainty(
        names=tuple(names),
        mean=tuple(float(v) for v in x),
        std=tuple(float(v) for v in std),
        correlation=tuple(tuple(round(float(c), 6) for c in row) for row in np.clip(corr, -1, 1)),
        method="Gauss-Newton covariance s^2 (J^T J)^-1 of the joint fit (weighted residuals), "
        "inflated by (1 + rho)/(1 - rho) for the residuals' lag-one autocorrelation rho",
    )


def autocorrelation_factor(residual: Array) -> float:
    """(1 + ρ)/(1 − ρ) for the lag-one autocorrelation ρ of ``residual`` (ρ < 0 counts as 0;
    each axis's samples are interleaved, so the lag is two entries)."""
    r = residual - residual.mean()
    denominator = float(r @ r)
    if denominator <= 0 or len(r) < 4:
        return 1.0
    rho = min(max(float(r[2:] @ r[:-2]) / denominator, 0.0), 0.999)
    return (1.0 + rho) / (1.0 - rho)


def _current(params: LimbParams, free: Free) -> float:
    value = getattr(getattr(params, free.group), free.name)
    return float(value if free.index is None else value[free.index])


# -- scoring, calibrating and validating on both kinds of data ------------------------------
@dataclass(frozen=True)
class LogScore:
    """A closed-loop log re-run in simulation: the simulated tracking error beside the log's."""

    name: str
    kp: float
    log_mae: tuple[float, float]
    sim_mae: tuple[float, float]
    samples: int

    @property
    def ratio(self) -> tuple[float, float]:
        return (self.sim_mae[0] / self.log_mae[0], self.sim_mae[1] / self.log_mae[1])

    def within(self, tolerance: float = 0.3) -> bool:
        return all(abs(r - 1.0) <= tolerance for r in self.ratio)

    def to_dict(self) -> dict[str, Any]:
        return {
            "log": self.name,
            "kp": self.kp,
            "samples": self.samples,
            "log_mae_deg": [round(v, 3) for v in self.log_mae],
            "sim_mae_deg": [round(v, 3) for v in self.sim_mae],
            "ratio": [round(v, 3) for v in self.ratio],
        }


def score_log(
    log: ClosedLoopLog, params: LimbParams, unknowns: LoopUnknowns, *, seed: int = 0
) -> LogScore:
    """Re-run ``log`` on the simulated limb as shipped (noise, jitter) through the timing
    loop; its mean absolute error over the log's times, by the paper's rule, beside the
    log's own."""
    y = rerun(log, params, unknowns, seed=seed)
    mae = np.abs(log.reference - y).mean(axis=0)
    return LogScore(log.name, log.kp, log.mae(), (float(mae[0]), float(mae[1])), len(log.times))


def load_data(paths: Sequence[Path], workdir: Path) -> tuple[list[Run], list[ClosedLoopLog]]:
    """Open-loop runs and closed-loop logs from files and folders.

    A folder with ``babble/``, ``trajectories/`` and ``steps/`` is the paper's raw data: its
    babble runs are read as they are and its eight closed-loop logs are imported (into
    ``workdir``) as ``daq import-paper`` does. ``.mcap`` recordings go by their controller.
    """
    from daq.core.errors import InputFileError
    from daq.model import fit
    from daq.recording.reader import load
    from daq.trial.importer import import_log, paper_requests

    open_paths: list[Path] = []
    logs: list[ClosedLoopLog] = []
    for path in paths:
        if path.is_dir() and (path / "babble").is_dir() and (path / "trajectories").is_dir():
            open_paths.append(path / "babble")
            for request in paper_requests(path):
                out = workdir / f"{request.log.stem}.mcap"
                logs.append(load_closed_loop(import_log(request, out, overwrite=True)))
            continue
        files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
        for file in files:
            if file.suffix != ".mcap":
                continue
            if not file.exists():
                raise InputFileError(file, "no such file")
            spec = load(file).attrs.get("trial", {}).get("spec", {})
            if spec.get("controller") not in (None, "open-loop"):
                logs.append(load_closed_loop(file))
            else:
                open_paths.append(file)
        if (path.is_dir() and any(p.suffix == ".csv" for p in path.iterdir())) or (
            not path.is_dir() and path.suffix != ".mcap"
        ):
            open_paths.append(path)
    runs = fit.pair_files(_csv_and_open_mcap(open_paths)) if open_paths else []
    return runs, logs


def _csv_and_open_mcap(paths: Sequence[Path]) -> list[Path]:
    """Folders stand for their CSVs only here: their recordings were sorted already."""
    out: list[Path] = []
    for path in paths:
        if path.is_dir():
            out += sorted(p for p in path.iterdir() if p.suffix == ".csv")
        else:
            out.append(path)
    return out


def fit_joint_from_starts(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    base: LimbParams,
    *,
    rate_hz: float = 100.0,
    pi_form: str = "standard",
    max_nfev: int = 30,
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> JointFit:
    """The joint fit from two starting scales, the better kept: the scale that re-runs the
    logs best with ``base`` held, and ten times it. The closed-loop cost has separate
    valleys in the scale (an under-powered start plant pulls towards too strong a loop),
    and a local optimiser stays in the one it starts in."""
    unknowns = LoopUnknowns(rate_hz=rate_hz, pi_form=pi_form)
    start = best_start_scale(logs, base, unknowns)
    best: JointFit | None = None
    for scale in (start, min(10.0 * start, SCALE_BOUNDS[1])):
        if progress is not None:
            progress(f"joint fit from controller-model scale {scale:.3g}")
        result = fit_joint(
            runs,
            logs,
            base,
            rate_hz=rate_hz,
            pi_form=pi_form,
            start_scale=scale,
            max_nfev=max_nfev,
            weighting=weighting,
        )
        if best is None or result.cost < best.cost:
            best = result
    assert best is not None
    return best


def best_start_scale(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> float:
    """The controller-model scale that re-runs ``logs`` best with ``params`` held, on a
    log-spaced grid: where the joint fit starts."""
    grid = np.geomspace(SCALE_BOUNDS[0], SCALE_BOUNDS[1], 17)
    costs = [
        float(
            np.mean(
                np.square(closed_loop_residuals(logs, params, replace(unknowns, model_scale=s)))
            )
        )
        for s in grid
    ]
    return float(grid[int(np.argmin(costs))])


@dataclass
class FullCalibration:
    params: LimbParams
    open_loop: Any
    """The open-loop stage, :class:`daq.model.fit.Calibration`."""
    runs: list[Any]
    """Per open-loop run: (name, samples, used, strict model score, strict baseline score)."""
    logs: list[LogScore]
    joint: JointFit | None
    final_scores: dict[str, Score] = field(default_factory=dict)
    """Per open-loop run, the final plant's strict score (:class:`daq.model.fit.Score`)."""


def calibrate_all(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    *,
    include_misaligned: bool = False,
    leave_one_out: bool = False,
    max_nfev: int = 30,
    pi_form: str = "standard",
    rate_hz: float = 100.0,
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> FullCalibration:
    """The open-loop fit, then (with closed-loop logs) the joint fit from it."""
    from daq.model import fit

    say = progress or (lambda _: None)
    if not runs:
        raise ConfigError(
            "no open-loop runs given: the plant is fitted on open-loop runs (and closed-loop "
            "logs with them)"
        )
    stage = fit.calibrate(
        runs, include_misaligned=include_misaligned, leave_one_out=leave_one_out, progress=say
    )
    if not logs:
        return FullCalibration(
            stage.params, stage, [], [], None, {r.name: r.model for r in stage.runs}
        )
    used = [r for r, rep in zip(runs, stage.runs, strict=True) if rep.used]
    say(f"closed loop: {len(logs)} logs, jointly with {len(used)} open-loop runs")
    joint = fit_joint_from_starts(
        used,
        logs,
        stage.params,
        rate_hz=rate_hz,
        pi_form=pi_form,
        max_nfev=max_nfev,
        weighting=weighting,
        progress=say,
    )
    source = (
        "daq model fit, jointly on open-loop "
        + ", ".join(r.name for r in used)
        + " and closed-loop "
        + ", ".join(log.name for log in logs)
    )
    # The rest offset's relaxation last and alone: it changes no simulated sample.
    params = fit.fit_offset_relax(replace(joint.params, source=source), used)
    say("scoring the closed-loop logs (timing loop, the limb as shipped)")
    scores = [score_log(log, params, joint.unknowns) for log in logs]
    final = {r.name: fit.check(params, r) for r in runs}
    return FullCalibration(params, stage, [], scores, joint, final)


@dataclass
class Validation:
    open_loop: list[Any]
    """:class:`daq.model.validate.OpenLoopFold` per held-out run."""
    closed_loop: list[tuple[LogScore, LoopUnknowns]]
    skipped: list[str]
    closed_loop_thermal: list[float] = field(default_factory=list)
    """Per closed-loop fold, its fitted ``actuators.thermal_time_scale``."""

    def targets(self) -> list[tuple[str, bool, str]]:
        """(target, met, figures) for each fidelity target that this run can tell."""
        from daq.model.validate import pooled_folds

        out: list[tuple[str, bool, str]] = []
        if self.open_loop:
            pooled = pooled_folds(self.open_loop)
            model, lag = pooled["model"], pooled["first_order_lag"]
            out.append(
                (
                    "open loop, held-out runs pooled: <= 10 deg RMS on each axis",
                    model.rms_yaw_deg <= 10 and model.rms_pitch_deg <= 10,
                    f"{model.rms_yaw_deg:.2f}/{model.rms_pitch_deg:.2f} deg",
                )
            )
            gains = (lag.rms_yaw_deg / model.rms_yaw_deg, lag.rms_pitch_deg / model.rms_pitch_deg)
            out.append(
                (
                    "open loop: >= 1.5x better than the first-order lag on each axis",
                    min(gains) >= 1.5,
                    f"{gains[0]:.2f}x/{gains[1]:.2f}x",
                )
            )
        if self.closed_loop:
            worst = max(
                (abs(r - 1.0) for score, _ in self.closed_loop for r in score.ratio), default=0.0
            )
            ok = all(score.within(0.3) for score, _ in self.closed_loop)
            out.append(
                (
                    "closed loop, each trial held out: sim MAE within +-30 % of the log's",
                    ok,
                    f"worst ratio off by {100 * worst:.0f} %; "
                    f"{sum(s.within(0.3) for s, _ in self.closed_loop)} of "
                    f"{len(self.closed_loop)} trials within",
                )
            )
        return out


def validate_all(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    *,
    max_nfev: int = 30,
    pi_form: str = "standard",
    rate_hz: float = 100.0,
    parts: tuple[str, ...] = ("open-loop", "closed-loop"),
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> Validation:
    """Leave-one-run-out over the open-loop runs and leave-one-trial-out over the
    closed-loop logs (``parts`` picks either); every fold is fitted without the data it is
    scored on. Each fold's score is reported to ``progress`` as soon as it is known."""
    from daq.model import fit
    from daq.model.validate import leave_one_run_out, usable

    say = progress or (lambda _: None)
    used, skipped = usable(runs)
    unknowns = LoopUnknowns(rate_hz=rate_hz, pi_form=pi_form)

    def joint_on(
        train_runs: Sequence[Run], train_logs: Sequence[ClosedLoopLog], stage: LimbParams
    ) -> JointFit:
        if not train_logs:
            return JointFit(stage, unknowns, math.nan, 0)
        return fit_joint_from_starts(
            train_runs,
            train_logs,
            stage,
            rate_hz=rate_hz,
            pi_form=pi_form,
            max_nfev=max_nfev,
            weighting=weighting,
        )

    folds = []
    if len(used) >= 2 and "open-loop" in parts:
        # Each fold as daq model fit: the open-loop stage, then the joint fit with every log.
        folds = leave_one_run_out(
            used,
            fitter=lambda rest: (
                joint_on(rest, logs, fit.fit_model(rest, fit.a_priori()).params).params
            ),
            progress=say,
        )
    closed = []
    thermal = []
    if logs and used and "closed-loop" in parts:
        # The open-loop stage sees no closed-loop log: one for every closed-loop fold.
        stage = fit.fit_model(used, fit.a_priori()).params
        for held_log in logs:
            others = [log for log in logs if log is not held_log]
            say(f"closed loop: fitting without {held_log.name}")
            joint = joint_on(used, others, stage)
            closed.append((score_log(held_log, joint.params, joint.unknowns), joint.unknowns))
            thermal.append(joint.params.actuators.thermal_time_scale)
            s = closed[-1][0]
            say(
                f"  held out {held_log.name}: sim {s.sim_mae[0]:.2f}/{s.sim_mae[1]:.2f}, log "
                f"{s.log_mae[0]:.2f}/{s.log_mae[1]:.2f} deg MAE, scale "
                f"{joint.unknowns.model_scale:.4g}, thermal time scale {thermal[-1]:.3g}"
            )
    return Validation(folds, closed, [r.name for r in skipped], thermal)

"""The simulated limb in closed loop: how strong the loop is with each controller model.

The simulator (:mod:`daq.sim`) knows nothing of controllers; this module brings the two
together for ``daq model show`` and the closed-loop calibration: it re-runs recorded
closed-loop trials (:func:`rerun`, :func:`rerun_batch`). The joint fit on them is
:mod:`daq.model.joint`, the whole calibration and its validation :mod:`daq.model.calibration`;
their names are still importable from here.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from controllers import PlantModel
from daq.core.errors import ConfigError
from daq.model import fit as fit_module
from daq.sim.batch import LinearLaw
from daq.sim.model import identified_gain_matrix
from daq.sim.params import LimbParams

if TYPE_CHECKING:
    from controllers.base import ControllerSettings
    from daq.core.references import HeldCommands
    from daq.model.calibration import FullCalibration as FullCalibration
    from daq.model.calibration import LogScore as LogScore
    from daq.model.calibration import Validation as Validation
    from daq.model.calibration import calibrate_all as calibrate_all
    from daq.model.calibration import load_data as load_data
    from daq.model.calibration import score_log as score_log
    from daq.model.calibration import validate_all as validate_all
    from daq.model.joint import WEIGHTINGS as WEIGHTINGS
    from daq.model.joint import JointFit as JointFit
    from daq.model.joint import autocorrelation_factor as autocorrelation_factor
    from daq.model.joint import best_start_scale as best_start_scale
    from daq.model.joint import closed_loop_divisors as closed_loop_divisors
    from daq.model.joint import closed_loop_parts as closed_loop_parts
    from daq.model.joint import closed_loop_residuals as closed_loop_residuals
    from daq.model.joint import fit_joint as fit_joint
    from daq.model.joint import fit_joint_from_starts as fit_joint_from_starts
    from daq.model.joint import gauss_newton_uncertainty as gauss_newton_uncertainty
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

    @functools.cached_property
    def fingerprint(self) -> str:
        """Names what the log holds (the re-runs' cache key), the same for a copy of it."""
        digest = hashlib.blake2b(digest_size=16)
        digest.update(repr((str(self.path), self.controller, self.kp, self.ki)).encode())
        for part in (self.times, self.outputs, self.reference):
            digest.update(np.ascontiguousarray(part).tobytes())
        return digest.hexdigest()

    def held_reference(self) -> HeldCommands:
        """The reference it was recorded with, from the samples already read: what
        :class:`~daq.drivers.replay.RecordedReference` reads from the file again."""
        from daq.core.references import HeldCommands

        return HeldCommands(self.times, self.reference, source=str(self.path))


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


RERUN_ENGINES = ("kernel", "loop")
"""How :func:`rerun` runs a log's trial: the compiled kernel (the timing loop's ticks, to
1e-9, docs/engines.md) or the timing loop itself."""


def rerun(
    log: ClosedLoopLog,
    params: LimbParams,
    unknowns: LoopUnknowns,
    *,
    seed: int = 0,
    engine: str = "kernel",
) -> Array:
    """Re-run ``log``'s trial on the simulated limb (its noise and jitter, ``seed``), with
    the same controller code as ``daq run``, on the compiled kernel or (``engine="loop"``)
    the timing loop; the simulated sensor reading at each log time (the newest tick at or
    before it)."""
    if engine not in RERUN_ENGINES:
        raise ConfigError(f"unknown engine {engine!r}; choose one of: {', '.join(RERUN_ENGINES)}")
    spec = rerun_spec(log, params, unknowns)
    run = _ticks_on_kernel if engine == "kernel" else _ticks_on_loop
    times, angles, ok = run(spec, log, params, seed)
    index = np.searchsorted(times, log.times + 1e-9, side="right") - 1
    out = np.full((len(log.times), 2), np.nan)
    known = index >= 0
    out[known] = angles[index[known]]
    if not ok:
        # An aborted re-run (e.g. beyond the angle limit) holds its last reading: scored
        # as it is, not dropped.
        out[~known] = 0.0
    return out


def _ticks_on_loop(
    spec: TrialSpec, log: ClosedLoopLog, params: LimbParams, seed: int
) -> tuple[Array, Array, bool]:
    """Each tick's time and reading through the timing loop, and whether the trial ran
    to its end."""
    import asyncio

    from daq.core.clock import VirtualClock
    from daq.core.loop import TimingLoop
    from daq.core.safety import SafetyMonitor
    from daq.drivers.replay import RecordedReference
    from daq.drivers.sim import SimDriver
    from daq.recording.memory import MemoryRecording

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
    angles = np.array(collector.angles, dtype=float).reshape(-1, 2)
    return np.array(collector.times, dtype=float), angles, outcome.ok


def _ticks_on_kernel(
    spec: TrialSpec, log: ClosedLoopLog, params: LimbParams, seed: int
) -> tuple[Array, Array, bool]:
    """:func:`_ticks_on_loop` on the compiled kernel, built as ``daq.trial.engine`` builds
    a simulated trial, the reference from the samples already read."""
    from daq.core.clock import VirtualClock
    from daq.core.safety import SafetyMonitor
    from daq.drivers.sim import SimDriver
    from daq.sim import kernel
    from daq.sim.batch import run_kernel
    from daq.trial.engine import compiled_checks, compiled_law, compiled_reference

    settings = spec.loop_settings()
    driver = SimDriver(VirtualClock(), params, seed=seed)
    monitor = SafetyMonitor(spec.safety, settings.period_s)
    monitor.hold_commands_at_most(driver.command_hold_s)
    limb = driver.limb
    trial = run_kernel(
        limb.params, limb.faults, limb.seed, compiled_law(spec.make_controller()),
        compiled_reference(log.held_reference()), compiled_checks(spec.safety, monitor),
        rate_hz=spec.rate_hz, ticks=settings.ticks,
    )  # fmt: skip
    times = np.asarray(np.arange(trial.ticks) * (1.0 / spec.rate_hz), dtype=np.float64)
    return times, trial.values[:, [kernel.O_YAW, kernel.O_PITCH]], trial.why == 0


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


@dataclass(frozen=True)
class _Prepared:
    """What re-running one log needs that no limb parameter changes, built once a process:
    the trial's spec (its controller-model matrix aside), the controller's settings, the
    tick count and the reference at every tick (evaluated once, not per re-run)."""

    spec: TrialSpec
    settings: ControllerSettings
    ticks: int
    reference: Array


_PREPARED: dict[tuple[Any, ...], _Prepared] = {}


def _prepared(log: ClosedLoopLog, unknowns: LoopUnknowns) -> _Prepared:
    key = (log.fingerprint, unknowns.rate_hz, unknowns.pi_form)
    found = _PREPARED.get(key)
    if found is None:
        # Any invertible matrix: each re-run puts in its own (:func:`_law`).
        template = LoopUnknowns(1.0, unknowns.rate_hz, unknowns.pi_form)
        spec = rerun_spec(log, LimbParams(), template, ((1.0, 0.0), (0.0, 1.0)))
        ticks = spec.loop_settings().ticks
        reference = tick_reference(log.held_reference(), unknowns.rate_hz, ticks)
        found = _PREPARED[key] = _Prepared(spec, spec.controller_settings(), ticks, reference)
    return found


def _law(
    prepared: _Prepared,
    gain: tuple[tuple[float, float], tuple[float, float]],
    model_scale: float,
) -> LinearLaw:
    """The controller :func:`rerun_spec` would give for this gain and scale, without
    building a whole spec (which costs more than the re-run)."""
    from dataclasses import replace

    from daq.trial.plugins import build_controller

    g = np.array(gain) * model_scale
    matrix = ((g[0, 0], g[0, 1]), (g[1, 0], g[1, 1]))
    plant = replace(prepared.settings.plant, matrix_deg=matrix)
    settings = replace(prepared.settings, plant=plant)
    return law_of(build_controller(prepared.spec.controller, settings))


def rerun_many(
    logs: Sequence[ClosedLoopLog],
    params: LimbParams,
    unknowns: LoopUnknowns,
    *,
    gain: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> list[Array]:
    """:func:`rerun` of each log on the batch path (noiseless limb, no thermal budget): the
    reading at each log time. The limb's identified gain (``gain``, if already known), its
    noiseless form and each controller are built once for all the logs.

    A limb whose identified gain is singular (a fit may probe one) has no controller
    model to invert: its trials cannot start, and read 0 throughout, as a re-run that
    stops before its first tick (:func:`at_log_times`)."""
    from daq.sim.batch import run_closed_loop

    gain = gain or identified_gain_matrix(params)
    limb = noiseless(params)
    laws: dict[tuple[str, float, float], LinearLaw | None] = {}
    out = []
    for log in logs:
        prepared = _prepared(log, unknowns)
        key = (log.controller, log.kp, log.ki)
        if key not in laws:
            try:
                laws[key] = _law(prepared, gain, unknowns.model_scale)
            except ValueError:  # the controller's settings: a singular gain matrix
                laws[key] = None
        law = laws[key]
        if law is None:
            out.append(np.zeros((len(log.times), 2)))
            continue
        safety = prepared.spec.safety
        result = run_closed_loop(
            limb, law, prepared.reference, rate_hz=unknowns.rate_hz,
            ticks=prepared.ticks, angle_limit_deg=safety.angle_limit_deg,
            sensor_range_deg=safety.sensor_range_deg, stall_s=safety.stall_s,
            silence_s=safety.silence_s,
        )  # fmt: skip
        out.append(at_log_times(log, result.times, result.measured))
    return out


def rerun_batch(
    log: ClosedLoopLog,
    params: LimbParams,
    unknowns: LoopUnknowns,
    *,
    gain: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> Array:
    """:func:`rerun` on the batch path (noiseless limb): the reading at each log time."""
    return rerun_many([log], params, unknowns, gain=gain)[0]


def at_log_times(log: ClosedLoopLog, times: Array, angles: Array) -> Array:
    """The newest simulated reading at or before each log time; an aborted re-run holds its
    last reading to the end (scored as it is, never dropped)."""
    out = np.zeros((len(log.times), 2))
    if len(times) == 0:
        return out
    index = np.clip(np.searchsorted(times, log.times + 1e-9, side="right") - 1, 0, None)
    out[:] = angles[np.minimum(index, len(times) - 1)]
    return out


# -- the joint fit and the calibration: daq.model.joint, daq.model.calibration ------------
SCALE_BOUNDS = fit_module.SCALE_BOUNDS

_MOVED = {
    **dict.fromkeys(
        (
            "JointFit",
            "closed_loop_residuals",
            "closed_loop_parts",
            "WEIGHTINGS",
            "closed_loop_divisors",
            "fit_joint",
            "gauss_newton_uncertainty",
            "autocorrelation_factor",
            "fit_joint_from_starts",
            "best_start_scale",
        ),
        "joint",
    ),
    **dict.fromkeys(
        (
            "LogScore",
            "score_log",
            "load_data",
            "FullCalibration",
            "calibrate_all",
            "Validation",
            "validate_all",
        ),
        "calibration",
    ),
}


def __getattr__(name: str) -> Any:
    # Still importable from here. Imported on first use: both modules import this one.
    module = _MOVED.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"daq.model.{module}"), name)

"""The simulated limb in closed loop: how strong the loop is with each controller model.

The simulator (:mod:`daq.sim`) knows nothing of controllers; this module brings the two
together for ``daq model show`` and the closed-loop calibration.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from controllers import PlantModel
from daq.errors import ConfigError
from daq.samples import Outcome, TickSample
from daq.sim.batch import LinearLaw
from daq.sim.model import identified_gain_matrix
from daq.sim.params import LimbParams

if TYPE_CHECKING:
    from daq.trial import TrialSpec

Array = NDArray[np.float64]


def loop_gains(params: LimbParams) -> dict[str, Any]:
    """The identified matrix and, per controller model, the singular values of G_sim·G_model⁻¹:
    how much stronger (or weaker) the loop is than the controller's design assumes."""
    identified = identified_gain_matrix(params)
    g_sim = np.array(identified)
    out: dict[str, Any] = {}
    for units in ("si", "lab-mm", "identified"):
        model = PlantModel(
            units=units,
            matrix_deg=identified if units == "identified" else None,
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
    from daq.errors import InputFileError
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


class _Collector:
    """Keeps each tick's measurement: the subscriber of a re-run trial."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.angles: list[tuple[float, float]] = []

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, sample: TickSample) -> None:
        self.times.append(sample.time_s)
        self.angles.append((sample.yaw_deg, sample.pitch_deg))

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        pass


def rerun_spec(log: ClosedLoopLog, params: LimbParams, unknowns: LoopUnknowns) -> TrialSpec:
    """The recorded trial as a spec for the simulated limb, with the unknowns filled in."""
    from daq.safety import SafetyLimits
    from daq.trial import TrialSpec

    g = np.array(identified_gain_matrix(params)) * unknowns.model_scale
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
        # The lab ran no host-side thermal budget; the angle limits stay.
        safety=SafetyLimits(thermal_max_mean_duty=1.0),
        label="rerun",
    )


def rerun(
    log: ClosedLoopLog, params: LimbParams, unknowns: LoopUnknowns, *, seed: int = 0
) -> Array:
    """Re-run ``log``'s trial on the simulated limb through the timing loop, with the same
    controller code as ``daq run``; the simulated sensor reading at each log time (the
    newest tick at or before it)."""
    import asyncio

    from daq.clock import VirtualClock
    from daq.drivers.replay import RecordedReference
    from daq.drivers.sim import SimDriver
    from daq.loop import TimingLoop
    from daq.safety import SafetyMonitor

    spec = rerun_spec(log, params, unknowns)
    clock = VirtualClock()
    collector = _Collector()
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

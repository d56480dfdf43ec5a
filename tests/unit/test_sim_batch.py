"""The batch path gives the timing loop's samples, tick for tick, to 1e-9."""

from __future__ import annotations

import asyncio
from typing import Any

import numpy as np
import pytest

from daq.core.clock import VirtualClock
from daq.core.errors import ConfigError
from daq.core.loop import TimingLoop
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.core.samples import Outcome, TickSample
from daq.drivers.sim import SimDriver
from daq.model.closedloop import law_of, tick_reference
from daq.sim.batch import run_closed_loop
from daq.sim.params import LimbParams, with_overrides
from daq.trial.spec import TrialSpec


class Rows:
    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []
        self.outcome: Outcome | None = None

    def start(self, info: dict[str, Any]) -> None:
        pass

    def sample(self, s: TickSample) -> None:
        self.rows.append(
            (s.time_s, s.yaw_deg, s.pitch_deg, s.sensor_sequence, s.u1_unsaturated,
             s.u2_unsaturated, s.u1, s.u2)
        )  # fmt: skip

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Outcome) -> None:
        self.outcome = outcome


def noiseless(**bend: float) -> LimbParams:
    return with_overrides(
        LimbParams(), sensor={"noise_deg": 0.0}, link={"jitter_s": 0.0}, bend=bend
    )


def both_ways(spec: TrialSpec, params: LimbParams) -> tuple[Rows, np.ndarray, str]:
    clock = VirtualClock()
    rows = Rows()
    settings = spec.loop_settings()
    loop = TimingLoop(
        SimDriver(clock, params),
        spec.make_controller(),
        spec.make_reference(),
        clock,
        settings,
        SafetyMonitor(spec.safety, settings.period_s),
        [rows],
    )
    asyncio.run(loop.run({}))
    reference = tick_reference(spec.make_reference(), spec.rate_hz, settings.ticks)
    result = run_closed_loop(
        params,
        law_of(spec.make_controller()),
        reference,
        rate_hz=spec.rate_hz,
        ticks=settings.ticks,
        angle_limit_deg=spec.safety.angle_limit_deg,
        stall_s=spec.safety.stall_s,
    )
    batch = np.column_stack(
        [result.times, result.measured, result.sequence, result.unsaturated, result.applied]
    )
    return rows, batch, result.aborted


NO_BUDGET = SafetyLimits(thermal_max_mean_duty=1.0, stall_s=1e6)
"""A noiseless limb at rest reads the same for seconds: no stall check, no thermal budget."""


@pytest.mark.parametrize(
    ("controller", "reference", "rate", "params", "extra"),
    [
        ("svd-hanus", "figure8", 100.0, noiseless(), {}),
        ("svd-hanus", "paper", 50.0, noiseless(creep_gain=0.8, creep_time_s=5.0), {"kp": 0.5}),
        ("svd-pi", "circle", 100.0, noiseless(creep_gain=0.3), {"pi_form": "parallel"}),
        ("diag-pi", "figure8", 20.0, noiseless(), {"discretisation": "zoh"}),
        (
            "svd-pi",
            "figure8",
            100.0,
            with_overrides(noiseless(), actuators={"antagonist_cooling": 1.5}),
            {},
        ),
    ],
)
def test_the_batch_path_gives_the_timing_loop_s_samples(
    controller: str, reference: str, rate: float, params: LimbParams, extra: dict[str, Any]
) -> None:
    spec = TrialSpec(
        controller=controller,
        reference=reference,
        duration_s=25.0,
        rate_hz=rate,
        safety=NO_BUDGET,
        **{"plant_units": "si", **extra},
    )
    loop, batch, aborted = both_ways(spec, params)
    assert loop.outcome is not None and loop.outcome.exit_status == "success" and not aborted
    timing = np.array(loop.rows)
    assert timing.shape == batch.shape
    assert np.max(np.abs(timing - batch)) < 1e-9
    assert np.ptp(timing[:, 1]) > 20  # it really moved
    saturated = np.mean(np.abs(timing[:, 6:]) >= 0.999)
    if reference in ("figure8", "circle"):
        assert saturated > 0.01  # the saturation branch was exercised


@pytest.mark.parametrize(
    ("reference", "limits", "why"),
    [
        # The on-board filter and deadzone, and an angle limit the figure eight crosses.
        ("figure8", SafetyLimits(thermal_max_mean_duty=1.0, angle_limit_deg=40.0), "angle limit"),
        # A step holds zero for 6 s first: a noiseless sensor at rest reads 0 for 2 s.
        ("step", SafetyLimits(thermal_max_mean_duty=1.0), "sensor stalled"),
    ],
)
def test_the_batch_path_stops_where_the_timing_loop_aborts(
    reference: str, limits: SafetyLimits, why: str
) -> None:
    params = with_overrides(noiseless(), sensor={"filter_hz": 20.0, "deadzone_deg": 0.5})
    spec = TrialSpec(reference=reference, amplitude_deg=60.0, duration_s=20.0, safety=limits)
    loop, batch, aborted = both_ways(spec, params)
    assert loop.outcome is not None and loop.outcome.exit_status == "abort"
    assert why in loop.outcome.reason and aborted == why
    timing = np.array(loop.rows)
    assert timing.shape == batch.shape and len(timing) < spec.loop_settings().ticks
    assert np.max(np.abs(timing - batch)) < 1e-9


def test_the_batch_path_refuses_a_reference_that_does_not_cover_the_ticks() -> None:
    spec = TrialSpec(duration_s=1.0)
    law = law_of(spec.make_controller())
    with pytest.raises(ConfigError, match="one reference per tick"):
        run_closed_loop(noiseless(), law, np.zeros((10, 2)), rate_hz=100.0, ticks=100)


def test_antagonist_cooling_changes_the_batch_path_s_trial() -> None:
    """The coupled case above is not the uncoupled one in disguise."""
    spec = TrialSpec(reference="figure8", duration_s=15.0, plant_units="si", safety=NO_BUDGET)
    law = law_of(spec.make_controller())
    ticks = spec.loop_settings().ticks
    reference = tick_reference(spec.make_reference(), spec.rate_hz, ticks)
    measured = [
        run_closed_loop(
            with_overrides(noiseless(), actuators={"antagonist_cooling": faster}),
            law,
            reference,
            rate_hz=spec.rate_hz,
            ticks=ticks,
        ).measured
        for faster in (0.0, 1.5)
    ]
    assert np.max(np.abs(measured[0] - measured[1])) > 1.0

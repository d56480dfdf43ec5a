"""The step-response metrics of ``daq report --compare`` on signals with known answers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
import pytest
from scipy.optimize import brentq

from daq.analysis.metrics import (
    STEADY_WINDOW_S,
    overshoot,
    rise_time,
    settling_time,
    steady_state_error,
    step_response,
)

RATE_HZ = 100.0


def first_order(tau: float, size: float, hold_s: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """A first-order lag's response to a step of ``size`` at t = 0, sampled at 100 Hz."""
    t = np.arange(0.0, hold_s, 1.0 / RATE_HZ)
    return t, size * (1.0 - np.exp(-t / tau))


@pytest.mark.parametrize("size", [30.0, -30.0])
@pytest.mark.parametrize("tau", [0.3, 1.0, 2.0])
def test_a_first_order_lag_rises_in_tau_ln_9_and_settles_in_tau_ln_20(
    tau: float, size: float
) -> None:
    t, y = first_order(tau, size)
    # Linear interpolation between 10 ms samples of an exponential: well under 1 ms off.
    assert rise_time(t, y, 0.0, size) == pytest.approx(tau * math.log(9), abs=1e-3)
    assert settling_time(t, y, 0.0, size) == pytest.approx(tau * math.log(20), abs=1e-3)
    assert overshoot(y, 0.0, size) == 0.0


def test_a_step_from_an_offset_is_measured_from_where_it_starts() -> None:
    t, y = first_order(1.0, 20.0)
    shifted = y + 10.0  # from 10° to 30°
    assert rise_time(t, shifted, 10.0, 30.0) == pytest.approx(math.log(9), abs=1e-3)
    assert rise_time(t, shifted, 0.0, 30.0) != pytest.approx(math.log(9), abs=1e-2)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_an_underdamped_second_order_overshoots_as_the_textbook_says(zeta: float) -> None:
    wn = 4.0
    wd = wn * math.sqrt(1 - zeta**2)

    def response(t: Any) -> Any:
        decay = np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2)
        return 30.0 * (1 - decay * np.sin(wd * t + math.acos(zeta)))

    t = np.arange(0.0, 10.0, 1e-3)
    y = response(t)
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert overshoot(y, 0.0, 30.0) == pytest.approx(expected, rel=1e-4)
    # Settled: the continuous response's last crossing of the ±5 % band, found by root
    # finding on the formula (between the last coarse grid points on either side of it).
    outside = np.abs(response(t) / 30.0 - 1.0) > 0.05
    last = int(np.flatnonzero(outside)[-1])
    exact = brentq(lambda s: abs(response(s) / 30.0 - 1.0) - 0.05, t[last], t[last + 1])
    assert settling_time(t, y, 0.0, 30.0) == pytest.approx(exact, abs=1e-5)
    # And never later than where the decay envelope itself is inside the band.
    envelope = math.log(20 / math.sqrt(1 - zeta**2)) / (zeta * wn)
    assert settling_time(t, y, 0.0, 30.0) <= envelope


def test_a_response_that_never_reaches_90_percent_has_no_rise_time() -> None:
    t, y = first_order(1.0, 30.0)
    assert math.isnan(rise_time(t, 0.85 * y, 0.0, 30.0))


def test_a_response_outside_the_band_at_the_end_did_not_settle() -> None:
    t, y = first_order(1.0, 30.0)
    assert math.isnan(settling_time(t, 0.9 * y, 0.0, 30.0))  # holds at 27°: 10 % short
    assert settling_time(t, np.full_like(t, 30.2), 0.0, 30.0) == 0.0  # in the band throughout


def test_the_settling_band_is_a_setting() -> None:
    t, y = first_order(1.0, 30.0)
    assert settling_time(t, y, 0.0, 30.0, band=0.02) == pytest.approx(math.log(50), abs=1e-3)


def test_steady_state_error_is_the_signed_shortfall_over_the_final_window() -> None:
    t = np.arange(0.0, 10.0, 0.01)
    short = np.where(t < 5, 0.0, 27.0)
    assert steady_state_error(t, short, 30.0, 30.0) == pytest.approx(3.0)
    assert steady_state_error(t, -short, -30.0, -30.0) == pytest.approx(3.0)  # either way
    beyond = np.where(t < 5, 0.0, 32.0)
    assert steady_state_error(t, beyond, 30.0, 30.0) == pytest.approx(-2.0)
    # Only the last STEADY_WINDOW_S count: a ramp's mean over its final 2 s.
    ramp = 3.0 * t
    final = t >= t[-1] - STEADY_WINDOW_S
    assert steady_state_error(t, ramp, 30.0, 30.0) == pytest.approx(
        float(np.mean(30.0 - ramp[final]))
    )


def step_frame(tau_yaw: float, tau_pitch: float, *, target: float = 30.0) -> pd.DataFrame:
    """A recording's frame: at rest, a step on at 1 s, off at 9 s, end at 10 s."""
    t = np.arange(0.0, 10.0, 1.0 / RATE_HZ)
    on, off = 1.0, 9.0
    held = (t >= on) & (t < off)
    reference = np.where(held, target, 0.0)
    since = np.clip(t - on, 0.0, None)
    yaw = np.where(held, target * (1 - np.exp(-since / tau_yaw)), 0.0)
    pitch = np.where(held, target * (1 - np.exp(-since / tau_pitch)), 0.0)
    frame = pd.DataFrame(
        {
            "time_s": t,
            "yaw_deg": yaw,
            "pitch_deg": pitch,
            "reference_yaw_deg": reference,
            "reference_pitch_deg": reference,
        }
    )
    frame.attrs["trial"] = {
        "reference": {
            "kind": "step",
            "target_deg": [target, target],
            "on_s": on,
            "off_s": off,
            "window_s": [on + 0.2, off],
        }
    }
    return frame


@pytest.mark.parametrize("target", [30.0, -30.0])
def test_a_recordings_step_response_is_measured_per_axis_over_its_hold(target: float) -> None:
    found = step_response(step_frame(0.5, 1.5, target=target))
    assert found is not None
    for axis, tau in (("yaw", 0.5), ("pitch", 1.5)):
        assert found[axis].rise_time_s == pytest.approx(tau * math.log(9), abs=1e-3)
        assert found[axis].settling_time_s == pytest.approx(tau * math.log(20), abs=1e-3)
        assert found[axis].overshoot_pct == 0.0
    # Over the hold's last 2 s (7-9 s, 6-8 s after the step), the lag's mean shortfall.
    since = np.arange(700, 900) / RATE_HZ - 1.0
    expected = float(np.mean(30.0 * np.exp(-since / 1.5)))
    assert found["pitch"].steady_state_error_deg == pytest.approx(expected, rel=1e-9)


def test_a_recording_of_another_reference_has_no_step_response() -> None:
    frame = step_frame(0.5, 0.5)
    frame.attrs["trial"] = {"reference": {"kind": "figure8"}}
    assert step_response(frame) is None


def test_a_step_recording_that_ended_before_the_step_has_no_step_response() -> None:
    frame = step_frame(0.5, 0.5)
    assert step_response(frame[frame["time_s"] < 0.9]) is None

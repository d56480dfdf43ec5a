from __future__ import annotations

import math

import numpy as np
import pytest

from daq.core.errors import ConfigError, SafetyError
from daq.core.safety import SafetyLimits, SafetyMonitor, ThermalBudget
from daq.core.samples import LimitFlag, Measurement

PERIOD = 0.01


def test_thermal_budget_holds_every_window_and_keeps_direction() -> None:
    budget = ThermalBudget(window_s=5.0, max_mean_duty=0.4)
    wanted = np.array([0.9, -0.3])
    applied = []
    for k in range(3000):
        u, _ = budget.limit(wanted, k * PERIOD, PERIOD)
        applied.append(u)
        # Scaled as a whole (possibly to zero when the budget is spent): same direction.
        assert u[0] * wanted[1] == pytest.approx(u[1] * wanted[0])
        assert u[0] * wanted[0] >= 0
    u1 = np.array(applied)[:, 0]
    window = round(5.0 / PERIOD)
    means = np.convolve(u1, np.ones(window) / window, mode="valid")
    assert means.max() <= 0.4 + 1e-9
    # The budget bites, but it does not starve the coil: the mean settles at the budget.
    assert means[-1] == pytest.approx(0.4, rel=0.02)


def held_means(times: list[float], applied: list[float], window: float, end: float) -> np.ndarray:
    """The true mean duty over every window, each command held until the next one."""
    grid = np.arange(0.0, end, 0.001)
    index = np.searchsorted(np.array(times), grid, side="right") - 1
    duty = np.array(applied)[index]
    n = round(window / 0.001)
    return np.convolve(duty, np.ones(n) / n, mode="valid")


def test_skipped_ticks_are_charged_for_the_time_they_were_held() -> None:
    # The loop falls behind: each command is held for 3.5 periods, not one.
    budget = ThermalBudget(window_s=5.0, max_mean_duty=0.4)
    times, applied = [], []
    t = 0.0
    while t < 30.0:
        u, _ = budget.limit(np.array([1.0, 0.0]), t, PERIOD)
        times.append(t)
        applied.append(float(u[0]))
        t += 3.5 * PERIOD
    means = held_means(times, applied, 5.0, 30.0)
    # Only the last command's overshoot past its expected period can exceed the budget.
    assert means.max() <= 0.4 + 2.5 * PERIOD / 5.0 + 1e-9
    assert means[-1] == pytest.approx(0.4, rel=0.03)


def test_input_limit_scales_the_whole_command() -> None:
    monitor = SafetyMonitor(SafetyLimits(input_limit=0.5, thermal_max_mean_duty=1.0), PERIOD)
    u, flags = monitor.limit(np.array([1.0, 0.5]), 0.0)
    np.testing.assert_allclose(u, [0.5, 0.25])
    assert flags == LimitFlag.INPUT_LIMIT


def test_thermal_flag_is_raised_when_the_budget_bites() -> None:
    monitor = SafetyMonitor(SafetyLimits(thermal_window_s=1.0, thermal_max_mean_duty=0.5), PERIOD)
    flags = [monitor.limit(np.array([1.0, 0.0]), k * PERIOD)[1] for k in range(100)]
    assert flags[0] == LimitFlag.NONE
    assert LimitFlag.THERMAL in flags[-1]


def reading(t: float, yaw: float, pitch: float, seq: int) -> Measurement:
    return Measurement(t, yaw, pitch, seq)


@pytest.mark.parametrize(
    ("yaw", "message"),
    [
        (math.nan, "sensor fault"),
        (math.inf, "sensor fault"),
        (400.0, "out of range"),
        (155.0, "angle limit"),
    ],
)
def test_bad_readings_abort(yaw: float, message: str) -> None:
    monitor = SafetyMonitor(SafetyLimits(), PERIOD)
    with pytest.raises(SafetyError, match=message):
        monitor.check(reading(0.0, yaw, 0.0, 0), 0.0)


def test_a_frozen_sensor_is_detected_and_a_noisy_one_is_not() -> None:
    limits = SafetyLimits(stall_s=1.0)
    noisy = SafetyMonitor(limits, PERIOD)
    for k in range(500):
        noisy.check(reading(k * PERIOD, 10 + 0.03125 * (k % 3), 5.0, k), k * PERIOD)
    frozen = SafetyMonitor(limits, PERIOD)
    for k in range(100):
        frozen.check(reading(k * PERIOD, 30.0, 35.0, k), k * PERIOD)
    with pytest.raises(SafetyError, match="stalled"):
        frozen.check(reading(1.0, 30.0, 35.0, 100), 1.0)


def test_silence_is_detected() -> None:
    monitor = SafetyMonitor(SafetyLimits(silence_s=0.5), PERIOD)
    for k in range(50):
        monitor.check(reading(0.0, 1.0, 2.0, 7), k * PERIOD)
    with pytest.raises(SafetyError, match="silent"):
        monitor.check(reading(0.0, 1.0, 2.0, 7), 0.5)


def test_limits_are_validated() -> None:
    with pytest.raises(ConfigError):
        SafetyLimits(input_limit=1.5)
    with pytest.raises(ConfigError):
        SafetyLimits(thermal_window_s=0)


def test_a_stall_after_any_command_never_overruns_a_budget_that_keeps_room_for_the_hold() -> None:
    # Saturated commands every period, and after every 75th the host stops for 0.35 s while
    # the limb holds the command until its 0.25 s watchdog switches the coils off.
    hold = 0.25
    budget = ThermalBudget(window_s=5.0, max_mean_duty=0.4, hold_s=hold)
    times, applied = [], []
    t = 0.0
    for k in range(4000):
        u, _ = budget.limit(np.array([1.0, 0.0]), t, hold)
        times.append(t)
        applied.append(float(u[0]))
        t += 0.35 if k % 75 == 74 else PERIOD
    times.append(t)
    applied.append(0.0)
    grid = np.arange(0.0, t, 0.001)
    index = np.searchsorted(np.array(times), grid, side="right") - 1
    held = np.array(applied)[index] * (grid - np.array(times)[index] < hold)
    n = round(5.0 / 0.001)
    means = np.convolve(held, np.ones(n) / n, mode="valid")
    assert means.max() <= 0.4 + 1e-3  # the grid's own rounding
    assert means.max() > 0.39
    budget.finish(t)
    assert budget.worst_mean_duty() == pytest.approx(means.max(), abs=0.01)


def test_a_monitor_keeps_room_for_the_drivers_hold() -> None:
    limits = SafetyLimits(thermal_window_s=1.0, thermal_max_mean_duty=0.4)
    nominal, bounded = SafetyMonitor(limits, PERIOD), SafetyMonitor(limits, PERIOD)
    bounded.hold_commands_at_most(0.25)
    # A first command held 0.2 s leaves 0.2 duty-seconds: less than a 0.25 s hold at full duty.
    for monitor in (nominal, bounded):
        monitor.limit(np.array([1.0, 0.0]), 0.0)
    u_nominal, _ = nominal.limit(np.array([1.0, 0.0]), 0.2)
    u_bounded, flags = bounded.limit(np.array([1.0, 0.0]), 0.2)
    assert u_nominal[0] == 1.0
    assert u_bounded[0] == pytest.approx(0.2 / 0.25)
    assert LimitFlag.THERMAL in flags
    with pytest.raises(ConfigError, match="command hold"):
        bounded.hold_commands_at_most(0.0)

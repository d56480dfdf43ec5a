from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from controllers import make_controller
from daq.core.clock import VirtualClock
from daq.core.errors import LinkLostError
from daq.core.loop import LoopSettings, TimingLoop
from daq.core.references import Step
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.testing import CollectingSubscriber, ScriptedDriver

RATE = 100.0
PERIOD = 1.0 / RATE


def build(driver: ScriptedDriver, clock: VirtualClock, duration: float = 2.0):
    subscriber = CollectingSubscriber()
    loop = TimingLoop(
        driver,
        make_controller("svd-hanus"),
        Step(amplitude_deg=10.0, on_s=0.1, off_s=1.5),
        clock,
        LoopSettings(rate_hz=RATE, duration_s=duration),
        SafetyMonitor(SafetyLimits(stall_s=100.0), PERIOD),
        [subscriber],
    )
    return loop, subscriber


def noisy(t: float) -> tuple[float, float]:
    # Never bit-identical twice, so the stall check stays quiet.
    return (math.sin(37 * t), math.cos(41 * t))


def test_ticks_follow_absolute_deadlines() -> None:
    clock = VirtualClock(start=1000.0)
    # Each read costs 40 % of a period: the period must not stretch.
    driver = ScriptedDriver(clock, noisy, read_cost_s=lambda k: 0.4 * PERIOD)
    loop, sub = build(driver, clock)
    outcome = asyncio.run(loop.run({}))
    assert outcome.exit_status == "success"
    assert outcome.ticks == 200 and outcome.overruns == 0
    assert [s.tick for s in sub.samples] == list(range(200))
    np.testing.assert_allclose([s.time_s for s in sub.samples], np.arange(200) * PERIOD)
    # The reads happened 0.4 period into each tick, on schedule.
    sensor_times = np.array([s.sensor_time_s for s in sub.samples])
    np.testing.assert_allclose(np.diff(sensor_times), PERIOD, atol=1e-9)
    assert sub.outcomes == [outcome]


def test_lateness_is_recorded_and_overruns_skip_missed_ticks() -> None:
    clock = VirtualClock()
    costs = {10: 1.5 * PERIOD, 50: 2.5 * PERIOD}
    driver = ScriptedDriver(clock, noisy, read_cost_s=lambda k: costs.get(k, 0.0))
    loop, sub = build(driver, clock)
    outcome = asyncio.run(loop.run({}))
    by_tick = {s.tick: s for s in sub.samples}
    # Tick 10's read ran 1.5 periods long: tick 11 starts half a period late, nothing skipped.
    assert by_tick[11].lateness_s == pytest.approx(0.5 * PERIOD)
    assert 11 in by_tick and 12 in by_tick
    # Read 50 (tick 50) took 2.5 periods: tick 51 is skipped, tick 52 runs half a period late.
    assert 51 not in by_tick
    assert by_tick[52].lateness_s == pytest.approx(0.5 * PERIOD)
    assert outcome.overruns == 1
    assert outcome.ticks == 199
    # The worst lateness is the one that made the loop skip: tick 51, 1.5 periods late.
    assert outcome.max_lateness_s == pytest.approx(1.5 * PERIOD)
    overruns = [(t, message) for t, kind, message in sub.events if kind == "overrun"]
    assert len(overruns) == 1
    assert overruns[0][0] == pytest.approx(51 * PERIOD)
    assert "skipped 1 tick" in overruns[0][1]


def test_normal_end_commands_the_actuators_off() -> None:
    clock = VirtualClock()
    driver = ScriptedDriver(clock, noisy)
    loop, sub = build(driver, clock)
    asyncio.run(loop.run({}))
    assert np.any(driver.sent[-2] != 0), "the step should have driven the coils"
    np.testing.assert_array_equal(driver.sent[-1], [0.0, 0.0])
    assert driver.closed == 1
    assert "actuators" in [kind for _, kind, _ in sub.events]


def test_safety_stop_ends_with_abort_and_zero_command() -> None:
    clock = VirtualClock()
    driver = ScriptedDriver(clock, lambda t: (math.nan, 0.0) if t > 0.5 else noisy(t))
    loop, sub = build(driver, clock)
    outcome = asyncio.run(loop.run({}))
    assert outcome.exit_status == "abort"
    assert "sensor fault" in outcome.reason
    np.testing.assert_array_equal(driver.sent[-1], [0.0, 0.0])
    assert sub.outcomes == [outcome]


def test_link_loss_ends_with_link_lost_and_zero_command() -> None:
    clock = VirtualClock()
    driver = ScriptedDriver(
        clock, noisy, fail_at=lambda k: LinkLostError("limb went away") if k == 30 else None
    )
    loop, _ = build(driver, clock)
    outcome = asyncio.run(loop.run({}))
    assert outcome.exit_status == "link-lost"
    assert outcome.ticks == 30
    np.testing.assert_array_equal(driver.sent[-1], [0.0, 0.0])


def test_unexpected_error_is_reraised_after_a_safe_stop() -> None:
    clock = VirtualClock()

    def broken(k: int) -> None:
        if k == 5:
            raise ZeroDivisionError("bug")
        return None

    driver = ScriptedDriver(clock, noisy, fail_at=broken)
    loop, sub = build(driver, clock)
    with pytest.raises(ZeroDivisionError):
        asyncio.run(loop.run({}))
    assert loop.outcome is not None and loop.outcome.exit_status == "fail"
    assert "internal error" in loop.outcome.reason
    np.testing.assert_array_equal(driver.sent[-1], [0.0, 0.0])
    assert sub.outcomes == [loop.outcome]


def test_cancellation_stops_safely_and_propagates() -> None:
    clock = VirtualClock(yield_every=1)
    driver = ScriptedDriver(clock, noisy)
    loop, _ = build(driver, clock, duration=100.0)

    async def main() -> None:
        task = asyncio.create_task(loop.run({}))
        for _ in range(20):
            await asyncio.sleep(0)
        task.cancel()
        await task

    with pytest.raises(asyncio.CancelledError):
        asyncio.run(main())
    assert loop.outcome is not None
    assert loop.outcome.exit_status == "abort" and "interrupted" in loop.outcome.reason
    assert 0 < loop.outcome.ticks < 100
    np.testing.assert_array_equal(driver.sent[-1], [0.0, 0.0])
    assert driver.closed == 1


@pytest.mark.parametrize(
    ("rate", "duration", "message"),
    [
        (0.0, 1.0, "rate"),
        (-5.0, 1.0, "rate"),
        (100.0, 0.0, "duration"),
        (100.0, -1.0, "duration"),
        (100.0, math.inf, "duration"),
    ],
)
def test_loop_settings_refuse_nonsense(rate: float, duration: float, message: str) -> None:
    from daq.core.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        LoopSettings(rate_hz=rate, duration_s=duration)


def test_a_failed_connect_raises_before_any_subscriber_starts() -> None:
    from daq.core.errors import DeviceNotFoundError

    clock = VirtualClock()
    driver = ScriptedDriver(clock, noisy, connect_error=DeviceNotFoundError("no limb on /dev/x"))
    loop, sub = build(driver, clock)
    with pytest.raises(DeviceNotFoundError):
        asyncio.run(loop.run({}))
    assert sub.info is None and sub.outcomes == [], "no recording may be started"
    assert driver.closed == 1, "a half-open link is still closed"


def test_the_recording_describes_the_driver_as_connected() -> None:
    clock = VirtualClock()
    driver = ScriptedDriver(clock, noisy)
    loop, sub = build(driver, clock, duration=0.1)
    asyncio.run(loop.run({"driver": {"name": "before connect"}}))
    assert sub.info is not None and sub.info["driver"] == {"name": "scripted"}

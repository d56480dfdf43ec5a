"""The wall clock's sleep-then-spin, its adaptive margin, the frozen heap and --rt-priority.

All on simulated time: the wall clock takes its monotonic clock and its sleeps injected, so
its logic runs here without waiting, whatever the machine's load.
"""

from __future__ import annotations

import asyncio
import gc
import json
import os
from collections.abc import Iterator
from typing import Any

import pytest

from controllers import make_controller
from daq.core.clock import SleepMargin, VirtualClock, WallClock
from daq.core.errors import ConfigError
from daq.core.loop import LoopSettings, TimingLoop
from daq.core.references import Step
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.testing import CollectingSubscriber, ScriptedDriver

SPIN_STEP_S = 5e-6
"""How long one turn of the event loop takes on the simulated machine."""


class SimulatedHost:
    """A monotonic clock and an ``asyncio.sleep`` that oversleeps by scripted amounts."""

    def __init__(self, oversleeps: Iterator[float]) -> None:
        self.t = 100.0
        self.oversleeps = oversleeps
        self.sleeps: list[float] = []
        self.yields = 0

    def monotonic(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += seconds + next(self.oversleeps)

    async def yield_(self) -> None:
        self.yields += 1
        self.t += SPIN_STEP_S

    def clock(self, margin: SleepMargin | None = None) -> WallClock:
        return WallClock(margin, monotonic=self.monotonic, sleep=self.sleep, yield_=self.yield_)


def constant(value: float) -> Iterator[float]:
    while True:
        yield value


def test_sleep_then_spin_meets_the_deadline_despite_a_millisecond_of_oversleep() -> None:
    host = SimulatedHost(constant(0.9e-3))  # what epoll's whole milliseconds cost
    clock = host.clock()

    async def ticks() -> list[float]:
        lateness = []
        for k in range(1, 201):
            deadline = 100.0 + k * 0.002  # 500 Hz
            await clock.sleep_until(deadline)
            lateness.append(host.t - deadline)
        return lateness

    lateness = asyncio.run(ticks())
    assert min(lateness) >= 0.0
    assert max(lateness) <= SPIN_STEP_S  # one event-loop turn, never a millisecond
    assert host.yields > 0 and clock.spins > 0  # it kept serving the event loop


def test_a_plain_sleep_would_have_been_late() -> None:
    """The same host with no margin: every tick late by the oversleep (the old behaviour)."""
    host = SimulatedHost(constant(0.9e-3))
    clock = host.clock(SleepMargin(1e-6, floor_s=1e-6, ceiling_s=1e-6, guard_s=0.0))

    async def one() -> float:
        await clock.sleep_until(100.005)
        return host.t - 100.005

    assert asyncio.run(one()) == pytest.approx(0.9e-3, abs=SPIN_STEP_S)


def test_margin_widens_at_once_after_a_long_oversleep_and_narrows_slowly() -> None:
    margin = SleepMargin(2e-3, floor_s=1e-3, ceiling_s=10e-3, guard_s=0.3e-3, half_life_s=10.0)
    start = margin.value
    assert start == pytest.approx(2e-3)
    margin.observe(4e-3, 0.01)
    assert margin.value == pytest.approx(4.3e-3)
    margin.observe(0.1e-3, 0.01)
    assert 4.29e-3 < margin.value < 4.3e-3  # one punctual sleep barely narrows it
    for _ in range(999):  # ten seconds of punctual sleeps at 100 Hz: the peak halves
        margin.observe(0.1e-3, 0.01)
    assert margin.value == pytest.approx(2e-3 + 0.3e-3, rel=1e-6)
    for _ in range(10_000):
        margin.observe(0.1e-3, 0.01)
    assert margin.value == pytest.approx(1e-3)  # back down to the floor
    margin.observe(1.0, 0.01)
    assert margin.value == pytest.approx(10e-3)  # never beyond the ceiling


def test_the_margins_memory_is_in_seconds_whatever_the_rate() -> None:
    slow, fast = SleepMargin(), SleepMargin()
    slow.observe(2e-3, 0.0)
    fast.observe(2e-3, 0.0)
    for _ in range(100):  # a second at 100 Hz ...
        slow.observe(0.1e-3, 0.01)
    for _ in range(500):  # ... and at 500 Hz
        fast.observe(0.1e-3, 0.002)
    assert slow.value == pytest.approx(fast.value, rel=1e-9)
    assert slow.value > 2e-3  # a 2 ms oversleep a second ago is still covered


def test_an_oversleep_that_comes_back_every_second_is_covered_at_100_hz() -> None:
    # The host oversleeps 0.1 ms, and 2.2 ms once a second (a 1 % tail): after the first
    # such tick, none is late. A margin that forgot per sleep (0.995 a sleep: 40 % of the
    # peak gone within the second) let every one of them through about 0.6 ms late.
    def oversleeps() -> Iterator[float]:
        while True:
            yield 2.2e-3
            yield from [0.1e-3] * 99

    host = SimulatedHost(oversleeps())
    clock = host.clock()

    async def ticks() -> list[float]:
        lateness = []
        for k in range(1, 3001):
            deadline = 100.0 + k * 0.01
            await clock.sleep_until(deadline)
            lateness.append(host.t - deadline)
        return lateness

    lateness = asyncio.run(ticks())
    assert max(lateness[:1]) > 0.1e-3  # the first one surprises it
    assert max(lateness[1:]) <= SPIN_STEP_S


def test_the_clock_learns_a_larger_oversleep_and_stops_being_late() -> None:
    # The host starts oversleeping 2.2 ms (a loaded machine): the first tick is late, and
    # from the next one on the margin covers it.
    host = SimulatedHost(constant(2.2e-3))
    clock = host.clock()

    async def ticks() -> list[float]:
        lateness = []
        for k in range(1, 51):
            deadline = 100.0 + k * 0.01
            await clock.sleep_until(deadline)
            lateness.append(host.t - deadline)
        return lateness

    lateness = asyncio.run(ticks())
    assert lateness[0] > 0.1e-3
    assert max(lateness[1:]) <= SPIN_STEP_S
    assert clock.margin.value >= 2.2e-3


def test_it_spins_at_most_half_the_period_however_wide_the_margin() -> None:
    # A few 4 ms oversleeps (a busy moment) widen the margin beyond a 500 Hz period; spinning
    # that long would mean spinning all the time, which a busy machine punishes. It spins
    # at most half the period (but at least the margin's floor) and still meets the
    # deadlines once the sleeps are punctual again.
    def oversleeps() -> Iterator[float]:
        yield from [4e-3] * 5
        while True:
            yield 0.1e-3

    host = SimulatedHost(oversleeps())
    clock = host.clock()
    period = 0.002
    spin_limit = max(clock.margin.floor_s, 0.5 * period)

    async def ticks() -> list[tuple[float, int]]:
        out = []
        for k in range(1, 101):
            deadline = 100.0 + k * period
            before = host.yields
            await clock.sleep_until(deadline)
            out.append((host.t - deadline, host.yields - before))
        return out

    late_and_turns = asyncio.run(ticks())
    assert clock.margin.value > period  # the margin itself is still wide
    for lateness, turns in late_and_turns[20:]:
        assert lateness <= SPIN_STEP_S
        assert turns * SPIN_STEP_S <= spin_limit + SPIN_STEP_S


def test_a_late_call_still_yields_to_the_event_loop_once() -> None:
    host = SimulatedHost(constant(0.0))
    clock = host.clock()
    asyncio.run(clock.sleep_until(50.0))  # long past
    assert host.sleeps == [] and host.yields == 1


def build(
    clock: Any, subscriber: CollectingSubscriber, *, rt_priority: bool = False
) -> tuple[TimingLoop, ScriptedDriver]:
    driver = ScriptedDriver(VirtualClock(), lambda t: (float(t), -float(t)))
    loop = TimingLoop(
        driver,
        make_controller("svd-hanus"),
        Step(amplitude_deg=10.0, on_s=0.1, off_s=0.5),
        clock,
        LoopSettings(rate_hz=100.0, duration_s=0.3, rt_priority=rt_priority),
        SafetyMonitor(SafetyLimits(), 0.01),
        [subscriber],
    )
    return loop, driver


class FreezeWatcher(CollectingSubscriber):
    frozen_during: list[int]

    def __init__(self) -> None:
        super().__init__()
        self.frozen_during = []

    def sample(self, sample: Any) -> None:
        super().sample(sample)
        self.frozen_during.append(gc.get_freeze_count())


def test_the_heap_is_frozen_during_the_ticks_and_unfrozen_after() -> None:
    gc.unfreeze()
    watcher = FreezeWatcher()
    loop, _ = build(VirtualClock(), watcher)
    outcome = asyncio.run(loop.run({}))
    assert outcome.ok and len(watcher.frozen_during) == 30
    assert min(watcher.frozen_during) > 0
    assert gc.get_freeze_count() == 0


def test_the_heap_is_unfrozen_after_a_failed_trial_too() -> None:
    gc.unfreeze()
    sub = CollectingSubscriber()
    loop, driver = build(VirtualClock(), sub)
    driver.signal = lambda t: (float("nan"), 0.0)  # a sensor fault on the first tick
    outcome = asyncio.run(loop.run({}))
    assert outcome.exit_status == "abort"
    assert gc.get_freeze_count() == 0


@pytest.fixture
def scheduler(monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """os's scheduling calls, replaced: what was asked, and whether it is allowed."""
    state: dict[str, Any] = {"allowed": True, "calls": [], "affinity": {0, 1}}

    def setscheduler(pid: int, policy: int, param: Any) -> None:
        if policy == os.SCHED_FIFO and not state["allowed"]:
            raise PermissionError(1, "Operation not permitted")
        state["calls"].append((policy, param.sched_priority))

    def setaffinity(pid: int, cpus: Any) -> None:
        state["affinity"] = set(cpus)

    monkeypatch.setattr(os, "sched_setscheduler", setscheduler)
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: os.SCHED_OTHER)
    monkeypatch.setattr(os, "sched_setaffinity", setaffinity)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(state["affinity"]))
    return state


def fast_wall_clock() -> WallClock:
    host = SimulatedHost(constant(0.0))
    return host.clock()


def test_rt_priority_refused_is_one_clear_error_before_anything_starts(
    scheduler: dict[str, Any],
) -> None:
    scheduler["allowed"] = False
    sub = CollectingSubscriber()
    loop, driver = build(fast_wall_clock(), sub, rt_priority=True)
    with pytest.raises(ConfigError, match="not permitted to use SCHED_FIFO"):
        asyncio.run(loop.run({}))
    assert sub.info is None and sub.outcomes == []  # no recording was started
    assert driver.reads == 0 and driver.sent == []


def test_rt_priority_runs_the_trial_under_fifo_on_one_cpu_and_restores(
    scheduler: dict[str, Any],
) -> None:
    sub = CollectingSubscriber()
    loop, _ = build(fast_wall_clock(), sub, rt_priority=True)
    outcome = asyncio.run(loop.run({}))
    assert outcome.ok
    assert scheduler["calls"] == [(os.SCHED_FIFO, 50), (os.SCHED_OTHER, 0)]
    assert scheduler["affinity"] == {0, 1}  # restored after being pinned
    realtime = [message for _, kind, message in sub.events if kind == "realtime"]
    assert realtime == ["SCHED_FIFO priority 50, pinned to CPU 1"]


def test_rt_priority_is_ignored_on_simulated_time(scheduler: dict[str, Any]) -> None:
    scheduler["allowed"] = False
    sub = CollectingSubscriber()
    loop, _ = build(VirtualClock(), sub, rt_priority=True)
    assert asyncio.run(loop.run({})).ok
    assert scheduler["calls"] == []


def test_rt_priority_is_a_trial_setting_the_dry_run_shows(cli: Any, tmp_path: Any) -> None:
    result = cli("run", "--dry-run", "--realtime", "--rt-priority", "--out", tmp_path)
    assert result.code == 0
    assert json.loads(result.out)["rt_priority"] is True
    assert list(tmp_path.iterdir()) == []

"""Idle work: what the clocks do while they wait (the live panel's redraw, progress lines).

On the wall clock it runs before the sleep, only when its measured cost times the safety
factor fits before the wake (the deadline less the spin margin), never in the spin; on the
virtual clock at the turns it hands to the event loop; at most as often as it asks, in
wall time. All on scripted time: nothing here waits or reads the real clock.
"""

from __future__ import annotations

import asyncio
import logging
from io import StringIO
from pathlib import Path
from typing import ClassVar

import pytest
from rich.console import Console

import daq
from daq.cli.console import ProgressDisplay
from daq.core.clock import IdleWork, SleepMargin, VirtualClock, WallClock
from daq.core.samples import TickSample
from daq.core.views import VIEW_EVENT, View
from daq.trial.spec import TrialSpec, run_trial

MARGIN_S = 1e-3


class Host:
    """Scripted time: sleeps and event-loop turns advance it, nothing else does, and a job's
    work advances it by the cost the test gives it."""

    def __init__(self) -> None:
        self.t = 50.0
        self.spinning = False
        self.runs: list[tuple[float, float, bool]] = []
        """(start, end, during the spin) of every run of the work."""

    def monotonic(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += seconds

    async def yield_(self) -> None:
        self.spinning = True
        self.t += 5e-6

    def clock(self) -> WallClock:
        margin = SleepMargin(MARGIN_S, floor_s=MARGIN_S, ceiling_s=MARGIN_S)  # fixed
        return WallClock(margin, monotonic=self.monotonic, sleep=self.sleep, yield_=self.yield_)

    def work(self, costs: list[float]) -> Work:
        return Work(self, costs)

    async def wait(self, clock: WallClock, deadline: float) -> None:
        self.spinning = False
        await clock.sleep_until(deadline)


class Work:
    """A job taking ``costs[i]`` on its i-th run (the last one after that)."""

    def __init__(self, host: Host, costs: list[float]) -> None:
        self.host, self.costs, self.calls = host, costs, 0

    def __call__(self) -> None:
        cost = self.costs[min(self.calls, len(self.costs) - 1)]
        start = self.host.t
        self.host.t += cost
        self.host.runs.append((start, self.host.t, self.host.spinning))
        self.calls += 1


@pytest.mark.parametrize("left_ms", [0.5, 1.0, 1.5, 2.0, 2.4, 2.6, 3.0, 5.0, 9.0])
def test_work_runs_only_when_its_cost_fits_before_the_spin(left_ms: float) -> None:
    host = Host()
    clock = host.clock()
    cost = 1e-3
    job = clock.idle.add(host.work([cost]), every_s=1e-6)  # always due
    assert job.cost_s == pytest.approx(cost)
    deadline = host.t + left_ms * 1e-3  # the time left before the deadline
    asyncio.run(host.wait(clock, deadline))
    fits = left_ms * 1e-3 - MARGIN_S >= IdleWork.SAFETY * cost
    assert job.runs == (1 if fits else 0)
    assert job.postponed == (0 if fits else 1)
    if fits:
        _, end, spinning = host.runs[-1]
        assert not spinning
        assert end <= deadline - MARGIN_S  # done before the spin was due to start
    assert host.t >= deadline  # and the deadline was still waited for


def test_work_never_runs_in_the_spin_or_past_the_wake_over_many_ticks() -> None:
    host = Host()
    clock = host.clock()
    # 100 Hz, a tick's own work from 0 to 8.1 ms: the time left varies from 10 ms to 1.9 ms.
    job = clock.idle.add(host.work([0.7e-3]), every_s=0.02)
    t0 = host.t
    for k in range(1, 2001):
        deadline = t0 + k * 0.01
        host.t += (k % 10) * 0.9e-3  # the tick
        before = len(host.runs)
        asyncio.run(host.wait(clock, deadline))
        for _, end, spinning in host.runs[before:]:
            assert not spinning
            assert end <= deadline - MARGIN_S
    assert job.runs > 100  # the ticks that leave room let it run
    assert job.postponed >= 50  # the others make it wait


def test_its_cost_is_the_median_of_recent_runs_so_one_slow_run_does_not_shut_it_out() -> None:
    host = Host()
    clock = host.clock()
    # The run when added takes 1 ms, the next one 20 ms (the OS took the CPU), then 1 ms.
    job = clock.idle.add(host.work([1e-3, 20e-3, 1e-3]), every_s=1e-6)
    for _ in range(4):
        asyncio.run(host.wait(clock, host.t + 10e-3))
    assert job.runs == 4
    assert job.cost_s == pytest.approx(1e-3)


def test_the_rate_cap_holds_in_wall_time() -> None:
    host = Host()
    clock = host.clock()
    job = clock.idle.add(host.work([0.5e-3]), every_s=0.1)
    t0 = host.t
    for k in range(1, 1001):  # 10 s at 100 Hz, room at every tick
        asyncio.run(host.wait(clock, t0 + k * 0.01))
    starts = [start for start, _, _ in host.runs[1:]]  # not the run when it was added
    assert 99 <= job.runs <= 10 / 0.1 + 1
    for second in range(10):  # and no burst in any one second
        assert sum(t0 + second <= t < t0 + second + 1 for t in starts) <= 11


def test_work_that_never_fits_never_runs_and_is_counted() -> None:
    host = Host()
    clock = host.clock()
    job = clock.idle.add(host.work([5e-3]), every_s=0.1)  # 7.5 ms needed, 2 ms left at 500 Hz
    t0 = host.t
    for k in range(1, 1001):
        asyncio.run(host.wait(clock, t0 + k * 2e-3))
    assert job.runs == 0 and len(host.runs) == 1  # only the run when it was added
    assert job.postponed > 900
    assert job.waited_s(host.t) == pytest.approx(2.0 - 0.1, abs=0.01)


def test_the_virtual_clock_runs_it_at_its_event_loop_turns_capped_in_wall_time() -> None:
    wall = Host()  # only its time: the virtual clock never sleeps
    idle = IdleWork(wall.monotonic)
    clock = VirtualClock(yield_every=64, idle=idle)
    k = 0
    sleeps_at_run: list[int] = []
    job = idle.add(lambda: sleeps_at_run.append(k), every_s=0.1)
    turns = 0
    for k in range(1, 100_001):  # 2 s of wall time at 20 µs a tick
        wall.t += 20e-6
        turns += clock.reach(k * 0.01)
    assert clock.now() == pytest.approx(1000.0)  # virtual time jumped as before
    assert turns == 100_000 // 64
    assert all(n % 64 == 0 for n in sleeps_at_run[1:])  # only on the turns
    assert 18 <= job.runs <= 2 / 0.1 + 1


class ScriptedWall:
    """A wall clock that moves 10 ms every time it is read: a trial on the virtual clock then
    takes a scripted, repeatable amount of "wall time"."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 10e-3
        return self.t


def virtual_clock() -> VirtualClock:
    return VirtualClock(yield_every=4, idle=IdleWork(ScriptedWall()))


class BrokenTerminal(StringIO):
    """A terminal that goes away when the first panel with a tick in it is drawn (``start``
    draws the panel before any tick, and so does the run that measures the redraw)."""

    def write(self, text: str) -> int:
        if "s left" in text:
            raise OSError(5, "Input/output error")
        return super().write(text)


def test_a_redraw_that_fails_drops_the_view_with_an_event_and_the_trial_goes_on(
    tmp_path: Path,
) -> None:
    view = ProgressDisplay(Console(file=BrokenTerminal(), force_terminal=True, width=100))
    path = tmp_path / "t.mcap"
    result = run_trial(TrialSpec(duration_s=2.0), path, clock=virtual_clock(), subscribers=[view])
    assert result.ok, result.reason
    frame = daq.load(path)
    assert frame.attrs["complete"] and len(frame) == 200
    (failure,) = [e for e in frame.attrs["events"] if e["kind"] == VIEW_EVENT]
    assert failure["message"].startswith("the live view failed in idle: OSError")
    assert "Input/output error" in failure["message"]
    assert 0 < failure["time_s"] < 2.0  # during the trial, at its latest sample


def test_in_a_simulated_trial_the_panel_is_redrawn_as_often_as_its_cap_allows(
    tmp_path: Path,
) -> None:
    out = StringIO()
    view = ProgressDisplay(Console(file=out, force_terminal=True, width=100))
    clock = virtual_clock()
    wall = clock.idle.monotonic
    assert isinstance(wall, ScriptedWall)
    result = run_trial(
        TrialSpec(duration_s=5.0), tmp_path / "t.mcap", clock=clock, subscribers=[view]
    )
    assert result.ok
    # One draw at start, one to measure the redraw, one at stop, and the idle ones between:
    # at most one per 0.1 s of the scripted wall time.
    assert 3 + 2 <= view.redraws <= 3 + wall.t / 0.1 + 1
    assert "s left" in out.getvalue()
    assert clock.idle.jobs == []  # nothing left to run after the trial


def test_off_a_terminal_progress_lines_come_every_few_seconds_of_wall_time(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    view = ProgressDisplay(Console(file=StringIO(), force_terminal=False), line_every_s=0.2)
    clock = virtual_clock()
    wall = clock.idle.monotonic
    assert isinstance(wall, ScriptedWall)
    with caplog.at_level(logging.INFO, logger="daq.cli.console"):
        assert run_trial(
            TrialSpec(duration_s=5.0), tmp_path / "t.mcap", clock=clock, subscribers=[view]
        ).ok
    progress = [r.getMessage() for r in caplog.records if "/5 s: error yaw" in r.getMessage()]
    assert 1 <= len(progress) <= wall.t / 0.2 + 1


class SlowView(View):
    """A view whose idle work takes 30 ms of scripted wall time: never fits at 100 Hz."""

    name: ClassVar[str] = "slow view"
    idle_every_s = 0.1

    def __init__(self, host: Host) -> None:
        self.host, self.calls = host, 0

    def idle(self) -> None:
        self.calls += 1
        self.host.t += 30e-3


def test_a_view_whose_work_never_fits_is_named_at_the_end_and_the_ticks_are_not_late(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    host = Host()
    view = SlowView(host)
    path = tmp_path / "t.mcap"
    with caplog.at_level(logging.WARNING, logger="daq.core.views"):
        result = run_trial(TrialSpec(duration_s=3.0), path, clock=host.clock(), subscribers=[view])
    assert result.ok
    assert view.calls == 1  # only the run that measured it
    assert daq.load(path)["lateness_s"].max() < 1e-4  # scripted time: no tick was made late
    (warning,) = [r.getMessage() for r in caplog.records if "slow view" in r.getMessage()]
    assert "updated 0 times in 3.0 s, not every 0.1 s" in warning and "30.00 ms" in warning


class FailsInSample(SlowView):
    """Fits easily (no cost), but fails at its tenth sample."""

    name: ClassVar[str] = "failing view"

    def __init__(self, host: Host) -> None:
        super().__init__(host)
        self.samples = 0

    def idle(self) -> None:
        self.calls += 1

    def sample(self, sample: TickSample) -> None:
        self.samples += 1
        if self.samples == 10:
            raise ValueError("gone")


def test_a_view_dropped_for_any_failure_gets_no_more_idle_time(tmp_path: Path) -> None:
    host = Host()
    view = FailsInSample(host)
    clock = host.clock()
    result = run_trial(
        TrialSpec(duration_s=3.0), tmp_path / "t.mcap", clock=clock, subscribers=[view]
    )
    assert result.ok
    assert view.calls == 1  # measured at start; dropped at 0.09 s, before its first turn
    assert clock.idle.jobs == []

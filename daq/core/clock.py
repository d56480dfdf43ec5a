"""Clocks the timing loop is driven by, injected so tests and simulations need no real time.

A clock has a monotonic ``now()`` in seconds and an awaitable ``sleep_until(deadline)``.
The loop schedules tick k at ``t0 + k·period`` on it: absolute deadlines, so the work done
in a tick never stretches the period.

The wall clock sleeps, then spins. ``asyncio.sleep`` wakes late: Linux's ``epoll_wait``
takes whole milliseconds and asyncio rounds the timeout up, and the scheduler adds its own
delay. So :class:`WallClock` sleeps until a *margin* before the deadline and spends the
rest yielding to the event loop (``asyncio.sleep(0)``), checking the time after each turn,
so link callbacks and signals are still served while it waits. The margin adapts to the
oversleep it measures (:class:`SleepMargin`): a decaying peak of the oversleeps of the last
few tens of seconds plus a guard, kept between a floor and a ceiling. It never spins for
more than half the interval between deadlines (but at least the floor): on a busy machine
a loop that spins all the time is the one the scheduler sets aside, and it then misses
more ticks, not fewer.

Both clocks do *idle work* while they wait (:class:`IdleWork`: a live panel's redraw, a
progress line), on the loop's own thread, so it never competes with a tick for the
interpreter. The wall clock runs it before it sleeps, only if it fits before the spin
must start; never while spinning. The virtual clock runs it when it hands control to the
event loop, rate-limited in wall time, so a trial that runs flat out still shows progress.
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol

from daq.core.errors import ConfigError


class IdleJob:
    """One piece of :class:`IdleWork`, and how it has fared (for a note at the end)."""

    def __init__(self, work: Callable[[], None], every_s: float, added_s: float) -> None:
        self.work = work
        self.every_s = every_s
        self.added_s = added_s
        """When it was added, on the work's wall clock."""
        self.next_due_s = added_s + every_s
        self.costs: deque[float] = deque(maxlen=IdleWork.RECENT)
        """What its recent runs took, the first one when it was added."""
        self.runs = 0
        """Runs while the clock waited (the one when it was added not counted)."""
        self.postponed = 0
        """Waits at which it was due but did not fit."""
        self.longest_wait_s = 0.0
        """The longest it was due without running, up to its last run."""

    @property
    def cost_s(self) -> float:
        """What a run is expected to take: the median of its recent runs (the lower of the
        middle two), so one run the OS interrupted neither shuts it out nor lets it in."""
        costs = sorted(self.costs)
        return costs[(len(costs) - 1) // 2]

    def waited_s(self, now_s: float) -> float:
        """The longest it has been due without running, counting a wait still going on."""
        return max(self.longest_wait_s, now_s - self.next_due_s)


class IdleWork:
    """Work a clock does while it waits for a deadline: on the loop's thread, between ticks.

    A job asks to run every ``every_s`` seconds of wall time, and never more often on
    average, whatever the waits offer (its rate cap). When
    the clock waits it offers :meth:`run` the time it can spare (until ``until_s``); a job
    that is due runs only if the cost of its recent runs times :attr:`SAFETY` fits in what
    is left of that, and is otherwise postponed to a later wait. So a job that never fits
    never runs: it is counted (:attr:`IdleJob.postponed`, :meth:`IdleJob.waited_s`) for
    its owner to report. Costs are measured on ``monotonic`` (the clock's own for the wall
    clock, so tests can script it), starting with one run when the job is added: add jobs
    before the ticks start. A job's exception comes out of :meth:`run` (and so out of the
    clock's wait): guard the work if its failure must not end the trial.
    """

    SAFETY = 1.5
    """How many times its expected cost a job needs before the clock's next commitment."""

    RECENT = 5
    """How many recent runs a job's cost is the median of."""

    def __init__(self, monotonic: Callable[[], float] = time.monotonic) -> None:
        self.jobs: list[IdleJob] = []
        self.monotonic = monotonic

    def add(self, work: Callable[[], None], every_s: float) -> IdleJob:
        """Run ``work`` once now to learn its cost, then at most every ``every_s``
        seconds while the clock waits and it fits."""
        if not every_s > 0:
            raise ValueError("idle work needs a positive interval")
        start = self.monotonic()
        job = IdleJob(work, every_s, start)
        work()
        job.costs.append(self.monotonic() - start)
        self.jobs.append(job)
        return job

    def remove(self, job: IdleJob) -> None:
        if job in self.jobs:
            self.jobs.remove(job)

    def run(self, until_s: float = math.inf) -> None:
        """Run the jobs that are due and fit before ``until_s`` (on :attr:`monotonic`)."""
        now = self.monotonic()
        for job in list(self.jobs):  # a job's owner may remove it while it runs
            if now < job.next_due_s:
                continue
            if now + self.SAFETY * job.cost_s > until_s:
                job.postponed += 1
                continue
            job.longest_wait_s = max(job.longest_wait_s, now - job.next_due_s)
            # On the job's own beat, so the rate is what it asked for; never two in a row
            # to catch up after a long wait.
            due = job.next_due_s + job.every_s
            job.next_due_s = due if due > now else now + job.every_s
            job.work()
            after = self.monotonic()
            job.costs.append(after - now)
            job.runs += 1
            now = after


class Clock(Protocol):
    idle: IdleWork
    """What to do while waiting (see :class:`IdleWork`)."""

    def now(self) -> float:
        """Seconds on a monotonic scale; only differences matter."""
        ...

    async def sleep_until(self, deadline: float) -> None:
        """Return at (or as soon as possible after) ``deadline``."""
        ...


class VirtualClock:
    """Simulated time: sleeping jumps straight to the deadline, so trials run flat out.

    ``work_s`` charges a fixed cost per sleep, so tests can make ticks late on purpose.
    Every ``yield_every`` sleeps it hands control to the event loop once, so signals
    (Ctrl-C) and other tasks are served even when no real waiting happens, and runs its
    :attr:`idle` work that is due then (in wall time: the jobs' rate caps are in seconds of
    ``idle.monotonic``, ``time.monotonic`` unless given). Simulated time has no deadline to
    keep, so that work has no budget to fit in.
    """

    def __init__(
        self, start: float = 0.0, *, yield_every: int = 64, idle: IdleWork | None = None
    ) -> None:
        self._now = start
        self._sleeps = 0
        self._yield_every = yield_every
        self.idle = idle or IdleWork()

    def now(self) -> float:
        return self._now

    def advance(self, seconds: float) -> None:
        """Let simulated time pass without sleeping, e.g. to model slow work in a test."""
        if seconds < 0:
            raise ValueError("time cannot run backwards")
        self._now += seconds

    async def sleep_until(self, deadline: float) -> None:
        if self.reach(deadline):
            await asyncio.sleep(0)

    def reach(self, deadline: float) -> bool:
        """:meth:`sleep_until` without the await, for a loop that knows its clock is virtual:
        jumps to ``deadline`` and says whether it is this sleep's turn to hand control to
        the event loop (the caller then does ``await asyncio.sleep(0)``). On that turn
        it first runs the idle work that is due."""
        if deadline > self._now:
            self._now = deadline
        self._sleeps += 1
        if self._sleeps % self._yield_every:
            return False
        if self.idle.jobs:
            self.idle.run()
        return True


class SleepMargin:
    """How long before a deadline the wall clock stops sleeping and starts spinning.

    ``observe`` is told each oversleep (how much later than asked a sleep returned) and the
    time since the one before. The margin is the decaying peak of those, plus ``guard_s``,
    within ``[floor_s, ceiling_s]``: one long oversleep widens it at once, and it narrows
    again slowly, halving the peak every ``half_life_s`` seconds of punctual sleeps. The
    memory is in seconds, not in sleeps, so it is the same at every rate: an oversleep the
    machine gives once every second or two is still covered when it comes back, at 100 Hz
    as at 500 Hz. The ceiling is low on purpose: oversleeps beyond a couple of milliseconds
    are the scheduler handing the CPU to someone else, which no margin cures and a long
    spin makes worse.
    """

    def __init__(
        self,
        initial_s: float = 2e-3,
        *,
        floor_s: float = 1.2e-3,
        ceiling_s: float = 2.5e-3,
        guard_s: float = 0.3e-3,
        half_life_s: float = 10.0,
    ) -> None:
        if not 0 < floor_s <= ceiling_s:
            raise ValueError("the margin's floor must be positive and at most its ceiling")
        if not half_life_s > 0:
            raise ValueError("the margin's half-life must be positive")
        self.floor_s = floor_s
        self.ceiling_s = ceiling_s
        self.guard_s = guard_s
        self.half_life_s = half_life_s
        self._peak = max(initial_s - guard_s, 0.0)
        self.value = self._clamped()

    def _clamped(self) -> float:
        return min(max(self._peak + self.guard_s, self.floor_s), self.ceiling_s)

    def observe(self, oversleep_s: float, since_s: float) -> None:
        """An oversleep of ``oversleep_s``, ``since_s`` seconds after the previous one."""
        decayed = self._peak * 0.5 ** (max(since_s, 0.0) / self.half_life_s)
        self._peak = max(oversleep_s, decayed)
        self.value = self._clamped()


async def _yield() -> None:
    await asyncio.sleep(0)


class WallClock:
    """The host's monotonic clock, for hardware and ``--realtime`` trials: sleeps to a margin
    before each deadline, then spins on the event loop (see the module's docstring).

    Before it sleeps it offers its :attr:`idle` work the time until it must wake (the
    deadline less the margin); work that does not fit waits for a later sleep, and none
    runs in the spin.

    ``monotonic``, ``sleep`` and ``yield_`` are injectable so the sleep-then-spin logic (and
    the idle work's budget) can be tested on simulated time; ``idle``, if given, must time
    its work on the same ``monotonic``.
    """

    def __init__(
        self,
        margin: SleepMargin | None = None,
        *,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        yield_: Callable[[], Awaitable[None]] = _yield,
        idle: IdleWork | None = None,
    ) -> None:
        self.margin = margin or SleepMargin()
        self.idle = idle or IdleWork(monotonic)
        self._monotonic = monotonic
        self._sleep = sleep
        self._yield = yield_
        self.spins = 0
        """Event-loop turns spent spinning, over the clock's life."""
        self.last_margin = 0.0
        """The margin the last :meth:`sleep_until` slept to (for diagnostics)."""
        self.last_wake: float | None = None
        """When its sleep returned, or None if it was called too late to sleep."""
        self._last_deadline: float | None = None
        self._last_observed: float | None = None

    SPIN_SHARE = 0.5
    """The largest share of the interval between deadlines spent spinning."""

    def now(self) -> float:
        return self._monotonic()

    async def sleep_until(self, deadline: float) -> None:
        now = self._monotonic()
        margin = self.margin.value
        if self._last_deadline is not None and deadline > self._last_deadline:
            interval = deadline - self._last_deadline
            margin = min(margin, max(self.margin.floor_s, self.SPIN_SHARE * interval))
        self._last_deadline = deadline
        self.last_margin = margin
        wake = deadline - margin
        if self.idle.jobs:
            self.idle.run(wake)  # only what fits before the wake: never in the spin
            now = self._monotonic()
        if wake > now:
            await self._sleep(wake - now)
            woke = self.last_wake = self._monotonic()
            since = 0.0 if self._last_observed is None else woke - self._last_observed
            self._last_observed = woke
            self.margin.observe(woke - wake, since)
        else:
            self.last_wake = None
            # Always yield, even when late, so link callbacks and signals are served each tick.
            await self._yield()
        while self._monotonic() < deadline:
            await self._yield()
            self.spins += 1


@dataclass(frozen=True)
class RealtimeState:
    """What :func:`enter_realtime` changed, so :func:`leave_realtime` can put it back."""

    policy: int
    priority: int
    affinity: frozenset[int] | None
    description: str


RT_PRIORITY = 50
"""SCHED_FIFO priority: above ordinary work, below the kernel's own threads (99)."""


def enter_realtime(priority: int = RT_PRIORITY) -> RealtimeState:
    """Run this process under SCHED_FIFO at ``priority``, pinned to one CPU (the last one,
    away from CPU 0's interrupts), where the OS allows; a clear error where it does not.

    Affinity is best effort (one line in the description says if it was refused); the
    real-time policy is what ``--rt-priority`` asks for, so failing to get it is an error.
    """
    if not hasattr(os, "sched_setscheduler"):
        raise ConfigError("--rt-priority needs SCHED_FIFO, which this platform does not offer")
    policy = os.sched_getscheduler(0)
    old_priority = os.sched_getparam(0).sched_priority
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ConfigError(
            "--rt-priority: not permitted to use SCHED_FIFO (needs CAP_SYS_NICE, or an "
            "rtprio limit for this user, e.g. in /etc/security/limits.conf)"
        ) from None
    except OSError as exc:
        raise ConfigError(f"--rt-priority: SCHED_FIFO refused: {exc.strerror}") from None
    affinity: frozenset[int] | None = None
    where = ""
    try:
        allowed = os.sched_getaffinity(0)
        if len(allowed) > 1:
            cpu = max(allowed)
            os.sched_setaffinity(0, {cpu})
            affinity = frozenset(allowed)
            where = f", pinned to CPU {cpu}"
    except OSError as exc:
        where = f", CPU affinity refused ({exc.strerror})"
    return RealtimeState(policy, old_priority, affinity, f"SCHED_FIFO priority {priority}{where}")


def leave_realtime(state: RealtimeState) -> None:
    """Back to the scheduling policy and CPUs the process had before."""
    os.sched_setscheduler(0, state.policy, os.sched_param(state.priority))
    if state.affinity is not None:
        os.sched_setaffinity(0, state.affinity)

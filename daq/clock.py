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
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol

from daq.errors import ConfigError


class Clock(Protocol):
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
    (Ctrl-C) and other tasks are served even when no real waiting happens.
    """

    def __init__(self, start: float = 0.0, *, yield_every: int = 64) -> None:
        self._now = start
        self._sleeps = 0
        self._yield_every = yield_every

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
        the event loop (the caller then does ``await asyncio.sleep(0)``)."""
        if deadline > self._now:
            self._now = deadline
        self._sleeps += 1
        return self._sleeps % self._yield_every == 0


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

    ``monotonic`` and ``sleep`` are injectable so the sleep-then-spin logic can be tested on
    simulated time.
    """

    def __init__(
        self,
        margin: SleepMargin | None = None,
        *,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        yield_: Callable[[], Awaitable[None]] = _yield,
    ) -> None:
        self.margin = margin or SleepMargin()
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

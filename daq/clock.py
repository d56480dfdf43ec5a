"""Clocks the timing loop is driven by, injected so tests and simulations need no real time.

A clock has a monotonic ``now()`` in seconds and an awaitable ``sleep_until(deadline)``.
The loop schedules tick k at ``t0 + k·period`` on it: absolute deadlines, so the work done
in a tick never stretches the period.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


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
        self._now = max(self._now, deadline)
        self._sleeps += 1
        if self._sleeps % self._yield_every == 0:
            await asyncio.sleep(0)


class WallClock:
    """The host's monotonic clock, for hardware and ``--realtime`` trials."""

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, deadline: float) -> None:
        delay = deadline - time.monotonic()
        # Always yield, even when late, so link callbacks and signals are served each tick.
        await asyncio.sleep(max(delay, 0.0))

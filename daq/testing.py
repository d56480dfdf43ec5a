"""Test doubles for the harness's seams. Product code never imports this module.

* :class:`ScriptedDriver` — a driver whose measurements come from a function of time,
  which records every command it is sent and can fail or stall on cue.
* :class:`CollectingSubscriber` — keeps everything the loop publishes (the product's own
  :class:`~daq.recording.memory.MemoryRecording`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from daq.core.clock import VirtualClock
from daq.core.errors import DaqError
from daq.core.samples import Measurement, Vector
from daq.recording.memory import MemoryRecording as CollectingSubscriber

__all__ = ["CollectingSubscriber", "ScriptedDriver"]


@dataclass
class ScriptedDriver:
    """Measurements from ``signal(t)``; ``fail_at(tick)`` may return an error to raise on read."""

    clock: VirtualClock
    signal: Callable[[float], tuple[float, float]] = lambda t: (0.0, 0.0)
    fail_at: Callable[[int], DaqError | None] = lambda tick: None
    read_cost_s: Callable[[int], float] = lambda tick: 0.0
    """Simulated time each read takes: makes ticks late on purpose."""
    connect_error: DaqError | None = None
    name: str = "scripted"
    sent: list[Vector] = field(default_factory=list)
    closed: int = 0
    reads: int = 0
    _t0: float = 0.0

    async def connect(self) -> None:
        if self.connect_error is not None:
            raise self.connect_error
        self._t0 = self.clock.now()

    async def read(self) -> Measurement:
        tick = self.reads
        self.reads += 1
        self.clock.advance(self.read_cost_s(tick))
        error = self.fail_at(tick)
        if error is not None:
            raise error
        t = self.clock.now() - self._t0
        yaw, pitch = self.signal(t)
        return Measurement(t, yaw, pitch, tick)

    async def send(self, command: Vector) -> None:
        self.sent.append(np.array(command, dtype=float))

    async def close(self) -> None:
        self.closed += 1

    def describe(self) -> dict[str, Any]:
        return {"name": self.name}

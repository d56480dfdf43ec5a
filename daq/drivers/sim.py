"""The simulated limb as a driver, in step with whatever clock the trial runs on."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from daq.clock import Clock
from daq.samples import Measurement, Vector
from daq.sim.faults import Faults
from daq.sim.limb import SimulatedLimb
from daq.sim.params import LimbParams


class SimDriver:
    name = "sim"

    def __init__(
        self,
        clock: Clock,
        params: LimbParams | None = None,
        *,
        seed: int = 0,
        faults: Faults | None = None,
    ) -> None:
        self.clock = clock
        self.limb = SimulatedLimb(params, seed=seed, faults=faults)
        self._t0 = 0.0
        self._closed = False
        self._now_fn = clock.now
        self._advanced_to = -math.inf
        """The limb's time as last advanced: advancing to it again changes nothing."""

    async def connect(self) -> None:
        self._t0 = self.clock.now()
        self._now_fn = self.clock.now
        self.limb.reset(0.0)
        self._advanced_to = 0.0
        self._closed = False

    def _now(self) -> float:
        return self._now_fn() - self._t0

    async def read(self) -> Measurement:
        now = self._now_fn() - self._t0
        if now != self._advanced_to:
            self.limb.advance(now)
            self._advanced_to = now
        return self.limb.latest()

    async def send(self, command: Vector) -> None:
        if self._closed:
            return
        now = self._now_fn() - self._t0
        if now != self._advanced_to:
            self.limb.advance(now)
            self._advanced_to = now
        self.limb.send(now, command)

    async def close(self) -> None:
        if not self._closed:
            self.limb.send(self._now(), np.zeros(2))
            self._closed = True

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "seed": self.limb.seed,
            "plant": self.limb.params.to_dict(),
            "faults": self.limb.faults.describe(),
        }

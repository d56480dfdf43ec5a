"""The simulated limb as a driver, in step with whatever clock the trial runs on.

Like the firmware, the simulated limb has a command watchdog: no command for
:data:`WATCHDOG_S` and its coils are switched off, so a host that stalls cannot keep them
driven. On a virtual clock with no stalls it never trips.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from daq.core.clock import Clock
from daq.core.samples import Measurement, Vector
from daq.sim.disturbance import Disturbance
from daq.sim.faults import Faults
from daq.sim.limb import SimulatedLimb
from daq.sim.params import LimbParams

WATCHDOG_S = 0.25
"""As long as the link drivers ask of a real limb's watchdog."""


class SimDriver:
    name = "sim"

    def __init__(
        self,
        clock: Clock,
        params: LimbParams | None = None,
        *,
        seed: int = 0,
        faults: Faults | None = None,
        disturbance: Disturbance | None = None,
    ) -> None:
        self.clock = clock
        self.limb = SimulatedLimb(params, seed=seed, faults=faults, disturbance=disturbance)
        self._timeline: list[tuple[float, str]] = []
        """The disturbance's loads coming on and off, not yet reported as events."""
        self._t0 = 0.0
        self._closed = False
        self._now_fn = clock.now
        self._advanced_to = -math.inf
        """The limb's time as last advanced: advancing to it again changes nothing."""
        self._last_send: float | None = None
        """When the last command that drives a coil was sent; None while the coils are off."""
        self.watchdog_trips = 0

    @property
    def command_hold_s(self) -> float:
        """The longest a command drives the coils with no newer one: the watchdog, plus
        how much later than the command its zero may arrive through the simulated link."""
        link, faults = self.limb.params.link, self.limb.faults
        spikes = faults.spike_s if faults.delay_spike_rate_hz > 0 else 0.0
        return WATCHDOG_S + link.jitter_s + spikes

    async def connect(self) -> None:
        self._t0 = self.clock.now()
        self._now_fn = self.clock.now
        self.limb.reset(0.0)
        self._advanced_to = 0.0
        self._last_send = None
        self._closed = False
        disturbance = self.limb.disturbance
        self._timeline = disturbance.timeline() if disturbance is not None else []

    @property
    def disturbance_deg(self) -> Any:
        """A disturbance's moment now, for the recording's disturbance channel: a function
        returning (yaw, pitch) degrees of passive deflection; None without a disturbance."""
        return None if self.limb.disturbance is None else self.limb.external_moment

    def _now(self) -> float:
        return self._now_fn() - self._t0

    def _advance(self, now: float) -> None:
        last = self._last_send
        if last is not None and now - last > WATCHDOG_S:
            # The watchdog trips at its own time, not when the host next looks.
            self.limb.advance(last + WATCHDOG_S)
            self.limb.send(last + WATCHDOG_S, np.zeros(2))
            self._last_send = None
            self.watchdog_trips += 1
        self.limb.advance(now)
        self._advanced_to = now

    async def read(self) -> Measurement:
        now = self._now_fn() - self._t0
        if now != self._advanced_to:
            self._advance(now)
        return self.limb.latest()

    async def send(self, command: Vector) -> None:
        if self._closed:
            return
        now = self._now_fn() - self._t0
        if now != self._advanced_to:
            self._advance(now)
        self.limb.send(now, command)
        self._last_send = now if command.any() else None

    async def close(self) -> None:
        if not self._closed:
            self.limb.send(self._now(), np.zeros(2))
            self._closed = True

    def drain_events(self) -> list[tuple[str, str]]:
        """A watchdog trip, or a disturbance's load coming on or off, once it has happened
        (the loop polls this)."""
        found = []
        while self._timeline and self._timeline[0][0] <= self._advanced_to:
            at, message = self._timeline.pop(0)
            found.append(("disturbance", f"{message} (at {at:.3f} s)"))
        if not self.watchdog_trips:
            return found
        trips, self.watchdog_trips = self.watchdog_trips, 0
        return [
            *found,
            (
                "watchdog",
                f"the simulated limb's watchdog switched the coils off {trips} time(s): no "
                f"command for {1000.0 * WATCHDOG_S:.0f} ms",
            ),
        ]

    def describe(self) -> dict[str, Any]:
        described = {
            "name": self.name,
            "seed": self.limb.seed,
            "plant": self.limb.params.to_dict(),
            "faults": self.limb.faults.describe(),
            "watchdog_s": WATCHDOG_S,
            "command_hold_s": self.command_hold_s,
        }
        if self.limb.disturbance is not None:  # only then: other recordings stay as they were
            described["disturbance"] = self.limb.disturbance.describe()
        return described

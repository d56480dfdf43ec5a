"""The seam between the timing loop and a limb: a handful of async methods.

A driver never knows which controller runs; the loop never knows which transport carries
the bytes. Every driver must leave the actuators commanded off when it is closed, even if
the loop could not send its own final zero.

A driver whose limb switches its coils off by itself when commands stop (a command watchdog)
says for how long it may hold one at most: ``command_hold_s``, which the thermal budget keeps
room for, so a host that stalls cannot overheat a coil. Without it, the budget keeps room
for one period only.
"""

from __future__ import annotations

from typing import Any, Protocol

from daq.core.samples import Measurement, Vector


class Driver(Protocol):
    name: str

    async def connect(self) -> None:
        """Open the link and make sure a first sample is available."""
        ...

    async def read(self) -> Measurement:
        """The latest sample received; never waits for a new one."""
        ...

    async def send(self, command: Vector) -> None:
        """Send PWM duties (u1, u2), each in [-1, 1]."""
        ...

    async def close(self) -> None:
        """Command the actuators off and release the link. Safe to call more than once."""
        ...

    def describe(self) -> dict[str, Any]:
        """What this driver is and how it is set up, for the recording."""
        ...

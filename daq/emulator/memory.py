"""The emulated limb in memory: a link transport with no I/O, on the trial's own clock.

Modelled on httpx's ``MockTransport``: the transport holds a *device* — anything with the
firmware's two methods, :meth:`~daq.emulator.firmware.LimbFirmware.receive` and
:meth:`~daq.emulator.firmware.LimbFirmware.advance` — and hands it the host's bytes directly,
at the injected clock's time. A :class:`~daq.drivers.link.LinkDriver` over it runs the whole
protocol (handshake, watchdog, telemetry, faults, STOP) deterministically, and on a
:class:`~daq.core.clock.VirtualClock` as fast as the CPU allows, whatever the machine's load::

    clock = VirtualClock()
    limb = LimbFirmware(faults=Faults(mute_after_s=2.0))
    driver = LinkDriver(MemoryTransport(limb, clock), clock=clock)

A test may pass its own device (a scripted one that ignores CONFIG, say) just as an httpx
test passes its own handler. Between two calls of the host, the device runs in steps of at
most ``step_s`` (the firmware's main loop, as the pty emulator runs it), so telemetry comes
at its own rate however seldom the host looks. :meth:`MemoryTransport.cut` pulls the cable.
"""

from __future__ import annotations

from typing import Any, Protocol

from daq.core.clock import Clock
from daq.core.errors import DeviceNotFoundError, LinkLostError

STEP_S = 0.001
"""The device's main-loop period: the longest step between two looks at it."""


class Device(Protocol):
    """The firmware's side of a byte link; times are seconds since it booted."""

    def receive(self, data: bytes, now: float) -> None: ...

    def advance(self, now: float) -> list[bytes]: ...


class MemoryTransport:
    """A :class:`~daq.drivers.link.Transport` to ``device``, in memory, timed by ``clock``."""

    def __init__(
        self,
        device: Device,
        clock: Clock,
        *,
        where: str = "the in-memory emulated limb",
        step_s: float = STEP_S,
    ) -> None:
        if not step_s > 0:
            raise ValueError("step_s must be positive")
        self.device = device
        self.clock = clock
        self.where = where
        self.step_s = step_s
        self._boot = clock.now()
        self._device_now = 0.0
        self._open = False
        self._cut = False
        self._held = bytearray()
        """What the device sent while the host was writing, kept for the next receive()."""
        self.present = True
        """False: nothing is there at all; ``open()`` fails as a missing port does."""
        self.bytes_to_device = 0
        self.bytes_from_device = 0
        self.opens = 0

    def now(self) -> float:
        """Seconds since the device booted, on the transport's clock."""
        return self.clock.now() - self._boot

    def cut(self) -> None:
        """Pull the cable: the host's next read or write fails; the device lives on."""
        self._cut = True

    async def open(self) -> None:
        if not self.present or self._cut:
            raise DeviceNotFoundError(f"{self.where} is not there")
        self._open = True
        self.opens += 1

    def _check(self) -> None:
        if self._cut:
            raise LinkLostError(f"{self.where} lost: the cable was pulled")
        if not self._open:
            raise LinkLostError(f"{self.where} is not open")

    def _run_device(self) -> list[bytes]:
        """Run the device up to now, step by step; what it sent meanwhile."""
        now = self.now()
        sent: list[bytes] = []
        t = self._device_now
        while t + self.step_s < now:
            t += self.step_s
            sent += self.device.advance(t)
        self._device_now = max(t, now)
        sent += self.device.advance(self._device_now)
        return sent

    def receive(self) -> bytes:
        self._check()
        self._held += b"".join(self._run_device())
        data, self._held = bytes(self._held), bytearray()
        self.bytes_from_device += len(data)
        return data

    async def write(self, data: bytes) -> None:
        self._check()
        # The device's time reaches now before it hears us; what it sent meanwhile is on
        # the wire already, for the next receive().
        self._held += b"".join(self._run_device())
        self.device.receive(bytes(data), self._device_now)
        self.bytes_to_device += len(data)

    async def close(self) -> None:
        self._open = False

    def counters(self) -> dict[str, int]:
        return {"bytes_to_limb": self.bytes_to_device, "bytes_from_limb": self.bytes_from_device}

    def describe(self) -> dict[str, Any]:
        return {"kind": "memory", "device": type(self.device).__name__, "step_s": self.step_s}

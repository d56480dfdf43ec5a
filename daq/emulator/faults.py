"""What goes wrong on the emulated limb, on purpose: :class:`Faults`.

Link faults (frames damaged, dropped, delayed, line noise), sensor faults (frozen, failed,
stopped) and a mute limb, for robustness tests of the host's side of the protocol.
:class:`~daq.emulator.firmware.LimbFirmware` applies them; the limb's own physics faults are
:class:`daq.sim.faults.Faults`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from daq.link.messages import PROTOCOL_VERSION

AFTER_FIELDS = ("freeze_after_s", "sensor_fault_after_s", "sensor_stop_after_s", "mute_after_s")
"""The :class:`Faults` that start some time after the host's connection."""


@dataclass
class Faults:
    """What goes wrong, on purpose.

    The ``*_after_s`` times count from the host's connection (the last HELLO), so a fault
    lands at the same point of every trial, however long the emulator ran before it.
    """

    protocol_version: int = PROTOCOL_VERSION
    """The version this firmware claims in HELLO_REPLY (and the only one it accepts)."""
    corrupt_rate: float = 0.0
    """Share of transmitted frames with one byte replaced by another non-zero byte."""
    drop_rate: float = 0.0
    """Share of transmitted frames that never leave."""
    latency_s: float = 0.0
    """Every transmitted frame is held this long (a slow link)."""
    garbage_every_s: float | None = None
    """Send a burst of random bytes this often (line noise)."""
    freeze_after_s: float | None = None
    """The sensor freezes: new samples keep coming with the values of this moment."""
    sensor_fault_after_s: float | None = None
    """The sensor can no longer be read: SENSOR_FAULT and no reading."""
    sensor_stop_after_s: float | None = None
    """The sensor stops delivering samples: telemetry goes on, flagged STALE."""
    mute_after_s: float | None = None
    """The firmware stops transmitting altogether (it still listens, and its watchdog works)."""
    legacy_ascii: bool = False
    """Behave like the lab's old firmware: newline-terminated ASCII ``yaw,pitch``, no frames."""
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("corrupt_rate", "drop_rate"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} is a share between 0 and 1, got {value!r}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"latency_s must be finite and not negative, got {self.latency_s!r}")
        if self.garbage_every_s is not None and not (
            math.isfinite(self.garbage_every_s) and self.garbage_every_s > 0
        ):
            raise ValueError(f"garbage_every_s must be positive, got {self.garbage_every_s!r}")
        for name in AFTER_FIELDS:
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and not negative, got {value!r}")
        if not 0 <= self.protocol_version <= 0xFF:
            raise ValueError(f"protocol_version is a byte, got {self.protocol_version!r}")

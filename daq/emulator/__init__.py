"""The limb's firmware, emulated, behind real transports.

* :mod:`daq.emulator.firmware` — :class:`LimbFirmware`, the device's side of the link
  protocol around the simulated limb, with the firmware's safety duties; its thermal budget
  is :mod:`daq.emulator.thermal`, the faults it injects on purpose :mod:`daq.emulator.faults`;
* :mod:`daq.emulator.pty` — on a pseudo-terminal, for ``daq emulate`` and serial tests;
* :mod:`daq.emulator.ble` — as a BLE peripheral behind bleak's ``backend=`` argument, paced
  by the BLE link layer of :mod:`daq.emulator.linklayer`;
* :mod:`daq.emulator.memory` — in memory, as a link transport on the trial's own clock
  (httpx's ``MockTransport`` is the model), for deterministic tests of the whole protocol.
"""

from __future__ import annotations

from daq.emulator.faults import Faults
from daq.emulator.firmware import FirmwareStats, LimbFirmware

__all__ = ["Faults", "FirmwareStats", "LimbFirmware"]

"""The firmware's control law for REFERENCE mode: the paper's SVD-PI with Hanus anti-windup.

In the paper the controller ran on the limb's microcontroller at the sensor rate and the host
streamed desired angles. Here it is the host's own implementation from ``controllers``,
handed to :class:`~daq.emulator.firmware.LimbFirmware` by whoever builds the emulator
(``daq emulate``, tests), so the drivers never depend on ``controllers``.
"""

from __future__ import annotations

from controllers import ControllerSettings, make_controller
from daq.emulator.firmware import FirmwareController


def paper_controller(
    kp: float, ki: float, rate_hz: float, input_limit: float
) -> FirmwareController:
    """SVD-PI with Hanus anti-windup, standard form, Tustin at ``rate_hz``."""
    settings = ControllerSettings(kp=kp, ki=ki, rate_hz=rate_hz, input_limit=input_limit)
    return make_controller("svd-hanus", settings)

"""The daq link protocol (``docs/protocol.md``): bytes only, for both ends.

* :mod:`daq.link.crc` — the frame check, CRC-16/CCITT-FALSE (``binascii.crc_hqx``);
* :mod:`daq.link.messages` — message types and byte layouts;
* :mod:`daq.link.framing` — frames on the wire (COBS by the ``cobs`` package) and a decoder
  that counts every bad one;
* :mod:`daq.link.nus` — the Nordic UART Service's UUIDs.

The host's session over a byte transport is a driver, :mod:`daq.drivers.link`; the
firmware's side is played by :mod:`daq.emulator`. The same bytes travel over UART and over
BLE (Nordic UART Service).
"""

from __future__ import annotations

from daq.link.framing import Frame, FrameDecoder, FrameError, SequenceTracker, encode_frame
from daq.link.messages import PROTOCOL_VERSION, MsgType, Status

__all__ = [
    "PROTOCOL_VERSION",
    "Frame",
    "FrameDecoder",
    "FrameError",
    "MsgType",
    "SequenceTracker",
    "Status",
    "encode_frame",
]

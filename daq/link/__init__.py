"""The daq link protocol (``docs/protocol.md``): framing, messages, and the host's side.

* :mod:`daq.link.crc`, :mod:`daq.link.cobs` — error detection and framing primitives;
* :mod:`daq.link.messages` — message types and byte layouts;
* :mod:`daq.link.framing` — frames on the wire and a decoder that counts every bad one;
* :mod:`daq.link.host` — the host's session over any byte transport (serial, BLE), as a
  :class:`~daq.drivers.base.Driver`.

The same bytes travel over UART and over BLE (Nordic UART Service).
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

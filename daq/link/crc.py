"""CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection, no final XOR.

The standard library computes it: ``binascii.crc_hqx(data, 0xFFFF)``. The nRF5 SDK's
``crc16_compute(data, size, NULL)`` and Zephyr's ``crc16_itu_t(0xFFFF, …)`` compute exactly
this, so the firmware needs no code of its own. Check value:
``crc16(b"123456789") == 0x29B1``.
"""

from __future__ import annotations

import binascii


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data``; pass a previous result as ``crc`` to continue it."""
    return binascii.crc_hqx(data, crc)

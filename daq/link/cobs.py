"""Consistent Overhead Byte Stuffing (Cheshire and Baker, 1999).

COBS rewrites a block so that it contains no 0x00 byte, at a cost of one byte per 254
(exactly one byte for the short frames of the link protocol). A 0x00 on the wire therefore
always means "end of frame", and a receiver that starts listening mid-stream, or loses
bytes, resynchronises at the next 0x00.
"""

from __future__ import annotations


class CobsError(ValueError):
    """The bytes are not a valid COBS encoding."""


def encode(data: bytes | bytearray) -> bytes:
    """The COBS encoding of ``data`` (without the 0x00 delimiter).

    A block of 254 non-zero bytes that ends the data gets no trailing 0x01 code byte: the
    canonical form, which the test vectors pin.
    """
    out = bytearray(b"\x00")
    code_at, code = 0, 1
    last = len(data) - 1
    for index, byte in enumerate(data):
        if byte:
            out.append(byte)
            code += 1
        if byte == 0 or code == 0xFF:
            out[code_at] = code
            code, code_at = 1, len(out)
            if byte == 0 or index < last:
                out.append(0)
    if code_at < len(out):
        out[code_at] = code
    return bytes(out)


def decode(data: bytes | bytearray) -> bytes:
    """The block whose COBS encoding is ``data`` (without the delimiter)."""
    out = bytearray()
    i, n = 0, len(data)
    if n == 0:
        raise CobsError("empty block")
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError(f"0x00 inside a block at offset {i}")
        end = i + code
        if end > n:
            raise CobsError(f"code byte {code} at offset {i} runs past the end ({n} bytes)")
        chunk = data[i + 1 : end]
        if 0 in chunk:
            raise CobsError(f"0x00 inside a block at offset {i + 1 + chunk.index(0)}")
        out += chunk
        i = end
        if code != 255 and i < n:
            out.append(0)
    return bytes(out)

"""Frames: ``COBS(type u8 · seq u16 · payload · crc16) · 0x00``, and a decoder that never throws.

The decoder takes bytes as they come (any chunking: UART reads, BLE notifications) and
returns the frames it completes. Anything that is not a good frame is counted by kind and
kept as a :class:`FrameError` for the caller to record; nothing raises.

COBS (Cheshire and Baker, 1999) is the ``cobs`` package's C implementation: a block of 254
non-zero bytes that ends the data gets no trailing code byte (the canonical form).
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

from cobs import cobs

from daq.link.crc import crc16
from daq.link.messages import MESSAGES, Message, MsgType, decode_payload

HEADER = struct.Struct("<BH")
CRC = struct.Struct("<H")
DELIMITER = b"\x00"
MAX_BODY = 64
"""Longest frame before COBS (header + payload + CRC); receivers drop longer ones."""
MAX_ENCODED = MAX_BODY + 1
"""COBS adds one byte to a block shorter than 255 bytes."""
SEQ_MODULUS = 1 << 16

BAD_FRAME_KINDS = (
    "cobs",
    "short",
    "crc",
    "overlong",
    "unknown-type",
    "wrong-direction",
    "bad-length",
)


def encode_frame(message: Message, seq: int) -> bytes:
    """The bytes on the wire for ``message`` with sequence number ``seq``, delimiter included."""
    body = HEADER.pack(message.TYPE, seq % SEQ_MODULUS) + message.payload()
    body += CRC.pack(crc16(body))
    return bytes(cobs.encode(body)) + DELIMITER


@dataclass(frozen=True)
class Frame:
    seq: int
    message: Message


@dataclass(frozen=True)
class FrameError:
    kind: str
    """One of :data:`BAD_FRAME_KINDS`."""
    detail: str
    raw: bytes
    """The first bytes of what arrived (COBS-encoded, without the delimiter)."""

    def describe(self) -> str:
        preview = self.raw[:24].hex(" ")
        more = " …" if len(self.raw) > 24 else ""
        return f"bad frame ({self.kind}): {self.detail} [{len(self.raw)} bytes: {preview}{more}]"


@dataclass
class DecoderStats:
    bytes: int = 0
    frames: int = 0
    """Good frames decoded."""
    empty: int = 0
    """Empty chunks (two 0x00 in a row): senders may use them to flush; not errors."""
    bad: Counter[str] = field(default_factory=Counter)

    @property
    def bad_frames(self) -> int:
        return sum(self.bad.values())

    def breakdown(self) -> str:
        return ", ".join(f"{kind} {n}" for kind, n in sorted(self.bad.items())) or "none"


class FrameDecoder:
    """Turns a byte stream into frames for one direction of the link.

    ``accept`` says which direction this end receives: ``"device"`` (the host's decoder,
    taking device-to-host types) or ``"host"`` (the firmware's).
    """

    def __init__(self, accept: str) -> None:
        if accept not in ("device", "host"):
            raise ValueError("accept must be 'device' or 'host'")
        self._from_host = accept == "host"
        self._buffer = bytearray()
        self._overlong = False
        self.stats = DecoderStats()
        self._errors: list[FrameError] = []

    def reset(self) -> None:
        """Forget any partial frame (the counters stay)."""
        self._buffer.clear()
        self._overlong = False

    def take_errors(self) -> list[FrameError]:
        errors, self._errors = self._errors, []
        return errors

    def feed(self, data: Iterable[int]) -> list[Frame]:
        frames: list[Frame] = []
        chunk = bytes(data)
        self.stats.bytes += len(chunk)
        start = 0
        while start <= len(chunk):
            end = chunk.find(0, start)
            if end < 0:
                self._extend(chunk[start:])
                break
            self._extend(chunk[start:end])
            frame = self._complete()
            if frame is not None:
                frames.append(frame)
            start = end + 1
        return frames

    def _extend(self, part: bytes) -> None:
        if self._overlong:
            return
        self._buffer += part
        if len(self._buffer) > MAX_ENCODED:
            self._overlong = True

    def _bad(self, kind: str, detail: str, raw: bytes) -> None:
        self.stats.bad[kind] += 1
        self._errors.append(FrameError(kind, detail, raw))

    def _complete(self) -> Frame | None:
        raw = bytes(self._buffer)
        overlong = self._overlong
        self.reset()
        if overlong:
            self._bad("overlong", f"more than {MAX_ENCODED} bytes before a delimiter", raw)
            return None
        if not raw:
            self.stats.empty += 1
            return None
        try:
            body: bytes = cobs.decode(raw)
        except cobs.DecodeError as exc:
            self._bad("cobs", str(exc), raw)
            return None
        if len(body) < HEADER.size + CRC.size:
            self._bad("short", f"{len(body)} bytes is shorter than a header and a CRC", raw)
            return None
        (expected,) = CRC.unpack_from(body, len(body) - CRC.size)
        actual = crc16(body[: -CRC.size])
        if actual != expected:
            self._bad("crc", f"CRC {actual:04x} does not match {expected:04x}", raw)
            return None
        type_id, seq = HEADER.unpack_from(body)
        try:
            kind = MsgType(type_id)
        except ValueError:
            self._bad("unknown-type", f"message type 0x{type_id:02x} is not in version 1", raw)
            return None
        if kind.from_host != self._from_host:
            self._bad("wrong-direction", f"{kind.name} travels the other way", raw)
            return None
        payload = body[HEADER.size : -CRC.size]
        cls = MESSAGES[kind]
        if len(payload) != cls.LAYOUT.size:
            self._bad(
                "bad-length",
                f"{kind.name} carries {cls.LAYOUT.size} payload bytes, got {len(payload)}",
                raw,
            )
            return None
        self.stats.frames += 1
        return Frame(seq, decode_payload(kind, payload))


class SequenceTracker:
    """Follows one sender's 16-bit frame counter: unwraps it and counts frames lost.

    A step forward of ``d`` (1 ≤ d < 32768, modulo 65536) means ``d - 1`` frames were lost;
    anything else is a repeat or an old frame, which the caller should ignore.
    """

    def __init__(self) -> None:
        self.last: int | None = None
        self.unwrapped = 0
        self.lost = 0
        self.stale = 0

    def reset(self, seq: int) -> None:
        self.last = seq
        self.unwrapped = seq

    def observe(self, seq: int) -> bool:
        """True if ``seq`` is new (in order, perhaps after a gap); False for repeats or old ones."""
        if self.last is None:
            self.reset(seq)
            return True
        step = (seq - self.last) % SEQ_MODULUS
        if step == 0 or step >= SEQ_MODULUS // 2:
            self.stale += 1
            return False
        self.lost += step - 1
        self.unwrapped += step
        self.last = seq
        return True

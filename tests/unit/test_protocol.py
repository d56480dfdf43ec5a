"""The link protocol: CRC, COBS, frames, the document's test vectors, and a decoder that
survives anything."""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path

import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from daq.link.crc import crc16
from daq.link.framing import (
    BAD_FRAME_KINDS,
    MAX_ENCODED,
    Frame,
    FrameDecoder,
    SequenceTracker,
    encode_frame,
)
from daq.link.messages import (
    ANGLE_INVALID,
    MESSAGES,
    Ack,
    Config,
    Heartbeat,
    HeartbeatReply,
    Hello,
    HelloReply,
    Message,
    MsgType,
    Pwm,
    Reference,
    Stop,
    Telemetry,
    angle_from_wire,
    angle_to_wire,
    duty_to_wire,
)
from daq.link.nus import DEFAULT_PAYLOAD

PROTOCOL_MD = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"

i16 = st.integers(-0x8000, 0x7FFF)
u8, u16, u32 = st.integers(0, 0xFF), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF)


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE straight from its definition, to check the standard library's."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc_check_value_and_definition() -> None:
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF
    for data in (b"\x00", b"\xff" * 7, bytes(range(256))):
        assert crc16(data) == crc_bitwise(data)
    assert crc16(b"6789", crc16(b"12345")) == 0x29B1  # continuable, as crc16_compute is


@settings(deadline=None)
@given(st.binary(max_size=300))
def test_crc_is_the_definition_for_any_bytes(data: bytes) -> None:
    assert crc16(data) == crc_bitwise(data)


def cobs_by_definition(data: bytes) -> bytes:
    """COBS as Cheshire and Baker define it, written out plainly: split at each 0x00, prefix
    each piece with its length + 1; a run of 254 non-zero bytes is a piece of its own (code
    0xFF, no implied zero), and a run that ends the data gets no empty piece after it."""
    out = bytearray()
    piece = bytearray()
    for index, byte in enumerate(data):
        if byte == 0:
            out += bytes([len(piece) + 1]) + piece
            piece.clear()
            continue
        piece.append(byte)
        if len(piece) == 254:
            out += b"\xff" + piece
            piece.clear()
            if index == len(data) - 1:
                return bytes(out)  # the canonical form: no trailing 0x01
    out += bytes([len(piece) + 1]) + piece
    return bytes(out)


@pytest.mark.parametrize(
    ("data", "encoded"),
    [  # The examples of Cheshire and Baker's paper, as tabulated on Wikipedia.
        ("", "01"),
        ("00", "01 01"),
        ("00 00", "01 01 01"),
        ("00 11 00", "01 02 11 01"),
        ("11 22 00 33", "03 11 22 02 33"),
        ("11 22 33 44", "05 11 22 33 44"),
        ("11 00 00 00", "02 11 01 01 01"),
    ],
)
def test_cobs_reference_examples(data: str, encoded: str) -> None:
    raw, wire = bytes.fromhex(data), bytes.fromhex(encoded)
    assert cobs_by_definition(raw) == wire
    assert cobs.encode(raw) == wire
    assert cobs.decode(wire) == raw


def test_cobs_long_blocks() -> None:
    run = bytes(range(1, 255))  # 254 non-zero bytes: one full block, no trailing code
    assert cobs.encode(run) == b"\xff" + run == cobs_by_definition(run)
    assert cobs.encode(b"\x00" + run) == b"\x01\xff" + run
    assert cobs.encode(run + b"\xff") == b"\xff" + run + b"\x02\xff"
    for data in (run, b"\x00" + run, run + b"\xff", run + b"\x00"):
        assert cobs.encode(data) == cobs_by_definition(data)
        assert cobs.decode(cobs.encode(data)) == data


@settings(deadline=None)
@given(st.binary(max_size=600))
def test_the_cobs_package_is_cobs_by_its_definition(data: bytes) -> None:
    encoded = cobs.encode(data)
    assert encoded == cobs_by_definition(data)
    assert 0 not in encoded
    assert cobs.decode(encoded) == data
    if len(data) < 254:
        assert len(encoded) == len(data) + 1


@settings(deadline=None)
@given(st.lists(st.tuples(st.integers(0, 0x7F), u16), min_size=1, max_size=4))
def test_frames_are_cobs_of_header_payload_crc(headers: list[tuple[int, int]]) -> None:
    """What encode_frame puts on the wire is the definition's COBS of body + CRC, then 0x00."""
    for type_id, seq in headers:
        message = Config(type_id, seq)
        wire = encode_frame(message, seq)
        body = bytes([MsgType.CONFIG]) + seq.to_bytes(2, "little") + message.payload()
        body += crc_bitwise(body).to_bytes(2, "little")
        assert wire == cobs_by_definition(body) + b"\x00"


@pytest.mark.parametrize("bad", ["00", "05 11 22", "02 11 00"])
def test_cobs_rejects_invalid_blocks(bad: str) -> None:
    with pytest.raises(cobs.DecodeError):
        cobs.decode(bytes.fromhex(bad))


def test_the_decoder_counts_invalid_cobs_as_bad_frames() -> None:
    decoder = FrameDecoder("device")
    assert decoder.feed(b"\x05\x11\x22\x00") == []
    (error,) = decoder.take_errors()
    assert error.kind == "cobs" and decoder.stats.bad_frames == 1


# -- messages -------------------------------------------------------------------------------

MESSAGE_STRATEGIES: dict[type[Message], st.SearchStrategy[Message]] = {
    Hello: st.builds(Hello, u8),
    Pwm: st.builds(Pwm, i16, i16),
    Reference: st.builds(Reference, i16, i16),
    Heartbeat: st.just(Heartbeat()),
    Stop: st.just(Stop()),
    Config: st.builds(Config, u8, st.integers(-(2**31), 2**31 - 1)),
    HelloReply: st.builds(HelloReply, u8, u8, u8, u8, u16, u16),
    Telemetry: st.builds(Telemetry, u32, i16, i16, i16, i16, u8),
    Ack: st.builds(Ack, u16, u8, u8),
    HeartbeatReply: st.builds(HeartbeatReply, u16, u32, u16, u16),
}
any_message = st.one_of(*MESSAGE_STRATEGIES.values())


def test_every_message_type_has_a_strategy() -> None:
    assert set(MESSAGE_STRATEGIES) == set(MESSAGES.values())


def direction(message: Message) -> str:
    return "host" if message.TYPE.from_host else "device"


@settings(deadline=None)
@given(any_message, u16)
def test_frames_round_trip(message: Message, seq: int) -> None:
    wire = encode_frame(message, seq)
    decoder = FrameDecoder(direction(message))
    assert decoder.feed(wire) == [Frame(seq, message)]
    assert decoder.take_errors() == [] and decoder.stats.frames == 1


@pytest.mark.parametrize("cls", list(MESSAGES.values()), ids=lambda c: c.__name__)
def test_every_frame_fits_one_default_ble_payload(cls: type[Message]) -> None:
    # Wire length = header 3 + payload + CRC 2 + COBS 1 + delimiter 1, whatever the values.
    assert 3 + cls.LAYOUT.size + 2 + 2 <= DEFAULT_PAYLOAD
    assert len(encode_frame(cls(*([0] * len(fields(cls)))), 0)) == 7 + cls.LAYOUT.size
    assert cls.TYPE.from_host == (cls.TYPE < 0x80)


def test_telemetry_fills_exactly_twenty_bytes() -> None:
    assert len(encode_frame(Telemetry(0xFFFFFFFF, -1, -1, -1, -1, 0xFF), 0xFFFF)) == 20


def test_units() -> None:
    assert angle_to_wire(10.5) == 336 and angle_from_wire(336) == 10.5
    assert angle_to_wire(float("nan")) == ANGLE_INVALID == angle_to_wire(2000.0)
    assert angle_from_wire(ANGLE_INVALID) != angle_from_wire(ANGLE_INVALID)  # NaN
    assert duty_to_wire(0.5) == 5000 and duty_to_wire(-2.0) == -10000
    with pytest.raises(ValueError, match="NaN"):
        duty_to_wire(float("nan"))


# -- the document's test vectors ------------------------------------------------------------

VECTOR_BLOCK = re.compile(r"```vector\n(.*?)```", re.S)


def document_vectors() -> list[dict[str, str]]:
    text = PROTOCOL_MD.read_text(encoding="utf-8")
    vectors = []
    for block in VECTOR_BLOCK.findall(text):
        entry = {}
        for line in block.strip().splitlines():
            key, _, value = line.partition(" ")
            entry[key] = value.strip()
        vectors.append(entry)
    return vectors


def parse_message(text: str) -> tuple[int, Message]:
    kind, *assignments = text.split()
    values = dict(a.split("=", 1) for a in assignments)
    seq = int(values.pop("seq"), 0)
    cls = MESSAGES[MsgType[kind]]
    assert set(values) == {f.name for f in fields(cls)}, text
    return seq, cls(**{name: int(value, 0) for name, value in values.items()})


VECTORS = document_vectors()


def test_the_document_has_vectors_for_every_message_type() -> None:
    kinds = {parse_message(v["message"])[1].TYPE for v in VECTORS}
    assert kinds == set(MsgType)
    assert len(VECTORS) >= len(MsgType)


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"] for v in VECTORS])
def test_document_vector(vector: dict[str, str]) -> None:
    seq, message = parse_message(vector["message"])
    wire = bytes.fromhex(vector["wire"])
    assert encode_frame(message, seq) == wire
    decoder = FrameDecoder(direction(message))
    assert decoder.feed(wire) == [Frame(seq, message)]
    # The body line: the frame before COBS, then its CRC, as the document shows them.
    body_hex, _, crc_hex = vector["body"].partition("| crc")
    body, crc = bytes.fromhex(body_hex), bytes.fromhex(crc_hex)
    assert crc_bitwise(body) == int.from_bytes(crc, "little")
    assert cobs.decode(wire[:-1]) == body + crc


# -- errors: every bad frame counted, none acted on ------------------------------------------

SAMPLES: list[Message] = [
    Hello(1),
    Pwm(5000, -2500),
    Reference(-960, 1440),
    Heartbeat(),
    Stop(),
    Config(1, 250),
    HelloReply(1, 1, 0, 3, 100, 500),
    Telemetry(1_510_000, 337, -104, 5000, -2500, 0x02),
    Telemetry(0, 0, 0, 0, 0, 0),
    Ack(5, 5, 0),
    HeartbeatReply(2, 1_503_250, 0, 0),
]


@pytest.mark.parametrize("message", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_single_byte_error_is_caught(message: Message) -> None:
    """Each byte of the frame (never the delimiter) replaced by each other non-zero value."""
    for seq in (0, 255, 65535):
        wire = encode_frame(message, seq)
        for at in range(len(wire) - 1):
            for value in range(1, 256):
                if value == wire[at]:
                    continue
                damaged = bytearray(wire)
                damaged[at] = value
                decoder = FrameDecoder(direction(message))
                assert decoder.feed(bytes(damaged)) == [], (message, seq, at, value)
                assert decoder.stats.bad_frames == 1
                assert len(decoder.take_errors()) == 1


def test_bad_frames_are_told_apart() -> None:
    decoder = FrameDecoder("device")
    good = encode_frame(Telemetry(1, 2, 3, 4, 5, 0), 9)
    bad_crc = bytearray(cobs.decode(good[:-1]))
    bad_crc[-1] ^= 0x01
    stream = b"".join(
        [
            b"\x05\x11\x00",  # COBS code running past the end
            b"\x03\x82\x01\x00",  # too short for header and CRC
            cobs.encode(bad_crc) + b"\x00",  # CRC off by a bit
            b"\x07" * (MAX_ENCODED + 5) + b"\x00",  # overlong
            encode_frame(Pwm(1, 2), 3),  # host-to-device type in the device's stream
            good,
        ]
    )
    frames = decoder.feed(stream)
    assert frames == [Frame(9, Telemetry(1, 2, 3, 4, 5, 0))]
    kinds = [e.kind for e in decoder.take_errors()]
    assert kinds == ["cobs", "short", "crc", "overlong", "wrong-direction"]
    assert set(kinds) <= set(BAD_FRAME_KINDS)


def test_unknown_type_and_wrong_length_pass_the_crc_but_not_the_checks() -> None:
    def frame(body: bytes) -> bytes:
        body += crc16(body).to_bytes(2, "little")
        encoded: bytes = cobs.encode(body)  # cobs has no type hints
        return encoded + b"\x00"

    decoder = FrameDecoder("device")
    assert decoder.feed(frame(b"\x9f\x01\x00") + frame(b"\x82\x01\x00\x01\x02")) == []
    assert [e.kind for e in decoder.take_errors()] == ["unknown-type", "bad-length"]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=80), max_size=12))
def test_random_bytes_never_raise_and_every_chunk_is_accounted_for(chunks: list[bytes]) -> None:
    decoder = FrameDecoder("device")
    frames = []
    for chunk in chunks:
        frames += decoder.feed(chunk)
    stream = b"".join(chunks)
    errors = decoder.take_errors()
    stats = decoder.stats
    assert stats.bytes == len(stream)
    assert len(errors) == stats.bad_frames  # every bad frame counted is also recorded
    assert len(frames) == stats.frames
    # Each 0x00 ends exactly one chunk: a good frame, a bad one, or an empty one.
    assert stats.frames + stats.bad_frames + stats.empty == stream.count(0)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(any_message, u16), min_size=1, max_size=8),
    st.binary(max_size=60),
    st.integers(1, 25),
)
def test_good_frames_survive_garbage_and_any_chunking(
    sent: list[tuple[Message, int]], garbage: bytes, chunk: int
) -> None:
    """Line noise, then frames (each direction's own), delivered in arbitrary pieces."""
    wanted = [(m, s) for m, s in sent if not m.TYPE.from_host]
    stream = garbage + b"\x00" + b"".join(encode_frame(m, s) for m, s in sent)
    decoder = FrameDecoder("device")
    frames = []
    for start in range(0, len(stream), chunk):
        frames += decoder.feed(stream[start : start + chunk])
    decoded = [(f.message, f.seq) for f in frames]
    # The garbage may at worst add bad frames; it can never hide or alter a good one.
    assert decoded[len(decoded) - len(wanted) :] == wanted
    host_frames = len(sent) - len(wanted)
    assert decoder.stats.bad["wrong-direction"] >= host_frames


def test_sequence_tracker_counts_losses_and_ignores_old_frames() -> None:
    tracker = SequenceTracker()
    assert tracker.observe(65534)
    assert tracker.observe(65535)
    assert tracker.observe(2)  # wrapped, two lost (0 and 1)
    assert tracker.lost == 2 and tracker.unwrapped == 65536 + 2
    assert not tracker.observe(2)  # a repeat
    assert not tracker.observe(65000)  # an old frame
    assert tracker.stale == 2 and tracker.last == 2

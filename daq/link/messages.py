"""The messages of the daq link protocol, version 1, and their payload layouts.

``docs/protocol.md`` is the specification; this module is its executable form. Every
multi-byte field is little-endian (the nRF52's own byte order). Values travel as integers
in fixed units, so no float and no NaN ever crosses the link:

* angles in 1/32 degree (the Bend Labs sensor's own counts), ``ANGLE_INVALID`` = no reading;
* PWM duty in 1/10000 (``DUTY_FULL_SCALE`` = 100 % in the positive direction);
* times in microseconds of the device's clock (u32, wraps every 71.6 minutes).
"""

from __future__ import annotations

import math
import struct
from dataclasses import astuple, dataclass, fields
from enum import IntEnum, IntFlag
from typing import ClassVar

PROTOCOL_VERSION = 1
"""Any change to a layout below increments it; hosts and devices refuse other versions."""

ANGLE_LSB_DEG = 1.0 / 32.0
ANGLE_INVALID = -0x8000
DUTY_FULL_SCALE = 10_000


class MsgType(IntEnum):
    # host -> device: 0x01-0x7F
    HELLO = 0x01
    PWM = 0x02
    REFERENCE = 0x03
    HEARTBEAT = 0x04
    STOP = 0x05
    CONFIG = 0x06
    # device -> host: 0x80-0xFF
    HELLO_REPLY = 0x81
    TELEMETRY = 0x82
    ACK = 0x83
    HEARTBEAT_REPLY = 0x84

    @property
    def from_host(self) -> bool:
        return self.value < 0x80


class Status(IntFlag):
    """TELEMETRY status flags."""

    NONE = 0
    WATCHDOG = 0x01
    """The command watchdog switched PWM off; cleared by the next PWM or REFERENCE."""
    PWM_MODE = 0x02
    """Host-side control: the device applies the PWM commands it receives."""
    REFERENCE_MODE = 0x04
    """Firmware-side control: the device runs its own controller towards a reference."""
    SENSOR_FAULT = 0x08
    """The sensor could not be read: yaw and pitch are ANGLE_INVALID."""
    DUTY_LIMITED = 0x10
    """The firmware's own duty limit cut the last command."""
    RX_ERROR = 0x20
    """At least one bad frame arrived since the previous TELEMETRY."""
    STALE = 0x40
    """No new sensor sample since the previous TELEMETRY: the values repeat the last one."""


class Capability(IntFlag):
    """HELLO_REPLY capability bits."""

    NONE = 0
    PWM = 0x01
    REFERENCE = 0x02


class Param(IntEnum):
    """CONFIG parameters: (id, unit, range, default) are in docs/protocol.md."""

    WATCHDOG_MS = 0x01
    TELEMETRY_HZ = 0x02
    MAX_DUTY = 0x03
    CONTROL_KP_MILLI = 0x04
    CONTROL_KI_MILLI = 0x05
    SESSION_TIMEOUT_MS = 0x06


class Result(IntEnum):
    """ACK result codes."""

    OK = 0
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    BAD_VALUE = 3
    UNKNOWN_PARAM = 4
    NOT_IN_SESSION = 5


@dataclass(frozen=True)
class Message:
    TYPE: ClassVar[MsgType]
    LAYOUT: ClassVar[struct.Struct]

    def payload(self) -> bytes:
        return self.LAYOUT.pack(*astuple(self))


@dataclass(frozen=True)
class Hello(Message):
    """Opens a session. Its layout (and HELLO_REPLY's) is the same in every version."""

    TYPE = MsgType.HELLO
    LAYOUT = struct.Struct("<B")
    protocol_version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class Pwm(Message):
    """Host-side control: apply these duties now (1/10000, -10000..10000)."""

    TYPE = MsgType.PWM
    LAYOUT = struct.Struct("<hh")
    u1: int
    u2: int

    @classmethod
    def from_duty(cls, u1: float, u2: float) -> Pwm:
        return cls(duty_to_wire(u1), duty_to_wire(u2))


@dataclass(frozen=True)
class Reference(Message):
    """Firmware-side control: track these angles (1/32 degree)."""

    TYPE = MsgType.REFERENCE
    LAYOUT = struct.Struct("<hh")
    yaw: int
    pitch: int

    @classmethod
    def from_degrees(cls, yaw: float, pitch: float) -> Reference:
        return cls(angle_to_wire(yaw), angle_to_wire(pitch))


@dataclass(frozen=True)
class Heartbeat(Message):
    TYPE = MsgType.HEARTBEAT
    LAYOUT = struct.Struct("<")


@dataclass(frozen=True)
class Stop(Message):
    """PWM off at once, control mode off, session closed."""

    TYPE = MsgType.STOP
    LAYOUT = struct.Struct("<")


@dataclass(frozen=True)
class Config(Message):
    TYPE = MsgType.CONFIG
    LAYOUT = struct.Struct("<Bi")
    param: int
    value: int


@dataclass(frozen=True)
class HelloReply(Message):
    TYPE = MsgType.HELLO_REPLY
    LAYOUT = struct.Struct("<BBBBHH")
    protocol_version: int
    firmware_major: int
    firmware_minor: int
    capabilities: int
    telemetry_hz: int
    watchdog_ms: int


@dataclass(frozen=True)
class Telemetry(Message):
    TYPE = MsgType.TELEMETRY
    LAYOUT = struct.Struct("<IhhhhB")
    device_time_us: int
    yaw: int
    pitch: int
    u1: int
    u2: int
    flags: int

    @property
    def status(self) -> Status:
        return Status(self.flags & 0x7F)


@dataclass(frozen=True)
class Ack(Message):
    """Answers STOP and CONFIG, and any frame the device refuses."""

    TYPE = MsgType.ACK
    LAYOUT = struct.Struct("<HBB")
    acked_seq: int
    acked_type: int
    result: int


@dataclass(frozen=True)
class HeartbeatReply(Message):
    TYPE = MsgType.HEARTBEAT_REPLY
    LAYOUT = struct.Struct("<HIHH")
    acked_seq: int
    device_time_us: int
    rx_bad_frames: int
    """Bad frames the device has received this session (saturates at 65535)."""
    watchdog_trips: int
    """Times the command watchdog switched PWM off this session (saturates at 65535)."""


MESSAGES: dict[MsgType, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Hello,
        Pwm,
        Reference,
        Heartbeat,
        Stop,
        Config,
        HelloReply,
        Telemetry,
        Ack,
        HeartbeatReply,
    )
}


def decode_payload(kind: MsgType, payload: bytes) -> Message:
    """The message of type ``kind``; ``struct.error`` if the length is wrong."""
    cls = MESSAGES[kind]
    values = cls.LAYOUT.unpack(payload)
    return cls(*values)


def field_names(cls: type[Message]) -> list[str]:
    return [f.name for f in fields(cls)]


def duty_to_wire(duty: float) -> int:
    """A duty in [-1, 1] as 1/10000 counts (clipped; NaN is refused, it must never go out)."""
    if math.isnan(duty):
        raise ValueError("a NaN duty cannot be sent")
    return round(min(max(duty, -1.0), 1.0) * DUTY_FULL_SCALE)


def duty_from_wire(value: int) -> float:
    return value / DUTY_FULL_SCALE


def angle_to_wire(degrees: float) -> int:
    """Degrees as 1/32 degree counts; NaN or beyond ±1023.97° is ``ANGLE_INVALID``."""
    if not math.isfinite(degrees):
        return ANGLE_INVALID
    counts = round(degrees / ANGLE_LSB_DEG)
    return counts if -0x7FFF <= counts <= 0x7FFF else ANGLE_INVALID


def angle_from_wire(value: int) -> float:
    return math.nan if value == ANGLE_INVALID else value * ANGLE_LSB_DEG

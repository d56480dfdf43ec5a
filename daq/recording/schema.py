"""How a tick is laid out on disk: a ROS 2 message in CDR, which Foxglove decodes natively.

Why CDR: every field is fixed-size, so a sample is one ``struct.pack`` (about a
microsecond) and a whole recording loads back with one ``numpy.frombuffer``. JSON would
cost tens of microseconds a sample and several times the bytes; protobuf would need a
generated module and a runtime for no gain on a flat record.

CDR aligns each field to its size, measured from the end of the 4-byte encapsulation
header. The fields below are ordered float64s, then uint32s, then bytes, so they are
naturally aligned and need no padding.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from daq.samples import TickSample

SAMPLE_TOPIC = "/daq/sample"
EVENT_TOPIC = "/daq/event"
SAMPLE_SCHEMA_NAME = "daq_msgs/msg/TickSample"
EVENT_SCHEMA_NAME = "daq.Event"
FORMAT_VERSION = "1"

# (name, ros2msg type, struct code, numpy dtype, comment) in wire order.
SAMPLE_FIELDS: tuple[tuple[str, str, str, str, str], ...] = (
    ("time_s", "float64", "d", "<f8", "trial time of the tick's deadline"),
    ("lateness_s", "float64", "d", "<f8", "how late the tick started"),
    ("reference_yaw_deg", "float64", "d", "<f8", "reference in force"),
    ("reference_pitch_deg", "float64", "d", "<f8", ""),
    ("yaw_deg", "float64", "d", "<f8", "latest measurement"),
    ("pitch_deg", "float64", "d", "<f8", ""),
    ("sensor_time_s", "float64", "d", "<f8", "when the sensor took it (device clock)"),
    ("u1_unsaturated", "float64", "d", "<f8", "controller output before any limit"),
    ("u2_unsaturated", "float64", "d", "<f8", ""),
    ("u1", "float64", "d", "<f8", "command applied (PWM duty, -1..1)"),
    ("u2", "float64", "d", "<f8", ""),
    ("tick", "uint32", "I", "<u4", "tick index; gaps are skipped (overrun) ticks"),
    ("sensor_sequence", "uint32", "I", "<u4", "sensor sample counter"),
    ("saturated", "bool", "?", "?", "the controller's saturation changed the command"),
    ("limit_flags", "uint8", "B", "u1", "1: input limit, 2: thermal budget"),
)

CDR_LE_HEADER = b"\x00\x01\x00\x00"

SAMPLE_STRUCT = struct.Struct("<4s" + "".join(code for _, _, code, _, _ in SAMPLE_FIELDS))
SAMPLE_DTYPE = np.dtype(
    [("_cdr_header", "V4")] + [(name, dtype) for name, _, _, dtype, _ in SAMPLE_FIELDS]
)
assert SAMPLE_DTYPE.itemsize == SAMPLE_STRUCT.size

MESSAGE_OPCODE = 0x05
SAMPLE_RECORD = struct.Struct("<BQHIQQ" + SAMPLE_STRUCT.format.removeprefix("<"))
"""A whole MCAP Message record carrying one sample: opcode, record length, channel id,
sequence (the tick), log time, publish time, then the CDR message itself."""
SAMPLE_RECORD_LENGTH = SAMPLE_RECORD.size - 9
"""The record's length field: everything after the opcode and the length itself."""
SAMPLE_RECORD_DTYPE = np.dtype(
    [
        ("_opcode", "u1"),
        ("_length", "<u8"),
        ("_channel", "<u2"),
        ("_sequence", "<u4"),
        ("_log_time", "<u8"),
        ("_publish_time", "<u8"),
    ]
    + [("_cdr_header", "V4")]
    + [(name, dtype) for name, _, _, dtype, _ in SAMPLE_FIELDS],
    align=False,
)
assert SAMPLE_RECORD_DTYPE.itemsize == SAMPLE_RECORD.size

SAMPLE_MSGDEF = "# One tick of a daq trial.\n" + "".join(
    f"{ros_type} {name}{'  # ' + comment if comment else ''}\n"
    for name, ros_type, _, _, comment in SAMPLE_FIELDS
)

EVENT_JSONSCHEMA = json.dumps(
    {
        "title": "daq event",
        "type": "object",
        "properties": {
            "time_s": {"type": "number", "description": "trial time"},
            "kind": {"type": "string", "description": "start, stop, safety, link, ..."},
            "message": {"type": "string"},
        },
        "required": ["time_s", "kind", "message"],
    }
)


def encode_sample(s: TickSample) -> bytes:
    return SAMPLE_STRUCT.pack(
        CDR_LE_HEADER,
        s.time_s,
        s.lateness_s,
        s.reference_yaw_deg,
        s.reference_pitch_deg,
        s.yaw_deg,
        s.pitch_deg,
        s.sensor_time_s,
        s.u1_unsaturated,
        s.u2_unsaturated,
        s.u1,
        s.u2,
        s.tick,
        s.sensor_sequence,
        s.saturated,
        s.limit_flags,
    )


def sample_record(s: TickSample, channel_id: int, log_time: int) -> bytes:
    """The MCAP Message record of one sample (see :data:`SAMPLE_RECORD`)."""
    return SAMPLE_RECORD.pack(
        MESSAGE_OPCODE,
        SAMPLE_RECORD_LENGTH,
        channel_id,
        s.tick,
        log_time,
        log_time,
        CDR_LE_HEADER,
        s.time_s,
        s.lateness_s,
        s.reference_yaw_deg,
        s.reference_pitch_deg,
        s.yaw_deg,
        s.pitch_deg,
        s.sensor_time_s,
        s.u1_unsaturated,
        s.u2_unsaturated,
        s.u1,
        s.u2,
        s.tick,
        s.sensor_sequence,
        s.saturated,
        s.limit_flags,
    )


def encode_event(time_s: float, kind: str, message: str) -> bytes:
    return json.dumps({"time_s": time_s, "kind": kind, "message": message}).encode()

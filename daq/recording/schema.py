"""How a tick is laid out on disk: a ROS 2 message in CDR, which Foxglove decodes natively.

Why CDR: every field is fixed-size, so a sample is one ``struct.pack`` (about a
microsecond) and a whole recording loads back with one ``numpy.frombuffer``. JSON would
cost tens of microseconds a sample and several times the bytes; protobuf would need a
generated module and a runtime for no gain on a flat record.

CDR aligns each field to its size, measured from the end of the 4-byte encapsulation
header. The fields below are ordered float64s, then uint32s, then bytes, so they are
naturally aligned and need no padding.

Events are Foxglove's own ``foxglove.Log`` in JSON (the schema embedded as JSON Schema), so
Foxglove's Log panel lists them with their level; the event's kind is the log's ``name``.
JSON costs nothing that matters here: events are rare. Recordings made before hold
``daq.Event`` messages (``{"time_s", "kind", "message"}``); the reader takes both.

Format 2 added the duties the limb applied (``u1_applied``, ``u2_applied``) beside the
commanded ones. A recording's sample layout is told by its schema's message definition, so
format 1 (:data:`V1_SAMPLE_MSGDEF`) still loads, its applied duties taken as commanded.
"""

from __future__ import annotations

import functools
import json
import struct
from typing import Any

import numpy as np

from daq.core.samples import TickSample

SAMPLE_TOPIC = "/daq/sample"
DISTURBANCE_TOPIC = "/daq/disturbance"
"""Only in recordings of a disturbed trial: the external moment at each tick."""
EVENT_TOPIC = "/daq/event"
SAMPLE_SCHEMA_NAME = "daq_msgs/msg/TickSample"
EVENT_SCHEMA_NAME = "foxglove.Log"
"""Events are Foxglove's well-known log message, so its Log panel shows them as they are."""
LEGACY_EVENT_SCHEMA_NAME = "daq.Event"
"""What events were before: ``{"time_s", "kind", "message"}``; still read."""
FORMAT_VERSION = "2"

# (name, ros2msg type, struct code, numpy dtype, comment) in wire order: format 1's, as its
# recordings carry it (a changed comment would change its message definition).
V1_SAMPLE_FIELDS: tuple[tuple[str, str, str, str, str], ...] = (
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
SAMPLE_FIELDS: tuple[tuple[str, str, str, str, str], ...] = (
    *V1_SAMPLE_FIELDS[:11],
    ("u1_applied", "float64", "d", "<f8", "duty on the coils as the limb reported it"),
    ("u2_applied", "float64", "d", "<f8", "(the commanded one where the limb reports none)"),
    *V1_SAMPLE_FIELDS[11:14],
    ("limit_flags", "uint8", "B", "u1", "1: input limit, 2: thermal budget, 4: the limb cut"),
)
APPLIED_FIELDS = ("u1_applied", "u2_applied")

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


@functools.cache
def record_dtype(sample: np.dtype[Any]) -> np.dtype[Any]:
    """The MCAP Message record of one sample laid out as ``sample``, as a numpy dtype."""
    header = [
        ("_opcode", "u1"),
        ("_length", "<u8"),
        ("_channel", "<u2"),
        ("_sequence", "<u4"),
        ("_log_time", "<u8"),
        ("_publish_time", "<u8"),
    ]
    fields = [(name, sample.fields[name][0]) for name in sample.names or ()]  # type: ignore[index]
    return np.dtype(header + fields, align=False)


SAMPLE_RECORD_DTYPE = record_dtype(SAMPLE_DTYPE)
assert SAMPLE_RECORD_DTYPE.itemsize == SAMPLE_RECORD.size


def _msgdef(fields: tuple[tuple[str, str, str, str, str], ...]) -> str:
    return "# One tick of a daq trial.\n" + "".join(
        f"{ros_type} {name}{'  # ' + comment if comment else ''}\n"
        for name, ros_type, _, _, comment in fields
    )


SAMPLE_MSGDEF = _msgdef(SAMPLE_FIELDS)
V1_SAMPLE_MSGDEF = _msgdef(V1_SAMPLE_FIELDS)
"""Format 1's message definition, which its recordings carry."""
V1_SAMPLE_DTYPE = np.dtype(
    [("_cdr_header", "V4")] + [(name, dtype) for name, _, _, dtype, _ in V1_SAMPLE_FIELDS]
)

LEGACY_EVENT_JSONSCHEMA = json.dumps(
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

# foxglove.Log as Foxglove's schemas define it (JSON encoding): the Log panel reads
# ``timestamp``, ``level``, ``message`` and ``name``; daq puts the event's kind in ``name``.
LOG_LEVELS = ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL")
"""foxglove.LogLevel by value."""
EVENT_JSONSCHEMA = json.dumps(
    {
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
                },
                "description": "Timestamp of log message",
            },
            "level": {
                "title": "foxglove.LogLevel",
                "description": "Log level",
                "oneOf": [{"title": name, "const": value} for value, name in enumerate(LOG_LEVELS)],
            },
            "message": {"type": "string", "description": "Log message"},
            "name": {"type": "string", "description": "Process or node name"},
            "file": {"type": "string", "description": "Filename"},
            "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    }
)

_KIND_LEVELS = {
    "safety": "ERROR",  # a safety check stopped the trial
    "link": "WARNING",
    "stall": "WARNING",
    "duty-limited": "WARNING",
    "watchdog": "WARNING",
    "frame": "WARNING",
    "limb-rx-error": "WARNING",
    "overrun": "WARNING",
    "view": "WARNING",  # a view failed; the trial went on
}
_STOP_LEVELS = {"success": "INFO", "abort": "WARNING"}  # link-lost, fail: ERROR


def event_level(kind: str, message: str) -> str:
    """The foxglove.LogLevel name of a daq event: a ``stop`` by how the trial ended (its
    message starts with the exit status), the kinds that report trouble as warnings or
    errors, everything else (start, actuators, device, link-stats, ...) as INFO."""
    if kind == "stop":
        return _STOP_LEVELS.get(message.partition(":")[0], "ERROR")
    return _KIND_LEVELS.get(kind, "INFO")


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
        s.u1_applied,
        s.u2_applied,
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
        s.u1_applied,
        s.u2_applied,
        s.tick,
        s.sensor_sequence,
        s.saturated,
        s.limit_flags,
    )


def sample_records(
    columns: dict[str, Any], channel_id: int, log_times: np.ndarray[Any, Any]
) -> np.ndarray[Any, Any]:
    """Many samples' MCAP Message records at once, as one array laid out as
    :data:`SAMPLE_RECORD_DTYPE` (its bytes are the records :func:`sample_record` packs one
    by one): ``columns`` holds an array per :class:`~daq.samples.TickSample` field."""
    records = np.zeros(len(log_times), dtype=SAMPLE_RECORD_DTYPE)
    records["_opcode"] = MESSAGE_OPCODE
    records["_length"] = SAMPLE_RECORD_LENGTH
    records["_channel"] = channel_id
    records["_sequence"] = columns["tick"]
    records["_log_time"] = log_times
    records["_publish_time"] = log_times
    records["_cdr_header"] = np.frombuffer(CDR_LE_HEADER, dtype="V4")[0]
    for name, *_ in SAMPLE_FIELDS:
        records[name] = columns[name]
    return records


def encode_event(log_time_ns: int, kind: str, message: str) -> bytes:
    """One event as a foxglove.Log JSON message stamped ``log_time_ns`` (Unix time)."""
    sec, nsec = divmod(max(log_time_ns, 0), 1_000_000_000)
    return json.dumps(
        {
            "timestamp": {"sec": sec, "nsec": nsec},
            "level": LOG_LEVELS.index(event_level(kind, message)),
            "message": message,
            "name": kind,
            "file": "",
            "line": 0,
        }
    ).encode()


def decode_event(data: bytes, epoch_ns: int) -> dict[str, Any]:
    """A foxglove.Log event as the reader gives every event: ``time_s`` (trial time, to
    the nanosecond, from the recording's ``epoch_ns``), ``kind``, ``message``, ``level``."""
    log = json.loads(data)
    stamp = log["timestamp"]
    nanoseconds = int(stamp["sec"]) * 1_000_000_000 + int(stamp["nsec"])
    level = log["level"]
    return {
        "time_s": (nanoseconds - epoch_ns) / 1e9,
        "kind": str(log["name"]),
        "message": str(log["message"]),
        "level": LOG_LEVELS[level] if isinstance(level, int) and 0 <= level < 6 else "UNKNOWN",
    }


def decode_legacy_event(data: bytes) -> dict[str, Any]:
    """A ``daq.Event`` as :func:`decode_event` gives it, its level from its kind."""
    event: dict[str, Any] = json.loads(data)
    event["level"] = event_level(str(event.get("kind", "")), str(event.get("message", "")))
    return event


# The disturbance channel (a trial with ``--disturbance`` only): one message per tick, the
# external bending moment the simulated limb felt, in degrees of passive deflection.
DISTURBANCE_SCHEMA_NAME = "daq_msgs/msg/Disturbance"
DISTURBANCE_MSGDEF = (
    "# The external bending moment on the limb at a tick, as degrees of passive deflection\n"
    "# of the unpowered limb (daq.sim.disturbance).\n"
    "float64 time_s  # trial time of the tick's deadline\n"
    "float64 yaw_deg\n"
    "float64 pitch_deg\n"
)
DISTURBANCE_STRUCT = struct.Struct("<4sddd")
DISTURBANCE_DTYPE = np.dtype(
    [("_cdr_header", "V4"), ("time_s", "<f8"), ("yaw_deg", "<f8"), ("pitch_deg", "<f8")]
)


def encode_disturbance(time_s: float, yaw_deg: float, pitch_deg: float) -> bytes:
    return DISTURBANCE_STRUCT.pack(CDR_LE_HEADER, time_s, yaw_deg, pitch_deg)

"""Events are recorded as Foxglove's own foxglove.Log, so the Log panel shows them; the
recordings written before, with daq's own event schema, still read."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.writer import Writer

import daq
from daq.core.errors import RecordingError
from daq.core.samples import Outcome
from daq.recording.schema import EVENT_TOPIC, LEGACY_EVENT_SCHEMA_NAME
from daq.recording.writer import TRIAL_METADATA, McapRecorder
from daq.trial.spec import TrialSpec, run_trial
from tests.support import REPO

EPOCH_NS = 1_700_000_000_123_456_789

# What foxglove.Log holds, as Foxglove's schema reference lists it (independent of ours).
FOXGLOVE_LOG_FIELDS = {
    "timestamp": "object",
    "level": None,  # an enum: foxglove.LogLevel
    "message": "string",
    "name": "string",
    "file": "string",
    "line": "integer",
}
LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}

# (time, kind, message) and the level each should be logged at.
EVENTS = [
    (0.0, "start", "driver sim connected", "INFO"),
    (0.0, "device", "limb firmware 1.2", "INFO"),
    (1.25, "overrun", "12.0 ms late: skipped 1 tick(s)", "WARNING"),
    (2.5, "frame", "bad CRC", "WARNING"),
    (2.75, "link", "the limb did not answer the closing heartbeat", "WARNING"),
    (3.0, "view", "the live view failed in sample: OSError: gone", "WARNING"),
    (3.5, "safety", "yaw 151.0° beyond the 150° limit", "ERROR"),
    (3.5, "actuators", "commanded off", "INFO"),
    (3.5, "link-stats", "tx_frames=350 rx_frames=349", "INFO"),
    (3.5, "no-such-kind", "a kind daq does not know yet", "INFO"),
]


def record_events(path: Path, exit_status: str = "abort") -> None:
    recorder = McapRecorder(path, epoch_ns=EPOCH_NS)
    recorder.start({"spec": {"controller": "test"}})
    for time_s, kind, message, _ in EVENTS:
        recorder.event(time_s, kind, message)
    recorder.stop(Outcome(exit_status, "why", 350, 0, 0.0, 3.5))


def event_messages(path: Path) -> list[tuple[Any, Any, Any]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [
            (schema, channel, message)
            for schema, channel, message in reader.iter_messages(topics=[EVENT_TOPIC])
        ]


def test_events_are_foxglove_log_messages_that_validate_against_its_schema(
    tmp_path: Path,
) -> None:
    path = tmp_path / "events.mcap"
    record_events(path)
    messages = event_messages(path)
    assert len(messages) == len(EVENTS) + 1  # and the stop
    schema, channel, _ = messages[0]
    assert (schema.name, schema.encoding, channel.message_encoding) == (
        "foxglove.Log",
        "jsonschema",
        "json",
    )
    jsonschema = json.loads(schema.data)
    Draft202012Validator.check_schema(jsonschema)
    assert {name: field.get("type") for name, field in jsonschema["properties"].items()} == (
        FOXGLOVE_LOG_FIELDS
    )
    assert [c["const"] for c in jsonschema["properties"]["level"]["oneOf"]] == list(range(6))
    validator = Draft202012Validator(jsonschema)
    for _, _, message in messages:
        log = json.loads(message.data)
        validator.validate(log)
        assert set(log) == set(FOXGLOVE_LOG_FIELDS)
        stamp = log["timestamp"]
        assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == message.log_time


def test_a_log_validates_as_the_foxglove_sdk_types_it(tmp_path: Path) -> None:
    """The SDK's own foxglove.Log takes every recorded event's fields as they are."""
    from foxglove.messages import Log, LogLevel, Timestamp

    by_value = {
        level.value: level
        for level in (getattr(LogLevel, name) for name in dir(LogLevel) if name[0].isupper())
    }
    path = tmp_path / "events.mcap"
    record_events(path)
    for _, _, message in event_messages(path):
        log = json.loads(message.data)
        typed = Log(
            timestamp=Timestamp(sec=log["timestamp"]["sec"], nsec=log["timestamp"]["nsec"]),
            level=by_value[log["level"]],
            message=log["message"],
            name=log["name"],
            file=log["file"],
            line=log["line"],
        )
        assert typed.encode()  # a complete message the SDK can send


def test_kinds_become_log_levels_and_names(tmp_path: Path) -> None:
    path = tmp_path / "events.mcap"
    record_events(path)
    logs = [json.loads(m.data) for _, _, m in event_messages(path)]
    expected = [(kind, message, LEVELS[level]) for _, kind, message, level in EVENTS]
    assert [(log["name"], log["message"], log["level"]) for log in logs[:-1]] == expected
    assert (logs[-1]["name"], logs[-1]["message"]) == ("stop", "abort: why")


@pytest.mark.parametrize(
    ("exit_status", "level"),
    [("success", "INFO"), ("abort", "WARNING"), ("link-lost", "ERROR"), ("fail", "ERROR")],
)
def test_a_trials_end_is_logged_at_the_level_of_how_it_ended(
    tmp_path: Path, exit_status: str, level: str
) -> None:
    path = tmp_path / "events.mcap"
    record_events(path, exit_status)
    stop = json.loads(event_messages(path)[-1][2].data)
    assert (stop["name"], stop["level"]) == ("stop", LEVELS[level])


def test_load_gives_each_events_trial_time_kind_message_and_level(tmp_path: Path) -> None:
    path = tmp_path / "events.mcap"
    record_events(path)
    events = daq.load(path).attrs["events"]
    got = [(e["time_s"], e["kind"], e["message"], e["level"]) for e in events[:-1]]
    assert got == [(pytest.approx(t, abs=1e-9), k, m, lv) for t, k, m, lv in EVENTS]
    assert events[-1] == {
        "time_s": 3.5,
        "kind": "stop",
        "message": "abort: why",
        "level": "WARNING",
    }


def test_a_trials_own_events_are_logs_too(tmp_path: Path) -> None:
    path = tmp_path / "trial.mcap"
    assert run_trial(TrialSpec(duration_s=1.0), path).ok
    (schema, _, _), *_ = messages = event_messages(path)
    assert schema.name == "foxglove.Log"
    names = [json.loads(m.data)["name"] for _, _, m in messages]
    assert names == ["start", "thermal", "actuators", "stop"]
    assert [e["kind"] for e in daq.load(path).attrs["events"]] == names


@pytest.mark.parametrize("name", ["svd-hanus_step", "diag-pi_figure8"])
def test_recordings_with_the_old_event_schema_still_read(name: str) -> None:
    path = REPO / "tests" / "data" / "legacy-events" / f"{name}.mcap"
    schema, _, _ = event_messages(path)[0]
    assert schema.name == LEGACY_EVENT_SCHEMA_NAME  # written before events were logs
    events = daq.load(path).attrs["events"]
    assert [(e["kind"], e["level"]) for e in events] == [
        ("start", "INFO"),
        ("actuators", "INFO"),
        ("stop", "INFO"),
    ]
    assert events[0]["time_s"] == 0.0 and events[-1]["message"] == "success: completed"


def _file_with_event(path: Path, schema_name: str, data: bytes) -> None:
    with open(path, "wb") as stream:
        writer = Writer(stream)
        writer.start()
        writer.add_metadata(TRIAL_METADATA, {"spec": json.dumps({"controller": "test"})})
        schema = writer.register_schema(schema_name, "jsonschema", b"{}")
        channel = writer.register_channel(EVENT_TOPIC, "json", schema)
        writer.add_message(channel, 1, data, 1)
        writer.finish()  # type: ignore[no-untyped-call]


def test_an_event_that_is_not_a_log_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _file_with_event(path, "foxglove.Log", json.dumps({"level": 2}).encode())
    with pytest.raises(RecordingError, match=r"bad\.mcap: is corrupt: event 0 is not a foxglove"):
        daq.load(path)


def test_events_of_an_unknown_schema_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.mcap"
    _file_with_event(path, "someone.Else", b"{}")
    with pytest.raises(RecordingError, match=r"unexpected schema 'someone\.Else' on /daq/event"):
        daq.load(path)

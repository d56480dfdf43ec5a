"""Reading recordings back: one pandas row per tick, the trial's metadata in ``attrs``.

The file is read in one sequential pass, so a recording cut short by a crash still loads
up to its last complete chunk (``attrs["complete"]`` is then False). Anything else wrong
with the file is a :class:`RecordingError` naming it.
"""

from __future__ import annotations

import contextlib
import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from daq.errors import RecordingError
from daq.recording.schema import (
    CDR_LE_HEADER,
    EVENT_TOPIC,
    SAMPLE_DTYPE,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
)
from daq.recording.writer import OUTCOME_METADATA, TRIAL_METADATA

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RawRecording:
    path: Path
    trial: dict[str, Any] = field(default_factory=dict)
    outcome: dict[str, Any] | None = None
    sample_data: list[bytes] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    complete: bool = False


def read_raw(path: Path | str) -> RawRecording:
    path = Path(path)
    if not path.exists():
        raise RecordingError(path, "no such recording")
    if path.is_dir():
        raise RecordingError(path, "is a folder, not a recording")
    with open(path, "rb") as head:
        if head.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(path, "is not an MCAP file")
    raw = RawRecording(path)
    channels: dict[int, str] = {}
    schemas: dict[int, str] = {}
    try:
        with open(path, "rb") as stream:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic == SAMPLE_TOPIC:
                        raw.sample_data.append(record.data)
                    elif topic == EVENT_TOPIC:
                        raw.events.append(json.loads(record.data))
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    if (
                        record.topic == SAMPLE_TOPIC
                        and schemas.get(record.schema_id) != SAMPLE_SCHEMA_NAME
                    ):
                        raise RecordingError(path, f"unexpected schema on {SAMPLE_TOPIC}")
                elif isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Metadata):
                    if record.name == TRIAL_METADATA:
                        raw.trial = _parse_trial(path, record.metadata)
                    elif record.name == OUTCOME_METADATA:
                        raw.outcome = _parse_outcome(record.metadata)
                elif isinstance(record, Footer):
                    raw.complete = True
    except InvalidMagic:
        raise RecordingError(path, "is not an MCAP file") from None
    except (EndOfFile, struct.error):
        # Cut short (a crash, a full disk): keep what was flushed.
        if not raw.trial:
            raise RecordingError(path, "is truncated before its trial description") from None
    except RecordingError:
        raise
    except (McapError, ValueError, zlib.error, UnicodeDecodeError) as exc:
        # mcap's CRC mismatch is a ValueError; zstandard raises its own ZstdError (a ValueError
        # subclass in recent versions) for a damaged chunk.
        raise RecordingError(path, f"is corrupt: {exc}") from None
    except Exception as exc:
        raise RecordingError(path, f"is corrupt: {type(exc).__name__}: {exc}") from None
    if not raw.trial:
        raise RecordingError(path, "is an MCAP file but not a daq recording (no trial metadata)")
    return raw


OUTCOME_NUMBERS: dict[str, type[int] | type[float]] = {
    "ticks": int,
    "overruns": int,
    "max_lateness_s": float,
    "end_time_s": float,
}


def _parse_outcome(metadata: dict[str, str]) -> dict[str, Any]:
    """MCAP metadata holds text only: the outcome's counts and times as numbers again."""
    outcome: dict[str, Any] = dict(metadata)
    for key, kind in OUTCOME_NUMBERS.items():
        if key in outcome:
            with contextlib.suppress(ValueError):  # else left as written
                outcome[key] = kind(outcome[key])
    return outcome


def _parse_trial(path: Path, metadata: dict[str, str]) -> dict[str, Any]:
    trial: dict[str, Any] = {}
    for key, value in metadata.items():
        if key == "format_version":
            trial[key] = value
            continue
        try:
            trial[key] = json.loads(value)
        except json.JSONDecodeError:
            raise RecordingError(path, f"trial metadata {key!r} is not valid JSON") from None
    return trial


def decode_samples(path: Path, data: list[bytes]) -> pd.DataFrame:
    size = SAMPLE_DTYPE.itemsize
    for index, message in enumerate(data):
        if len(message) != size or message[:4] != CDR_LE_HEADER:
            raise RecordingError(path, f"sample {index} is not a {SAMPLE_SCHEMA_NAME} message")
    array = np.frombuffer(b"".join(data), dtype=SAMPLE_DTYPE)
    names = [name for name in SAMPLE_DTYPE.names or () if not name.startswith("_")]
    return pd.DataFrame({name: array[name] for name in names})


def load(path: Path | str) -> pd.DataFrame:
    """A recording as a DataFrame, one row per tick.

    ``attrs`` holds ``trial`` (everything the trial was run with), ``outcome`` (exit status,
    reason, overruns; None if the recording was cut short), ``events``, ``complete`` and
    ``path``.
    """
    raw = read_raw(path)
    frame = decode_samples(raw.path, raw.sample_data)
    frame.attrs.update(
        path=str(raw.path),
        trial=raw.trial,
        outcome=raw.outcome,
        events=raw.events,
        complete=raw.complete,
    )
    return frame

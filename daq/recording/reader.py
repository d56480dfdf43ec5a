"""Reading recordings back: one pandas row per tick, the trial's metadata in ``attrs``.

The file is read in one sequential pass, so a recording cut short by a crash still loads
up to its last complete chunk (``attrs["complete"]`` is then False). Anything else wrong
with the file is a :class:`RecordingError` naming it.

Speed: a chunk that holds only samples (what :mod:`daq.recording.chunked` writes) is an
array of identical records, decoded with one ``numpy.frombuffer`` after its CRC is checked;
no Python work per message. Any other chunk (events; recordings written by mcap's own
``Writer``) is taken apart record by record by mcap.
"""

from __future__ import annotations

import contextlib
import io
import json
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from daq.core.errors import RecordingError
from daq.recording.schema import (
    APPLIED_FIELDS,
    CDR_LE_HEADER,
    DISTURBANCE_DTYPE,
    DISTURBANCE_TOPIC,
    EVENT_SCHEMA_NAME,
    EVENT_TOPIC,
    LEGACY_EVENT_SCHEMA_NAME,
    MESSAGE_OPCODE,
    SAMPLE_DTYPE,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    V1_SAMPLE_DTYPE,
    V1_SAMPLE_MSGDEF,
    decode_event,
    decode_legacy_event,
    record_dtype,
)
from daq.recording.writer import CLOCK_METADATA, OUTCOME_METADATA, TRIAL_METADATA

if TYPE_CHECKING:
    import pandas as pd

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class RawRecording:
    path: Path
    trial: dict[str, Any] = field(default_factory=dict)
    outcome: dict[str, Any] | None = None
    sample_blocks: list[bytes | list[bytes]] = field(default_factory=list)
    """In file order: whole chunks of sample records (bytes), or single sample messages."""
    events: list[dict[str, Any]] = field(default_factory=list)
    """``time_s``, ``kind``, ``message`` and ``level`` (a foxglove.LogLevel name) of each
    event, whichever event schema the recording was written with."""
    complete: bool = False
    epoch_ns: int = 0
    """Unix time of trial time zero (``daq.clock`` metadata; 0 if the file has none)."""
    sample_dtype: np.dtype[Any] = SAMPLE_DTYPE
    """The samples' layout, as the sample channel's schema defines it (format 1 or 2)."""
    disturbance: list[bytes] = field(default_factory=list)
    """A disturbed trial's external moment, one message per tick (none in other recordings)."""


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
    taker = _RecordTaker(raw)
    at = [len(MCAP_MAGIC)] * 2  # where the last records read start, for a damaged file
    try:
        with open(path, "rb") as stream:
            for record in _records(stream.read(), at):
                taker.take(record)
    except InvalidMagic:
        raise RecordingError(path, "is not an MCAP file") from None
    except (EndOfFile, struct.error):
        if _has_footer(path):  # written to its end, so not cut short: damaged inside
            raise RecordingError(
                path,
                f"is damaged at byte {at[1]} of {path.stat().st_size}: the record there, or "
                f"the one before it at byte {at[0]}, is corrupt (it has its footer, so it was "
                "not cut short)",
            ) from None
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
    raw.events = _decode_events(path, taker.event_messages, raw.epoch_ns)
    return raw


class _RecordTaker:
    """Takes a recording's records in file order into ``raw``, remembering the channels and
    schemas that later records refer to."""

    def __init__(self, raw: RawRecording) -> None:
        self.raw = raw
        self.channels: dict[int, str] = {}
        self.schemas: dict[int, str] = {}
        self.schema_data: dict[int, bytes] = {}
        self.template: np.ndarray[Any, Any] | None = None
        """The bytes every sample record on the sample channel starts with, once known."""
        self.event_schemas: dict[int, str] = {}  # event channel id -> its schema's name
        self.event_messages: list[tuple[str, bytes]] = []  # decoded once the epoch is known
        self.decompressor = zstandard.ZstdDecompressor()

    def take(self, record: McapRecord) -> None:
        raw = self.raw
        if isinstance(record, Chunk):
            block = _sample_chunk(
                raw.path, record, self.template, self.decompressor, raw.sample_dtype
            )
            if block is not None:
                raw.sample_blocks.append(block)
                return
            for inner in breakup_chunk(record, validate_crc=True):
                self._take_indexed(inner)
        elif isinstance(record, Metadata):
            if record.name == TRIAL_METADATA:
                raw.trial = _parse_trial(raw.path, record.metadata)
            elif record.name == OUTCOME_METADATA:
                raw.outcome = _parse_outcome(record.metadata)
            elif record.name == CLOCK_METADATA:
                raw.epoch_ns = int(record.metadata["epoch_ns"])
        elif isinstance(record, Footer):
            raw.complete = True
        else:
            self._take_indexed(record)

    def _take_indexed(self, record: McapRecord) -> None:
        """A message, channel or schema, in a chunk or not; anything else is skipped."""
        if isinstance(record, Message):
            self._message(record)
        elif isinstance(record, Channel):
            self._channel(record)
        elif isinstance(record, Schema):
            self.schemas[record.id] = record.name
            self.schema_data[record.id] = record.data

    def _message(self, record: Message) -> None:
        topic = self.channels.get(record.channel_id)
        blocks = self.raw.sample_blocks
        if topic == SAMPLE_TOPIC:
            if not blocks or not isinstance(blocks[-1], list):
                blocks.append([])
            block = blocks[-1]
            assert isinstance(block, list)
            block.append(record.data)
        elif topic == EVENT_TOPIC:
            self.event_messages.append((self.event_schemas[record.channel_id], record.data))
        elif topic == DISTURBANCE_TOPIC:
            self.raw.disturbance.append(record.data)

    def _channel(self, record: Channel) -> None:
        path = self.raw.path
        self.channels[record.id] = record.topic
        if record.topic == EVENT_TOPIC:
            name = self.schemas.get(record.schema_id, "")
            if name not in (EVENT_SCHEMA_NAME, LEGACY_EVENT_SCHEMA_NAME):
                raise RecordingError(path, f"unexpected schema {name!r} on {EVENT_TOPIC}")
            self.event_schemas[record.id] = name
        if record.topic == SAMPLE_TOPIC:
            if self.schemas.get(record.schema_id) != SAMPLE_SCHEMA_NAME:
                raise RecordingError(path, f"unexpected schema on {SAMPLE_TOPIC}")
            if self.schema_data.get(record.schema_id) == V1_SAMPLE_MSGDEF.encode():
                self.raw.sample_dtype = V1_SAMPLE_DTYPE
            self.template = _sample_template(record.id, self.raw.sample_dtype)


def _decode_events(
    path: Path, messages: list[tuple[str, bytes]], epoch_ns: int
) -> list[dict[str, Any]]:
    events = []
    for number, (schema, data) in enumerate(messages):
        try:
            if schema == EVENT_SCHEMA_NAME:
                events.append(decode_event(data, epoch_ns))
            else:
                events.append(decode_legacy_event(data))
        except (ValueError, KeyError, TypeError) as exc:  # JSONDecodeError is a ValueError
            raise RecordingError(
                path, f"is corrupt: event {number} is not a {schema} message ({exc})"
            ) from None
    return events


OUTCOME_NUMBERS: dict[str, type[int] | type[float]] = {
    "ticks": int,
    "overruns": int,
    "max_lateness_s": float,
    "end_time_s": float,
    "stalls": int,
    "longest_stall_s": float,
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


_READERS: dict[int, Any] = {
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.METADATA: Metadata.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.FOOTER: Footer.read,
}
_LENGTH = struct.Struct("<Q")
_FOOTER_RECORD_LENGTH = 1 + 8 + 20
"""Opcode, length, then the footer's summary start, summary offset start and summary CRC."""


def _has_footer(path: Path) -> bool:
    """The file ends as a complete MCAP file does: a footer record, then the magic."""
    tail_length = _FOOTER_RECORD_LENGTH + len(MCAP_MAGIC)
    with open(path, "rb") as stream:
        if stream.seek(0, io.SEEK_END) < len(MCAP_MAGIC) + tail_length:
            return False
        stream.seek(-tail_length, io.SEEK_END)
        tail = stream.read()
    return (
        tail.endswith(MCAP_MAGIC)
        and tail[0] == Opcode.FOOTER
        and _LENGTH.unpack_from(tail, 1)[0] == _FOOTER_RECORD_LENGTH - 9
    )


def _records(data: bytes, at: list[int]) -> Iterator[McapRecord]:
    """The file's top-level records that a recording is made of, parsed by mcap; the rest
    (message indexes, statistics, summary) are skipped unread. ``at`` follows where the
    last two records read start (the one before, the one being read)."""
    if data[: len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise InvalidMagic(data[: len(MCAP_MAGIC)])
    position, size = len(MCAP_MAGIC), len(data)
    while position < size:
        at[:] = at[1], position
        if position + 9 > size:
            raise EndOfFile()
        opcode = data[position]
        (length,) = _LENGTH.unpack_from(data, position + 1)
        start = position + 9
        end = start + length
        if end > size:
            raise EndOfFile()
        if opcode == Opcode.MESSAGE:
            yield Message.read(ReadDataStream(io.BytesIO(data[start:end])), length)
        elif opcode in _READERS:
            record = _READERS[opcode](ReadDataStream(io.BytesIO(data[start:end])))
            yield record
            if opcode == Opcode.FOOTER:
                if data[end:] != MCAP_MAGIC:
                    raise McapError("no closing magic after the footer")
                return
        position = end
    raise EndOfFile()


def _head(records: np.dtype[Any]) -> np.ndarray[Any, Any]:
    """The bytes every sample record shares: opcode, length, channel id, CDR header."""
    fields: Any = records.fields
    cdr_at = fields["_cdr_header"][1]
    head: np.ndarray[Any, Any] = np.r_[0 : fields["_sequence"][1], cdr_at : cdr_at + 4]
    return head


def _sample_template(channel_id: int, sample_dtype: np.dtype[Any]) -> np.ndarray[Any, Any]:
    records = record_dtype(sample_dtype)
    record = np.zeros(1, dtype=records)
    record["_opcode"], record["_length"], record["_channel"] = (
        MESSAGE_OPCODE,
        records.itemsize - 9,
        channel_id,
    )
    record["_cdr_header"] = np.void(CDR_LE_HEADER)
    template: np.ndarray[Any, Any] = record.view(np.uint8)[_head(records)]
    return template


def _sample_chunk(
    path: Path,
    chunk: Chunk,
    template: np.ndarray[Any, Any] | None,
    decompressor: zstandard.ZstdDecompressor,
    sample_dtype: np.dtype[Any] = SAMPLE_DTYPE,
) -> bytes | None:
    """The chunk's records, checked, if it holds nothing but samples; else None."""
    records = record_dtype(sample_dtype)
    size = records.itemsize
    if (
        template is None
        or chunk.compression not in ("zstd", "")
        or chunk.uncompressed_size % size
        or not chunk.uncompressed_size
    ):
        return None
    data = (
        decompressor.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        if chunk.compression == "zstd"
        else chunk.data
    )
    if len(data) != chunk.uncompressed_size:
        raise RecordingError(path, "is corrupt: a chunk's size does not match its header")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise RecordingError(path, "is corrupt: a chunk's CRC does not match its data")
    heads = np.frombuffer(data, dtype=np.uint8).reshape(-1, size)[:, _head(records)]
    if not (heads == template).all():
        return None
    return data


def decode_samples(
    path: Path, blocks: list[bytes | list[bytes]], sample_dtype: np.dtype[Any] = SAMPLE_DTYPE
) -> dict[str, np.ndarray[Any, Any]]:
    """One array per sample field, in file order. Runs of whole chunks are joined and
    decoded at once; single messages (other writers' files) are checked one by one."""
    size = sample_dtype.itemsize
    records = record_dtype(sample_dtype)
    runs: list[np.ndarray[Any, Any]] = []
    chunks: list[bytes] = []
    index = 0

    def close_chunks() -> None:
        if chunks:
            runs.append(np.frombuffer(b"".join(chunks), dtype=records))
            chunks.clear()

    for block in blocks:
        if isinstance(block, bytes):
            chunks.append(block)
            index += len(block) // records.itemsize
            continue
        close_chunks()
        for message in block:
            if len(message) != size or message[:4] != CDR_LE_HEADER:
                raise RecordingError(path, f"sample {index} is not a {SAMPLE_SCHEMA_NAME} message")
            index += 1
        runs.append(np.frombuffer(b"".join(block), dtype=sample_dtype))
    close_chunks()
    names = [name for name in sample_dtype.names or () if not name.startswith("_")]
    if not runs:
        return {name: np.zeros(0, dtype=sample_dtype[name]) for name in names}
    if len(runs) == 1:
        return {name: runs[0][name] for name in names}
    return {name: np.concatenate([run[name] for run in runs]) for name in names}


def _with_applied(columns: dict[str, np.ndarray[Any, Any]]) -> dict[str, np.ndarray[Any, Any]]:
    """Format 1's columns in format 2's order, the applied duties copied from the commanded."""
    given = columns | {"u1_applied": columns["u1"], "u2_applied": columns["u2"]}
    names = [name for name in SAMPLE_DTYPE.names or () if not name.startswith("_")]
    return {name: given[name] for name in names}


def _disturbance_columns(
    raw: RawRecording, time_s: np.ndarray[Any, Any]
) -> dict[str, np.ndarray[Any, Any]]:
    """``disturbance_yaw_deg`` and ``disturbance_pitch_deg`` at each sample's time (NaN where
    a tick has none, as in a recording cut short between the two messages)."""
    if any(len(data) != DISTURBANCE_DTYPE.itemsize for data in raw.disturbance):
        raise RecordingError(
            raw.path, f"is corrupt: a {DISTURBANCE_TOPIC} message has the wrong size"
        )
    moments = np.frombuffer(b"".join(raw.disturbance), dtype=DISTURBANCE_DTYPE)
    index = np.searchsorted(moments["time_s"], time_s)
    found = (index < len(moments)) & (
        moments["time_s"][np.minimum(index, len(moments) - 1)] == time_s
    )
    columns = {}
    for axis in ("yaw", "pitch"):
        values = np.full(len(time_s), np.nan)
        values[found] = moments[f"{axis}_deg"][index[found]]
        columns[f"disturbance_{axis}_deg"] = values
    return columns


def load(path: Path | str) -> pd.DataFrame:
    """A recording as a DataFrame, one row per tick (with ``disturbance_yaw_deg`` and
    ``disturbance_pitch_deg``, the external moment, for a disturbed trial).

    ``attrs`` holds ``trial`` (everything the trial was run with), ``outcome`` (exit status,
    reason, overruns; None if the recording was cut short), ``events``, ``complete`` and
    ``path``.
    """
    import pandas as pd

    raw = read_raw(path)
    columns = decode_samples(raw.path, raw.sample_blocks, raw.sample_dtype)
    if APPLIED_FIELDS[0] not in columns:
        # Format 1 recorded no applied duties: those it commanded, as the limb was told.
        columns = _with_applied(columns)
    if raw.disturbance:
        columns |= _disturbance_columns(raw, columns["time_s"])
    frame = pd.DataFrame(columns, copy=False)
    frame.attrs.update(
        path=str(raw.path),
        trial=raw.trial,
        outcome=raw.outcome,
        events=raw.events,
        complete=raw.complete,
    )
    return frame

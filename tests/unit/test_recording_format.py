"""The fast recording path: pre-packed sample records in sample-only chunks, decoded whole.

What it must keep: a file mcap's own readers read completely (indexed and streamed, CRCs
checked), the same frame as the per-message path gives, older recordings written by mcap's
``Writer`` still loading, and a file cut anywhere loading up to its last whole chunk.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, McapRecord, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

import daq
from daq.core.errors import RecordingError
from daq.core.samples import Outcome, TickSample
from daq.recording.reader import MCAP_MAGIC
from daq.recording.schema import (
    EVENT_TOPIC,
    LEGACY_EVENT_JSONSCHEMA,
    LEGACY_EVENT_SCHEMA_NAME,
    SAMPLE_DTYPE,
    SAMPLE_FIELDS,
    SAMPLE_MSGDEF,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    encode_sample,
)
from daq.recording.writer import TRIAL_METADATA, McapRecorder

N = 2_500


def samples(n: int = N) -> list[TickSample]:
    rng = np.random.default_rng(7)
    rows: list[list[float]] = rng.normal(size=(n, 9)).tolist()
    return [
        TickSample(
            k + k // 1000,  # a gap now and then, as skipped ticks leave
            k / 100.0,
            abs(row[0]) * 1e-4,
            *(row[1], row[2], row[3], row[4]),
            k / 100.0 - 0.003,
            k // 2,
            *(row[5], row[6], row[7], row[8]),
            bool(k % 3 == 0),
            k % 4,
        )
        for k, row in enumerate(rows)
    ]


def record(path: Path, ticks: list[TickSample], *, events_every: int = 170) -> None:
    recorder = McapRecorder(path, epoch_ns=1_700_000_000_000_000_000)
    recorder.start({"spec": {"controller": "test"}, "versions": {"daq": "0"}})
    for k, sample in enumerate(ticks):
        recorder.sample(sample)
        if k % events_every == 0:
            recorder.event(sample.time_s, "note", f"tick {k}")
    recorder.stop(Outcome("success", "done", len(ticks), 0, 0.0, ticks[-1].time_s))


def record_with_mcap_writer(path: Path, ticks: list[TickSample]) -> None:
    """What recordings looked like before: mcap's Writer, one message object per sample."""
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start()
        schema = writer.register_schema(SAMPLE_SCHEMA_NAME, "ros2msg", SAMPLE_MSGDEF.encode())
        channel = writer.register_channel(SAMPLE_TOPIC, "cdr", schema)
        event_schema = writer.register_schema(
            LEGACY_EVENT_SCHEMA_NAME, "jsonschema", LEGACY_EVENT_JSONSCHEMA.encode()
        )
        events = writer.register_channel(EVENT_TOPIC, "json", event_schema)
        writer.add_metadata(TRIAL_METADATA, {"spec": json.dumps({"controller": "test"})})
        for k, sample in enumerate(ticks):
            t = round(sample.time_s * 1e9)
            writer.add_message(channel, t, encode_sample(sample), t, sample.tick)
            if k % 170 == 0:
                note = {"time_s": sample.time_s, "kind": "note", "message": "x"}
                writer.add_message(events, t, json.dumps(note).encode(), t)
            if k % 100 == 99:
                writer.flush()
        writer.finish()


@pytest.fixture(scope="module")
def ticks() -> list[TickSample]:
    return samples()


@pytest.fixture(scope="module")
def ours(tmp_path_factory: pytest.TempPathFactory, ticks: list[TickSample]) -> Path:
    path = tmp_path_factory.mktemp("fast") / "ours.mcap"
    record(path, ticks)
    return path


def expected_columns(ticks: list[TickSample]) -> dict[str, np.ndarray]:
    return {name: np.array([getattr(s, name) for s in ticks]) for name, *_ in SAMPLE_FIELDS}


def test_load_gives_every_field_of_every_sample(ours: Path, ticks: list[TickSample]) -> None:
    frame = daq.load(ours)
    assert list(frame.columns) == [name for name, *_ in SAMPLE_FIELDS]
    for name, values in expected_columns(ticks).items():
        np.testing.assert_array_equal(frame[name].to_numpy(), values, err_msg=name)
    assert frame.attrs["complete"] is True
    assert len(frame.attrs["events"]) == len(range(0, N, 170)) + 1  # and the stop event


def test_sample_chunks_are_decoded_whole_never_message_by_message(
    ours: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import daq.recording.reader as reader

    taken_apart: list[list[McapRecord]] = []

    def counting(chunk: Chunk, validate_crc: bool = False) -> list[McapRecord]:
        records = breakup_chunk(chunk, validate_crc)
        taken_apart.append(records)
        return records

    monkeypatch.setattr(reader, "breakup_chunk", counting)
    frame = daq.load(ours)
    assert len(frame) == N
    assert taken_apart  # the event chunks
    for records in taken_apart:
        assert all(
            not isinstance(r, Message) or len(r.data) != SAMPLE_DTYPE.itemsize for r in records
        )


def test_mcaps_indexed_reader_sees_every_message_in_time_order(ours: Path) -> None:
    with open(ours, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        messages = list(reader.iter_messages(log_time_order=True))
    topics = [channel.topic for _, channel, _ in messages]
    assert topics.count(SAMPLE_TOPIC) == N
    assert topics.count(EVENT_TOPIC) == len(range(0, N, 170)) + 1
    times = [message.log_time for _, _, message in messages]
    assert times == sorted(times)
    assert summary.statistics.message_count == len(messages)
    assert summary.statistics.chunk_count == len(summary.chunk_indexes)
    assert [m.sequence for _, c, m in messages if c.topic == SAMPLE_TOPIC] == [
        s.tick for s in samples()
    ]


def test_mcaps_stream_reader_checks_every_crc(ours: Path) -> None:
    with open(ours, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Message" for r in records) > N


def test_older_recordings_written_by_mcaps_writer_load_the_same(
    tmp_path: Path, ours: Path, ticks: list[TickSample]
) -> None:
    older = tmp_path / "older.mcap"
    record_with_mcap_writer(older, ticks)
    old, new = daq.load(older), daq.load(ours)
    assert old.equals(new)


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.77, 0.99])
def test_a_file_cut_anywhere_loads_its_whole_chunks(
    tmp_path: Path, ours: Path, ticks: list[TickSample], fraction: float
) -> None:
    data = ours.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * fraction)])
    frame = daq.load(cut)
    assert frame.attrs["complete"] is False
    n = len(frame)
    assert n <= N  # a cut in the summary keeps every sample
    np.testing.assert_array_equal(frame["tick"].to_numpy(), [s.tick for s in ticks[:n]])
    np.testing.assert_array_equal(frame["u1"].to_numpy(), [s.u1 for s in ticks[:n]])


def test_a_file_cut_before_its_trial_description_says_so(tmp_path: Path, ours: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(ours.read_bytes()[:200])
    with pytest.raises(RecordingError, match="truncated before its trial description"):
        daq.load(cut)


def test_a_damaged_chunk_is_a_clear_error(tmp_path: Path, ours: Path) -> None:
    with open(ours, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    index = summary.chunk_indexes[3]
    data = bytearray(ours.read_bytes())
    middle = index.chunk_start_offset + index.chunk_length // 2
    data[middle : middle + 16] = bytes(b ^ 0xFF for b in data[middle : middle + 16])
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match="corrupt"):
        daq.load(damaged)


def test_trailing_garbage_after_the_footer_is_corrupt(tmp_path: Path, ours: Path) -> None:
    data = ours.read_bytes()
    assert data.endswith(MCAP_MAGIC)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:-4] + b"oops")
    with pytest.raises(RecordingError, match="corrupt"):
        daq.load(bad)


FORMAT_1 = Path(__file__).resolve().parents[1] / "data" / "format-1" / "svd-hanus_step.mcap"


def test_a_format_1_recording_loads_its_applied_duties_as_commanded() -> None:
    frame = daq.load(FORMAT_1)
    assert frame.attrs["trial"]["format_version"] == "1" and frame.attrs["complete"]
    assert list(frame.columns) == [name for name, *_ in SAMPLE_FIELDS]
    assert len(frame) == 1000 and frame["u1"].abs().max() > 0.1
    np.testing.assert_array_equal(frame["u1_applied"], frame["u1"])
    np.testing.assert_array_equal(frame["u2_applied"], frame["u2"])


def test_the_applied_duties_round_trip(tmp_path: Path) -> None:
    ticks = [replace(s, u1_applied=0.5 * s.u1, u2_applied=-0.25) for s in samples(300)]
    path = tmp_path / "applied.mcap"
    record(path, ticks)
    frame = daq.load(path)
    assert frame.attrs["trial"]["format_version"] == "2"
    np.testing.assert_array_equal(frame["u1_applied"], [0.5 * s.u1 for s in ticks])
    np.testing.assert_array_equal(frame["u2_applied"], -0.25)

"""The chunk writer: its records are mcap's byte for byte, and writing them off the caller's
thread changes nothing in the file and loses no failure."""

from __future__ import annotations

import errno
import io
import random
import threading

import pytest
from mcap.data_stream import RecordBuilder
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC

from daq.core.samples import TickSample
from daq.recording.chunked import ChunkedWriter, message_index
from daq.recording.schema import SAMPLE_RECORD_LENGTH, sample_record


def tick(k: int) -> TickSample:
    return TickSample(k, k / 500, 1e-6 * k, 1.5 * k, -0.5, 0.25 * k, 2.0, k / 500 - 0.01, k,
                      0.1, -0.2, 0.1, -0.2, k % 3 == 0, k % 4)  # fmt: skip


def write_trial(
    stream: io.BytesIO, chunks: int = 5, per_chunk: int = 500, *, background: bool = True
) -> None:
    writer = ChunkedWriter(stream, background=background)
    writer.start(profile="", library="test")
    schema = writer.register_schema("daq_msgs/msg/TickSample", "ros2msg", b"float64 x\n")
    channel = writer.register_channel("/daq/sample", "cdr", schema)
    writer.set_fast_channel(channel)
    events = writer.register_channel("/daq/event", "json", schema)
    writer.add_metadata("daq.trial", {"a": "1"})
    writer.flush()
    for c in range(chunks):
        for k in range(c * per_chunk, (c + 1) * per_chunk):
            log_time = 1_000_000 * k + 7
            writer.add_record(log_time, sample_record(tick(k), channel, log_time))
            if k % 97 == 0:
                writer.add_message(events, log_time, b'{"kind":"note"}', log_time)
        writer.flush()
    writer.add_metadata("daq.outcome", {"exit_status": "success"})
    writer.finish()


def test_every_record_is_what_mcaps_own_record_classes_write() -> None:
    stream = io.BytesIO()
    write_trial(stream)
    data = stream.getvalue()
    records = list(StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records)
    assert sum(isinstance(r, Chunk) for r in records) == 10  # 5 of samples, 5 of events
    rebuilt = RecordBuilder()
    for record in records:
        record.write(rebuilt)
    assert data == MCAP0_MAGIC + rebuilt.end() + MCAP0_MAGIC


def test_a_message_index_is_mcaps() -> None:
    entries = [(10, 0), (20, SAMPLE_RECORD_LENGTH + 9), (2**63, 2**40)]
    builder = RecordBuilder()
    MessageIndex(channel_id=3, records=entries).write(builder)
    assert message_index(3, entries) == builder.end()


class FailingStream(io.RawIOBase):
    """A file system that fills up after ``room`` bytes."""

    def __init__(self, room: int) -> None:
        self.room = room
        self.written = bytearray()
        self.writers: set[str] = set()

    def writable(self) -> bool:
        return True

    def write(self, data: object) -> int:
        self.writers.add(threading.current_thread().name)
        chunk = bytes(data)  # type: ignore[call-overload]
        if len(self.written) + len(chunk) > self.room:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.written += chunk
        return len(chunk)


def test_a_write_that_fails_off_the_thread_is_raised_again_on_it() -> None:
    stream = FailingStream(room=20_000)
    writer = ChunkedWriter(stream)  # type: ignore[arg-type]
    writer.start()
    schema = writer.register_schema("s", "ros2msg", b"")
    channel = writer.register_channel("/daq/sample", "cdr", schema)
    writer.set_fast_channel(channel)
    noise = random.Random(1)
    raised: list[OSError] = []
    for k in range(5000):
        log_time = 1_000_000 * k
        writer.add_record(log_time, noise.randbytes(SAMPLE_RECORD_LENGTH + 9))
        if k % 500 == 499 and not raised:
            try:
                writer.flush()
            except OSError as exc:
                raised.append(exc)  # a flush after the failed one says so
    # However far the thread had got, finish() says so, with the same error.
    with pytest.raises(OSError, match="No space left") as finished:
        writer.finish()
    assert finished.value.errno == errno.ENOSPC
    assert all(exc is finished.value for exc in raised)
    # The chunks themselves were written by the background thread, not by this one.
    assert "daq-mcap-writer" in stream.writers
    assert len(stream.written) <= stream.room
    assert not [t for t in threading.enumerate() if t.name == "daq-mcap-writer"]


def test_finish_waits_for_every_chunk_and_stops_the_thread() -> None:
    stream = io.BytesIO()
    write_trial(stream, chunks=3)
    assert not [t for t in threading.enumerate() if t.name == "daq-mcap-writer"]
    assert stream.getvalue().endswith(MCAP0_MAGIC)


def test_in_place_writing_gives_the_same_file_with_no_thread() -> None:
    threaded, in_place = io.BytesIO(), io.BytesIO()
    write_trial(threaded)
    started = threading.active_count()
    write_trial(in_place, background=False)
    assert threading.active_count() == started
    assert in_place.getvalue() == threaded.getvalue()


def test_in_place_a_failed_write_is_raised_by_the_flush_itself() -> None:
    stream = FailingStream(room=20_000)
    writer = ChunkedWriter(stream, background=False)  # type: ignore[arg-type]
    writer.start()
    channel = writer.register_channel(
        "/daq/sample", "cdr", writer.register_schema("s", "ros2msg", b"")
    )
    writer.set_fast_channel(channel)
    noise = random.Random(1)
    raised: list[OSError] = []
    for k in range(5000):
        writer.add_record(1_000_000 * k, noise.randbytes(SAMPLE_RECORD_LENGTH + 9))
        if k % 500 == 499 and not raised:
            try:
                writer.flush()
            except OSError as exc:
                raised.append(exc)
    assert [exc.errno for exc in raised] == [errno.ENOSPC]  # at the flush that hit it
    assert len(stream.written) <= stream.room
    assert stream.writers == {threading.current_thread().name}

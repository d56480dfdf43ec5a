"""An MCAP writer for one fast channel: whole chunks of fixed-size sample records.

mcap's own ``Writer`` builds a Python record object per message (several microseconds
each). A trial writes hundreds of thousands of samples of one fixed layout, so here each
sample arrives as a complete, pre-packed MCAP Message record (one ``struct.pack``, see
:data:`daq.recording.schema.SAMPLE_RECORD`) and is appended to a buffer. Every other record
— header, schemas, channels, chunks, message indexes, metadata, statistics, summary,
footer — is laid out byte for byte as mcap's own record classes write it, so mcap's
readers, mcap-ros2 and Foxglove read the file (the tests check).

Samples and everything else (events) go into separate chunks. A chunk of samples is then a
plain array of identical records, which :mod:`daq.recording.reader` decodes with one
``numpy.frombuffer``; overlapping chunks are normal in MCAP and every reader merges them
by log time. Schemas and channels are written once, before the first chunk.

Off the tick: closing a chunk on the caller's thread is only a hand-over of its buffer.
Compressing it, checksumming it and writing it (with its message index) happen on one
background thread, in order; zstd, the CRC and the file writes release the GIL, so the
timing loop keeps its thread (about a millisecond a second at 500 Hz that used to sit
inside one tick). Whatever needs a file offset on the caller's thread (metadata, the
summary) first waits for that thread to finish what it was given, so the file is laid out
exactly as if everything had been written in place. A write that fails there is raised
again, as the same ``OSError``, by the next :meth:`~ChunkedWriter.flush_chunks`,
:meth:`~ChunkedWriter.flush` or :meth:`~ChunkedWriter.finish`. Chunks handed over are
written however the program ends: the thread is not a daemon, and if its owner's thread
ends without :meth:`~ChunkedWriter.finish`, it writes what it holds and stops.

The thread is for trials with deadlines in real time. On simulated time nothing waits for
a deadline, and handing the interpreter lock between two threads costs a little more than
the compression takes (``python -m benchmarks campaign``: 31.4 against 30.6 µs a tick), so
``background=False`` does the same work in place, at the flush, with no thread at all.
"""

from __future__ import annotations

import itertools
import queue
import struct
import threading
import zlib
from collections import defaultdict
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC

_CHUNK_HEAD = struct.Struct("<BQQQQI")
"""A Chunk record up to its compression name: opcode, length, start and end time,
uncompressed size and CRC (then the name, prefixed by its length, and the data's length)."""
_INDEX_HEAD = struct.Struct("<BQHI")
"""A MessageIndex record up to its entries: opcode, length, channel id, entries' length."""

IDLE_CHECK_S = 0.25
"""How often an idle background writer checks whether its owner's thread has ended."""


class _ChunkBuffer:
    """Records of one chunk in the making, with their message index."""

    __slots__ = ("data", "index")

    def __init__(self) -> None:
        self.data = bytearray()
        self.index: dict[int, list[tuple[int, int]]] = {}

    def add(self, channel_id: int, log_time: int, record: bytes) -> None:
        entries = self.index.get(channel_id)
        if entries is None:
            entries = self.index[channel_id] = []
        entries.append((log_time, len(self.data)))
        self.data += record


_Job = tuple[bytearray, dict[int, list[tuple[int, int]]], bool]
"""A chunk's records, its message index by channel, and whether to flush the stream after."""


def message_index(channel_id: int, entries: list[tuple[int, int]]) -> bytes:
    """The MessageIndex record of ``entries`` ((log time, offset) pairs), as mcap writes it."""
    body = struct.pack(f"<{2 * len(entries)}Q", *itertools.chain.from_iterable(entries))
    head = _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(body), channel_id, len(body))
    return head + body


class ChunkedWriter:
    """Writes an MCAP file; :meth:`add_record` is the fast path for pre-packed messages."""

    def __init__(
        self, stream: IO[bytes], *, compression: str = "zstd", background: bool = True
    ) -> None:
        if compression not in ("zstd", ""):
            raise ValueError(f"unsupported chunk compression {compression!r}")
        self._stream = stream
        self._background = background
        self._compression = compression
        self._compression_name = struct.pack("<I", len(compression)) + compression.encode()
        self._compressor = zstandard.ZstdCompressor() if compression == "zstd" else None
        self._offset = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes = bytearray()
        """The summary's ChunkIndex records, packed as each chunk is written: about 100 bytes
        a chunk kept, where the record objects kept about 580 (an hour in real time writes
        3,600 chunks; ``python -m benchmarks recording``)."""
        self._chunk_count = 0
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)
        self._metadata = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._other = _ChunkBuffer()
        self._fast_channel = 0
        self._fast_data = bytearray()
        self._fast_entries: list[tuple[int, int]] = []
        self._jobs: queue.Queue[_Job | None] = queue.Queue()
        self._worker: threading.Thread | None = None
        self._owner = threading.current_thread()
        self._error: BaseException | None = None

    # -- the file's outline ----------------------------------------------------------------
    def _write(self, data: bytes | bytearray) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _record(self, record: Header | Schema | Channel | Metadata | DataEnd | Footer) -> int:
        """Writes one record; returns its offset. Only while no chunk is being written."""
        builder = RecordBuilder()
        record.write(builder)
        offset = self._offset
        self._write(builder.end())
        return offset

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP0_MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._settle()
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        self._settle()
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata={},
        )
        self._channels.append(channel)
        self._record(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush_chunks()
        self._settle()
        record = Metadata(name=name, metadata=data)
        builder = RecordBuilder()
        record.write(builder)
        encoded = builder.end()
        self._metadata_indexes.append(
            MetadataIndex(offset=self._offset, length=len(encoded), name=name)
        )
        self._write(encoded)
        self._metadata += 1

    # -- messages --------------------------------------------------------------------------
    def set_fast_channel(self, channel_id: int) -> None:
        """The channel whose messages arrive through :meth:`add_record`."""
        self._fast_channel = channel_id

    def add_record(self, log_time: int, record: bytes) -> None:
        """A complete Message record (opcode, length, header, data) on the fast channel."""
        self._fast_entries.append((log_time, len(self._fast_data)))
        self._fast_data += record

    def add_record_block(self, log_times: list[int], records: bytes | memoryview) -> None:
        """Many complete Message records of one size on the fast channel at once, as
        :meth:`add_record` would add them one by one."""
        size = len(records) // len(log_times) if log_times else 0
        base = len(self._fast_data)
        self._fast_entries.extend(
            zip(log_times, range(base, base + size * len(log_times), size), strict=True)
        )
        self._fast_data += records

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        builder = RecordBuilder()
        Message(
            channel_id=channel_id,
            sequence=sequence,
            log_time=log_time,
            publish_time=publish_time,
            data=data,
        ).write(builder)
        self._other.add(channel_id, log_time, builder.end())
        self._counts[channel_id] += 1

    @property
    def buffered(self) -> int:
        """Bytes of records waiting for their chunk (not those handed to the writer thread)."""
        return len(self._fast_data) + len(self._other.data)

    def flush_chunks(self, *, flush_stream: bool = False) -> None:
        """Close the chunks in progress and hand them to the writer thread (and, if asked,
        flush the stream after them); raises what an earlier write failed with."""
        self._raise_failure()
        jobs: list[_Job] = []
        if self._fast_data:
            entries = self._fast_entries
            self._counts[self._fast_channel] += len(entries)
            jobs.append((self._fast_data, {self._fast_channel: entries}, False))
            self._fast_data, self._fast_entries = bytearray(), []
        if self._other.data:
            jobs.append((self._other.data, self._other.index, False))
            self._other = _ChunkBuffer()
        if flush_stream:
            if jobs:
                data, index, _ = jobs[-1]
                jobs[-1] = (data, index, True)
            elif self._worker is not None:
                jobs.append((bytearray(), {}, True))
            else:
                self._stream.flush()
        for job in jobs:
            self._submit(job)

    def flush(self) -> None:
        """Every chunk in progress closed and on its way to the file, which is flushed after
        it; the caller does not wait for the writing."""
        self.flush_chunks(flush_stream=True)

    def finish(self) -> None:
        """Chunks, data end, summary (schemas, channels, statistics, indexes, offsets), footer.

        Waits for the writer thread, which then stops, whether or not this succeeds."""
        try:
            self.flush_chunks()
            self._settle()
            self._finish_summary()
        finally:
            self._stop_worker()

    def _finish_summary(self) -> None:
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._offset
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list[object]) -> None:
            start = summary.count
            for record in records:
                if isinstance(record, bytes):  # already packed
                    summary.write(record)
                else:
                    record.write(summary)  # type: ignore[attr-defined]
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + start,
                    group_length=summary.count - start,
                )
            )

        group(Opcode.SCHEMA, list(self._schemas))
        group(Opcode.CHANNEL, list(self._channels))
        statistics = Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=self._metadata,
            chunk_count=self._chunk_count,
            message_start_time=self._start_time or 0,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, [bytes(self._chunk_indexes)])
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, list(self._metadata_indexes))
        summary_offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        crc = zlib.crc32(data)
        footer_head = Footer(
            summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=0
        )
        head = RecordBuilder()
        footer_head.write(head)
        crc = zlib.crc32(head.end()[:-4], crc)  # the footer up to its own CRC field
        self._write(data)
        self._record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._write(MCAP0_MAGIC)
        self._stream.flush()

    # -- the writer thread -----------------------------------------------------------------
    def _submit(self, job: _Job) -> None:
        if not self._background:
            self._do(job)
            return
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="daq-mcap-writer", daemon=False)
            self._worker.start()
        self._jobs.put(job)

    def _settle(self) -> None:
        """Wait until the writer thread has written everything it was given; raise what it
        failed with. After this the caller's thread may write to the stream itself."""
        if self._worker is not None:
            self._jobs.join()
        self._raise_failure()

    def _raise_failure(self) -> None:
        if self._error is not None:
            raise self._error

    def _stop_worker(self) -> None:
        worker, self._worker = self._worker, None
        if worker is not None:
            self._jobs.put(None)
            worker.join()

    def _work(self) -> None:
        while True:
            try:
                job = self._jobs.get(timeout=IDLE_CHECK_S)
            except queue.Empty:
                if not (self._owner.is_alive() and threading.main_thread().is_alive()):
                    return  # its owner ended without finish(): everything given is written
                continue
            try:
                if job is None:
                    return
                if self._error is None:
                    self._do(job)
            except BaseException as exc:
                self._error = exc  # raised on the owner's thread; nothing more is written
            finally:
                self._jobs.task_done()

    def _do(self, job: _Job) -> None:
        data, index, flush_stream = job
        if data:
            self._write_chunk(data, index)
        if flush_stream:
            self._stream.flush()

    def _write_chunk(self, raw: bytearray, index: dict[int, list[tuple[int, int]]]) -> None:
        # The earliest and the latest log time (entries are (log time, offset) pairs).
        start = min(min(entries)[0] for entries in index.values() if entries)
        end = max(max(entries)[0] for entries in index.values() if entries)
        data = self._compressor.compress(raw) if self._compressor is not None else bytes(raw)
        head = _CHUNK_HEAD.pack(
            Opcode.CHUNK,
            8 + 8 + 8 + 4 + len(self._compression_name) + 8 + len(data),
            start,
            end,
            len(raw),
            zlib.crc32(raw),
        )
        head += self._compression_name + struct.pack("<Q", len(data))
        if self._start_time is None or start < self._start_time:
            self._start_time = start
        self._end_time = max(self._end_time, end)
        chunk_start = self._offset
        self._write(head)
        self._write(data)
        chunk_length = self._offset - chunk_start
        offsets: dict[int, int] = {}
        indexes = bytearray()
        for channel_id, entries in index.items():
            if not entries:
                continue
            offsets[channel_id] = self._offset + len(indexes)
            indexes += message_index(channel_id, entries)
        self._write(indexes)
        packed = RecordBuilder()
        ChunkIndex(
            message_start_time=start,
            message_end_time=end,
            chunk_start_offset=chunk_start,
            chunk_length=chunk_length,
            message_index_offsets=offsets,
            message_index_length=len(indexes),
            compression=self._compression,
            compressed_size=len(data),
            uncompressed_size=len(raw),
        ).write(packed)
        self._chunk_indexes += packed.end()
        self._chunk_count += 1

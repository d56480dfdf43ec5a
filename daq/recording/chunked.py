"""An MCAP writer for one fast channel: whole chunks of fixed-size sample records.

mcap's own ``Writer`` builds a Python record object per message (several microseconds
each). A trial writes hundreds of thousands of samples of one fixed layout, so here each
sample arrives as a complete, pre-packed MCAP Message record (one ``struct.pack``, see
:data:`daq.recording.schema.SAMPLE_RECORD`) and is appended to a buffer. Every other record
— header, schemas, channels, chunks, message indexes, metadata, statistics, summary,
footer — is written with mcap's own record classes, so the file is exactly what mcap writes
in layout and checksums; mcap's readers, mcap-ros2 and Foxglove read it (the tests check).

Samples and everything else (events) go into separate chunks. A chunk of samples is then a
plain array of identical records, which :mod:`daq.recording.reader` decodes with one
``numpy.frombuffer``; overlapping chunks are normal in MCAP and every reader merges them
by log time. Schemas and channels are written once, before the first chunk.
"""

from __future__ import annotations

import zlib
from collections import defaultdict
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC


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

    def times(self) -> tuple[int, int]:
        """The earliest and the latest log time in the chunk."""
        return (
            min(min(entries)[0] for entries in self.index.values()),
            max(max(entries)[0] for entries in self.index.values()),
        )


class ChunkedWriter:
    """Writes an MCAP file; :meth:`add_record` is the fast path for pre-packed messages."""

    def __init__(self, stream: IO[bytes], *, compression: str = "zstd") -> None:
        if compression not in ("zstd", ""):
            raise ValueError(f"unsupported chunk compression {compression!r}")
        self._stream = stream
        self._compression = compression
        self._compressor = zstandard.ZstdCompressor() if compression == "zstd" else None
        self._offset = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)
        self._metadata = 0
        self._start_time: int | None = None
        self._end_time = 0
        self._fast = _ChunkBuffer()
        self._other = _ChunkBuffer()
        self._fast_channel = 0
        self._fast_data = self._fast.data
        self._fast_entries: list[tuple[int, int]] = []

    # -- the file's outline ----------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _record(self, record: Header | Schema | Channel | Metadata | DataEnd | Footer) -> int:
        """Writes one record; returns its offset."""
        builder = RecordBuilder()
        record.write(builder)
        offset = self._offset
        self._write(builder.end())
        return offset

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP0_MAGIC)
        self._record(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._record(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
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
        self._fast_entries = self._fast.index[channel_id] = []

    def add_record(self, log_time: int, record: bytes) -> None:
        """A complete Message record (opcode, length, header, data) on the fast channel."""
        fast = self._fast_entries
        fast.append((log_time, len(self._fast_data)))
        self._fast_data += record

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
        """Bytes of records waiting for their chunk."""
        return len(self._fast.data) + len(self._other.data)

    def flush_chunks(self) -> None:
        """Close the chunks in progress and write them out (not the stream's own flush)."""
        if self._fast_data:
            self._counts[self._fast_channel] += len(self._fast_entries)
            self._write_chunk(self._fast)
            self._fast_entries.clear()
        if self._other.data:
            self._write_chunk(self._other)
            self._other.index.clear()

    def _write_chunk(self, buffer: _ChunkBuffer) -> None:
        raw = bytes(buffer.data)
        start, end = buffer.times()
        data = self._compressor.compress(raw) if self._compressor is not None else raw
        chunk = Chunk(
            compression=self._compression,
            data=data,
            message_start_time=start,
            message_end_time=end,
            uncompressed_crc=zlib.crc32(raw),
            uncompressed_size=len(raw),
        )
        if self._start_time is None or start < self._start_time:
            self._start_time = start
        self._end_time = max(self._end_time, end)
        builder = RecordBuilder()
        chunk.write(builder)
        encoded = builder.end()
        chunk_start = self._offset
        self._write(encoded)
        offsets: dict[int, int] = {}
        indexes = RecordBuilder()
        for channel_id, entries in buffer.index.items():
            if not entries:
                continue
            offsets[channel_id] = self._offset + indexes.count
            MessageIndex(channel_id=channel_id, records=entries).write(indexes)
        index_length = indexes.count
        self._write(indexes.end())
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_start,
                chunk_length=len(encoded),
                message_index_offsets=offsets,
                message_index_length=index_length,
                compression=self._compression,
                compressed_size=len(data),
                uncompressed_size=len(raw),
            )
        )
        del buffer.data[:]  # the same bytearray: the fast path keeps a reference to it

    def flush(self) -> None:
        self.flush_chunks()
        self._stream.flush()

    def finish(self) -> None:
        """Chunks, data end, summary (schemas, channels, statistics, indexes, offsets), footer."""
        self.flush_chunks()
        self._record(DataEnd(data_section_crc=0))
        summary_start = self._offset
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list[object]) -> None:
            start = summary.count
            for record in records:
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
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time or 0,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [statistics])
        group(Opcode.CHUNK_INDEX, list(self._chunk_indexes))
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

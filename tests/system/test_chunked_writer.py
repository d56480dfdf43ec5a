"""The chunk writer's background thread when its owner goes without finishing the file."""

from __future__ import annotations

import contextlib
import io
import subprocess
import threading
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

import daq
from daq.recording.chunked import ChunkedWriter
from daq.recording.schema import SAMPLE_RECORD_LENGTH
from tests.support import PYTHON


def test_chunks_given_by_a_thread_that_then_ends_are_still_written() -> None:
    stream = io.BytesIO()

    def owner() -> None:
        writer = ChunkedWriter(stream)
        writer.start()
        schema = writer.register_schema("s", "ros2msg", b"")
        writer.set_fast_channel(writer.register_channel("/daq/sample", "cdr", schema))
        for k in range(1000):
            writer.add_record(k, bytes(SAMPLE_RECORD_LENGTH + 9))
        writer.flush()  # and no finish(): the thread just ends

    thread = threading.Thread(target=owner)
    thread.start()
    thread.join()
    for worker in [t for t in threading.enumerate() if t.name == "daq-mcap-writer"]:
        worker.join()  # it stops by itself once its owner has gone
    chunks: list[Chunk] = []
    with contextlib.suppress(EndOfFile):  # the file ends there: no summary, no footer
        for record in StreamReader(io.BytesIO(stream.getvalue()), emit_chunks=True).records:
            if isinstance(record, Chunk):
                chunks.append(record)
    assert len(chunks) == 1 and chunks[0].uncompressed_size == 1000 * (SAMPLE_RECORD_LENGTH + 9)


SCRIPT = """
import sys
from daq.recording.writer import McapRecorder
from daq.core.samples import TickSample
recorder = McapRecorder(sys.argv[1])
recorder.start({"spec": {}})
for k in range(250):
    recorder.sample(TickSample(k, k / 100, 0.0, 1.0, 2.0, 1.0, 2.0, k / 100, k,
                               0.1, 0.2, 0.1, 0.2, False, 0))
raise RuntimeError("the program dies with chunks just handed to the writer thread")
"""


def test_a_program_that_dies_right_after_a_flush_still_writes_the_chunks(tmp_path: Path) -> None:
    path = tmp_path / "died.mcap"
    done = subprocess.run([PYTHON, "-c", SCRIPT, str(path)], capture_output=True, text=True)
    assert done.returncode == 1 and "the program dies" in done.stderr
    frame = daq.load(path)
    assert frame.attrs["complete"] is False
    # Flushed at 1 s and 2 s of trial time (after ticks 100 and 200), then it died.
    assert frame["tick"].tolist() == list(range(201))

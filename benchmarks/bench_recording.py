"""Recording speed: writing a sample (encoding included) and loading into pandas.

python -m benchmarks recording

300,000 samples (a 600 s trial at 500 Hz), flushed once a second of trial time as a trial
does. References in the same run: mcap's own ``Writer`` (one message object per sample, as
recordings were written before) and, for loading, mcap's own reader (``iter_messages``,
Python work per message) gathering the same samples into the same numpy array.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import Result
from daq.core.samples import Outcome, TickSample
from daq.recording.reader import load
from daq.recording.schema import (
    SAMPLE_DTYPE,
    SAMPLE_MSGDEF,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    encode_sample,
)
from daq.recording.writer import TRIAL_METADATA, McapRecorder

N_SAMPLES = 300_000
RATE = 500.0


def _samples() -> list[TickSample]:
    """Signals like a trial's: smooth references and commands, a sensor quantised to
    1/32 degree with noise, lateness of a few microseconds (so they compress as a real
    recording does, not as random numbers)."""
    rng = np.random.default_rng(0)
    t = np.arange(N_SAMPLES) / RATE
    w = 2 * np.pi * t / 20.0
    ref = np.stack([45 * np.sin(w), 45 * np.sin(2 * w)], axis=1)
    angles = np.round((ref * 0.9 + rng.normal(scale=1.0, size=ref.shape)) * 32) / 32
    u = np.clip((ref - angles) * 0.05, -1, 1)
    late = np.abs(rng.normal(scale=5e-6, size=N_SAMPLES))
    rows = np.column_stack([t, late, ref, angles, t - 0.004, u * 1.1, u]).tolist()
    return [
        TickSample(
            k,
            r[0],
            r[1],
            r[2],
            r[3],
            r[4],
            r[5],
            r[6],
            k // 5,
            r[7],
            r[8],
            r[9],
            r[10],
            r[7] != r[9],
            0,
        )
        for k, r in enumerate(rows)
    ]


def _ours(path: Path, samples: list[TickSample]) -> float:
    recorder = McapRecorder(path)
    recorder.start({"spec": {}})
    start = time.perf_counter()
    for sample in samples:
        recorder.sample(sample)
    recorder.stop(Outcome("success", "bench", N_SAMPLES, 0, 0.0, samples[-1].time_s))
    return (time.perf_counter() - start) / N_SAMPLES


def _mcap_writer(path: Path, samples: list[TickSample]) -> float:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start()
        schema = writer.register_schema(SAMPLE_SCHEMA_NAME, "ros2msg", SAMPLE_MSGDEF.encode())
        channel = writer.register_channel(SAMPLE_TOPIC, "cdr", schema)
        writer.add_metadata(TRIAL_METADATA, {"spec": "{}"})
        start = time.perf_counter()
        last_flush = 0.0
        for s in samples:
            t = round(s.time_s * 1e9)
            writer.add_message(channel, t, encode_sample(s), t, s.tick)
            if s.time_s - last_flush >= 1.0:
                writer.flush()
                last_flush = s.time_s
        writer.finish()
        return (time.perf_counter() - start) / N_SAMPLES


def _mcap_reader(path: Path) -> float:
    from mcap.reader import make_reader

    start = time.perf_counter()
    with open(path, "rb") as stream:
        data = [m.data for _, _, m in make_reader(stream).iter_messages(topics=[SAMPLE_TOPIC])]
    array = np.frombuffer(b"".join(data), dtype=SAMPLE_DTYPE)
    assert len(array) == N_SAMPLES
    return time.perf_counter() - start


def _kept_per_chunk(chunks: int = 3600, per_chunk: int = 500) -> float:
    """Bytes the writer keeps for the file's summary per chunk written (an hour at 500 Hz),
    by tracemalloc; the file itself goes to a stream that keeps nothing."""
    import io
    import tracemalloc

    from daq.recording.chunked import ChunkedWriter

    class Discard(io.RawIOBase):
        def writable(self) -> bool:
            return True

        def write(self, data: Any) -> int:
            return len(data)

    writer = ChunkedWriter(Discard(), background=False)  # type: ignore[arg-type]
    writer.start()
    channel = writer.register_channel(
        SAMPLE_TOPIC, "cdr", writer.register_schema(SAMPLE_SCHEMA_NAME, "ros2msg", b"")
    )
    writer.set_fast_channel(channel)
    record = bytes(100)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for chunk in range(chunks):
        for k in range(per_chunk):
            writer.add_record(chunk * 1_000_000_000 + k, record)
        writer.flush_chunks()
    kept = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    writer.finish()
    return kept / chunks


def run() -> list[Result]:
    import pandas  # noqa: F401  (imported once, as in any analysis session)

    samples = _samples()
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        ours = _ours(folder / "ours.mcap", samples)
        reference = _mcap_writer(folder / "mcap.mcap", samples)
        size = (folder / "ours.mcap").stat().st_size
        start = time.perf_counter()
        frame = load(folder / "ours.mcap")
        loaded = time.perf_counter() - start
        assert len(frame) == N_SAMPLES
        start = time.perf_counter()
        load(folder / "mcap.mcap")
        older = time.perf_counter() - start
        library = _mcap_reader(folder / "ours.mcap")
    return [
        Result("write one sample, encode + record + flushes", ours * 1e6, "us", "target 3"),
        Result("  mcap Writer, same samples (reference)", reference * 1e6, "us"),
        Result("bytes per sample on disk (zstd)", size / N_SAMPLES, "B"),
        Result(
            f"daq.load, {N_SAMPLES} samples",
            N_SAMPLES / loaded / 1e6,
            "M samples/s",
            f"{loaded:.3f} s; target 1",
        ),
        Result(
            "  mcap's reader, same file, to numpy (reference)",
            N_SAMPLES / library / 1e6,
            "M samples/s",
            f"{library:.3f} s",
        ),
        Result(
            "  daq.load of a recording by mcap's Writer",
            N_SAMPLES / older / 1e6,
            "M samples/s",
            f"{older:.3f} s; its sample-only chunks decode whole too",
        ),
        Result(
            "memory the writer keeps per chunk (one a second)",
            _kept_per_chunk(),
            "B",
            "3,600 chunks of 500 samples: the file's summary",
        ),
    ]

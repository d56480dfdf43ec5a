"""The MCAP recorder: a subscriber that writes every tick, events and the trial's metadata.

The file is valid MCAP from the first flush on: chunks are closed and flushed at least once
a second (of trial time or of wall time, whichever comes first), so a crash loses at most
about a second. The trial's description is written as metadata before the first sample,
the outcome as metadata after the last.

Speed: a sample is one ``struct.pack`` of its whole MCAP record, appended to the chunk in
the making (:class:`~daq.recording.chunked.ChunkedWriter`); the time check that decides a
flush is one comparison per sample, and the wall clock is looked at every 32nd sample.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from daq.core.errors import RecordingError
from daq.core.samples import Outcome, TickSample
from daq.recording.schema import (
    DISTURBANCE_MSGDEF,
    DISTURBANCE_SCHEMA_NAME,
    DISTURBANCE_TOPIC,
    EVENT_JSONSCHEMA,
    EVENT_SCHEMA_NAME,
    EVENT_TOPIC,
    FORMAT_VERSION,
    SAMPLE_MSGDEF,
    SAMPLE_RECORD,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    encode_disturbance,
    encode_event,
    sample_record,
    sample_records,
)

if TYPE_CHECKING:
    from daq.recording.chunked import ChunkedWriter

TRIAL_METADATA = "daq.trial"
OUTCOME_METADATA = "daq.outcome"
CLOCK_METADATA = "daq.clock"
"""``epoch_ns``: the Unix time of trial time zero, so an event's trial time can be read back
from its foxglove.Log timestamp."""


class McapRecorder:
    def __init__(
        self,
        path: Path | str,
        *,
        flush_period_s: float = 1.0,
        epoch_ns: int | None = None,
        overwrite: bool = False,
        background: bool = True,
    ) -> None:
        """``epoch_ns`` is the Unix time of trial time zero; now, if not given. An existing
        file is never replaced unless ``overwrite``. ``background``: chunks are compressed
        and written by a thread, off the tick (for real time); else at each flush."""
        self.path = Path(path)
        self.background = background
        self.overwrite = overwrite
        self.flush_period_s = flush_period_s
        self._given_epoch_ns = epoch_ns
        self.samples = 0
        self._stream: IO[bytes] | None = None
        self._writer: ChunkedWriter | None = None
        self._epoch_ns = 0
        self._last_flush_t = 0.0
        self._last_flush_wall = 0.0
        self._disturbance: Callable[[], tuple[float, float]] | None = None
        self._disturbance_channel = 0

    def record_disturbance(self, moment: Callable[[], tuple[float, float]]) -> None:
        """Before :meth:`start`: also write ``moment()`` (the external load's (yaw, pitch) in
        degrees of passive deflection) on its own channel at every sample. Recordings
        without it have no such channel."""
        self._disturbance = moment

    def start(self, info: dict[str, Any]) -> None:
        existed = self.path.exists()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # FileExistsError too: a file stands where a folder must
            above = next((p for p in self.path.parents if p.exists()), None)
            why = (
                f"{above} is a file, not a folder"
                if above is not None and not above.is_dir()
                else f"its folder cannot be made: {exc.strerror or exc}"
            )
            raise RecordingError(self.path, why) from None
        try:
            # "x": two trials picking the same name at once must not overwrite each other.
            self._stream = open(self.path, "wb" if self.overwrite else "xb")  # noqa: SIM115
        except FileExistsError:
            raise RecordingError(
                self.path, "exists; choose another --out or pass --overwrite"
            ) from None
        except OSError as exc:
            raise RecordingError(self.path, f"cannot be written: {exc.strerror}") from None
        try:
            self._start_writer(info)
        except OSError as exc:
            with contextlib.suppress(OSError):
                self._stream.close()
            self._stream = None
            if not existed:
                self.path.unlink(missing_ok=True)  # ours, and empty of data: nothing is lost
            raise RecordingError(self.path, f"cannot be written: {exc.strerror}") from None

    def _start_writer(self, info: dict[str, Any]) -> None:
        assert self._stream is not None
        self._epoch_ns = time.time_ns() if self._given_epoch_ns is None else self._given_epoch_ns
        from daq.recording.chunked import ChunkedWriter  # mcap and zstd: on the first trial

        writer = ChunkedWriter(self._stream, background=self.background)
        writer.start(profile="", library=f"daq {info.get('versions', {}).get('daq', '')}".strip())
        sample_schema = writer.register_schema(
            SAMPLE_SCHEMA_NAME, "ros2msg", SAMPLE_MSGDEF.encode()
        )
        self._sample_channel = writer.register_channel(SAMPLE_TOPIC, "cdr", sample_schema)
        writer.set_fast_channel(self._sample_channel)
        event_schema = writer.register_schema(
            EVENT_SCHEMA_NAME, "jsonschema", EVENT_JSONSCHEMA.encode()
        )
        self._event_channel = writer.register_channel(EVENT_TOPIC, "json", event_schema)
        if self._disturbance is not None:
            schema = writer.register_schema(
                DISTURBANCE_SCHEMA_NAME, "ros2msg", DISTURBANCE_MSGDEF.encode()
            )
            self._disturbance_channel = writer.register_channel(DISTURBANCE_TOPIC, "cdr", schema)
        writer.add_metadata(
            TRIAL_METADATA,
            {"format_version": FORMAT_VERSION}
            | {key: json.dumps(value) for key, value in info.items()},
        )
        writer.add_metadata(CLOCK_METADATA, {"epoch_ns": str(self._epoch_ns)})
        writer.flush()
        self._writer = writer
        self._last_flush_wall = time.monotonic()

    def _log_time(self, time_s: float) -> int:
        return self._epoch_ns + round(time_s * 1e9)

    def sample(self, sample: TickSample) -> None:
        writer = self._writer
        assert writer is not None, "start() first"
        log_time = self._epoch_ns + round(sample.time_s * 1e9)
        writer.add_record(log_time, sample_record(sample, self._sample_channel, log_time))
        if self._disturbance is not None:
            yaw, pitch = self._disturbance()
            data = encode_disturbance(sample.time_s, yaw, pitch)
            writer.add_message(self._disturbance_channel, log_time, data, log_time)
        self.samples += 1
        if sample.time_s - self._last_flush_t >= self.flush_period_s or (
            self.samples % 32 == 0
            and time.monotonic() - self._last_flush_wall >= self.flush_period_s
        ):
            self._flush(sample.time_s)

    def sample_block(self, columns: dict[str, Any]) -> None:
        """Many samples at once (a compiled trial's), an array per
        :class:`~daq.samples.TickSample` field: packed as one array, chunks closed at the
        samples :meth:`sample` would close them at on trial time."""
        writer = self._writer
        assert writer is not None, "start() first"
        times = np.asarray(columns["time_s"], dtype=float)
        log_times = self._epoch_ns + np.rint(times * 1e9).astype(np.int64)
        data = memoryview(sample_records(columns, self._sample_channel, log_times).tobytes()).cast(
            "B"
        )
        size = SAMPLE_RECORD.size
        start, n = 0, len(times)
        while start < n:
            end = self._flush_index(times, start)
            logs = log_times[start:end].tolist()
            writer.add_record_block(logs, data[start * size : end * size])
            self.samples += end - start
            if end <= n and times[end - 1] - self._last_flush_t >= self.flush_period_s:
                self._flush(float(times[end - 1]))
            start = end

    def _flush_index(self, times: np.ndarray[Any, Any], start: int) -> int:
        """One past the first sample from ``start`` on whose time closes a chunk (as
        :meth:`sample` decides), or the end."""
        last, period = self._last_flush_t, self.flush_period_s
        at = int(np.searchsorted(times, last + period - 1e-6, side="left"))
        at = max(at, start)
        while at < len(times) and times[at] - last < period:
            at += 1
        return min(at + 1, len(times))

    def _flush(self, time_s: float) -> None:
        assert self._writer is not None
        try:
            self._writer.flush()
        except OSError as exc:
            raise RecordingError(self.path, f"cannot be written: {exc.strerror}") from None
        self._last_flush_t = time_s
        self._last_flush_wall = time.monotonic()

    def event(self, time_s: float, kind: str, message: str) -> None:
        if self._writer is None:
            return
        log_time = self._log_time(time_s)
        self._writer.add_message(
            self._event_channel, log_time, encode_event(log_time, kind, message), log_time
        )

    def stop(self, outcome: Outcome) -> None:
        writer, stream = self._writer, self._stream
        if writer is None or stream is None:
            return
        try:
            self.event(outcome.end_time_s, "stop", f"{outcome.exit_status}: {outcome.reason}")
            writer.add_metadata(
                OUTCOME_METADATA,
                {
                    "exit_status": outcome.exit_status,
                    "reason": outcome.reason,
                    "ticks": str(outcome.ticks),
                    "overruns": str(outcome.overruns),
                    "max_lateness_s": repr(outcome.max_lateness_s),
                    "end_time_s": repr(outcome.end_time_s),
                    "stalls": str(outcome.stalls),
                    "longest_stall_s": repr(outcome.longest_stall_s),
                },
            )
            writer.finish()
        except OSError as exc:
            raise RecordingError(self.path, f"could not be finished: {exc.strerror}") from None
        finally:
            self._writer = None
            self._stream = None
            with contextlib.suppress(OSError):  # already reported, if it matters
                stream.close()

"""What the host's side of the link counts: its frames and its ticks' timing.

:class:`LinkStats` counts frames both ways, the bad, lost and repeated ones, and what the
limb's telemetry flagged; :class:`TickTiming` what the trial's ticks saw of the link (new
samples per read, the age of the sample behind each command). A
:class:`~daq.drivers.link.LinkDriver` keeps one of each and records both at close.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class LinkStats:
    tx_frames: int = 0
    rx_frames: int = 0
    bad_frames: int = 0
    lost_frames: int = 0
    stale_frames: int = 0
    """Repeated or out-of-date frames (an old sequence number), ignored."""
    stale_telemetry: int = 0
    """Telemetry flagged STALE: the link is alive but the sensor gave nothing new."""
    watchdog_trips_seen: int = 0
    limb_rx_errors_seen: int = 0
    """Telemetry frames flagged RX_ERROR: the limb received bad frames from us."""
    duty_limited_seen: int = 0
    """Times the limb started cutting commands (DUTY_LIMITED: its duty limit or thermal
    budget)."""
    device_rx_bad_frames: int | None = None
    device_watchdog_trips: int | None = None
    round_trip_ms: float | None = None

    def line(self, breakdown: str, transport: dict[str, int] | None = None) -> str:
        device = (
            f"limb_rx_bad_frames={self.device_rx_bad_frames} "
            f"limb_watchdog_trips={self.device_watchdog_trips}"
            if self.device_rx_bad_frames is not None
            else "limb counters unavailable"
        )
        return (
            f"tx_frames={self.tx_frames} rx_frames={self.rx_frames} "
            f"bad_frames={self.bad_frames} ({breakdown}) lost_frames={self.lost_frames} "
            f"repeated_frames={self.stale_frames} stale_telemetry={self.stale_telemetry} "
            f"watchdog_trips_seen={self.watchdog_trips_seen} "
            f"limb_rx_errors_seen={self.limb_rx_errors_seen} "
            f"duty_limited_seen={self.duty_limited_seen} {device}"
            + "".join(f" {key}={value}" for key, value in (transport or {}).items())
        )


LATENCY_BINS_PER_MS = 20
LATENCY_BINS = 40_000
"""Latencies are counted to the nearest 0.05 ms up to 2 s (longer ones in the last bin, and
the longest kept): constant memory, however long the trial."""
OFFSET_WINDOW_S = 10.0
"""The limb's clock offset is the least host-minus-limb time of this many recent seconds,
so a limb crystal that drifts from the host's (20 ppm is 72 ms an hour) is followed."""


class TickTiming:
    """What the trial's ticks saw of the link: new samples at each read, and how old the
    sample behind each command was when it went out.

    The limb's clock and the host's have an unknown offset; it is taken from the sample
    that arrived quickest in the last :data:`OFFSET_WINDOW_S`, so an age here leaves out the
    link's shortest one-way delay: a lower bound, exact to that delay.
    """

    def __init__(self) -> None:
        self.restart()

    def restart(self) -> None:
        """Count from here: the trial's first tick (the handshake's samples come as the limb
        starts its stream, at times unlike the trial's)."""
        self._offsets: deque[tuple[int, float]] = deque()
        """(second of host time, the least host-minus-limb time in it)."""
        self._offset_s = math.inf
        self.ticks = 0
        self.stale_ticks = 0
        """Ticks whose read brought no new sample."""
        self.samples = 0
        self.most_per_tick = 0
        self.commands = 0
        self.longest_ms = math.nan
        self._bins = [0] * (LATENCY_BINS + 1)

    def arrived(self, host_s: float, sensed_s: float) -> None:
        offset, second = host_s - sensed_s, math.floor(host_s)
        if self._offsets and self._offsets[-1][0] == second:
            if offset < self._offsets[-1][1]:
                self._offsets[-1] = (second, offset)
                self._offset_s = min(self._offset_s, offset)
            return
        self._offsets.append((second, offset))
        if self._offsets[0][0] <= second - OFFSET_WINDOW_S:
            while self._offsets[0][0] <= second - OFFSET_WINDOW_S:
                self._offsets.popleft()
            self._offset_s = min(least for _, least in self._offsets)
        else:
            self._offset_s = min(self._offset_s, offset)

    def read(self, new_samples: int) -> None:
        self.ticks += 1
        self.samples += new_samples
        self.most_per_tick = max(self.most_per_tick, new_samples)
        if not new_samples:
            self.stale_ticks += 1

    def sent(self, host_s: float, sensed_s: float) -> None:
        if not self._offsets:
            return  # no sample has arrived yet to give the offset
        age_ms = max((host_s - sensed_s - self._offset_s) * 1e3, 0.0)
        self._bins[min(round(age_ms * LATENCY_BINS_PER_MS), LATENCY_BINS)] += 1
        self.commands += 1
        if not age_ms <= self.longest_ms:
            self.longest_ms = age_ms

    def latency_ms(self, percent: float) -> float:
        """That percentile of the sense-to-command latency, to the nearest 0.05 ms (NaN: no
        command)."""
        if not self.commands:
            return math.nan
        counts = np.cumsum(self._bins)
        index = int(np.searchsorted(counts, percent / 100.0 * self.commands))
        if index >= LATENCY_BINS:
            return self.longest_ms  # beyond the bins: the longest is all that is known
        return min(index / LATENCY_BINS_PER_MS, self.longest_ms)

    def line(self) -> str:
        return (
            f"ticks={self.ticks} samples_per_tick={self.samples / max(self.ticks, 1):.2f} "
            f"most_samples_per_tick={self.most_per_tick} stale_ticks={self.stale_ticks} "
            f"latency_p50_ms={self.latency_ms(50):.2f} latency_p99_ms={self.latency_ms(99):.2f} "
            f"latency_max_ms={self.longest_ms:.2f}"
        )

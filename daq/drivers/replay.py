"""Replay: a recording's measurements fed back to a controller, tick by tick.

The limb's answer at each tick is what the recording measured at that trial time, so a
controller can be run again on exactly the data another one saw. On a virtual clock the
replay also reproduces the recording's skipped ticks and each tick's lateness, and holds
commands as long as the recorded limb did (for the thermal budget), so a controller with the
recorded settings produces the recorded commands bit for bit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from daq.core.clock import Clock, VirtualClock
from daq.core.references import HeldCommands
from daq.core.samples import Measurement, Vector
from daq.recording.reader import load


class RecordedReference(HeldCommands):
    """The reference a recording was made with, in force at each recorded tick. It keeps the
    original's description (its kind, a step's window), so a replay is scored the same way."""

    def __init__(self, recording: Path | str) -> None:
        frame = load(recording)
        values = frame[["reference_yaw_deg", "reference_pitch_deg"]].to_numpy()
        super().__init__(frame["time_s"].to_numpy(), values, source=str(recording))
        self.original: dict[str, Any] = dict(frame.attrs["trial"].get("reference", {}))
        self.kind = str(self.original.get("kind", "csv"))

    def describe(self) -> dict[str, Any]:
        return self.original | {"replayed_from": self.source}


class ReplayDriver:
    name = "replay"

    def __init__(self, clock: Clock, recording: Path | str) -> None:
        self.clock = clock
        self.path = Path(recording)
        self._frame: pd.DataFrame | None = None
        self._t0 = 0.0
        self._row = 0
        self._reads = 0

    def _load(self) -> pd.DataFrame:
        if self._frame is None:
            frame = load(self.path)
            self._frame = frame
            self._times = frame["time_s"].to_numpy()
            self._ticks = frame["tick"].to_numpy().astype(int)
            self._lateness = np.nan_to_num(frame["lateness_s"].to_numpy())
            # Plain arrays: a pandas row lookup per tick would cost more than the controller.
            self._yaw = frame["yaw_deg"].to_numpy()
            self._pitch = frame["pitch_deg"].to_numpy()
            self._sensor_t = frame["sensor_time_s"].to_numpy()
            self._sequence = frame["sensor_sequence"].to_numpy()
            rate = frame.attrs["trial"].get("spec", {}).get("rate_hz")
            self._period = 1.0 / float(rate) if rate else None
        return self._frame

    @property
    def command_hold_s(self) -> float | None:
        """The recorded limb's, so that the thermal budget cuts as it did."""
        hold = self._load().attrs["trial"].get("driver", {}).get("command_hold_s")
        return None if hold is None else float(hold)

    async def connect(self) -> None:
        self._load()
        self._t0 = self.clock.now()
        self._row = 0
        self._reads = 0

    async def read(self) -> Measurement:
        self._load()
        t = self.clock.now() - self._t0
        if isinstance(self.clock, VirtualClock):
            # The ticks run as recorded, one read each (two may start within a rounding
            # error of each other, so time cannot tell them apart).
            row = min(self._reads, len(self._times) - 1)
            self._reads += 1
        else:
            row = max(int(np.searchsorted(self._times, t + 1e-9, side="right")) - 1, 0)
        self._row = row
        return Measurement(
            float(self._sensor_t[row]),
            float(self._yaw[row]),
            float(self._pitch[row]),
            int(self._sequence[row]),
        )

    async def send(self, command: Vector) -> None:
        # The next tick starts when the recorded one did: as late, and after the ticks the
        # recording skipped (overruns).
        row = self._row
        if (
            isinstance(self.clock, VirtualClock)
            and self._period is not None
            and row + 1 < len(self._ticks)
        ):
            start = self._ticks[row + 1] * self._period + self._lateness[row + 1]
            self.clock.advance(max(self._t0 + start - self.clock.now(), 0.0))

    async def close(self) -> None:
        """Nothing to switch off: no actuators behind a recording."""

    def describe(self) -> dict[str, Any]:
        frame = self._load()
        return {"name": self.name, "recording": str(self.path), "samples": len(frame)}

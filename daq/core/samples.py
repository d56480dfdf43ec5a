"""The data that flows through a trial (measurements in, one record per tick out) and
the interface of those who listen to it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntFlag
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Measurement:
    """One sensor sample as the host received it."""

    time_s: float
    """When the sensor took it, on the device's own clock."""
    yaw_deg: float
    pitch_deg: float
    sequence: int
    """Counts sensor samples; unchanged means nothing new has arrived."""
    u1_applied: float = math.nan
    """The duties on the coils when the sample was taken, if the limb says (NaN if not)."""
    u2_applied: float = math.nan
    duty_limited: bool = False
    """The limb had cut the command in force (its duty limit or thermal budget)."""

    def vector(self) -> Vector:
        return np.array([self.yaw_deg, self.pitch_deg])


class LimitFlag(IntFlag):
    """Why the command sent differs from the one the controller proposed."""

    NONE = 0
    INPUT_LIMIT = 1
    """Clipped to the configured largest duty."""
    THERMAL = 2
    """Scaled down by a coil's thermal budget."""
    LIMB = 4
    """The limb had cut the command in force itself (its duty limit or thermal budget)."""


@dataclass(slots=True)
class TickSample:
    """Everything about one tick of the timing loop; the recorder writes one per tick."""

    tick: int
    time_s: float
    """Trial time of the tick's deadline (k / rate)."""
    lateness_s: float
    """How long after its deadline the tick started."""
    reference_yaw_deg: float
    reference_pitch_deg: float
    yaw_deg: float
    pitch_deg: float
    sensor_time_s: float
    sensor_sequence: int
    u1_unsaturated: float
    u2_unsaturated: float
    u1: float
    """Applied command, after the controller's saturation and the safety limits."""
    u2: float
    saturated: bool
    """The controller's own saturation changed the command this tick."""
    limit_flags: int
    u1_applied: float = math.nan
    """The duties on the limb's coils as it reported them with this tick's sample (after
    its own duty limit, thermal budget and watchdog); the commanded ones where the driver
    reports none."""
    u2_applied: float = math.nan


@dataclass(frozen=True)
class Outcome:
    """How a trial ended, like a bluesky stop document."""

    exit_status: str
    """``success``; ``abort`` (a safety stop or an interruption); ``link-lost``; or ``fail``
    (an error, or a link that failed before the first tick)."""
    reason: str
    ticks: int
    """Ticks executed."""
    overruns: int
    """Ticks skipped because the loop fell a whole period or more behind."""
    max_lateness_s: float
    end_time_s: float
    """Trial time of the last executed tick."""
    stalls: int = 0
    """Times the loop fell a whole period or more behind (each a run of overruns)."""
    longest_stall_s: float = 0.0
    """The longest the host went without a new command."""

    @property
    def ok(self) -> bool:
        return self.exit_status == "success"


class Subscriber(Protocol):
    """Listens to a trial: recorder, progress display, metrics."""

    def start(self, info: dict[str, Any]) -> None:
        """Before the first tick, with the trial's full description."""
        ...

    def sample(self, sample: TickSample) -> None:
        """After every tick."""
        ...

    def event(self, time_s: float, kind: str, message: str) -> None:
        """Something worth a line: a fault, a safety action, the actuators switched off."""
        ...

    def stop(self, outcome: Outcome) -> None:
        """Once, after the last tick, however the trial ended."""
        ...

"""References: where the limb should point at each moment of a trial, in degrees.

A reference is a function of trial time returning (yaw, pitch), plus a description for
the recording. Built-ins: ``step``, ``figure8``, ``circle``, ``paper``, ``hold`` (per-axis
targets from the start) and ``setpoints`` (per-axis targets from given times); any path to a
CSV file ``time_s,yaw_deg,pitch_deg`` is a held command file.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from daq.core.csvfile import read_numeric_csv
from daq.core.errors import ConfigError, SettingError
from daq.core.settings import check

Vector = NDArray[np.float64]

# The paper's trajectory (FACTS): waypoints evenly spaced in time, zero velocity at each.
PAPER_YAW_DEG = (0.0, -50.0, -90.0, 0.0, 90.0, 90.0, 0.0)
PAPER_PITCH_DEG = (0.0, 0.0, -90.0, -90.0, 0.0, 0.0, 0.0)
PAPER_COMMAND_PERIOD_S = 0.2
"""The lab's host streamed a new desired angle every 0.2 s."""

COMMAND_LIMIT_DEG = 180.0
"""The largest commanded angle, from a command file or ``--amplitude``: the sensor's range."""

COMMAND_LIMITS = {"yaw_deg": COMMAND_LIMIT_DEG, "pitch_deg": COMMAND_LIMIT_DEG}


class Reference(Protocol):
    @property
    def kind(self) -> str:
        """``step``, ``figure8``, ``circle``, ``paper`` or ``csv``."""
        ...

    def __call__(self, t: float) -> Vector:
        """(yaw, pitch) in degrees at trial time ``t`` seconds."""
        ...

    def describe(self) -> dict[str, Any]:
        """The settings that define this reference, ``kind`` first."""
        ...


@dataclass(frozen=True)
class Step:
    """Both axes to ``amplitude_deg`` (either sign) from ``on_s`` until ``off_s``, zero otherwise.

    The step error is taken over ``window_s`` (defaults follow the paper's K_P = 2 run).
    """

    amplitude_deg: float = 30.0
    on_s: float = 6.2
    off_s: float = 16.8
    window_start_s: float | None = None
    """Start of the hold window the step error averages over; ``on_s + 0.2`` if unset."""
    kind: str = "step"

    def __post_init__(self) -> None:
        if (
            not math.isfinite(self.amplitude_deg)
            or self.amplitude_deg == 0
            or abs(self.amplitude_deg) > 180
        ):
            raise SettingError(
                "amplitude_deg",
                f"must be a non-zero angle within ±180 deg for a step, got {self.amplitude_deg}",
            )
        if not (0 <= self.on_s < self.off_s < math.inf):
            raise ConfigError(
                f"step times must satisfy 0 <= on < off, got on={self.on_s}, off={self.off_s}"
            )
        start = self.window[0]
        if not (self.on_s <= start < self.off_s):
            raise SettingError("step_window_start_s", f"must start within [on, off), got {start}")

    @property
    def window(self) -> tuple[float, float]:
        start = self.on_s + 0.2 if self.window_start_s is None else self.window_start_s
        return (start, self.off_s)

    def __call__(self, t: float) -> Vector:
        value = self.amplitude_deg if self.on_s <= t < self.off_s else 0.0
        return np.array([value, value])

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "amplitude_deg": self.amplitude_deg,
            "target_deg": [self.amplitude_deg, self.amplitude_deg],
            "on_s": self.on_s,
            "off_s": self.off_s,
            "window_s": list(self.window),
        }


@dataclass(frozen=True)
class Figure8:
    """yaw = A·sin(ωt), pitch = A·sin(2ωt): a figure eight through the rest pose."""

    amplitude_deg: float = 45.0
    period_s: float = 20.0
    kind: str = "figure8"

    def __call__(self, t: float) -> Vector:
        w = 2.0 * math.pi * t / self.period_s
        return np.array([self.amplitude_deg * math.sin(w), self.amplitude_deg * math.sin(2.0 * w)])

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "amplitude_deg": self.amplitude_deg, "period_s": self.period_s}


@dataclass(frozen=True)
class Circle:
    """A circle of radius A about the rest pose; the radius ramps up over the first quarter
    period so the reference starts at rest instead of jumping to the rim."""

    amplitude_deg: float = 45.0
    period_s: float = 20.0
    kind: str = "circle"

    def __call__(self, t: float) -> Vector:
        w = 2.0 * math.pi * t / self.period_s
        radius = self.amplitude_deg * min(1.0, 4.0 * t / self.period_s)
        return np.array([radius * math.sin(w), radius * math.cos(w)])

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "amplitude_deg": self.amplitude_deg, "period_s": self.period_s}


@dataclass(frozen=True)
class PaperTrajectory:
    """The paper's trajectory: piecewise cubics with zero velocity at each waypoint
    (MATLAB ``cubicpolytraj``), waypoints evenly spaced over ``period_s``, then held at the
    last one. Like the lab's host, it changes only every ``hold_s`` (0 for continuous).
    ``amplitude_deg`` scales the waypoints, whose peak is 90°."""

    period_s: float = 60.0
    amplitude_deg: float = 90.0
    hold_s: float = PAPER_COMMAND_PERIOD_S
    kind: str = "paper"

    def smooth(self, t: float) -> Vector:
        """The cubic itself, without the hold."""
        segments = len(PAPER_YAW_DEG) - 1
        position = min(max(t, 0.0) / self.period_s, 1.0) * segments
        index = min(int(position), segments - 1)
        s = position - index
        blend = s * s * (3.0 - 2.0 * s)
        scale = self.amplitude_deg / 90.0
        yaw = PAPER_YAW_DEG[index] + (PAPER_YAW_DEG[index + 1] - PAPER_YAW_DEG[index]) * blend
        pitch = (
            PAPER_PITCH_DEG[index] + (PAPER_PITCH_DEG[index + 1] - PAPER_PITCH_DEG[index]) * blend
        )
        return np.array([yaw * scale, pitch * scale])

    def __call__(self, t: float) -> Vector:
        if self.hold_s > 0:
            # The small tolerance keeps t = k·hold on the new command despite rounding.
            t = math.floor(t / self.hold_s + 1e-9) * self.hold_s
        return self.smooth(t)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "period_s": self.period_s,
            "amplitude_deg": self.amplitude_deg,
            "hold_s": self.hold_s,
            "waypoints_yaw_deg": list(PAPER_YAW_DEG),
            "waypoints_pitch_deg": list(PAPER_PITCH_DEG),
        }


class HeldCommands:
    """Commands held from their time until the next one's; zero before the first.

    A command is in force from its own time on, as when a host sends it then. (Scoring the
    lab's logs, the paper counts a command only strictly after its time: see
    :mod:`daq.trial.importer`.)
    """

    kind = "csv"

    def __init__(self, times_s: Vector, values_deg: Vector, *, source: str = "") -> None:
        self.times_s = np.asarray(times_s, dtype=float)
        self.values_deg = np.asarray(values_deg, dtype=float)
        self.source = source
        if self.times_s.ndim != 1 or self.values_deg.shape != (len(self.times_s), 2):
            raise ConfigError("held commands need N times and N×2 values")

    @classmethod
    def from_csv(cls, path: Path | str) -> HeldCommands:
        table = read_numeric_csv(path, ("time_s", "yaw_deg", "pitch_deg"), limits=COMMAND_LIMITS)
        return cls(table[:, 0], table[:, 1:], source=str(path))

    def __call__(self, t: float) -> Vector:
        index = int(np.searchsorted(self.times_s, t + 1e-9, side="right")) - 1
        if index < 0:
            return np.zeros(2)
        held: Vector = self.values_deg[index].copy()
        return held

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "source": self.source,
            "rows": len(self.times_s),
            "end_s": float(self.times_s[-1]),
        }


class Setpoints:
    """Per-axis targets, each (yaw, pitch) in force from its time until the next one's;
    zero before the first. ``hold`` is one target from the start."""

    def __init__(self, rows: tuple[tuple[float, float, float], ...], *, kind: str = "setpoints"):
        self.kind = kind
        self.rows = tuple((float(t), float(y), float(p)) for t, y, p in rows)
        if not self.rows:
            raise ConfigError(f"{kind} needs at least one setpoint (time, yaw, pitch)")
        times = [row[0] for row in self.rows]
        if times[0] < 0 or any(b <= a for a, b in itertools.pairwise(times)):
            raise ConfigError(
                f"{kind}: setpoint times must start at >= 0 s and increase, got {times}"
            )
        for t, yaw, pitch in self.rows:
            if not all(math.isfinite(v) for v in (t, yaw, pitch)):
                raise ConfigError(
                    f"{kind}: setpoints must be finite numbers, got {(t, yaw, pitch)}"
                )
            if max(abs(yaw), abs(pitch)) > COMMAND_LIMIT_DEG:
                raise ConfigError(
                    f"{kind}: a target must be within ±{COMMAND_LIMIT_DEG:g} deg, "
                    f"got {(yaw, pitch)}"
                )
        self._times = np.array(times)

    def __call__(self, t: float) -> Vector:
        index = int(np.searchsorted(self._times, t + 1e-9, side="right")) - 1
        if index < 0:
            return np.zeros(2)
        return np.array(self.rows[index][1:])

    def describe(self) -> dict[str, Any]:
        if self.kind == "hold":
            return {"kind": self.kind, "target_deg": list(self.rows[0][1:])}
        return {"kind": self.kind, "setpoints": [list(row) for row in self.rows]}


def parse_setpoint(text: str, *, option: str = "--at") -> tuple[float, float, float]:
    """``'13.3:-30,-60'`` (time s : yaw, pitch degrees) as (13.3, -30.0, -60.0)."""
    problem = f"{option} {text!r} must be TIME:YAW,PITCH, e.g. 13.3:-30,-60"
    time_text, colon, values = text.partition(":")
    parts = values.split(",")
    if not colon or len(parts) != 2:
        raise ConfigError(problem)
    try:
        return (float(time_text), float(parts[0]), float(parts[1]))
    except ValueError:
        raise ConfigError(problem) from None


REFERENCES: tuple[str, ...] = ("step", "figure8", "circle", "paper", "hold", "setpoints")


def make_reference(
    name: str,
    *,
    amplitude_deg: float | None = None,
    period_s: float | None = None,
    step_on_s: float | None = None,
    step_off_s: float | None = None,
    window_start_s: float | None = None,
    hold_deg: tuple[float, float] | None = None,
    setpoints: tuple[tuple[float, float, float], ...] | None = None,
) -> Reference:
    """A reference by name, or a command file by path. Unset options keep their defaults.

    A step may go either way (the lab's stepped to −30°); the other shapes take a positive
    amplitude. ``hold`` takes ``hold_deg`` (yaw, pitch), ``setpoints`` its ``setpoints``
    (time, yaw, pitch), and no other reference takes either.
    """
    if name == "hold":
        if hold_deg is None or setpoints is not None:
            raise SettingError("hold_deg", "a hold needs its target (yaw, pitch) and no setpoints")
        return Setpoints(((0.0, hold_deg[0], hold_deg[1]),), kind="hold")
    if name == "setpoints":
        if setpoints is None or hold_deg is not None:
            raise SettingError("setpoints", "setpoints need their rows (time, yaw, pitch)")
        return Setpoints(setpoints)
    if hold_deg is not None or setpoints is not None:
        raise ConfigError(
            f"hold_deg and setpoints go with reference hold and setpoints, not {name!r}"
        )
    for key, value in (
        ("period_s", period_s),
        ("step_on_s", step_on_s),
        ("step_off_s", step_off_s),
    ):
        check(key, value)
    if amplitude_deg is not None and name != "step" and not 0 < amplitude_deg <= 180:
        raise SettingError(
            "amplitude_deg", f"must be a positive angle, at most 180 degrees, got {amplitude_deg}"
        )
    common: dict[str, Any] = {}
    if amplitude_deg is not None:
        common["amplitude_deg"] = amplitude_deg
    if name == "step":
        step: dict[str, Any] = dict(common)
        if step_on_s is not None:
            step["on_s"] = step_on_s
        if step_off_s is not None:
            step["off_s"] = step_off_s
        return Step(window_start_s=window_start_s, **step)
    if period_s is not None:
        common["period_s"] = period_s
    if name == "figure8":
        return Figure8(**common)
    if name == "circle":
        return Circle(**common)
    if name == "paper":
        return PaperTrajectory(**common)
    if name.lower().endswith(".csv") or Path(name).exists():
        return HeldCommands.from_csv(name)
    raise ConfigError(
        f"unknown reference {name!r}; choose one of: {', '.join(REFERENCES)}, or a CSV file "
        "time_s,yaw_deg,pitch_deg"
    )

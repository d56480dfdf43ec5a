"""External loads on the simulated limb: pushes and gravity (``daq run --disturbance SPEC``).

A disturbance is an external bending moment per axis (yaw, pitch). Its unit is the
*degree of passive deflection*: a moment of D degrees is one that bends the unpowered limb
by D degrees once it has settled (the moment divided by the unpowered limb's bending
stiffness). In the limb's equations (:mod:`daq.sim.model`) it adds to the coils' pull:

    θ* = (g ∘ (D · (s ∘ ξ)) + m) / (1 + κ·Σ ξ)

so the silicone body follows it with its lag and creeps under it, and contracted coils,
which stiffen the limb, give way to it a little less.

Each spec is ``KIND:key=value,...`` (repeatable; loads add up):

* ``step:at=T,yaw=A,pitch=B`` — from T s on, for good;
* ``pulse:at=T,for=D,yaw=A,pitch=B`` (``push`` is the same: a push by hand) — from T for D s;
* ``ramp:at=T,for=D,yaw=A,pitch=B`` — rising linearly from 0 at T to its value at T + D,
  then held;
* ``pushes:from=T,every=G,for=D,size=S,count=N,seed=K`` — a seeded random push train: N
  pushes of D s, the first at T, then gaps drawn uniformly in [G/2, 3G/2] (at least 2·D
  from one onset to the next); each axis of each push takes a size drawn uniformly in
  [S/2, S] with a random sign. The seed is the trial's unless given;
* ``gravity:mount=vertical|horizontal,sag=W,down=+1|-1`` — the limb's weight at its tip,
  a load that depends on the pose. ``sag`` is W·L/k in degrees: how far the weight bends
  the unpowered limb held straight out horizontally. Each axis is taken as a planar bend
  of constant curvature (the model's axes are independent): hanging down
  (``vertical``, the lab's rig) the moment straightens the limb, −W·(1 − cos θ)/θ per axis;
  held out ``horizontal``, only pitch is loaded, ``down``·W·sin θ/θ (``down`` the sign of
  pitch that points down). ``sag`` defaults to :data:`GRAVITY_SAG_DEG`, calibrated against
  the lab's ``gravity-1.csv`` (``daq model gravity``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from daq.core.errors import ConfigError

GRAVITY_SAG_DEG = 76.1
"""The lab's limb hanging down: W·L/k (degrees), fitted to ``gravity-1.csv``'s sag at
(−30°, −60°) with the shipped limb and controller (``daq model gravity``; docs/disturbance.md)."""

MOUNTS = ("vertical", "horizontal")
TIMED = ("step", "pulse", "push", "ramp")
KINDS = (*TIMED, "pushes", "gravity")
LOAD_LIMIT_DEG = 180.0
"""A load beyond this many degrees of deflection is a typing mistake."""
TRAIN_LIMIT = 1000
"""More pushes than this in one train is a typing mistake."""
_KEYS = {
    "step": {"at", "yaw", "pitch"},
    "pulse": {"at", "for", "yaw", "pitch"},
    "push": {"at", "for", "yaw", "pitch"},
    "ramp": {"at", "for", "yaw", "pitch"},
    "pushes": {"from", "every", "for", "size", "count", "seed"},
    "gravity": {"mount", "sag", "down"},
}
_USAGE = (
    "step:at=T,yaw=A,pitch=B; pulse|push:at=T,for=D,yaw=A,pitch=B; ramp:at=T,for=D,yaw=A,"
    "pitch=B; pushes:from=T,every=G,for=D,size=S,count=N; "
    "gravity[:mount=vertical|horizontal,sag=W,down=1|-1]"
)


@dataclass(frozen=True)
class Load:
    """A timed moment: (yaw, pitch) degrees of passive deflection from ``at_s``."""

    kind: str
    at_s: float
    for_s: float
    """How long it lasts (a pulse), or takes to rise (a ramp); inf for a step."""
    yaw_deg: float
    pitch_deg: float

    def scale(self, t: float) -> float:
        """0..1: how much of the load is on at ``t``."""
        if t < self.at_s:
            return 0.0
        if self.kind == "ramp":
            return min(1.0, (t - self.at_s) / self.for_s)
        if self.kind in ("pulse", "push"):
            return 1.0 if t < self.at_s + self.for_s else 0.0
        return 1.0

    @property
    def end_s(self) -> float:
        return self.at_s + self.for_s

    @property
    def edges(self) -> tuple[float, ...]:
        """Where the moment jumps or bends: the physics steps end there."""
        return (self.at_s,) if math.isinf(self.for_s) else (self.at_s, self.end_s)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "at_s": self.at_s,
            "for_s": None if math.isinf(self.for_s) else self.for_s,
            "yaw_deg": self.yaw_deg,
            "pitch_deg": self.pitch_deg,
        }


@dataclass(frozen=True)
class Gravity:
    """The limb's weight at its tip for a mounting: a moment from the pose."""

    mount: str = "vertical"
    sag_deg: float = GRAVITY_SAG_DEG
    down: float = 1.0

    def moment(self, yaw_deg: float, pitch_deg: float) -> tuple[float, float]:
        if self.mount == "vertical":
            return (-self.sag_deg * _versine(yaw_deg), -self.sag_deg * _versine(pitch_deg))
        return (0.0, self.down * self.sag_deg * _sinc(pitch_deg))

    def describe(self) -> dict[str, Any]:
        return {"mount": self.mount, "sag_deg": self.sag_deg, "down": self.down}


def _versine(angle_deg: float) -> float:
    """(1 − cos θ)/θ: the tip's sideways offset over the length, odd in θ."""
    theta = math.radians(angle_deg)
    if abs(theta) < 1e-6:
        return theta / 2.0
    return (1.0 - math.cos(theta)) / theta


def _sinc(angle_deg: float) -> float:
    """sin θ/θ: the tip's reach along the mounting over the length."""
    theta = math.radians(angle_deg)
    return 1.0 if abs(theta) < 1e-6 else math.sin(theta) / theta


@dataclass(frozen=True)
class Disturbance:
    """Every load of a trial, push trains drawn: what the limb feels at each moment."""

    specs: tuple[str, ...]
    loads: tuple[Load, ...]
    gravity: Gravity | None = None

    @classmethod
    def parse(cls, specs: Sequence[str] | str | None, seed: int = 0) -> Disturbance | None:
        """The disturbance of ``specs`` (``--disturbance``, repeatable), or None if none."""
        if specs is None:
            return None
        if isinstance(specs, str):
            specs = [specs]
        loads: list[Load] = []
        gravity: Gravity | None = None
        for raw in specs:
            if not isinstance(raw, str):
                raise ConfigError(
                    f"a disturbance must be text such as 'push:at=20,for=1.5,yaw=15', got {raw!r}"
                )
            kind, values = _split(raw.strip())
            if kind == "gravity":
                if gravity is not None:
                    raise ConfigError(f"disturbance {raw!r}: gravity is given twice")
                gravity = _gravity(raw, values)
            elif kind == "pushes":
                loads.extend(_train(raw, values, seed))
            else:
                loads.append(_timed(raw, kind, values))
        if not loads and gravity is None:
            return None
        return cls(tuple(specs), tuple(sorted(loads, key=lambda load: load.at_s)), gravity)

    def moment(self, t: float, yaw_deg: float, pitch_deg: float) -> tuple[float, float]:
        """The moment (yaw, pitch), degrees of passive deflection, at ``t`` in this pose."""
        yaw = pitch = 0.0
        for load in self.loads:
            share = load.scale(t)
            if share:
                yaw += share * load.yaw_deg
                pitch += share * load.pitch_deg
        if self.gravity is not None:
            g_yaw, g_pitch = self.gravity.moment(yaw_deg, pitch_deg)
            yaw += g_yaw
            pitch += g_pitch
        return (yaw, pitch)

    def next_edge(self, t: float) -> float:
        """The first time after ``t`` at which a timed load jumps or bends (inf if none)."""
        later = [edge for load in self.loads for edge in load.edges if edge > t]
        return min(later, default=math.inf)

    def timeline(self) -> list[tuple[float, str]]:
        """(time, message) for each load coming on and going off, in time order."""
        found: list[tuple[float, str]] = []
        for load in self.loads:
            size = f"yaw {load.yaw_deg:+.1f}°, pitch {load.pitch_deg:+.1f}°"
            if load.kind == "ramp":
                found.append((load.at_s, f"{load.kind} on: rising to {size} over {load.for_s:g} s"))
            elif math.isinf(load.for_s):
                found.append((load.at_s, f"{load.kind} on: {size}"))
            else:
                found.append((load.at_s, f"{load.kind} on: {size} for {load.for_s:g} s"))
                found.append((load.end_s, f"{load.kind} off"))
        if self.gravity is not None:
            g = self.gravity
            found.append((0.0, f"gravity on: {g.mount} mounting, sag {g.sag_deg:g}°"))
        return sorted(found, key=lambda item: item[0])

    def describe(self) -> dict[str, Any]:
        """What the recording keeps: the specs, every load as drawn, gravity, the unit."""
        return {
            "specs": list(self.specs),
            "unit": "degrees of passive deflection of the unpowered limb",
            "loads": [load.describe() for load in self.loads],
            "gravity": self.gravity.describe() if self.gravity else None,
        }


def _split(spec: str) -> tuple[str, dict[str, str]]:
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    if kind not in KINDS:
        raise ConfigError(f"unknown disturbance {spec!r}; choose one of: {_USAGE}")
    values: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, equals, value = item.partition("=")
        key = key.strip()
        if not equals or key not in _KEYS[kind]:
            raise ConfigError(
                f"disturbance {spec!r}: {item!r} is not one of {kind}'s settings "
                f"({', '.join(sorted(_KEYS[kind]))}, each as key=value)"
            )
        if key in values:
            raise ConfigError(f"disturbance {spec!r}: {key} is given twice")
        values[key] = value.strip()
    return kind, values


def _number(
    spec: str, values: dict[str, str], key: str, default: float | None, *, low: float = -math.inf
) -> float:
    if key not in values:
        if default is None:
            raise ConfigError(f"disturbance {spec!r} needs {key}=...")
        return default
    try:
        value = float(values[key])
    except ValueError:
        raise ConfigError(f"disturbance {spec!r}: {key}={values[key]!r} is not a number") from None
    if not math.isfinite(value) or value < low:
        raise ConfigError(f"disturbance {spec!r}: {key} must be a finite number >= {low:g}")
    return value


def _size(spec: str, values: dict[str, str], key: str, default: float | None = 0.0) -> float:
    value = _number(spec, values, key, default)
    if abs(value) > LOAD_LIMIT_DEG:
        raise ConfigError(
            f"disturbance {spec!r}: {key} must be within ±{LOAD_LIMIT_DEG:g} degrees of deflection"
        )
    return value


def _timed(spec: str, kind: str, values: dict[str, str]) -> Load:
    at = _number(spec, values, "at", 0.0, low=0.0)
    duration = math.inf if kind == "step" else _number(spec, values, "for", None, low=0.0)
    if duration == 0:
        raise ConfigError(f"disturbance {spec!r}: for must be more than 0 s")
    yaw, pitch = _size(spec, values, "yaw"), _size(spec, values, "pitch")
    if yaw == 0 and pitch == 0:
        raise ConfigError(f"disturbance {spec!r} loads neither axis: give yaw=... or pitch=...")
    return Load(kind, at, duration, yaw, pitch)


def _train(spec: str, values: dict[str, str], seed: int) -> list[Load]:
    start = _number(spec, values, "from", 5.0, low=0.0)
    every = _number(spec, values, "every", 10.0, low=0.0)
    duration = _number(spec, values, "for", 1.0, low=0.0)
    size = _size(spec, values, "size", 15.0)
    count = _number(spec, values, "count", 5.0, low=1.0)
    own_seed = _number(spec, values, "seed", float(seed), low=0.0)
    if duration <= 0 or every <= 0 or size <= 0:
        raise ConfigError(f"disturbance {spec!r}: every, for and size must be more than 0")
    if count != int(count) or count > TRAIN_LIMIT or own_seed != int(own_seed):
        raise ConfigError(
            f"disturbance {spec!r}: count must be a whole number up to {TRAIN_LIMIT} and "
            "seed a whole number"
        )
    # Its own stream (purpose 4): the limb's noise and faults draw from others.
    rng = np.random.default_rng([int(own_seed), 4])
    loads, at = [], start
    for _ in range(int(count)):
        signs = rng.choice([-1.0, 1.0], size=2)
        sizes = rng.uniform(size / 2, size, size=2)
        yaw, pitch = (float(v) for v in np.round(signs * sizes, 3))
        loads.append(Load("push", round(at, 3), duration, yaw, pitch))
        at += max(2.0 * duration, float(rng.uniform(every / 2, 3 * every / 2)))
    return loads


def _gravity(spec: str, values: dict[str, str]) -> Gravity:
    mount = values.get("mount", "vertical")
    if mount not in MOUNTS:
        raise ConfigError(f"disturbance {spec!r}: mount must be one of {', '.join(MOUNTS)}")
    sag = _size(spec, values, "sag", GRAVITY_SAG_DEG)
    if sag < 0:
        raise ConfigError(f"disturbance {spec!r}: sag must be >= 0 degrees")
    down = _number(spec, values, "down", 1.0)
    if down not in (1.0, -1.0):
        raise ConfigError(f"disturbance {spec!r}: down must be 1 or -1 (the sign of pitch down)")
    return Gravity(mount, sag, down)

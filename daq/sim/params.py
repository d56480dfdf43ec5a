"""The simulated limb's parameters: one place, each with a unit and a reason, loadable
from and savable to a JSON file (``daq run --plant FILE``)."""

from __future__ import annotations

import json
import math
import types
import typing
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

from daq.errors import ConfigError, InputFileError


def param(default: Any, unit: str, why: str) -> Any:
    """A parameter with its unit and the reason for it, shown by ``daq model show``."""
    if isinstance(default, tuple | list):
        value = tuple(tuple(row) if isinstance(row, list | tuple) else row for row in default)
        return field(default_factory=lambda: value, metadata={"unit": unit, "why": why})
    return field(default=default, metadata={"unit": unit, "why": why})


@dataclass(frozen=True)
class ActuatorParams:
    heating_time_s: float = param(0.5, "s", "a driven coil's activation rises within this time")
    cooling_time_s: float = param(3.0, "s", "passive cooling is slower than heating (FACTS: 1-5 s)")


@dataclass(frozen=True)
class BendParams:
    gain_deg: tuple[tuple[float, float], tuple[float, float]] = param(
        ((45.0, 45.0), (40.0, -40.0)),
        "deg per unit activation",
        "rows (yaw, pitch), columns (pair 1, pair 2): yaw follows u1+u2, pitch u1-u2 (babble logs)",
    )
    lag_s: float = param(0.1, "s", "the silicone body's mechanical lag behind the coil forces")


@dataclass(frozen=True)
class SensorParams:
    rate_hz: float = param(100.0, "Hz", "Bend Labs sensor rate (1-500 Hz)")
    noise_deg: float = param(0.3, "deg", "white noise on each axis (quoted precision 0.1 deg)")
    resolution_deg: float = param(1.0 / 32.0, "deg", "the sensor reports int16 counts of 1/32 deg")


@dataclass(frozen=True)
class LinkParams:
    command_delay_s: float = param(0.03, "s", "host to coils: link and PWM update")
    sensor_delay_s: float = param(0.03, "s", "sensor to host: link")


@dataclass(frozen=True)
class LimbParams:
    actuators: ActuatorParams = field(default_factory=ActuatorParams)
    bend: BendParams = field(default_factory=BendParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    link: LinkParams = field(default_factory=LinkParams)
    source: str = "built-in defaults"

    def __post_init__(self) -> None:
        for group in (self.actuators, self.bend, self.sensor, self.link):
            for f in fields(group):
                value = getattr(group, f.name)
                for number in _numbers(value):
                    if not math.isfinite(number):
                        raise ConfigError(f"plant parameter {f.name} must be finite, got {number}")
        positive = {
            "heating_time_s": self.actuators.heating_time_s,
            "cooling_time_s": self.actuators.cooling_time_s,
            "lag_s": self.bend.lag_s,
            "rate_hz": self.sensor.rate_hz,
            "resolution_deg": self.sensor.resolution_deg,
        }
        for name, value in positive.items():
            if value <= 0:
                raise ConfigError(f"plant parameter {name} must be positive, got {value}")
        for name, value in {
            "noise_deg": self.sensor.noise_deg,
            "command_delay_s": self.link.command_delay_s,
            "sensor_delay_s": self.link.sensor_delay_s,
        }.items():
            if value < 0:
                raise ConfigError(f"plant parameter {name} cannot be negative, got {value}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def save(self, path: Path | str) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LimbParams:
        return _build(cls, data, "")

    @classmethod
    def load(cls, path: Path | str) -> LimbParams:
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputFileError(path, "no such plant file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(path, f"cannot be read: {exc}") from None
        except json.JSONDecodeError as exc:
            raise InputFileError(path, f"is not valid JSON: {exc.msg}", line=exc.lineno) from None
        if not isinstance(data, dict):
            raise InputFileError(path, "must hold a JSON object of plant parameters")
        data.setdefault("source", str(path))
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise InputFileError(path, str(exc)) from None

    def describe(self) -> list[tuple[str, str, str, str]]:
        """(name, value, unit, why) for every parameter."""
        rows = []
        for group in (self.actuators, self.bend, self.sensor, self.link):
            for f in fields(group):
                rows.append(
                    (f.name, str(getattr(group, f.name)), f.metadata["unit"], f.metadata["why"])
                )
        return rows


def _numbers(value: Any) -> list[float]:
    if isinstance(value, tuple):
        return [n for item in value for n in _numbers(item)]
    return [float(value)]


T = TypeVar("T")


def _build(cls: type[T], data: Any, where: str) -> T:
    """A dataclass from nested dicts, refusing unknown keys and wrong types by name."""
    if not isinstance(data, dict):
        raise ConfigError(f"plant parameters{where or ''} must be an object")
    known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"unknown plant parameter {where + '.' if where else ''}{unknown[0]}")
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        path = f"{where}.{name}" if where else name
        if is_dataclass(hint):
            values[name] = _build(hint, value, path)  # type: ignore[arg-type]
        else:
            values[name] = _coerce(hint, value, path)
    return cls(**values)


def _coerce(hint: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(hint)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"plant parameter {path} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"plant parameter {path} must be text, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple) or len(value) != len(args):
            raise ConfigError(
                f"plant parameter {path} must be a list of {len(args)}, got {value!r}"
            )
        return tuple(
            _coerce(a, v, f"{path}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (typing.Union, types.UnionType):
        raise ConfigError(f"plant parameter {path} has an unsupported type")
    raise ConfigError(f"plant parameter {path} has an unsupported type {hint!r}")


def with_overrides(params: LimbParams, **groups: dict[str, Any]) -> LimbParams:
    """A copy with some parameters of some groups replaced."""
    changed = {name: replace(getattr(params, name), **values) for name, values in groups.items()}
    return replace(params, **changed)

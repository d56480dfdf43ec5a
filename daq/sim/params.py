"""The simulated limb's parameters: one place, each with a unit and a reason, loadable
from and savable to a JSON file (``daq run --plant FILE``).

``LimbParams()`` is the shipped default: ``daq model fit`` on the lab's open-loop babble
runs 1-6 jointly with the paper's eight closed-loop logs, also shipped as
``daq/sim/default_plant.json``. Temperatures are normalised: 0 is ambient, 1 the coil's
austenite-finish temperature.
"""

from __future__ import annotations

import functools
import json
import math
import re
import typing
from dataclasses import asdict, dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any

import msgspec

from daq.core.errors import ConfigError, InputFileError

DEFAULT_PLANT_FILE = Path(__file__).with_name("default_plant.json")
COILS = ("u1+", "u1-", "u2+", "u2-")
"""The four coils: pair 1 driven by u1 > 0 and u1 < 0, pair 2 by u2 > 0 and u2 < 0."""


def param(default: Any, unit: str, why: str) -> Any:
    """A parameter with its unit and the reason for it, shown by ``daq model show``."""
    if isinstance(default, tuple | list):
        value = tuple(tuple(row) if isinstance(row, list | tuple) else row for row in default)
        return field(default_factory=lambda: value, metadata={"unit": unit, "why": why})
    return field(default=default, metadata={"unit": unit, "why": why})


@dataclass(frozen=True)
class ActuatorParams:
    heating_time_s: float = param(
        1.0281652778058044,
        "s",
        "full duty heats a cold coil to its austenite finish in this time, losses ignored "
        "(fit; as in the babble runs, see thermal_time_scale)",
    )
    cooling_time_s: float = param(
        5.345688331498216,
        "s",
        "passive cooling time constant; slower than heating (FACTS: 1-5 s; fit; as in the "
        "babble runs, see thermal_time_scale)",
    )
    supply_share: float = param(
        3.4632688189428014,
        "1",
        "coils share one power wire: a coil's heating is divided by 1 + this x the others' duty",
    )
    antagonist_cooling: float = param(
        0.0,
        "1",
        "a coil whose opposite coil contracts returns faster: it loses heat 1 + this x the "
        "opposite coil's austenite fraction times as fast (0 = off; tried, not fitted by default)",
    )
    thermal_time_scale: float = param(
        0.4662800810609352,
        "1",
        "the simulated limb heats and cools with the two time constants above times this: "
        "they are the lab's babble runs', and its closed-loop logs (likely another session) show a "
        "limb this much quicker (fit to them; 1 = the babble runs' limb, and what a plant "
        "file that sets actuators but not this means)",
    )
    strength: tuple[float, float, float, float] = param(
        (0.7850115262180669, 1.5587287224601136, 1.3862928082793955, 0.6269170635402486),
        "1",
        "relative pull of coils u1+, u1-, u2+, u2- (coils and anchorings differ; fit: mean 1 "
        "after the open-loop stage, the joint fit moves them on)",
    )

    def cooling_s(self, *, babble: bool = False) -> float:
        """The cooling time constant a simulation runs with: scaled by ``thermal_time_scale``,
        except for a lab babble run (``babble``), which the unscaled constants describe. The
        heating time scales with it, so only this one is needed: heating and cooling keep
        their ratio (the coil's equilibrium) and run that much faster or slower."""
        return self.cooling_time_s * (1.0 if babble else self.thermal_time_scale)


@dataclass(frozen=True)
class TransformationParams:
    austenite_start: float = param(
        0.05005695462492692,
        "T/T_Af",
        "heating: martensite turns to austenite from here up to 1 (fit)",
    )
    martensite_start: float = param(
        0.9498342976509594,
        "T/T_Af",
        "cooling: austenite turns back from here; below A_s gives hysteresis (fit)",
    )
    martensite_finish: float = param(
        0.061289721984692826,
        "T/T_Af",
        "cooling: fully martensite below this; under 0 leaves residual strain at rest (fit)",
    )


@dataclass(frozen=True)
class BendParams:
    gain_deg: tuple[float, float] = param(
        (46.3690503031357, 43.65395897210141),
        "deg",
        "(yaw, pitch) bend of one fully contracted unit-strength coil: the beam's L*d/(E*I) per "
        "axis times the coil's pull; pitch > yaw on the real limb (FACTS; fit)",
    )
    stiffening: float = param(
        4.635611151395021e-05,
        "1 per coil",
        "contracted (austenite) coils stiffen the limb against each other: the bend is divided "
        "by 1 + this x the summed austenite fraction (antagonistic pairs; fit)",
    )
    lag_s: float = param(
        0.04059374164995137, "s", "the silicone body's mechanical lag behind the coils (fit)"
    )
    creep_gain: float = param(
        0.11046204768407351,
        "1",
        "under sustained pull the silicone keeps creeping: a slow extra bend of this x the pull "
        "builds up over creep_time_s and relaxes as slowly (rate-like while heated, stays bent "
        "after; 0 = none; fit)",
    )
    creep_time_s: float = param(
        26.67653037429735, "s", "time constant of the slow creep, building up and relaxing (fit)"
    )
    offset_relax_per_s: float = param(
        0.024613437264266697,
        "1/s",
        "a logged run's starting bend (set left by the run before) relaxes towards straight as "
        "exp(-this x t): how the run's rest offset is placed when a log is fitted or scored; "
        "the simulated limb itself starts straight (0 = held for the whole run; fitted last "
        "and alone on the final plant, strict offset)",
    )


@dataclass(frozen=True)
class SensorParams:
    rate_hz: float = param(100.0, "Hz", "Bend Labs sensor rate (1-500 Hz)")
    noise_deg: float = param(0.3, "deg", "white noise on each axis (quoted precision 0.1 deg)")
    resolution_deg: float = param(1.0 / 32.0, "deg", "the sensor reports int16 counts of 1/32 deg")
    filter_hz: float = param(
        0.0, "Hz", "on-board 2nd-order low-pass cut-off; 0 = off (maker's example: 20 Hz)"
    )
    deadzone_deg: float = param(
        0.0, "deg", "on-board deadzone: smaller changes are not reported (maker's example: 0.5)"
    )


@dataclass(frozen=True)
class LinkParams:
    command_delay_s: float = param(
        0.04654079324552339, "s", "host to coils: link and PWM update (fit, with the sensor delay)"
    )
    sensor_delay_s: float = param(0.02, "s", "sensor to host: a BLE notification and the relay")
    jitter_s: float = param(
        0.01, "s", "extra delay per message, uniform in [0, this]: BLE connection intervals"
    )


@dataclass(frozen=True)
class LabLoopParams:
    """How the lab's closed loop ran: not the limb, but what its logs can only be re-run
    with. Fitted to the paper's closed-loop logs by ``daq model fit``."""

    model_scale: float = param(
        0.12678250207482736,
        "1",
        "the lab's controller model G was this x the limb's identified gain (the firmware's "
        "scaling of eq. 2 is unknown, FACTS): its loop ran 1/this as strong as designed. The "
        "simulated limb's default controller model (fit to the closed-loop logs)",
    )
    rate_hz: float = param(
        100.0, "Hz", "the firmware control loop's rate (not in the logs; ours, 100 Hz, assumed)"
    )
    pi_form: str = param(
        "standard",
        "choice",
        "the PI law the firmware ran: standard K_P(1 + K_I/s) or parallel K_P + K_I/s "
        "(chosen by closed-loop fit)",
    )


@dataclass(frozen=True)
class Uncertainty:
    """How well the data pin the fitted parameters: a Gaussian over the free ones, from the
    fit's own covariance (Gauss-Newton, s^2 (J^T J)^-1). ``daq run --plant-sample N``
    draws from it."""

    names: tuple[str, ...] = ()
    """Dotted names, an index in brackets for a list entry: ``bend.gain_deg[0]``."""
    mean: tuple[float, ...] = ()
    std: tuple[float, ...] = ()
    correlation: tuple[tuple[float, ...], ...] = ()
    method: str = ""


@functools.cache
def shipped_uncertainty() -> Uncertainty:
    """The shipped fit's uncertainty: its correlation matrix lives in the shipped file only."""
    try:
        data = json.loads(DEFAULT_PLANT_FILE.read_text(encoding="utf-8")).get("uncertainty", {})
        return msgspec.convert(data, Uncertainty, strict=True)
    except (OSError, ValueError, msgspec.ValidationError):
        return Uncertainty()


GROUPS = ("actuators", "transformation", "bend", "sensor", "link", "lab_loop")


@dataclass(frozen=True)
class LimbParams:
    actuators: ActuatorParams = field(default_factory=ActuatorParams)
    transformation: TransformationParams = field(default_factory=TransformationParams)
    bend: BendParams = field(default_factory=BendParams)
    sensor: SensorParams = field(default_factory=SensorParams)
    link: LinkParams = field(default_factory=LinkParams)
    lab_loop: LabLoopParams = field(default_factory=LabLoopParams)
    uncertainty: Uncertainty = field(default_factory=lambda: shipped_uncertainty())
    source: str = (
        "built-in defaults (daq model fit on babble runs 1-6, run 7 left out as misaligne"
        "d, jointly with the paper's eight closed-loop logs)"
    )

    def __post_init__(self) -> None:
        for group in self._groups():
            for f in fields(group):
                value = getattr(group, f.name)
                if isinstance(value, str):
                    continue
                for number in _numbers(value):
                    if not math.isfinite(number):
                        raise ConfigError(f"plant parameter {f.name} must be finite, got {number}")
        a, tr, b, s, k = self.actuators, self.transformation, self.bend, self.sensor, self.link
        positive = {
            "heating_time_s": a.heating_time_s,
            "cooling_time_s": a.cooling_time_s,
            "lag_s": b.lag_s,
            "creep_time_s": b.creep_time_s,
            "thermal_time_scale": a.thermal_time_scale,
            "rate_hz": s.rate_hz,
            "resolution_deg": s.resolution_deg,
        }
        for name, value in positive.items():
            if value <= 0:
                raise ConfigError(f"plant parameter {name} must be positive, got {value}")
        for name, value in {
            "supply_share": a.supply_share,
            "strength": min(a.strength),
            "stiffening": b.stiffening,
            "creep_gain": b.creep_gain,
            "offset_relax_per_s": b.offset_relax_per_s,
            "antagonist_cooling": a.antagonist_cooling,
            "noise_deg": s.noise_deg,
            "filter_hz": s.filter_hz,
            "deadzone_deg": s.deadzone_deg,
            "command_delay_s": k.command_delay_s,
            "sensor_delay_s": k.sensor_delay_s,
            "jitter_s": k.jitter_s,
        }.items():
            if value < 0:
                raise ConfigError(f"plant parameter {name} cannot be negative, got {value}")
        if not 0 <= tr.austenite_start < 1:
            raise ConfigError(
                f"plant parameter austenite_start must be in [0, 1), got {tr.austenite_start}"
            )
        if not tr.martensite_finish < tr.martensite_start <= 1:
            raise ConfigError(
                "plant parameters need martensite_finish < martensite_start <= 1, got "
                f"{tr.martensite_finish} and {tr.martensite_start}"
            )
        if not self.lab_loop.model_scale > 0 or not self.lab_loop.rate_hz > 0:
            raise ConfigError("plant parameters lab_loop.model_scale and rate_hz must be positive")
        if self.lab_loop.pi_form not in ("standard", "parallel"):
            raise ConfigError(
                f"plant parameter lab_loop.pi_form must be standard or parallel, got "
                f"{self.lab_loop.pi_form!r}"
            )
        u = self.uncertainty
        n = len(u.names)
        if len(u.mean) != n or len(u.std) != n or (u.correlation and len(u.correlation) != n):
            raise ConfigError("plant uncertainty: names, mean, std and correlation must agree")
        if any(len(row) != n for row in u.correlation) or any(v < 0 for v in u.std):
            raise ConfigError("plant uncertainty: correlation must be n x n and std >= 0")
        if s.filter_hz >= s.rate_hz / 2:
            raise ConfigError(
                f"plant parameter filter_hz must be below half the sensor rate, got {s.filter_hz}"
            )

    def _groups(self) -> tuple[Any, ...]:
        return tuple(getattr(self, name) for name in GROUPS)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def save(self, path: Path | str) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LimbParams:
        """Strict: numbers must be numbers (not text or booleans), lists have their length,
        unknown parameters are refused, each by its dotted name; missing ones keep the
        default — except ``actuators.thermal_time_scale``, which is 1 in a file that sets
        actuators but not it (written before the scale existed, or by hand): its time
        constants are then the limb's as it runs."""
        actuators = data.get("actuators") if isinstance(data, dict) else None
        if isinstance(actuators, dict) and "thermal_time_scale" not in actuators:
            data = {**data, "actuators": {**actuators, "thermal_time_scale": 1.0}}
        try:
            parsed: Any = msgspec.convert(data, _schema(cls), strict=True)
        except msgspec.ValidationError as exc:
            raise ConfigError(_explain(exc)) from None
        return cls(**_set_fields(parsed, cls))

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
        for group_name, group in zip(GROUPS, self._groups(), strict=True):
            for f in fields(group):
                value = getattr(group, f.name)
                shown = ", ".join(f"{v:.4g}" for v in value) if isinstance(value, tuple) else value
                rows.append(
                    (
                        f"{group_name}.{f.name}",
                        f"{shown:.4g}" if isinstance(shown, float) else str(shown),
                        f.metadata["unit"],
                        f.metadata["why"],
                    )
                )
        return rows


def _numbers(value: Any) -> list[float]:
    if isinstance(value, tuple):
        return [n for item in value for n in _numbers(item)]
    return [float(value)]


# -- strict loading with msgspec ----------------------------------------------------------
_SCHEMAS: dict[type, type] = {}


def _schema(cls: Any) -> type:
    """A msgspec Struct mirroring the dataclass ``cls``: every field optional (missing ones
    keep the dataclass default), unknown fields refused, nested groups mirrored too."""
    cached = _SCHEMAS.get(cls)
    if cached is None:
        hints = typing.get_type_hints(cls)
        cached = msgspec.defstruct(
            f"{cls.__name__}File",
            [
                (
                    f.name,
                    (_schema(hints[f.name]) if is_dataclass(hints[f.name]) else hints[f.name])
                    | msgspec.UnsetType,
                    msgspec.UNSET,
                )
                for f in fields(cls)
            ],
            forbid_unknown_fields=True,
        )
        _SCHEMAS[cls] = cached
    return cached


_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$")
_UNKNOWN = re.compile(r"Object contains unknown field `(?P<name>[^`]*)`")
_EXPECTED = re.compile(
    r"Expected `(?P<type>[^`]*)`(?: of length (?P<n>\d+))?, got `?(?P<got>[^`]*)`?$"
)
_KINDS = {"float": "a number", "str": "text", "object": "an object", "array": "a list"}


def _explain(error: msgspec.ValidationError) -> str:
    """msgspec's message in the words of a plant file: which parameter, what is wrong."""
    match = _AT.match(str(error))
    assert match is not None  # the pattern matches any text
    what, where = match.group("what"), (match.group("path") or "").lstrip(".")
    where = re.sub(r"\.?\[(\d+)\]", r"[\1]", where)
    unknown = _UNKNOWN.match(what)
    if unknown:
        name = f"{where}.{unknown.group('name')}" if where else unknown.group("name")
        return f"unknown plant parameter {name}"
    expected = _EXPECTED.match(what)
    if expected:
        kind = _KINDS.get(expected.group("type").split(" ")[0], expected.group("type"))
        if expected.group("n"):
            kind = f"a list of {expected.group('n')}"
        got = expected.group("got")
        return f"plant parameter {where or '(the file)'} must be {kind}, got {got}"
    return f"plant parameter {where or '(the file)'}: {what}"


def _set_fields(value: Any, cls: Any) -> dict[str, Any]:
    """The fields a file set, as constructor arguments of ``cls`` (nested groups built)."""
    out: dict[str, Any] = {}
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        item = getattr(value, f.name)
        if item is msgspec.UNSET:
            continue
        hint: Any = hints[f.name]
        nested = is_dataclass(hint)
        out[f.name] = hint(**_set_fields(item, hint)) if nested else item
    return out


def with_overrides(params: LimbParams, **groups: dict[str, Any]) -> LimbParams:
    """A copy with some parameters of some groups replaced."""
    changed = {name: replace(getattr(params, name), **values) for name, values in groups.items()}
    return replace(params, **changed)

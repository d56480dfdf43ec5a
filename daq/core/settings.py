"""Every trial setting, declared once.

A :class:`Setting` says what a setting is called in a schedule or sweep (its ``key``: a
:class:`~daq.trial.spec.TrialSpec` field, ``safety.NAME``, a driver option or how a
schedule runs an entry), the ``daq run`` option that sets it, its type, unit, default,
range and help text. :data:`SETTINGS` is the one table: ``daq run``'s options, the keys a
schedule and a sweep accept, ``daq schedule --keys``, the range checks and the wording of
their errors are all generated from it, so a setting added here is a setting everywhere.

Errors about one setting are :class:`~daq.core.errors.SettingError`: they carry the key, and
each front end names it as its user typed it (``--max-duty`` on the command line,
``safety.input_limit`` in a schedule) through :func:`option_of` or the key itself.
"""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from daq.core.errors import ConfigError, SettingError

Place = Literal["spec", "safety", "driver", "run", "cli"]
"""Where a setting goes: a TrialSpec field, a safety limit, a driver option, how a schedule
runs an entry, or how ``daq run`` runs and prints (no schedule key)."""

CONTROL = "Controller"
REFERENCE = "Reference"
LIMB = "Limb and loop"
OUTPUT = "Output"

Matrix = tuple[tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class Range:
    """The values a number may take: ``low``/``high`` inclusive unless ``open_low``."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    wording: str = ""
    """The range as the error says it ("a number from 0 to 1000"); generated if empty."""

    def problem(self, value: float, kind: Any) -> str | None:
        """Why ``value`` is out of range, or None."""
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be finite, got {value!r}"
        low_ok = self.low is None or (value > self.low if self.open_low else value >= self.low)
        high_ok = self.high is None or value <= self.high
        if low_ok and high_ok:
            return None
        return f"must be {self.wording or self._said(kind)}, got {value:g}"

    def _said(self, kind: Any) -> str:
        noun = "a whole number" if kind is int else "a number"
        if self.low is not None and self.high is not None and not self.open_low:
            return f"{noun} from {self.low:g} to {self.high:g}"
        if self.open_low and self.low == 0:
            bound = "positive" if self.high is None else f"in (0, {self.high:g}]"
            return bound if self.high is None else f"{noun} {bound}"
        if self.low is not None:
            return f"{noun} >= {self.low:g}"
        return f"{noun} <= {self.high:g}"


POSITIVE = Range(0, open_low=True)


@dataclass(frozen=True)
class Setting:
    """One setting of a trial, or of how one is run."""

    key: str
    """Its name in a schedule or sweep (``kp``, ``safety.input_limit``, ``port``, ``repeat``);
    for a ``cli`` setting, the ``daq run`` parameter's name."""
    help: str
    kind: Any
    """Its type as a schedule gives it (the TrialSpec field's type)."""
    default: Any = None
    place: Place = "spec"
    option: str | None = None
    """The ``daq run`` option (``--max-duty``), or None where ``daq run`` has none."""
    short: str | None = None
    panel: str = LIMB
    cli_kind: Any = None
    """Its type on the command line, where it differs (``--plant-matrix`` is text)."""
    shown_default: str | None = None
    """What ``daq run --help`` shows as the default, where the value would mislead."""
    choices: str | None = None
    """The registry its choices come from (``daq.cli.choices`` names the enum)."""
    range: Range | None = None
    unit: str = ""
    drivers: tuple[str, ...] = ()
    """A driver option: the drivers that take it."""
    replayable: bool = False
    """A replay may change it (it follows the recording in everything else)."""

    @property
    def name(self) -> str:
        """The last part of the key: the field, limit or option it sets."""
        return self.key.rpartition(".")[2]

    @property
    def parameter(self) -> str:
        """The ``daq run`` function parameter that carries it."""
        return self.key.replace(".", "_")

    def check_type(self, value: Any) -> None:
        """A :class:`SettingError` if ``value`` is not of this setting's type (strictly: a
        whole number is a number, but true is not)."""
        import msgspec

        try:
            msgspec.convert(value, self.kind, strict=True)
        except msgspec.ValidationError:
            raise SettingError(
                self.key, f"must be {kind_words(self.kind)}, got {value!r}"
            ) from None

    def check(self, value: Any) -> None:
        """A :class:`SettingError` if ``value`` is out of this setting's range."""
        if self.range is None or value is None or isinstance(value, bool):
            return
        if isinstance(value, int | float):
            problem = self.range.problem(value, self.kind if self.kind in (int, float) else float)
            if problem:
                raise SettingError(self.key, problem)


GAIN = Range(0, 1000.0)
"""K_P and K_I beyond this are typing mistakes, not gains (the limb's loop fails far below)."""

# One row per setting, in the order daq run --help and daq schedule --keys list them.
# fmt: off
SETTINGS: tuple[Setting, ...] = (
    Setting("controller",
        "The control law: svd-hanus, svd-pi, diag-pi or open-loop (or a plug-in).",
        str, "svd-hanus", option="--controller", short="-c", panel=CONTROL, choices="controllers",
        replayable=True),
    Setting("kp", "Proportional gain K_P.",
        float, 2.0, option="--kp", panel=CONTROL, range=GAIN, replayable=True),
    Setting("ki", "Integral gain K_I.",
        float, 1.5, option="--ki", panel=CONTROL, range=GAIN, replayable=True),
    Setting("pi_form",
        "standard: K_P(1 + K_I/s), the paper's; parallel: K_P + K_I/s, the lab scripts'.",
        str, "standard", option="--pi-form", panel=CONTROL, choices="pi_forms", replayable=True),
    Setting("discretisation", "python-control's c2d method for the controller.",
        str, "tustin", option="--discretisation", panel=CONTROL, choices="discretisations",
        replayable=True),
    Setting("plant_units",
        "Units of the gain matrix the controller inverts: si, lab-mm (1000x larger G), identified "
        "(--plant-matrix, or the simulated limb's own), or calibrated (the lab's controller model "
        "as fitted, daq model show); default: calibrated on sim, else si.",
        str, "default", option="--plant-units", panel=CONTROL, choices="plant_units",
        replayable=True),
    Setting("plant_matrix_deg",
        "identified: G in deg per unit duty as 'yaw_u1,yaw_u2;pitch_u1,pitch_u2' (in a schedule, "
        "a 2x2 list); default for sim: identified from its plant (daq model show).",
        Matrix | None, None, option="--plant-matrix", panel=CONTROL, cli_kind=str | None),
    Setting("plant_axes", "lab: yaw follows u1+u2 (as the limb does); paper: eq. 2's rows.",
        str, "lab", option="--plant-axes", panel=CONTROL, choices="plant_axes", replayable=True),
    Setting("pairing", "diag-pi: the inputs driving yaw,pitch.",
        str, "u1,u2", option="--pairing", panel=CONTROL, choices="pairings", replayable=True),
    Setting("reference",
        "step, figure8, circle, paper, hold (--yaw, --pitch), setpoints (--at), or a CSV file "
        "time_s,yaw_deg,pitch_deg.",
        str, "figure8", option="--traj", short="-t", panel=REFERENCE),
    Setting("amplitude_deg",
        "Degrees: step target (30), figure8/circle size (45), paper peak (90).",
        float | None, None, option="--amplitude", panel=REFERENCE, unit="deg"),
    Setting("period_s",
        "Seconds: one loop of figure8/circle (20); the paper trajectory's length (60).",
        float | None, None, option="--period", panel=REFERENCE, range=POSITIVE, unit="s"),
    Setting("step_on_s", "Step on time, s (6.2).",
        float | None, None, option="--step-on", panel=REFERENCE, range=Range(0), unit="s"),
    Setting("step_off_s", "Step off time, s (16.8).",
        float | None, None, option="--step-off", panel=REFERENCE, range=POSITIVE, unit="s"),
    Setting("step_window_start_s", "Start of the step error's hold window, s (on + 0.2).",
        float | None, None, option="--step-window", panel=REFERENCE, unit="s"),
    Setting("hold_deg",
        "reference hold: the (yaw, pitch) target held from the start, degrees (daq run: --yaw, "
        "--pitch).",
        tuple[float, float] | None, None, panel=REFERENCE, unit="deg"),
    Setting("setpoints",
        "setpoints: TIME:YAW,PITCH (s: degrees) in force from TIME, repeatable, e.g. --at 0:0,0 "
        "--at 13.3:-30,-60 (in a schedule, rows [time_s, yaw_deg, pitch_deg]).",
        tuple[tuple[float, float, float], ...] | None, None, option="--at", panel=REFERENCE,
        cli_kind=list[str] | None),
    Setting("yaw", "hold: the yaw target, degrees (0).",
        float | None, None, place="cli", option="--yaw", panel=REFERENCE, unit="deg"),
    Setting("pitch", "hold: the pitch target, degrees (0).",
        float | None, None, place="cli", option="--pitch", panel=REFERENCE, unit="deg"),
    Setting("duration_s", "Trial length, s.",
        float, 60.0, option="--duration", short="-d", range=POSITIVE, unit="s", replayable=True),
    Setting("rate_hz", "Loop rate, Hz.",
        float, 100.0, option="--rate",
        range=Range(0, 10000.0, open_low=True, wording="a positive number of Hz (at most 10000)"),
        unit="Hz", replayable=True),
    Setting("driver", "The limb: simulated, replayed or real (sim, replay, serial or ble).",
        str, "sim", option="--driver", choices="drivers", replayable=True),
    Setting("driver_options",
        "The driver's options as one table (or set them as keys of their own).",
        dict[str, Any], {}),
    Setting("plant", "sim: a plant parameter file (JSON); the calibrated limb if unset.",
        str | None, None, place="driver", option="--plant", cli_kind=Path | None, drivers=("sim",)),
    Setting("plant_sample",
        "sim: draw plausible limb N from the plant's fitted uncertainty (0 = the fit).",
        int | None, None, place="driver", option="--plant-sample", range=Range(0),
        drivers=("sim",)),
    Setting("faults",
        "sim: a seeded fault (repeatable; a list in a schedule): stall@T, drop=P, delay-spike=R, "
        "dead-coil=C@T.",
        list[str] | str | None, None, place="driver", option="--fault", cli_kind=list[str] | None,
        drivers=("sim",)),
    Setting("disturbance",
        "sim: an external load (repeatable; a list in a schedule), in degrees of passive "
        "deflection: push:at=T,for=D,yaw=A,pitch=B; step, pulse, ramp; pushes:from=T,every=G,"
        "for=D,size=S,count=N; gravity[:mount=vertical|horizontal,sag=W] (docs/disturbance.md).",
        list[str] | str | None, None, place="driver", option="--disturbance",
        cli_kind=list[str] | None, drivers=("sim",)),
    Setting("port", "serial: the port, e.g. /dev/ttyACM0.",
        str | None, None, place="driver", option="--port", drivers=("serial",)),
    Setting("baudrate", "serial: baud rate (115200).",
        int | None, None, place="driver", option="--baud", range=POSITIVE, drivers=("serial",)),
    Setting("address", "ble: the limb's address.",
        str | None, None, place="driver", option="--address", drivers=("ble",)),
    Setting("name", "ble: the limb's advertised name.",
        str | None, None, place="driver", option="--name", drivers=("ble",)),
    Setting("recording", "replay: the recording to replay.",
        str | None, None, place="driver", option="--from", cli_kind=Path | None,
        drivers=("replay",), replayable=True),
    Setting("seed", "Seed for the simulated limb's noise and faults.",
        int, 0, option="--seed", range=Range(0, 2.0**63 - 1, wording="a whole number >= 0")),
    Setting("realtime", "Run the simulated limb on the wall clock instead of flat out.",
        bool, False, option="--realtime"),
    Setting("rt_priority",
        "Real-time trials: run the loop under SCHED_FIFO pinned to one CPU (an error where the OS "
        "does not allow it).",
        bool, False, option="--rt-priority"),
    Setting("safety", "A table of safety limits (the safety.* keys).",
        dict[str, Any], None),
    Setting("safety.input_limit", "Largest PWM duty sent to either pair.",
        float, 1.0, place="safety", option="--max-duty",
        range=Range(0, 1.0, open_low=True, wording="a duty in (0, 1]"), unit="duty",
        replayable=True),
    Setting("safety.thermal_window_s",
        "Thermal budget: the sliding window each coil's duty is averaged over, s.",
        float, 20.0, place="safety", option="--thermal-window", range=POSITIVE, unit="s",
        replayable=True),
    Setting("safety.thermal_max_mean_duty",
        "Thermal budget: largest mean duty per coil over the window (1 = off).",
        float, 0.8, place="safety", option="--thermal-max-duty",
        range=Range(0, 1.0, open_low=True, wording="a duty in (0, 1]"), unit="duty",
        replayable=True),
    Setting("safety.angle_limit_deg", "Abort beyond this bend on either axis, degrees.",
        float, 150.0, place="safety", option="--angle-limit", range=POSITIVE, unit="deg",
        replayable=True),
    Setting("safety.sensor_range_deg",
        "Readings beyond this are not angles the sensor can report: a sensor fault, degrees.",
        float, 180.0, place="safety", range=POSITIVE, unit="deg"),
    Setting("safety.stall_s",
        "New samples with both axes bit-identical for this long: the sensor has frozen, s.",
        float, 2.0, place="safety", range=POSITIVE, unit="s"),
    Setting("safety.silence_s",
        "No new sample for this long: the sensor or the link has gone quiet, s.",
        float, 1.0, place="safety", range=POSITIVE, unit="s"),
    Setting("label", "A tag for the file name, the recording and the manifest.",
        str, "", option="--label", panel=OUTPUT, replayable=True),
    Setting("repeat",
        "Run the trial N times, each its own recording and manifest row, labelled -r1..-rN; "
        "repetition k runs with seed + k - 1.",
        int, 1, place="run", range=Range(1, 1000)),
    Setting("rest_until_within_deg",
        "Real limb: before the trial, wait with the coils off until both axes read within this "
        "many degrees of 0 (the pose every reference starts from).",
        float | None, None, place="run", range=POSITIVE, unit="deg"),
    Setting("rest_timeout_s",
        "Real limb: the longest that wait lasts; then the trial starts anyway, with a warning.",
        float, 120.0, place="run", range=POSITIVE, unit="s"),
    Setting("out", "A .mcap file, or a folder for a new one.",
        Path | None, None, place="cli", option="--out", short="-o", panel=OUTPUT,
        shown_default="runs/", replayable=True),
    Setting("overwrite", "Replace an existing --out file.",
        bool, False, place="cli", option="--overwrite", panel=OUTPUT, replayable=True),
    Setting("as_json", "Print the summary as JSON.",
        bool, False, place="cli", option="--json", panel=OUTPUT, replayable=True),
    Setting("quiet", "No progress display.",
        bool, False, place="cli", option="--quiet", short="-q", panel=OUTPUT, replayable=True),
    Setting("dry_run", "Check the settings and print the trial, touching nothing.",
        bool, False, place="cli", option="--dry-run", panel=OUTPUT, replayable=True),
    Setting("engine",
        "What runs a simulated trial: auto (the compiled kernel wherever the trial allows it, "
        "else the timing loop), kernel, or loop.",
        str, "auto", place="cli", option="--engine", panel=OUTPUT, replayable=True),
    Setting("foxglove",
        "Serve the trial live to the Foxglove app on localhost (needs foxglove-sdk).",
        bool, False, place="cli", option="--foxglove", panel=OUTPUT, replayable=True),
    Setting("foxglove_port", "--foxglove: the WebSocket port (0: any free one).",
        int, 8765, place="cli", option="--foxglove-port", panel=OUTPUT, range=Range(0, 65535),
        replayable=True),
)
# fmt: on

CONTROLLER_SETTING_KEYS: dict[str, tuple[str, ...]] = {
    "kp": ("kp",),
    "ki": ("ki",),
    "pi_form": ("pi_form",),
    "rate_hz": ("rate_hz",),
    "discretisation": ("discretisation",),
    "plant": ("plant_units", "plant_axes", "plant_matrix_deg"),
    "input_limit": ("safety.input_limit",),
    "pairing": ("pairing",),
}
"""The spec keys each shared controller setting (``controllers.SETTING_NAMES``) is built
from by :meth:`daq.trial.spec.TrialSpec.controller_settings`: what ``daq controllers`` lists."""

_BY_KEY = {setting.key: setting for setting in SETTINGS}


def setting(key: str) -> Setting:
    """The setting of a key (``kp``, ``safety.input_limit``, ``port``)."""
    try:
        return _BY_KEY[key]
    except KeyError:
        raise ConfigError(f"unknown setting {key!r}") from None


def settings_in(*places: Place) -> Iterator[Setting]:
    """The settings that go in these places, in the table's order."""
    return (s for s in SETTINGS if s.place in places)


def schedule_settings() -> tuple[Setting, ...]:
    """Every key a schedule entry may hold, in the order ``daq schedule --keys`` lists them:
    the spec's fields, its safety limits, the driver options, how the entry runs."""
    order: tuple[Place, ...] = ("spec", "safety", "driver", "run")
    return tuple(s for place in order for s in SETTINGS if s.place == place)


def driver_options(driver: str) -> tuple[str, ...]:
    """The options a driver takes that a user sets (the table's driver rows)."""
    return tuple(s.key for s in SETTINGS if driver in s.drivers)


def find(key: str) -> Setting | None:
    """The setting of a key, or None."""
    return _BY_KEY.get(key)


_WORDS = {float: "a number", int: "a whole number", str: "text", bool: "true or false"}


def kind_words(kind: Any) -> str:
    """A setting's type as an error says it: ``float | None`` is "a number or empty"."""
    if kind is type(None):
        return "empty"
    if kind in _WORDS:
        return _WORDS[kind]
    origin = typing.get_origin(kind)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(kind_words(arg) for arg in typing.get_args(kind))
    if origin is tuple:
        return "2x2 finite numbers"
    if origin is dict:
        return "a table"
    if origin is list:
        return f"a list of {kind_words(typing.get_args(kind)[0])}"
    return str(kind)


def option_of(key: str) -> str:
    """How ``daq run`` names a setting: its option, else the key itself."""
    found = _BY_KEY.get(key)
    return found.option if found is not None and found.option else key


def check(key: str, value: Any) -> None:
    """A :class:`SettingError` if ``value`` is out of the setting's range."""
    _BY_KEY[key].check(value)


def check_all(values: dict[str, Any], prefix: str = "") -> None:
    """Check every value of a flat mapping whose keys are settings (``prefix`` + name)."""
    for name, value in values.items():
        found = _BY_KEY.get(prefix + name)
        if found is not None:
            found.check(value)

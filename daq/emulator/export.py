"""Controllers for the limb's firmware: the discretised law as a C header (``daq export``).

The firmware (``firmware/``) runs the PI family of :mod:`controllers.linear` — svd-hanus,
svd-pi and diag-pi — from the matrices the host itself uses: the header carries A, B, C, D
and the Hanus gain H exactly as :mod:`controllers.linear` discretised them (in closed form,
bit for bit python-control's ``c2d``; every double written so that it reads back bit for
bit), the saturation, the input limit, the rate and gains, and every setting that produced
them, so a firmware build says what it runs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import ControllerSettings, DiscretePI, make_controller
from daq.core.errors import ConfigError

EXPORTABLE = ("svd-hanus", "svd-pi", "diag-pi")
"""The controllers the firmware can run: one discrete PI law, three mixing matrices."""

SATURATIONS = {
    "preserve_direction": "FW_SATURATION_PRESERVE_DIRECTION",
    "clip": "FW_SATURATION_CLIP",
}
GAIN_RANGE_MILLI = (0, 100_000)
"""CONFIG's CONTROL_KP_MILLI / CONTROL_KI_MILLI range (docs/protocol.md)."""


@dataclass(frozen=True)
class ExportedController:
    name: str
    settings: ControllerSettings
    controller: DiscretePI

    @property
    def kp_milli(self) -> int:
        return round(self.settings.kp * 1000)

    @property
    def ki_milli(self) -> int:
        return round(self.settings.ki * 1000)

    @property
    def rate_millihz(self) -> int:
        return round(self.settings.rate_hz * 1000)


def _text(value: float) -> str:
    return f"{value:g}" if float(f"{value:g}") == value else repr(value)


def _milli(option: str, value: float, low: int, high: int, why: str) -> None:
    scaled = value * 1000
    if not (math.isfinite(value) and abs(scaled - round(scaled)) < 1e-6):
        raise ConfigError(f"{option} {_text(value)} {why}")
    if not low <= round(scaled) <= high:
        raise ConfigError(
            f"{option} {_text(value)} is outside what the firmware takes "
            f"({low / 1000:g} to {high / 1000:g})"
        )


def build(name: str, settings: ControllerSettings) -> ExportedController:
    """The controller to export, checked against what the firmware and CONFIG can carry."""
    if name not in EXPORTABLE:
        raise ConfigError(
            f"controller {name!r} cannot run on the firmware; choose one of: "
            f"{', '.join(EXPORTABLE)}"
        )
    carried = "cannot be told to the limb: CONFIG carries gains in steps of 0.001"
    _milli("--kp", settings.kp, *GAIN_RANGE_MILLI, carried)
    _milli("--ki", settings.ki, *GAIN_RANGE_MILLI, carried)
    _milli("--rate", settings.rate_hz, 1, 1_000_000, "is not a whole number of millihertz")
    try:
        controller = make_controller(name, settings)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    assert isinstance(controller, DiscretePI)
    for label, matrix in _matrices(controller):
        if matrix.shape != (2, 2) or not np.all(np.isfinite(matrix)):
            raise ConfigError(f"the discretised {label} is not a finite 2×2 matrix")
    return ExportedController(name, settings, controller)


def _matrices(controller: DiscretePI) -> list[tuple[str, np.ndarray[Any, Any]]]:
    h = controller.h if controller.h is not None else np.zeros((2, 2))
    return [
        ("A", controller.a),
        ("B", controller.b),
        ("C", controller.c),
        ("D", controller.d),
        ("H", h),
    ]


def _literal(value: float) -> str:
    """A C double literal that reads back as exactly ``value`` (Python's shortest repr)."""
    text = repr(float(value))
    if text in ("-0.0", "0.0"):
        return "0.0"
    return text if any(c in text for c in ".e") else text + ".0"


def _matrix(m: np.ndarray[Any, Any]) -> str:
    rows = ", ".join("{" + ", ".join(_literal(v) for v in row) + "}" for row in m)
    return "{" + rows + "}"


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def header(
    exported: ExportedController, *, versions: dict[str, str], command: Sequence[str]
) -> str:
    """The C header for ``exported``; ``command`` is the command line that regenerates it."""
    ctrl = exported.controller
    described = ctrl.describe()
    saturation = SATURATIONS[described["saturation"]]
    settings_json = json.dumps(described, sort_keys=True, separators=(",", ":"))
    pretty = json.dumps(described, sort_keys=True, indent=2)
    made_by = ", ".join(f"{k} {versions[k]}" for k in ("daq", "control", "numpy") if k in versions)
    lines = [
        "/*",
        f" * The {exported.name} controller for the limb's firmware (firmware/, REFERENCE mode).",
        " * Generated: do not edit. Regenerate with:",
        f" *   {' '.join(command)}",
        f" * by {made_by}.",
        " *",
        " *   e = r - y;  u_c = C v + D e;  u = N(u_c);  v <- A v + B e + H (u_a - u_c)",
        " *",
        " * r, y in degrees (yaw, pitch); u in duty (u1, u2), N the saturation below, u_a the",
        " * command applied. Every number reads back as the double the host computed.",
        " * The settings and their provenance (controllers' describe()):",
        " *",
        *(f" *   {line}".rstrip() for line in pretty.replace("*/", "* /").splitlines()),
        " */",
        "#ifndef DAQ_CONTROLLER_HEADER",
        "#define DAQ_CONTROLLER_HEADER",
        "",
        f"#define DAQ_CONTROLLER_NAME {_c_string(exported.name)}",
        f"#define DAQ_CONTROLLER_RATE_MILLIHZ {exported.rate_millihz}u",
        f"#define DAQ_CONTROLLER_KP_MILLI {exported.kp_milli}",
        f"#define DAQ_CONTROLLER_KI_MILLI {exported.ki_milli}",
        f"#define DAQ_CONTROLLER_PI_FORM {_c_string(exported.settings.pi_form)}",
        f"#define DAQ_CONTROLLER_DISCRETISATION {_c_string(exported.settings.discretisation)}",
        f"#define DAQ_CONTROLLER_INPUT_LIMIT {_literal(exported.settings.input_limit)}",
        f"#define DAQ_CONTROLLER_SATURATION {saturation}",
        f"#define DAQ_CONTROLLER_ANTI_WINDUP {1 if ctrl.anti_windup else 0}",
        *(f"#define DAQ_CONTROLLER_{label} {_matrix(m)}" for label, m in _matrices(ctrl)),
        f"#define DAQ_CONTROLLER_SETTINGS {_c_string(settings_json)}",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def parse_header(text: str) -> dict[str, Any]:
    """The values of a header :func:`header` wrote (for checks and tests)."""
    values: dict[str, Any] = {}
    for line in text.splitlines():
        if not line.startswith("#define DAQ_CONTROLLER_") or len(line.split()) < 3:
            continue
        _, key, value = line.split(" ", 2)
        key = key.removeprefix("DAQ_CONTROLLER_")
        if value.startswith("{"):
            rows = value.strip("{}").split("}, {")
            values[key] = np.array([[float(v) for v in row.split(",")] for row in rows])
        elif value.startswith('"'):
            values[key] = json.loads(value)
        else:
            values[key] = value
    return values

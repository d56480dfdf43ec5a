"""The fixed choices the CLI offers, as ``StrEnum`` types: typer lists them in ``--help``,
rejects anything else as a usage error and completes them in the shell.

They mirror the registries (controllers, drivers, plant settings) without importing them,
so the CLI starts fast; a test checks that they stay the same. Controller plug-ins are
added to :data:`ControllerName` by name, read from the installed packages' entry points
(metadata only: no plug-in is imported until it runs).
"""

from __future__ import annotations

from enum import StrEnum
from typing import TYPE_CHECKING

CONTROLLER_ENTRY_POINTS = "daq.controllers"
"""``controllers.ENTRY_POINT_GROUP``, which is not imported here (it would import numpy)."""


class BuiltinControllerName(StrEnum):
    SVD_HANUS = "svd-hanus"
    SVD_PI = "svd-pi"
    DIAG_PI = "diag-pi"
    OPEN_LOOP = "open-loop"


def controller_choices(plugins: list[str]) -> type[StrEnum]:
    """The built-ins' names, then ``plugins`` (without any built-in's name), as one enum."""
    builtin = [(member.name, member.value) for member in BuiltinControllerName]
    others = [name for name in plugins if name not in {value for _, value in builtin}]
    members = builtin + [(f"PLUGIN_{number}", name) for number, name in enumerate(others)]
    # The functional API, since the members are known only at run time (mypy wants literals).
    choices: type[StrEnum] = StrEnum("ControllerName", members)  # type: ignore[misc]
    return choices


def _plugin_controller_names() -> list[str]:
    """The installed plug-ins' names, sorted, as ``controllers.controller_names`` has them."""
    from importlib.metadata import entry_points

    return sorted(set(entry_points(group=CONTROLLER_ENTRY_POINTS).names))


if TYPE_CHECKING:  # plug-ins are known only at run time; the built-ins are members either way
    ControllerName = BuiltinControllerName
else:
    ControllerName = controller_choices(_plugin_controller_names())


class PIForm(StrEnum):
    STANDARD = "standard"
    PARALLEL = "parallel"


class Discretisation(StrEnum):
    TUSTIN = "tustin"
    ZOH = "zoh"
    EULER = "euler"
    BACKWARD_DIFF = "backward_diff"


class PlantUnits(StrEnum):
    DEFAULT = "default"
    SI = "si"
    LAB_MM = "lab-mm"
    IDENTIFIED = "identified"
    CALIBRATED = "calibrated"


class PlantAxes(StrEnum):
    LAB = "lab"
    PAPER = "paper"


class Pairing(StrEnum):
    U1_U2 = "u1,u2"
    U2_U1 = "u2,u1"


class DriverName(StrEnum):
    SIM = "sim"
    REPLAY = "replay"
    SERIAL = "serial"
    BLE = "ble"


class ReportFormat(StrEnum):
    TABLE = "table"
    CSV = "csv"
    MARKDOWN = "markdown"
    JSON = "json"


class ReportMetric(StrEnum):
    SUMMARY = "summary"
    DISTURBANCE = "disturbance"


class StabilityFormat(StrEnum):
    TABLE = "table"
    JSON = "json"

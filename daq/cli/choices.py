"""The fixed choices the CLI offers, as ``StrEnum`` types: typer lists them in ``--help``,
rejects anything else as a usage error and completes them in the shell.

They mirror the registries (controllers, drivers, plant settings) without importing them,
so the CLI starts fast; a test checks that they stay the same.
"""

from __future__ import annotations

from enum import StrEnum


class ControllerName(StrEnum):
    SVD_HANUS = "svd-hanus"
    SVD_PI = "svd-pi"
    DIAG_PI = "diag-pi"
    OPEN_LOOP = "open-loop"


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


class StabilityFormat(StrEnum):
    TABLE = "table"
    JSON = "json"

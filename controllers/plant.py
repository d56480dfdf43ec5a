"""The static plant model the controllers invert: eq. 2 of the paper, units explicit.

The limb is modelled as a cantilevered Euler-Bernoulli beam under a constant moment
M = F·d, with the PWM duty u standing in for the force F, so the bend angle is
θ = u·d·L/(E·I). Two diagonal SMA pairs give the 2×2 static gain matrix G.

Everything here is in degrees of bend per unit PWM duty, rows ordered (yaw, pitch) to
match the sensor, columns (u1, u2). Two choices decide G and are therefore explicit,
recorded settings, never accidents:

* ``units``: ``"si"`` puts lengths in metres (G ≈ 13.1 and 6.1 °/unit);
  ``"lab-mm"`` reproduces the lab scripts, which enter d_x, d_y as the bare numbers 6 and 2
  (millimetres) and so make G 1000× larger: the same K_P then gives a 1000× smaller loop gain.
* ``axes``: ``"lab"`` has yaw follow u1 + u2 and pitch follow u1 − u2, as the limb's
  open-loop logs show; ``"paper"`` follows eq. 2 as printed (row 1 pitch with the u1 + u2
  pattern, row 2 yaw).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

Units = Literal["si", "lab-mm", "identified"]
Axes = Literal["lab", "paper"]

UNITS: tuple[str, ...] = ("si", "lab-mm", "identified")
AXES: tuple[str, ...] = ("lab", "paper")


@dataclass(frozen=True)
class BeamGeometry:
    """Geometry and material of the limb (FACTS: scripts and paper)."""

    length_m: float = 93.55e-3
    """Limb length L."""
    arm_x_m: float = 6e-3
    """Moment arm d_x of the coils about the stiff axis."""
    arm_y_m: float = 2e-3
    """Moment arm d_y of the coils about the soft axis."""
    youngs_modulus_pa: float = 0.7925e6
    """Mean of 0.19 MPa silicone and 1.395 MPa tubing (Gent relation at Shore 35A)."""
    section_long_m: float = 16.4e-3
    """Long side of the paper's rectangular cross-section."""
    section_short_m: float = 8e-3
    """Short side of the paper's rectangular cross-section."""

    @property
    def diagonal_angle_rad(self) -> float:
        """φ, the angle of the diagonal coil pairs: atan(d_y / d_x)."""
        return math.atan2(self.arm_y_m, self.arm_x_m)

    @property
    def inertia_y_m4(self) -> float:
        return self.section_short_m * self.section_long_m**3 / 12.0

    @property
    def inertia_x_m4(self) -> float:
        return self.section_long_m * self.section_short_m**3 / 12.0


@dataclass(frozen=True)
class PlantModel:
    """The gain matrix a controller inverts, with where it came from."""

    geometry: BeamGeometry = field(default_factory=BeamGeometry)
    units: Units = "si"
    axes: Axes = "lab"
    matrix_deg: tuple[tuple[float, float], tuple[float, float]] | None = None
    """Only for ``units="identified"``: G in °/unit duty, rows (yaw, pitch)."""

    def __post_init__(self) -> None:
        if self.units not in UNITS:
            raise ValueError(
                f"unknown plant units {self.units!r}; choose one of {', '.join(UNITS)}"
            )
        if self.axes not in AXES:
            raise ValueError(f"unknown plant axes {self.axes!r}; choose one of {', '.join(AXES)}")
        if (self.units == "identified") != (self.matrix_deg is not None):
            raise ValueError("a gain matrix is given exactly when units are 'identified'")

    def gain_matrix(self) -> NDArray[np.float64]:
        """G in degrees per unit duty, rows (yaw, pitch), columns (u1, u2)."""
        if self.matrix_deg is not None:
            matrix = np.array(self.matrix_deg, dtype=float)
        else:
            matrix = np.degrees(
                eq2_matrix_rad(self.geometry, lab_millimetres=self.units == "lab-mm")
            )
            if self.axes == "paper":
                # Eq. 2 prints rows (pitch, yaw); our outputs are (yaw, pitch). On the real
                # limb ("lab") the [1, 1] row is yaw, so eq. 2's row order already fits.
                matrix = matrix[::-1].copy()
        if matrix.shape != (2, 2) or not np.all(np.isfinite(matrix)):
            raise ValueError("the plant gain matrix must be a finite 2×2 matrix")
        with np.errstate(all="ignore"):
            condition = np.linalg.cond(matrix)
        if not np.isfinite(condition) or condition > 1e12:
            raise ValueError("the plant gain matrix is singular; the controllers cannot invert it")
        return matrix

    def describe(self) -> dict[str, Any]:
        """Everything that defines G, for the recording."""
        out: dict[str, Any] = {
            "units": self.units,
            "axes": self.axes,
            "rows": ["yaw", "pitch"],
            "columns": ["u1", "u2"],
            "matrix_deg_per_unit": self.gain_matrix().tolist(),
        }
        if self.units != "identified":
            out["geometry"] = asdict(self.geometry)
        return out


def eq2_matrix_rad(geometry: BeamGeometry, *, lab_millimetres: bool = False) -> NDArray[np.float64]:
    """Eq. 2 exactly as printed: rows (pitch, yaw), radians per unit duty.

    ``lab_millimetres`` enters the moment arms in millimetres while everything else stays
    SI, as the lab's analysis scripts do.
    """
    arm_scale = 1e3 if lab_millimetres else 1.0
    g = geometry
    phi = g.diagonal_angle_rad
    stiff = (
        g.length_m * g.arm_x_m * arm_scale * math.cos(phi) / (g.youngs_modulus_pa * g.inertia_y_m4)
    )
    soft = (
        g.length_m * g.arm_y_m * arm_scale * math.sin(phi) / (g.youngs_modulus_pa * g.inertia_x_m4)
    )
    return np.array([[stiff, stiff], [soft, -soft]])

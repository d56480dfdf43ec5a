"""Open loop: u = N(G⁻¹·r). No feedback at all; the baseline every closed loop must beat."""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers.base import Command, ControllerSettings, Vector
from controllers.saturation import preserve_direction


class OpenLoop:
    name = "open-loop"

    def __init__(self, settings: ControllerSettings) -> None:
        self.settings = settings
        self.inverse = np.linalg.inv(settings.plant.gain_matrix())

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        unsaturated = self.inverse @ reference
        return Command(unsaturated, preserve_direction(unsaturated, self.settings.input_limit))

    def update(self, applied: Vector) -> None:
        """Stateless: nothing to advance."""

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "law": "u = N(G^-1 * r)",
            "anti_windup": "none",
            "saturation": "preserve_direction",
            "inverse_gain": self.inverse.tolist(),
            "plant": self.settings.plant.describe(),
            "input_limit": self.settings.input_limit,
            "rate_hz": self.settings.rate_hz,
        }

"""An example controller plug-in for daq: u = N(G⁻¹·(r + K_P·(r − y))).

The reference goes straight through the inverse plant (as ``open-loop`` does) and the
error adds a proportional correction on top. No integrator, so nothing to wind up.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers import Command, ControllerSettings, preserve_direction
from controllers.base import Vector


class FeedforwardP:
    """Feed-forward through G⁻¹ plus proportional feedback; direction-preserving N(u)."""

    settings_used = ("kp", "plant", "input_limit")
    """The shared settings this law reads; ``daq controllers`` lists them with defaults."""

    name = "feedforward-p"

    def __init__(self, settings: ControllerSettings) -> None:
        self.settings = settings
        self.inverse = np.linalg.inv(settings.plant.gain_matrix())

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        target = reference + self.settings.kp * (reference - measurement)
        unsaturated = self.inverse @ target
        return Command(unsaturated, preserve_direction(unsaturated, self.settings.input_limit))

    def update(self, applied: Vector) -> None:
        """Stateless: nothing to advance."""

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "law": "u = N(G^-1 * (r + kp*(r - y)))",
            "kp": self.settings.kp,
            "anti_windup": "none",
            "saturation": "preserve_direction",
            "inverse_gain": self.inverse.tolist(),
            "plant": self.settings.plant.describe(),
            "input_limit": self.settings.input_limit,
        }

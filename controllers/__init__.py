"""Control laws for a two-input, two-output SMA limb.

This package knows nothing of drivers, files or clocks: a controller maps (reference,
measurement) to a command and is told what was applied. Pick one by name::

    from controllers import ControllerSettings, make_controller
    ctrl = make_controller("svd-hanus", ControllerSettings(kp=2.0, ki=1.5, rate_hz=100))
"""

from __future__ import annotations

from collections.abc import Callable

from controllers.base import (
    DISCRETISATIONS,
    PI_FORMS,
    Command,
    Controller,
    ControllerSettings,
    Discretisation,
    PIForm,
)
from controllers.linear import DiscretePI, diagonal_pi, svd_pi
from controllers.open_loop import OpenLoop
from controllers.plant import AXES, UNITS, BeamGeometry, PlantModel
from controllers.saturation import clip, preserve_direction

Factory = Callable[[ControllerSettings], Controller]

CONTROLLERS: dict[str, Factory] = {
    "svd-hanus": lambda s: svd_pi(s, anti_windup=True),
    "svd-pi": lambda s: svd_pi(s, anti_windup=False),
    "diag-pi": diagonal_pi,
    "open-loop": OpenLoop,
}
"""Every controller by the name the CLI and the recordings use."""


class UnknownControllerError(KeyError):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"unknown controller {self.name!r}; choose one of: {', '.join(CONTROLLERS)}"


def make_controller(name: str, settings: ControllerSettings | None = None) -> Controller:
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise UnknownControllerError(name) from None
    return factory(settings or ControllerSettings())


__all__ = [
    "AXES",
    "CONTROLLERS",
    "DISCRETISATIONS",
    "PI_FORMS",
    "UNITS",
    "BeamGeometry",
    "Command",
    "Controller",
    "ControllerSettings",
    "DiscretePI",
    "Discretisation",
    "OpenLoop",
    "PIForm",
    "PlantModel",
    "UnknownControllerError",
    "clip",
    "make_controller",
    "preserve_direction",
]

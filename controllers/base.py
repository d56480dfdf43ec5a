"""What every controller offers the timing loop, and the settings they share.

A controller is pure computation: it never touches a clock, a file or a driver. Each tick
the loop calls :meth:`Controller.compute` with the reference and the measurement, applies
its own safety limits to the proposed command, sends it, and then reports what was
actually applied through :meth:`Controller.update` — which is what anti-windup needs.

A :class:`ControllerFactory` builds one from the shared :class:`ControllerSettings`; it is
what the registry holds for the built-ins and what a plug-in's entry point names.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from controllers.plant import PlantModel

Vector = NDArray[np.float64]
PIForm = Literal["standard", "parallel"]
Discretisation = Literal["tustin", "zoh", "euler", "backward_diff"]

PI_FORMS: tuple[str, ...] = ("standard", "parallel")
DISCRETISATIONS: tuple[str, ...] = ("tustin", "zoh", "euler", "backward_diff")


@dataclass(frozen=True)
class Command:
    """One tick's output: what the linear law asked for and what the controller proposes."""

    unsaturated: Vector
    """u_c, the controller's linear output before any limit."""
    proposed: Vector
    """The command after the controller's own saturation (N(u) or a per-input clip)."""


class Controller(Protocol):
    """The seam between the timing loop and a control law."""

    name: str

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        """The command for this tick. Does not advance the controller's state."""
        ...

    def update(self, applied: Vector) -> None:
        """Advance one sample, given the command that actually reached the actuators."""
        ...

    def reset(self) -> None:
        """Return to the initial state."""
        ...

    def describe(self) -> dict[str, Any]:
        """Every setting that defines this controller, for the recording."""
        ...


@dataclass(frozen=True)
class ControllerSettings:
    """Settings shared by the controllers; each law uses the ones that apply to it."""

    kp: float = 2.0
    ki: float = 1.5
    pi_form: PIForm = "standard"
    """``standard``: l(s) = K_P(1 + K_I/s), the paper's; ``parallel``: K_P + K_I/s, the lab's."""
    rate_hz: float = 100.0
    """The loop rate the continuous design is discretised at."""
    discretisation: Discretisation = "tustin"
    """python-control's ``c2d`` method."""
    plant: PlantModel = field(default_factory=PlantModel)
    input_limit: float = 1.0
    """Largest PWM duty magnitude."""
    pairing: tuple[int, int] = (0, 1)
    """diag-pi only: the input that drives yaw and the one that drives pitch."""

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "rate_hz", "input_limit"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite non-negative number, got {value}")
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        if self.input_limit <= 0:
            raise ValueError(f"input_limit must be positive, got {self.input_limit}")
        if self.pi_form not in PI_FORMS:
            raise ValueError(
                f"unknown PI form {self.pi_form!r}; choose one of {', '.join(PI_FORMS)}"
            )
        if self.discretisation not in DISCRETISATIONS:
            raise ValueError(
                f"unknown discretisation {self.discretisation!r}; "
                f"choose one of {', '.join(DISCRETISATIONS)}"
            )
        if sorted(self.pairing) != [0, 1]:
            raise ValueError(f"pairing must be (0, 1) or (1, 0), got {self.pairing}")

    @property
    def integral_gain(self) -> float:
        """The gain on ∫e: K_P·K_I in the standard form, K_I in the parallel one."""
        return self.kp * self.ki if self.pi_form == "standard" else self.ki

    def describe(self) -> dict[str, Any]:
        return {
            "kp": self.kp,
            "ki": self.ki,
            "pi_form": self.pi_form,
            "pi_law": "kp*(1 + ki/s)" if self.pi_form == "standard" else "kp + ki/s",
            "rate_hz": self.rate_hz,
            "discretisation": self.discretisation,
            "input_limit": self.input_limit,
            "plant": self.plant.describe(),
        }


SETTING_NAMES: tuple[str, ...] = tuple(f.name for f in fields(ControllerSettings))
"""Every shared setting a controller may read, in the order ``daq controllers`` lists them."""


class ControllerFactory(Protocol):
    """What builds a controller: a :class:`Controller` class whose ``__init__`` takes the
    settings, or any callable that does, saying which of the settings it reads.

    This is the whole interface of a plug-in (see docs/plugins.md)::

        class MyController:
            settings_used = ("kp", "rate_hz", "input_limit")

            def __init__(self, settings: ControllerSettings) -> None: ...
            # and Controller's compute, update, reset, describe and name
    """

    settings_used: tuple[str, ...]
    """Names from :data:`SETTING_NAMES`: what ``daq controllers`` lists, with defaults."""

    def __call__(self, settings: ControllerSettings) -> Controller: ...

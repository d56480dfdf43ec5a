"""The PI family: one discrete state-space law behind svd-hanus, svd-pi and diag-pi.

All three are K(s) = l(s)·M with a PI l(s) and a static 2×2 matrix M:

* svd-hanus / svd-pi: M = V·Σ⁻¹·Uᵀ from the SVD G = U·Σ·Vᵀ, so G·K = l(s)·I;
* diag-pi: M pairs each output with one input and inverts only that entry of G.

In state space (continuous): v̇ = A·v + B·e, u_c = C·v + D·e with A = 0, B = k_i·M, C = I,
D = K_P·M. python-control discretises it at the loop rate. Hanus conditioning feeds back
the command actually applied, u_a:

    v[k+1] = A_d·v + B_d·e + H·(u_a − u_c),   H = B_d·D_d⁻¹,

which makes the state what it would have been had the controller asked for u_a itself,
so the integrators cannot wind up however long the actuators stay saturated.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import control
import numpy as np

from controllers.base import Command, ControllerSettings, Vector
from controllers.saturation import clip, preserve_direction

Saturation = Callable[[Vector, float], Vector]


class DiscretePI:
    """u = l(s)·M·e, discretised, with optional Hanus anti-windup."""

    def __init__(
        self,
        name: str,
        settings: ControllerSettings,
        mixing: Vector,
        *,
        anti_windup: bool,
        saturation: Saturation,
        extra: dict[str, Any] | None = None,
    ) -> None:
        self.name = name
        self.settings = settings
        self.mixing = np.array(mixing, dtype=float)
        self.anti_windup = anti_windup
        self._saturation = saturation
        self._extra = extra or {}
        n = 2
        continuous = control.ss(
            np.zeros((n, n)),
            settings.integral_gain * self.mixing,
            np.eye(n),
            settings.kp * self.mixing,
        )
        self.continuous = continuous
        discrete = control.c2d(continuous, 1.0 / settings.rate_hz, method=settings.discretisation)
        self.a = np.asarray(discrete.A, dtype=float)
        self.b = np.asarray(discrete.B, dtype=float)
        self.c = np.asarray(discrete.C, dtype=float)
        self.d = np.asarray(discrete.D, dtype=float)
        if anti_windup:
            if settings.kp <= 0 or not np.isfinite(np.linalg.cond(self.d)):
                raise ValueError("Hanus conditioning needs an invertible D: K_P must be positive")
            self.h: Vector | None = self.b @ np.linalg.inv(self.d)
        else:
            self.h = None
        self.state = np.zeros(n)
        self._error: Vector | None = None
        self._unsaturated: Vector | None = None

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        error = reference - measurement
        unsaturated = self.c @ self.state + self.d @ error
        self._error = error
        self._unsaturated = unsaturated
        return Command(unsaturated, self._saturation(unsaturated, self.settings.input_limit))

    def update(self, applied: Vector) -> None:
        if self._error is None or self._unsaturated is None:
            raise RuntimeError("update() needs a compute() before it")
        state = self.a @ self.state + self.b @ self._error
        if self.h is not None:
            state += self.h @ (applied - self._unsaturated)
        self.state = state
        self._error = self._unsaturated = None

    def reset(self) -> None:
        self.state = np.zeros(2)
        self._error = self._unsaturated = None

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "law": "u = l(s) * M * e",
            "anti_windup": "hanus" if self.anti_windup else "none",
            "saturation": self._saturation.__name__,
            "mixing_matrix": self.mixing.tolist(),
            "discrete": {
                "A": self.a.tolist(),
                "B": self.b.tolist(),
                "C": self.c.tolist(),
                "D": self.d.tolist(),
                "H": None if self.h is None else self.h.tolist(),
            },
            **self._extra,
            **self.settings.describe(),
        }


def svd_decoupler(gain: Vector) -> tuple[Vector, dict[str, Any]]:
    """M = V·Σ⁻¹·Uᵀ from G = U·Σ·Vᵀ (equal to G⁻¹ for a square G), with the factors."""
    u, sigma, vt = np.linalg.svd(gain)
    mixing = vt.T @ np.diag(1.0 / sigma) @ u.T
    return mixing, {"svd": {"U": u.tolist(), "sigma": sigma.tolist(), "V": vt.T.tolist()}}


def svd_pi(settings: ControllerSettings, *, anti_windup: bool) -> DiscretePI:
    mixing, factors = svd_decoupler(settings.plant.gain_matrix())
    return DiscretePI(
        "svd-hanus" if anti_windup else "svd-pi",
        settings,
        mixing,
        anti_windup=anti_windup,
        saturation=preserve_direction,
        extra=factors,
    )


def diagonal_pi(settings: ControllerSettings) -> DiscretePI:
    """One PI per output, each driving the one input it is paired with; no decoupling."""
    gain = settings.plant.gain_matrix()
    mixing = np.zeros((2, 2))
    for output, column in enumerate(settings.pairing):
        if gain[output, column] == 0:
            axis = ("yaw", "pitch")[output]
            raise ValueError(
                f"diag-pi pairs {axis} with u{column + 1}, which does not move it (G = 0)"
            )
        # Normalising by that one entry of G gives each loop the gain l(s) on its own axis.
        mixing[column, output] = 1.0 / gain[output, column]
    return DiscretePI(
        "diag-pi",
        settings,
        mixing,
        anti_windup=False,
        saturation=clip,
        extra={
            "pairing": {
                "yaw": f"u{settings.pairing[0] + 1}",
                "pitch": f"u{settings.pairing[1] + 1}",
            }
        },
    )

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

Speed: the discretisation is done here, in closed form, exactly as python-control's ``c2d``
(scipy's ``cont2discrete``) does it: bit for bit the same matrices, without importing
python-control (and with it matplotlib) on the way to a trial. Per tick, the loop runs the
same three 2×2 matrix–vector products as the textbook form, because A_d and C_d are
exactly the identity and multiplying by them changes no bit; the rest is plain floats.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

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
        self.continuous_abcd: tuple[Vector, Vector, Vector, Vector] = (
            np.zeros((n, n)),
            settings.integral_gain * self.mixing,
            np.eye(n),
            settings.kp * self.mixing,
        )
        self.a, self.b, self.c, self.d = discretise(
            *self.continuous_abcd, 1.0 / settings.rate_hz, settings.discretisation
        )
        if anti_windup:
            if settings.kp <= 0 or not np.isfinite(np.linalg.cond(self.d)):
                raise ValueError("Hanus conditioning needs an invertible D: K_P must be positive")
            self.h: Vector | None = self.b @ np.linalg.inv(self.d)
        else:
            self.h = None
        # A_d = I and C_d = I (A = 0), so A_d·v = C_d·v = v exactly; checked, not assumed.
        self._identity = bool(
            np.array_equal(self.a, np.eye(n)) and np.array_equal(self.c, np.eye(n))
        )
        # D·e and B·e in one product: the rows of a matrix-vector product do not depend on
        # each other, so stacking them changes no bit (tests compare with the plain form).
        self._db = np.vstack((self.d, self.b))
        self._state = (0.0, 0.0)
        self._next: tuple[float, float] | None = None
        self._unsaturated: Vector | None = None

    @property
    def continuous(self) -> Any:
        """The continuous design as a python-control state-space system (imports it)."""
        import control

        return control.ss(*self.continuous_abcd)

    @property
    def state(self) -> Vector:
        """The controller's state v (a copy)."""
        return np.array(self._state)

    def compute(self, reference: Vector, measurement: Vector) -> Command:
        error = reference - measurement
        s0, s1 = self._state
        if self._identity:
            de0, de1, be0, be1 = (self._db @ error).tolist()
            u0, u1 = s0 + de0, s1 + de1
            self._next = (s0 + be0, s1 + be1)
        else:
            state = np.array(self._state)
            u0, u1 = (self.c @ state + self.d @ error).tolist()
            n0, n1 = (self.a @ state + self.b @ error).tolist()
            self._next = (n0, n1)
        unsaturated = np.array((u0, u1))
        self._unsaturated = unsaturated
        return Command(unsaturated, self._saturation(unsaturated, self.settings.input_limit))

    def update(self, applied: Vector) -> None:
        following, unsaturated = self._next, self._unsaturated
        if following is None or unsaturated is None:
            raise RuntimeError("update() needs a compute() before it")
        n0, n1 = following
        # Applied exactly as asked (the same array, untouched): u_a − u_c = 0 adds nothing.
        if self.h is not None and applied is not unsaturated:
            h0, h1 = (self.h @ (applied - unsaturated)).tolist()
            n0 += h0
            n1 += h1
        self._state = (n0, n1)
        self._next = self._unsaturated = None

    def reset(self) -> None:
        self._state = (0.0, 0.0)
        self._next = self._unsaturated = None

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


GBT_ALPHA = {"tustin": 0.5, "euler": 0.0, "backward_diff": 1.0}
"""The generalised bilinear transforms and their alpha, as scipy names them."""


def discretise(
    a: Vector, b: Vector, c: Vector, d: Vector, dt: float, method: str
) -> tuple[Vector, Vector, Vector, Vector]:
    """(A_d, B_d, C_d, D_d) as ``control.c2d(ss(a, b, c, d), dt, method)`` gives them.

    The same operations as scipy's ``cont2discrete``; for the PI family (A = 0) the linear
    solves are with the identity, which are exact, so they are skipped. ``zoh`` uses the
    same matrix exponential scipy does.
    """
    n = a.shape[0]
    if method in GBT_ALPHA:
        alpha = GBT_ALPHA[method]
        if np.any(a):
            from scipy import linalg

            ima = np.eye(n) - alpha * dt * a
            ad = linalg.solve(ima, np.eye(n) + (1.0 - alpha) * dt * a)
            bd = linalg.solve(ima, dt * b)
            cd = linalg.solve(ima.transpose(), c.transpose()).transpose()
        else:
            ad, bd, cd = np.eye(n), dt * b, c.copy()
        return ad, bd, cd, d + alpha * np.dot(c, bd)
    if method == "zoh":
        from scipy import linalg

        m = b.shape[1]
        em = np.vstack((np.hstack((a, b)), np.zeros((m, n + m))))
        ms = linalg.expm(dt * em)[:n, :]
        return ms[:, :n], ms[:, n:], c.copy(), d.copy()
    raise ValueError(f"unknown discretisation {method!r}")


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

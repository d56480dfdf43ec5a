"""Actuator saturation: the hard limit and the paper's direction-preserving N(u).

Both run on every tick, so they work on the two inputs as plain floats and return ``u``
itself when it is already within the limit; the values are those of the numpy forms
(``np.clip`` and ``u / max(1, max|u| / limit)``), NaN included.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


def clip(u: Vector, limit: float = 1.0) -> Vector:
    """Each input limited on its own to [-limit, limit]: what the PWM stage does."""
    if u.shape == (2,):
        u1, u2 = u.tolist()
        if -limit <= u1 <= limit and -limit <= u2 <= limit:
            return u
    return np.clip(u, -limit, limit)


def preserve_direction(u: Vector, limit: float = 1.0) -> Vector:
    """N(u) = u / max(1, ‖u‖∞ / limit): scales the whole vector so the largest input fits.

    Clipping each input alone turns the command; for an ill-conditioned plant that can
    push the limb the wrong way. Scaling keeps the direction the controller asked for.
    """
    if u.shape == (2,):
        u1, u2 = u.tolist()
        a1, a2 = abs(u1), abs(u2)
        if a1 <= limit and a2 <= limit:
            return u
        # max(|u|) as numpy takes it: NaN wins.
        peak: float = a1 + a2 if a1 != a1 or a2 != a2 else max(a1, a2)
        scaled: Vector = u * (limit / peak)
        return scaled
    peak = float(np.max(np.abs(u)))
    if peak <= limit:
        return u
    return u * (limit / peak)

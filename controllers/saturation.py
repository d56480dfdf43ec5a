"""Actuator saturation: the hard limit and the paper's direction-preserving N(u)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Vector = NDArray[np.float64]


def clip(u: Vector, limit: float = 1.0) -> Vector:
    """Each input limited on its own to [-limit, limit]: what the PWM stage does."""
    return np.clip(u, -limit, limit)


def preserve_direction(u: Vector, limit: float = 1.0) -> Vector:
    """N(u) = u / max(1, ‖u‖∞ / limit): scales the whole vector so the largest input fits.

    Clipping each input alone turns the command; for an ill-conditioned plant that can
    push the limb the wrong way. Scaling keeps the direction the controller asked for.
    """
    peak = float(np.max(np.abs(u)))
    if peak <= limit:
        return u
    return u * (limit / peak)

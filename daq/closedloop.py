"""The simulated limb in closed loop: how strong the loop is with each controller model.

The simulator (:mod:`daq.sim`) knows nothing of controllers; this module brings the two
together for ``daq model show`` and the closed-loop calibration.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controllers import PlantModel
from daq.sim.model import identified_gain_matrix
from daq.sim.params import LimbParams


def loop_gains(params: LimbParams) -> dict[str, Any]:
    """The identified matrix and, per controller model, the singular values of G_sim·G_model⁻¹:
    how much stronger (or weaker) the loop is than the controller's design assumes."""
    identified = identified_gain_matrix(params)
    g_sim = np.array(identified)
    out: dict[str, Any] = {}
    for units in ("si", "lab-mm", "identified"):
        model = PlantModel(
            units=units,
            matrix_deg=identified if units == "identified" else None,
        )
        ratio = g_sim @ np.linalg.inv(model.gain_matrix())
        sv = np.linalg.svd(ratio, compute_uv=False)
        out[units] = {
            "matrix_deg": model.gain_matrix().round(4).tolist(),
            "singular_values": [float(sv.min()), float(sv.max())],
        }
    return {
        "identified_matrix_deg": [list(row) for row in identified],
        "identified_note": "bend after 20 s of +-0.2 duty on one pair",
        "loop_gain": out,
    }

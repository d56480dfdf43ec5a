"""The LMI printed in the paper's Section IV, solved as printed, to show what it tests.

    [[AᵀQ + QA,  QB − CᵀW], [BᵀQ − WC,  δI − 2W − WD − DᵀW]] ⪯ 0,   Q ≻ 0,   δ > 0

By the positive-real (KYP) lemma this holds exactly when, at every frequency,

    W·(I + H(jω)) + (I + H(jω))*·W ⪰ δ·I,      H = C(sI − A)⁻¹B + D,

the multivariable circle criterion for a sector-[0, 1] nonlinearity in negative feedback
around H, with W as a constant multiplier. There is no β in it, and every positive multiple
of a solution (Q, W, δ) is another solution: the LMI certifies stability or does not, and the
W a solver returns is one point of a cone, fixed only by whatever normalisation it chose.
Plugging that W into ‖W·M·W⁻¹‖∞ therefore gives a number that depends on the solver.

This module is for showing that (docs/stability.md and the tests); ``daq stability``
computes β with :mod:`controllers.stability`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.stability_lmi import (
    Matrix,
    Realisation,
    StabilityAnalysisError,
    default_solver,
    load_cvxpy,
)


@dataclass(frozen=True)
class PrintedLMISolution:
    """One solution of the printed LMI, normalised to trace(W) = 1 with δ as large as it goes."""

    feasible: bool
    """δ > 0 found: stable by the circle criterion with this multiplier."""
    q: Matrix
    w: Matrix
    delta: float

    def scaled(self, factor: float) -> PrintedLMISolution:
        """(c·Q, c·W, c·δ): the LMI is homogeneous, so this is a solution whenever self is."""
        return PrintedLMISolution(
            self.feasible, factor * self.q, factor * self.w, factor * self.delta
        )


def printed_lmi_matrix(h: Realisation, q: Matrix, w: Matrix, delta: float) -> Matrix:
    """The printed LMI's matrix at (Q, W, δ); the LMI holds when it is ⪯ 0."""
    size = h.d.shape[0]
    return np.block(
        [
            [h.a.T @ q + q @ h.a, q @ h.b - h.c.T @ w],
            [h.b.T @ q - w @ h.c, delta * np.eye(size) - 2 * w - w @ h.d - h.d.T @ w],
        ]
    )


def solve_printed_lmi(
    h: Realisation, *, fixed_w: Matrix | None = None, solver: str | None = None
) -> PrintedLMISolution:
    """Solve the printed LMI for the loop H (continuous), W full symmetric as the paper has it.

    The paper gives no normalisation; we fix trace(W) = 1 and maximise δ, one choice of many.
    ``fixed_w`` pins W (scaled to trace 1) and leaves Q and δ free.
    """
    if h.discrete:
        raise StabilityAnalysisError("the printed LMI is the continuous-time KYP form")
    cp = load_cvxpy()
    n, size = h.states, h.d.shape[0]
    q = cp.Variable((n, n), symmetric=True)
    w = cp.Variable((size, size), symmetric=True)
    delta = cp.Variable()
    matrix = cp.bmat(
        [
            [h.a.T @ q + q @ h.a, q @ h.b - h.c.T @ w],
            [h.b.T @ q - w @ h.c, delta * np.eye(size) - 2 * w - w @ h.d - h.d.T @ w],
        ]
    )
    constraints: list[Any] = [0.5 * (matrix + matrix.T) << 0, q >> 0, cp.trace(w) == 1]
    if fixed_w is not None:
        constraints.append(w == fixed_w / np.trace(fixed_w))
    problem = cp.Problem(cp.Maximize(delta), constraints)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Solution may be inaccurate")
        problem.solve(solver=solver or default_solver())
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise StabilityAnalysisError(f"the printed LMI: the solver returned {problem.status}")
    found = float(delta.value)
    return PrintedLMISolution(
        found > 1e-9, np.asarray(q.value, dtype=float), np.asarray(w.value, dtype=float), found
    )


def circle_margin(h: Realisation, w: Matrix, omega: Matrix) -> float:
    """min over the grid of λ_min(W·(I + H) + (I + H)*·W): the frequency-domain reading."""
    response = h.frequency_response(omega)
    shifted = np.eye(h.d.shape[0]) + response
    hermitian = w @ shifted + np.conj(np.swapaxes(shifted, 1, 2)) @ w
    return float(np.linalg.eigvalsh(hermitian)[:, 0].min())


def negated(m: Realisation) -> Realisation:
    """−M: the paper's negative-feedback convention for the loop the saturation closes."""
    return Realisation(m.a, m.b, -m.c, -m.d, m.dt)

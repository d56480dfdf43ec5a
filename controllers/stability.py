"""Robust stability of svd-hanus under saturation and unmodelled dynamics (paper, Section IV).

The loop is pulled apart as Campo and Morari do: everything linear goes into M(s), and
the uncertain pieces into a block-diagonal Δ = diag(Δ_sat, Δ_dyn) with ‖Δ‖ ≤ 1.

* **Saturation.** N(u) = u / max(1, ‖u‖∞) is u times a scalar in (0, 1]: a sector-[0, 1]
  cone. Centred at ½ it is u_a = ½(u_c + Δ_sat·u_c) with Δ_sat = (2α − 1)·I, a scalar times
  the identity, so the scaling W for it may be any full 2×2 matrix.
* **Unmodelled dynamics** (optional). A multiplicative input uncertainty driven by the
  applied input, u_plant = u_a + Δ_dyn·w(s)·u_a, with Δ_dyn diagonal (one per coil pair), so
  its scaling is diagonal.

The controller is the very one the loop runs (:func:`controllers.linear.svd_pi` with
Hanus conditioning), and the plant is the static gain G it inverts. Because G·K = l(s)·I and
Hanus feeds back u_a, G cancels out of M: β does not depend on the plant model at all.
The condition is then: M stable and β = inf_W ‖W·M·W⁻¹‖∞ < 1 (see docs/stability.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from controllers.base import ControllerSettings
from controllers.linear import discretise, svd_pi
from controllers.stability_lmi import (
    Matrix,
    Realisation,
    ScalingBlock,
    StabilityAnalysisError,
    passes,
    peak_gain,
    scaled_hinf_norm,
)

INPUTS = 2
SATURATION_BLOCK = ScalingBlock(INPUTS, "full")
DYNAMICS_BLOCK = ScalingBlock(INPUTS, "diagonal")

Timing = Literal["continuous", "discrete", "discrete+delay"]
TIMINGS: tuple[str, ...] = ("continuous", "discrete", "discrete+delay")
"""``continuous``: the paper's analysis. ``discrete``: the controller as c2d made it, at the
loop rate, the measurement of tick k seeing tick k's command; ``discrete+delay``: seeing
the previous tick's command, as a sampled loop really does."""

PAPER_PRINTED: dict[str, Any] = {
    "source": "Patterson, Sabelhaus and Majidi 2022, Section IV, as printed",
    "ki": 1.5,
    "saturation_only": {"kp_limit": 2.0},
    "with_dynamics": {"r0": 0.1, "r_inf": 1.5, "tau": 0.1, "beta_at_kp_2": 4.7793, "kp_limit": 0.5},
}
"""The paper's numbers, shown beside ours and never used in a computation."""


@dataclass(frozen=True)
class UncertaintyWeight:
    """w(s) = (τs + r0)/((τ/r∞)s + 1): relative error r0 at steady state, r∞ at high
    frequency, 100 % near 1/τ rad/s."""

    r0: float
    r_inf: float
    tau: float

    def __post_init__(self) -> None:
        for name in ("r0", "r_inf", "tau"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"the weight's {name} must be a positive number, got {value:g}")

    @classmethod
    def paper(cls) -> UncertaintyWeight:
        w = PAPER_PRINTED["with_dynamics"]
        return cls(w["r0"], w["r_inf"], w["tau"])

    def realisation(self, dt: float | None = None) -> Realisation:
        """w(s)·I₂ in state space; at a sample time, by Tustin, which keeps its peak gain."""
        # python-control's ss(tf(...)) and c2d(..., "tustin"), the same operations without
        # importing it: den monic, then D = num0 and C = num1 − num0·den1 (scipy's tf2ss).
        den0 = self.tau / self.r_inf
        num0, num1, den1 = self.tau / den0, self.r0 / den0, 1.0 / den0
        a, b, c, d = -den1, 1.0, num1 - num0 * den1, num0
        if dt is not None:
            matrices = discretise(
                np.array([[a]]), np.array([[b]]), np.array([[c]]), np.array([[d]]), dt, "tustin"
            )
            a, b, c, d = (float(m.item()) for m in matrices)
        eye = np.eye(INPUTS)
        return Realisation(a * eye, b * eye, c * eye, d * eye, dt)

    def describe(self) -> dict[str, float]:
        return {"r0": self.r0, "r_inf": self.r_inf, "tau": self.tau}


@dataclass(frozen=True)
class Analysis:
    """The outcome of the Campo–Morari test for one set of controller settings."""

    settings: ControllerSettings
    weight: UncertaintyWeight | None
    timing: Timing
    m_stable: bool
    stable: bool
    """Proven robustly stable: M stable and β < 1 (strictly, with the LMI's margin)."""
    beta: float | None
    """inf_W ‖W·M·W⁻¹‖∞; None when M is not stable (the norm is then infinite)."""
    scaling: Matrix | None
    """The W found, blocks (saturation, dynamics); None when M is not stable."""
    weighted_ti: float | None
    """The classical check ‖w·T_I‖∞ of the unsaturated loop; None without a weight."""

    def describe(self) -> dict[str, Any]:
        return {
            "timing": self.timing,
            "beta": self.beta,
            "stable": self.stable,
            "m_stable": self.m_stable,
            "scaling": None if self.scaling is None else self.scaling.tolist(),
            "weighted_ti": self.weighted_ti,
        }


@dataclass(frozen=True)
class GainLimit:
    """The largest K_P that passes, searched upward from ``kp_min`` to ``kp_max``."""

    kp_limit: float | None
    """None when every K_P tried passes (no finite limit) or none does."""
    kp_min: float
    kp_max: float
    finding: Literal["limit", "passes-everywhere", "fails-everywhere"]
    beta_at_kp_max: float | None
    passes_again_at: float | None
    """A larger K_P on the search grid that passes again, if any: the pass set is then
    not an interval and ``kp_limit`` is its first boundary."""

    def describe(self) -> dict[str, Any]:
        return {
            "kp_limit": self.kp_limit,
            "finding": self.finding,
            "kp_min": self.kp_min,
            "kp_max": self.kp_max,
            "beta_at_kp_max": self.beta_at_kp_max,
            "passes_again_at": self.passes_again_at,
        }


def blocks(weight: UncertaintyWeight | None) -> tuple[ScalingBlock, ...]:
    """W's structure, following Δ's: full for Δ_sat, diagonal for Δ_dyn."""
    return (SATURATION_BLOCK,) if weight is None else (SATURATION_BLOCK, DYNAMICS_BLOCK)


def analyse(
    settings: ControllerSettings,
    weight: UncertaintyWeight | None = None,
    timing: Timing = "continuous",
    *,
    tolerance: float = 1e-5,
) -> Analysis:
    """β, the scaling and the classical check for svd-hanus with these settings."""
    m = closed_loop(settings, weight, timing)
    weighted_ti = None
    if weight is not None:
        weighted_ti = weighted_input_sensitivity_norm(settings, weight, timing, tolerance=tolerance)
    if not m.is_stable():
        return Analysis(settings, weight, timing, False, False, None, None, weighted_ti)
    norm = scaled_hinf_norm(m, blocks(weight), tolerance=tolerance)
    stable = passes(m, blocks(weight))
    return Analysis(settings, weight, timing, True, stable, norm.beta, norm.scaling, weighted_ti)


def weighted_input_sensitivity_norm(
    settings: ControllerSettings,
    weight: UncertaintyWeight,
    timing: Timing = "continuous",
    *,
    tolerance: float = 1e-5,
) -> float | None:
    """‖w·T_I‖∞ of the loop without saturation: the classical robust-stability check
    (< 1 passes). T_I = K·G(I + K·G)⁻¹ is l/(1 + l)·I here, so no scaling can lower it."""
    m = _interconnection(settings, weight, timing, saturation="linear")
    if not m.is_stable():
        return None
    return scaled_hinf_norm(m, (DYNAMICS_BLOCK,), tolerance=tolerance).beta


def passes_at(
    settings: ControllerSettings,
    weight: UncertaintyWeight | None = None,
    timing: Timing = "continuous",
) -> bool:
    """Whether these settings pass (M stable and β < 1): one SDP, no bisection."""
    return passes(closed_loop(settings, weight, timing), blocks(weight))


def kp_limit(
    settings: ControllerSettings,
    weight: UncertaintyWeight | None = None,
    timing: Timing = "continuous",
    *,
    kp_min: float = 0.01,
    kp_max: float = 100.0,
    relative_tolerance: float = 1e-5,
) -> GainLimit:
    """The largest K_P (other settings fixed) for which the test passes.

    Brackets on a doubling grid from ``kp_min``: the first grid gain that fails, after one
    that passes, brackets the boundary, which bisection then narrows. The grid goes on to
    ``kp_max`` so that a pass set with a gap is reported rather than hidden.
    """
    if not 0 < kp_min < kp_max:
        raise ValueError(f"the K_P search needs 0 < kp_min < kp_max, got {kp_min:g}, {kp_max:g}")

    def ok(kp: float) -> bool:
        return passes_at(replace(settings, kp=kp), weight, timing)

    grid = np.geomspace(kp_min, kp_max, int(np.ceil(np.log2(kp_max / kp_min))) + 1)
    verdicts = [ok(float(kp)) for kp in grid]
    if not verdicts[0]:
        return GainLimit(None, kp_min, kp_max, "fails-everywhere", None, None)
    if all(verdicts):
        beta = analyse(replace(settings, kp=kp_max), weight, timing).beta
        return GainLimit(None, kp_min, kp_max, "passes-everywhere", beta, None)
    first_fail = verdicts.index(False)
    low, high = float(grid[first_fail - 1]), float(grid[first_fail])
    later = zip(grid[first_fail:], verdicts[first_fail:], strict=True)
    again = next((float(kp) for kp, passed in later if passed), None)
    while high - low > relative_tolerance * high:
        middle = 0.5 * (low + high)
        if ok(middle):
            low = middle
        else:
            high = middle
    return GainLimit(low, kp_min, kp_max, "limit", None, again)


def closed_loop(
    settings: ControllerSettings,
    weight: UncertaintyWeight | None = None,
    timing: Timing = "continuous",
) -> Realisation:
    """M: from Δ's outputs (w_sat, w_dyn) to its inputs (z_sat = u_c, z_dyn = w·u_a)."""
    return _interconnection(settings, weight, timing, saturation="centred")


def saturation_loop(settings: ControllerSettings, timing: Timing = "continuous") -> Realisation:
    """M0, the linear map the saturation closes: u_c = M0·u_a, u_a = N(u_c), with no
    centring (M = M0·(2 − M0)⁻¹ is the centred one). The paper's LMI acts on −M0."""
    return _interconnection(settings, None, timing, saturation="raw")


def _interconnection(
    settings: ControllerSettings,
    weight: UncertaintyWeight | None,
    timing: Timing,
    *,
    saturation: Literal["centred", "raw", "linear"],
) -> Realisation:
    """Assemble the loop from its signal equations (reference set to zero).

    Signals σ = (e, u_c, u_a), states x = (v, x_w, x_d), Δ outputs q = (w_sat, w_dyn):

        e   = −G·(u_a + w_dyn)          or −G·x_d with the one-sample delay
        u_c = C·v + D·e
        u_a = ½·(u_c + w_sat)           (centred; raw: u_a = w_sat; linear: u_a = u_c)
        v'  = A·v + B·e + H·(u_a − u_c),   x_w' = A_w·x_w + B_w·u_a,   x_d' = u_a + w_dyn
        z   = (u_c, C_w·x_w + D_w·u_a)

    σ = L·σ + R·(x, q) is solved for σ, and the rest is linear in (x, q).
    """
    if timing not in TIMINGS:
        raise ValueError(f"unknown timing {timing!r}; choose one of {', '.join(TIMINGS)}")
    if settings.kp <= 0:
        raise ValueError("Hanus conditioning inverts K_P: the analysis needs K_P > 0")
    dt = None if timing == "continuous" else 1.0 / settings.rate_hz
    a, b, c, d, h = _controller(settings, discrete=dt is not None)
    w = weight.realisation(dt) if weight is not None else None
    at = _Layout(
        a.shape[0], w.states if w else 0, timing == "discrete+delay", saturation, w is not None
    )
    e, u_c, u_a = _signals(at, settings.plant.gain_matrix(), c, d)
    rows = np.zeros((at.states, at.width))
    rows[at.v] = b @ e + h @ (u_a - u_c)
    rows[at.v, at.v] += a
    outputs: list[Matrix] = [] if saturation == "linear" else [u_c]
    if w is not None:
        rows[at.w] = w.b @ u_a
        rows[at.w, at.w] += w.a
        z_dyn = w.d @ u_a
        z_dyn[:, at.w] += w.c
        outputs.append(z_dyn)
    if at.delay:
        rows[at.held] = u_a
        if at.q_dyn is not None:
            rows[at.held, at.q_dyn] += np.eye(INPUTS)
    out = np.vstack(outputs)
    n = at.states
    return Realisation(rows[:, :n], rows[:, n:], out[:, :n], out[:, n:], dt)


@dataclass(frozen=True)
class _Layout:
    """Where each state and each Δ output sits in the columns (x, q) of the loop."""

    controller_states: int
    weight_states: int
    delay: bool
    saturation: Literal["centred", "raw", "linear"]
    dynamics: bool

    @property
    def states(self) -> int:
        return self.controller_states + self.weight_states + (INPUTS if self.delay else 0)

    @property
    def width(self) -> int:
        return self.states + INPUTS * (int(self.saturation != "linear") + int(self.dynamics))

    @property
    def v(self) -> slice:
        return slice(0, self.controller_states)

    @property
    def w(self) -> slice:
        return slice(self.controller_states, self.controller_states + self.weight_states)

    @property
    def held(self) -> slice:
        """The one-sample delay's states: last tick's plant input."""
        return slice(self.states - (INPUTS if self.delay else 0), self.states)

    @property
    def q_sat(self) -> slice | None:
        return slice(self.states, self.states + INPUTS) if self.saturation != "linear" else None

    @property
    def q_dyn(self) -> slice | None:
        return slice(self.width - INPUTS, self.width) if self.dynamics else None


def _signals(at: _Layout, gain: Matrix, c: Matrix, d: Matrix) -> tuple[Matrix, Matrix, Matrix]:
    """(e, u_c, u_a), each as coefficients on (x, q), from σ = L·σ + R·(x, q)."""
    e, u_c, u_a = slice(0, 2), slice(2, 4), slice(4, 6)
    coupling = np.zeros((6, 6))
    sources = np.zeros((6, at.width))
    if at.delay:
        sources[e, at.held] = -gain
    else:
        coupling[e, u_a] = -gain
        if at.q_dyn is not None:
            sources[e, at.q_dyn] = -gain
    sources[u_c, at.v] = c
    coupling[u_c, e] = d
    # The cone's centre feeds u_c through; its radius scales Δ_sat's output.
    centre, radius = {"centred": (0.5, 0.5), "raw": (0.0, 1.0), "linear": (1.0, 0.0)}[at.saturation]
    coupling[u_a, u_c] = centre * np.eye(INPUTS)
    if at.q_sat is not None:
        sources[u_a, at.q_sat] = radius * np.eye(INPUTS)
    try:
        signals = np.asarray(np.linalg.solve(np.eye(6) - coupling, sources), dtype=np.float64)
    except np.linalg.LinAlgError:
        raise StabilityAnalysisError("the loop is not well posed (algebraic loop)") from None
    return signals[e], signals[u_c], signals[u_a]


def _controller(
    settings: ControllerSettings, discrete: bool
) -> tuple[Matrix, Matrix, Matrix, Matrix, Matrix]:
    """(A, B, C, D, H) of svd-hanus, continuous or as the loop runs it, H = B·D⁻¹.

    With K_I = 0 the PI is a pure gain: its integrator states are never driven and are
    dropped, since an undriven integrator would make M look (falsely) unstable.
    """
    controller = svd_pi(settings, anti_windup=True)
    if discrete:
        a, b, c, d = controller.a, controller.b, controller.c, controller.d
    else:
        a, b, c, d = controller.continuous_abcd
    if settings.integral_gain == 0:
        empty = np.zeros((0, 0))
        return empty, np.zeros((0, INPUTS)), np.zeros((INPUTS, 0)), d, np.zeros((0, INPUTS))
    return a, b, c, d, b @ np.linalg.inv(d)


def saturation_only_closed_form(kp: float) -> float:
    """β for the continuous saturation-only case with K_I > 0, by hand (docs/stability.md):
    M = m(s)·I with m from (1 − K_P)/(1 + K_P) at DC to −K_P/(2 + K_P) at high frequency."""
    return max(abs(1 - kp) / (1 + kp), kp / (2 + kp))


__all__ = [
    "PAPER_PRINTED",
    "TIMINGS",
    "Analysis",
    "GainLimit",
    "StabilityAnalysisError",
    "Timing",
    "UncertaintyWeight",
    "analyse",
    "blocks",
    "closed_loop",
    "kp_limit",
    "passes_at",
    "peak_gain",
    "saturation_loop",
    "saturation_only_closed_form",
    "weighted_input_sensitivity_norm",
]

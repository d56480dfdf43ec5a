"""The scaled H∞ norm inf_W ‖W·M·W⁻¹‖∞ over constant, block-structured W, exactly.

For a stable M = (A, B, C, D) and a fixed β, the bounded-real (KYP) lemma turns
‖W·M·W⁻¹‖∞ < β into an LMI in P = Pᵀ ≻ 0 and X = WᵀW ≻ 0. Written in Schur-complement
form it is linear in (P, X) with M's matrices appearing only as factors, so one compiled
cvxpy problem serves every M of the same shape (DPP): only parameter values change.

* continuous:  [[−(AᵀP + PA), −PB, CᵀX], [−BᵀP, β²X, DᵀX], [XC, XD, X]] ≻ 0
* discrete:    [[P, 0, AᵀP, CᵀX], [0, β²X, BᵀP, DᵀX], [PA, PB, P, 0], [XC, XD, 0, X]] ≻ 0

The LMI is homogeneous in (P, X), so we normalise trace(X) = 1 and maximise the smallest
eigenvalue margin s (bounded, since X itself is a diagonal block of the LMI); the test
passes when s > 0. Leaving P out of the normalisation matters for sampled loops, whose
poles near z = 1 make P large: with P in the trace the margin would shrink to noise.
β itself comes from bisection between a frequency-sweep lower bound and an upper bound
the LMI certifies.

cvxpy is imported inside the functions: it is slow to import and only this module needs it.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

Matrix = NDArray[np.float64]
ScalingKind = Literal["full", "diagonal"]

SOLVERS: tuple[str, ...] = ("CLARABEL", "SCS")
"""Open-source SDP solvers, in order of preference."""

FEASIBILITY_MARGIN = 1e-9
"""Smallest eigenvalue margin counted as strictly feasible (trace-normalised LMI)."""

P_PENALTY = 1e-9
"""Weight of trace(P) in the objective: keeps the solver off huge, ill-scaled P at no cost
to the margin."""


class StabilityAnalysisError(RuntimeError):
    """The SDP solver failed, or the problem is not one this module can analyse."""


@dataclass(frozen=True)
class Realisation:
    """A state-space model; ``dt`` is None for continuous time, else the sample time in s."""

    a: Matrix
    b: Matrix
    c: Matrix
    d: Matrix
    dt: float | None = None

    @property
    def states(self) -> int:
        return int(self.a.shape[0])

    @property
    def discrete(self) -> bool:
        return self.dt is not None

    def poles(self) -> NDArray[np.complex128]:
        if not self.states:
            return np.zeros(0, dtype=np.complex128)
        return np.asarray(np.linalg.eigvals(self.a), dtype=np.complex128)

    def is_stable(self) -> bool:
        poles = self.poles()
        if self.discrete:
            return bool(np.all(np.abs(poles) < 1.0))
        return bool(np.all(poles.real < 0.0))

    def frequency_response(self, omega: NDArray[np.float64]) -> NDArray[np.complex128]:
        """M at each angular frequency (rad/s): an array of shape (len(omega), outputs, inputs)."""
        point = np.exp(1j * omega * self.dt) if self.dt is not None else 1j * omega
        response = np.broadcast_to(self.d.astype(complex), (len(omega), *self.d.shape)).copy()
        if self.states:
            pencil = point[:, None, None] * np.eye(self.states) - self.a
            response += self.c @ np.linalg.solve(
                pencil, np.broadcast_to(self.b, pencil.shape[:1] + self.b.shape)
            )
        return response

    def default_frequencies(self, points: int = 2000) -> NDArray[np.float64]:
        """A log grid spanning the poles by three decades either side, plus 0 (and Nyquist)."""
        magnitudes = np.abs(self.poles())
        if self.dt is not None:
            nyquist = np.pi / self.dt
            grid = np.concatenate([[0.0], np.logspace(-4, np.log10(nyquist), points), [nyquist]])
            return grid
        magnitudes = magnitudes[magnitudes > 0]
        low = float(magnitudes.min()) if magnitudes.size else 1.0
        high = float(magnitudes.max()) if magnitudes.size else 1.0
        grid = np.logspace(np.log10(low) - 3, np.log10(high) + 3, points)
        return np.concatenate([[0.0], grid, [1e3 * grid[-1]]])


@dataclass(frozen=True)
class ScalingBlock:
    """One block of W, matching one block of Δ: ``full`` for a scalar-times-identity Δ
    (any W commutes with it), ``diagonal`` for a diagonal Δ."""

    size: int
    kind: ScalingKind


@dataclass(frozen=True)
class ScaledNorm:
    """β = inf_W ‖W·M·W⁻¹‖∞ and the W that achieves it (to the bisection tolerance)."""

    beta: float
    """The smallest β the LMI certified: an upper bound within ``tolerance`` of the infimum."""
    lower: float
    """The largest β shown infeasible (or the frequency-sweep lower bound)."""
    scaling: Matrix
    """W with WᵀW = X from the certifying solution, normalised so its largest entry is 1."""
    solves: int


def peak_gain(m: Realisation, omega: NDArray[np.float64], scaling: Matrix | None = None) -> float:
    """max over the grid of σ̄(W·M(jω)·W⁻¹): a lower bound on ‖W·M·W⁻¹‖∞."""
    response = m.frequency_response(omega)
    if scaling is not None:
        response = scaling @ response @ np.linalg.inv(scaling)
    return float(np.linalg.svd(response, compute_uv=False)[:, 0].max())


def peak_spectral_radius(m: Realisation, omega: NDArray[np.float64]) -> float:
    """max over the grid of ρ(M(jω)): no scaling can push the norm below it."""
    return float(np.abs(np.linalg.eigvals(m.frequency_response(omega))).max())


def scaled_hinf_norm(
    m: Realisation,
    blocks: tuple[ScalingBlock, ...],
    *,
    tolerance: float = 1e-5,
    solver: str | None = None,
) -> ScaledNorm:
    """inf over structured constant W of ‖W·M·W⁻¹‖∞, by bisection on the bounded-real LMI.

    ``tolerance`` is relative: the result is within tolerance·β of the infimum.
    """
    _check_shape(m, blocks)
    if not m.is_stable():
        raise StabilityAnalysisError("M is not stable: its H∞ norm is infinite")
    lmi = _compiled(m.states, blocks, m.discrete, solver or default_solver())
    omega = m.default_frequencies()
    lower = peak_spectral_radius(m, omega)
    upper = 1.01 * peak_gain(m, omega) + 1e-9
    solves = 0
    best: Matrix | None = None
    while best is None:
        solves += 1
        margin, x = lmi.solve(m, upper)
        if margin > FEASIBILITY_MARGIN:
            best = x
        else:
            lower, upper = upper, 2.0 * upper
            if upper > 1e9:
                raise StabilityAnalysisError("no finite β found: is M well posed?")
    while upper - lower > tolerance * upper:
        middle = 0.5 * (lower + upper)
        solves += 1
        margin, x = lmi.solve(m, middle)
        if margin > FEASIBILITY_MARGIN:
            upper, best = middle, x
        else:
            lower = middle
    return ScaledNorm(upper, lower, _scaling_from_gram(best), solves)


def passes(
    m: Realisation,
    blocks: tuple[ScalingBlock, ...],
    beta: float = 1.0,
    *,
    solver: str | None = None,
) -> bool:
    """Whether some structured W gives ‖W·M·W⁻¹‖∞ < beta (one SDP; M must be stable)."""
    _check_shape(m, blocks)
    if not m.is_stable():
        return False
    lmi = _compiled(m.states, blocks, m.discrete, solver or default_solver())
    margin, _ = lmi.solve(m, beta)
    return margin > FEASIBILITY_MARGIN


def _check_shape(m: Realisation, blocks: tuple[ScalingBlock, ...]) -> None:
    size = sum(block.size for block in blocks)
    if m.d.shape != (size, size):
        raise StabilityAnalysisError(
            f"M is {m.d.shape[0]}×{m.d.shape[1]} but the Δ blocks total {size}×{size}"
        )


def load_cvxpy() -> Any:
    """cvxpy, imported on first use (it takes about a second); its partial type hints
    describe little of the modelling API, so it is handled as Any."""
    import cvxpy

    return cvxpy


def default_solver() -> str:
    cp = load_cvxpy()

    for name in SOLVERS:
        if name in cp.installed_solvers():
            return name
    raise StabilityAnalysisError(f"no SDP solver installed; install one of {', '.join(SOLVERS)}")


def _scaling_from_gram(gram: Matrix) -> Matrix:
    """The symmetric square root of X = WᵀW, keeping the block structure of X."""
    values, vectors = np.linalg.eigh(0.5 * (gram + gram.T))
    root: Matrix = (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T
    root /= float(np.abs(root).max())
    # Entries outside X's blocks, and rounding residue, read better as exact zeros.
    root[np.abs(root) < 1e-9] = 0.0
    return root


class _BoundedRealLMI:
    """The bounded-real LMI for one shape of M, compiled once; M and β are parameters."""

    def __init__(
        self, states: int, blocks: tuple[ScalingBlock, ...], discrete: bool, solver: str
    ) -> None:
        cp = load_cvxpy()

        self.solver = solver
        self.discrete = discrete
        size = sum(block.size for block in blocks)
        n = states
        self.a = cp.Parameter((n, n))
        self.b = cp.Parameter((n, size))
        self.c = cp.Parameter((size, n))
        self.d = cp.Parameter((size, size))
        self.beta_sq = cp.Parameter(nonneg=True)
        self.margin = cp.Variable()
        self.x = _structured_gram(blocks)
        self.p = cp.Variable((n, n), symmetric=True) if n else None
        lmi = _lmi(self.a, self.b, self.c, self.d, self.beta_sq, self.p, self.x, discrete, cp.bmat)
        # The matrix is symmetric by construction; symmetrise the expression so cvxpy
        # accepts ">>".
        constraints = [
            0.5 * (lmi + lmi.T) >> self.margin * np.eye(lmi.shape[0]),
            cp.trace(self.x) == 1,
            self.x >> 0,
        ]
        objective = self.margin
        if self.p is not None:
            constraints.append(self.p >> 0)
            # Nothing else bounds P; a whisper of a penalty keeps it, and the solver, tame.
            objective = objective - P_PENALTY * cp.trace(self.p)
        self.problem = cp.Problem(cp.Maximize(objective), constraints)

    def solve(self, m: Realisation, beta: float) -> tuple[float, Matrix]:
        """The LMI's smallest eigenvalue at the solver's (P, X), recomputed in numpy (so a
        certificate never rests on the solver's own accuracy claim), and X."""
        cp = load_cvxpy()

        if m.states:
            self.a.value, self.b.value, self.c.value = m.a, m.b, m.c
        self.d.value = m.d
        self.beta_sq.value = beta**2
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": judged below by checking the certificate.
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                self.problem.solve(solver=self.solver)
        except cp.error.SolverError as exc:
            raise StabilityAnalysisError(f"the SDP solver {self.solver} failed: {exc}") from exc
        if self.problem.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return -np.inf, np.eye(m.d.shape[0])
        if self.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            raise StabilityAnalysisError(
                f"the SDP solver {self.solver} returned {self.problem.status}"
            )
        x = np.asarray(self.x.value, dtype=float)
        p = None if self.p is None else np.asarray(self.p.value, dtype=float)
        matrix = _lmi(m.a, m.b, m.c, m.d, beta**2, p, x, self.discrete, np.block)
        matrix = 0.5 * (matrix + matrix.T)
        eigenvalues = np.linalg.eigvalsh(matrix)
        # Relative to the matrix's size, so rounding in a large P cannot pass for a margin.
        margin = float(eigenvalues[0]) - 1e-12 * float(np.abs(eigenvalues).max())
        if p is not None:
            margin = min(margin, float(np.linalg.eigvalsh(0.5 * (p + p.T))[0]))
        return margin, x


def _structured_gram(blocks: tuple[ScalingBlock, ...]) -> Any:
    """X = WᵀW with Δ's block structure: a full symmetric block or a diagonal one each."""
    cp = load_cvxpy()

    parts: list[Any] = []
    for block in blocks:
        if block.kind == "full":
            parts.append(cp.Variable((block.size, block.size), symmetric=True))
        else:
            parts.append(cp.diag(cp.Variable(block.size)))
    return cp.bmat(
        [
            [
                part if i == j else np.zeros((part.shape[0], other.shape[1]))
                for j, other in enumerate(parts)
            ]
            for i, part in enumerate(parts)
        ]
    )


def _lmi(
    a: Any, b: Any, c: Any, d: Any, beta_sq: Any, p: Any, x: Any, discrete: bool, bmat: Any
) -> Any:
    """The Schur-form bounded-real matrix, ≻ 0 iff ‖X½·M·X⁻½‖∞ < β (module docstring).

    Written once for both cvxpy expressions (``bmat=cp.bmat``) and numbers (``np.block``),
    so the certificate check tests exactly the matrix the solver saw.
    """
    if p is None:
        return bmat([[beta_sq * x, (x @ d).T], [x @ d, x]])
    n, size = p.shape[0], x.shape[0]
    if not discrete:
        return bmat(
            [
                [-(p @ a).T - p @ a, -p @ b, (x @ c).T],
                [-(p @ b).T, beta_sq * x, (x @ d).T],
                [x @ c, x @ d, x],
            ]
        )
    zeros = np.zeros((n, size))
    return bmat(
        [
            [p, zeros, (p @ a).T, (x @ c).T],
            [zeros.T, beta_sq * x, (p @ b).T, (x @ d).T],
            [p @ a, p @ b, p, zeros],
            [x @ c, x @ d, zeros.T, x],
        ]
    )


@functools.lru_cache(maxsize=32)
def _compiled(
    states: int, blocks: tuple[ScalingBlock, ...], discrete: bool, solver: str
) -> _BoundedRealLMI:
    return _BoundedRealLMI(states, blocks, discrete, solver)

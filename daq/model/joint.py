"""The joint fit: the plant's free parameters and the lab loop's controller-model scale,
fitted by least squares on open-loop runs and closed-loop logs together (the logs re-run on
the batch path, :func:`daq.model.closedloop.rerun_many`), with the fit's uncertainty."""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from daq.core.errors import ConfigError
from daq.model.closedloop import Array, ClosedLoopLog, LoopUnknowns, rerun_many
from daq.model.fit import SCALE_BOUNDS, Free, Run
from daq.sim.params import LimbParams, Uncertainty


@dataclass
class JointFit:
    params: LimbParams
    """The fitted limb, with the fitted lab loop and the fit's uncertainty recorded."""
    unknowns: LoopUnknowns
    cost: float
    evaluations: int


def closed_loop_residuals(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> Array:
    """Simulated minus logged angles at every log time of every log, one array."""
    return np.concatenate(closed_loop_parts(logs, params, unknowns))


def closed_loop_parts(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> list[Array]:
    """Simulated minus logged angles at every log time, one array per log."""
    reruns = rerun_many(logs, params, unknowns)
    return [(y - log.outputs).ravel() for y, log in zip(reruns, logs, strict=True)]


WEIGHTINGS = {
    "sample": "each closed-loop sample weighs the same (long, slow logs dominate)",
    "log": "each closed-loop log weighs the same, whatever its length (a 15 s trajectory "
    "as much as a 120 s one)",
}
"""How the joint fit weighs the closed-loop logs against each other. The shipped limb is
fitted with ``sample``; ``log`` gives the short, fast trajectories as much say as the slow
ones (held-out comparison: benchmarks/README.md, *Simulated limb fidelity*)."""


def closed_loop_divisors(lengths: Sequence[int], weighting: str = "sample") -> list[float]:
    """What each closed-loop log's residuals are divided by in the joint fit, for logs of
    ``lengths`` samples: the group's squared residuals weigh 1 in all, shared out per
    sample (``sample``: the root of the group's sample count) or per log (``log``: the
    root of the number of logs times the log's own count), see :data:`WEIGHTINGS`."""
    if weighting not in WEIGHTINGS:
        raise ConfigError(
            f"unknown weighting {weighting!r}; choose one of: {', '.join(WEIGHTINGS)}"
        )
    if weighting == "sample":
        return [math.sqrt(max(sum(lengths), 1)) for _ in lengths]
    return [math.sqrt(len(lengths) * max(n, 1)) for n in lengths]


def fit_joint(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    base: LimbParams | None = None,
    *,
    free_set: Sequence[Free] | None = None,
    rate_hz: float = 100.0,
    pi_form: str = "standard",
    start_scale: float = 1.0,
    max_nfev: int = 40,
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> JointFit:
    """Least squares over the plant's free parameters and the controller-model scale, on
    open-loop runs (per-run mean offset, training only) and closed-loop logs (simulated
    minus logged angles) together, each group weighted by its own sample count so that
    neither swamps the other; within the closed-loop group, ``weighting`` (one of
    :data:`WEIGHTINGS`) weighs the logs."""
    from scipy.optimize import least_squares

    from daq.model import fit

    base = base or LimbParams()
    free = tuple(free_set if free_set is not None else fit.JOINT)
    n_open = max(sum(r.samples for r in runs), 1)
    divisors = closed_loop_divisors([len(log.times) for log in logs], weighting)
    calls = [0]

    def split(vector: Array) -> tuple[LimbParams, LoopUnknowns]:
        params = fit.to_params(vector[:-1], base, free)
        return params, LoopUnknowns(float(10.0 ** vector[-1]), rate_hz, pi_form)

    def objective(vector: Array) -> Array:
        calls[0] += 1
        params, unknowns = split(vector)
        parts = [
            fit.residuals(fit.simulate_run(params, r), r, "mean").ravel() / np.sqrt(n_open)
            for r in runs
        ]
        if logs:
            closed = closed_loop_parts(logs, params, unknowns)
            parts += [r / d for r, d in zip(closed, divisors, strict=True)]
        return np.concatenate(parts)

    start = [_current(base, f) for f in free]
    x0 = np.array([*start, np.log10(start_scale)])
    low = np.array([f.low for f in free] + [np.log10(SCALE_BOUNDS[0])])
    high = np.array([f.high for f in free] + [np.log10(SCALE_BOUNDS[1])])
    x0 = np.clip(x0, low + 1e-9 * (high - low), high - 1e-9 * (high - low))
    if progress is not None:
        progress(f"joint fit: {len(runs)} open-loop runs, {len(logs)} closed-loop logs")
    # Finite differences of 0.1 % of each parameter: the sensor's 1/32 deg steps make the
    # closed-loop residuals piecewise constant at the default (1e-8) steps.
    result = least_squares(
        objective,
        x0,
        bounds=(low, high),
        x_scale=(high - low) / 20,
        diff_step=1e-3,
        max_nfev=max_nfev,
    )
    params, unknowns = split(result.x)
    names = [f.dotted for f in free] + ["lab_loop.log10_model_scale"]
    params = replace(
        params,
        lab_loop=replace(
            params.lab_loop,
            model_scale=unknowns.model_scale,
            rate_hz=unknowns.rate_hz,
            pi_form=unknowns.pi_form,
        ),
        uncertainty=gauss_newton_uncertainty(names, result.x, result.jac, result.fun),
    )
    return JointFit(params, unknowns, float(result.cost), calls[0])


def gauss_newton_uncertainty(
    names: Sequence[str], x: Array, jac: Array, residual: Array
) -> Uncertainty:
    """Means, standard deviations and correlations from s²·(JᵀJ)⁻¹ at the optimum (a
    pseudo-inverse: directions the data do not pin get the widest spread they allow).

    The residuals of a log are strongly autocorrelated (a sample 0.1 s after another says
    little new), which the plain formula ignores; the covariance is inflated by the AR(1)
    variance factor (1 + ρ)/(1 − ρ) of the residuals' lag-one autocorrelation ρ."""
    m, n = jac.shape
    s2 = float(residual @ residual) / max(m - n, 1)
    cov = np.linalg.pinv(jac.T @ jac) * s2 * autocorrelation_factor(residual)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.where(np.outer(std, std) > 0, cov / np.outer(std, std), 0.0)
    np.fill_diagonal(corr, 1.0)
    return Uncertainty(
        names=tuple(names),
        mean=tuple(float(v) for v in x),
        std=tuple(float(v) for v in std),
        correlation=tuple(tuple(round(float(c), 6) for c in row) for row in np.clip(corr, -1, 1)),
        method="Gauss-Newton covariance s^2 (J^T J)^-1 of the joint fit (weighted residuals), "
        "inflated by (1 + rho)/(1 - rho) for the residuals' lag-one autocorrelation rho",
    )


def autocorrelation_factor(residual: Array) -> float:
    """(1 + ρ)/(1 − ρ) for the lag-one autocorrelation ρ of ``residual`` (ρ < 0 counts as 0;
    each axis's samples are interleaved, so the lag is two entries)."""
    r = residual - residual.mean()
    denominator = float(r @ r)
    if denominator <= 0 or len(r) < 4:
        return 1.0
    rho = min(max(float(r[2:] @ r[:-2]) / denominator, 0.0), 0.999)
    return (1.0 + rho) / (1.0 - rho)


def _current(params: LimbParams, free: Free) -> float:
    value = getattr(getattr(params, free.group), free.name)
    return float(value if free.index is None else value[free.index])


def fit_joint_from_starts(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    base: LimbParams,
    *,
    rate_hz: float = 100.0,
    pi_form: str = "standard",
    max_nfev: int = 30,
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> JointFit:
    """The joint fit from two starting scales, the better kept: the scale that re-runs the
    logs best with ``base`` held, and ten times it. The closed-loop cost has separate
    valleys in the scale (an under-powered start plant pulls towards too strong a loop),
    and a local optimiser stays in the one it starts in."""
    unknowns = LoopUnknowns(rate_hz=rate_hz, pi_form=pi_form)
    start = best_start_scale(logs, base, unknowns)
    best: JointFit | None = None
    for scale in (start, min(10.0 * start, SCALE_BOUNDS[1])):
        if progress is not None:
            progress(f"joint fit from controller-model scale {scale:.3g}")
        result = fit_joint(
            runs,
            logs,
            base,
            rate_hz=rate_hz,
            pi_form=pi_form,
            start_scale=scale,
            max_nfev=max_nfev,
            weighting=weighting,
        )
        if best is None or result.cost < best.cost:
            best = result
    assert best is not None
    return best


def best_start_scale(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> float:
    """The controller-model scale that re-runs ``logs`` best with ``params`` held, on a
    log-spaced grid: where the joint fit starts."""
    grid = np.geomspace(SCALE_BOUNDS[0], SCALE_BOUNDS[1], 17)
    costs = []
    for scale in grid:
        parts = _grid_parts(logs, params, replace(unknowns, model_scale=scale))
        costs.append(float(np.mean(np.square(np.concatenate(parts)))))
    return float(grid[int(np.argmin(costs))])


_GRID: OrderedDict[tuple[str, LimbParams, LoopUnknowns], Array] = OrderedDict()
GRID_KEPT = 17 * 16
"""Re-runs of :func:`best_start_scale`'s grid kept: leave-one-log-out folds start from the
same plant, so each fold's grid is the others' but one log (17 scales, up to 16 logs)."""


def _grid_parts(
    logs: Sequence[ClosedLoopLog], params: LimbParams, unknowns: LoopUnknowns
) -> list[Array]:
    """:func:`closed_loop_parts`, each log re-run at most once for the same limb."""
    keys = [(log.fingerprint, params, unknowns) for log in logs]
    missing = [log for log, key in zip(logs, keys, strict=True) if key not in _GRID]
    for log, part in zip(missing, closed_loop_parts(missing, params, unknowns), strict=True):
        _GRID[(log.fingerprint, params, unknowns)] = part
    parts = []
    for key in keys:
        _GRID.move_to_end(key)
        parts.append(_GRID[key])
    while len(_GRID) > GRID_KEPT:
        _GRID.popitem(last=False)
    return parts

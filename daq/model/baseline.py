"""The first-order baseline every model is scored beside, and the alignment check built on
it: runs whose outputs line up with their commands only under a stretched time axis."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from daq.model.runs import Array, Run
from daq.model.scoring import FIT_DT_S, Score, residuals, score, score_prediction
from daq.sim import model

TIME_SCALES = tuple(np.round(np.arange(0.5, 2.01, 0.05), 2))
MISALIGNED_GAIN = 0.9
"""A stretched time axis must cut the baseline's error by 10 % to call a run misaligned."""
ALIGNMENT_MIN_SAMPLES = 100
"""Shorter runs are too short to tell a stretched time axis from a lucky fit: scale 1."""


# -- the first-order baseline -------------------------------------------------------------
BASELINE_TAUS = tuple(float(t) for t in np.geomspace(0.05, 50.0, 30))
BASELINE_DELAYS = tuple(float(d) for d in np.arange(0.0, 0.61, 0.04))


@dataclass(frozen=True)
class Baseline:
    """Per axis y = offset + g·u(t − delay) through 1/(τs + 1), g a row over (u1, u2)."""

    delay_s: tuple[float, float]
    tau_s: tuple[float, float]
    gains: tuple[tuple[float, float], tuple[float, float]]

    def predict(self, run: Run) -> Array:
        columns = []
        for axis in (0, 1):
            features = _lag_features(run, self.delay_s[axis], self.tau_s[axis])
            columns.append(features @ np.array(self.gains[axis]))
        return np.stack(columns, axis=1)


def _lag_features(run: Run, delay: float, tau: float) -> Array:
    """Each command held, delayed and passed through 1/(τs + 1), at the output times."""
    dt = FIT_DT_S
    grid = np.arange(0.0, run.output_times.max() + 2 * dt, dt)
    edges = np.concatenate([grid, [grid[-1] + dt]])
    held = model.held_average(run.command_times + delay, run.commands, edges)
    a = math.exp(-dt / tau)
    from scipy.signal import lfilter

    lagged = np.zeros_like(held)
    lagged[1:] = lfilter([1.0 - a], [1.0, -a], held[:-1], axis=0)
    out: Array = np.stack([np.interp(run.output_times, grid, lagged[:, j]) for j in (0, 1)], 1)
    return out


def fit_baseline(
    runs: Sequence[Run],
    *,
    delays: Sequence[float] = BASELINE_DELAYS,
    taus: Sequence[float] = BASELINE_TAUS,
) -> Baseline:
    """The global least-squares optimum over a (delay, τ) grid; gains are linear."""
    best: list[tuple[float, float, float, Array]] = []
    cache = {(d, t): [_lag_features(r, d, t) for r in runs] for d in delays for t in taus}
    for axis in (0, 1):
        winner: tuple[float, float, float, Array] | None = None
        for (delay, tau), features in cache.items():
            x = np.concatenate(
                [(f - f[r.valid].mean(0))[r.valid] for f, r in zip(features, runs, strict=True)]
            )
            y = np.concatenate(
                [r.outputs[r.valid, axis] - r.outputs[r.valid, axis].mean() for r in runs]
            )
            gains, *_ = np.linalg.lstsq(x, y, rcond=None)
            cost = float(np.sum((x @ gains - y) ** 2))
            if winner is None or cost < winner[0]:
                winner = (cost, delay, tau, gains)
        assert winner is not None
        best.append(winner)
    return Baseline(
        (best[0][1], best[1][1]),
        (best[0][2], best[1][2]),
        (
            (float(best[0][3][0]), float(best[0][3][1])),
            (float(best[1][3][0]), float(best[1][3][1])),
        ),
    )


def check_baseline(baseline: Baseline, run: Run, offset: str = "rest") -> Score:
    return score_prediction(baseline.predict(run), run, offset)


# -- alignment ----------------------------------------------------------------------------
def time_scale(run: Run) -> float:
    """The stretch of the command times under which a first-order lag, fitted to this run
    alone, explains it best; 1 unless another scale cuts its error by 10 %."""
    if run.samples < ALIGNMENT_MIN_SAMPLES:
        return 1.0
    errors = {}
    for scale in TIME_SCALES:
        stretched = run.scaled(float(scale))
        quick = fit_baseline_quick(stretched)
        errors[float(scale)] = score(residuals(quick.predict(stretched), stretched)).rms_deg
    best = min(errors, key=errors.__getitem__)
    return best if errors[best] < MISALIGNED_GAIN * errors[1.0] else 1.0


def fit_baseline_quick(run: Run) -> Baseline:
    """A coarse baseline for alignment: a few delays and time constants."""
    return fit_baseline([run], delays=(0.1, 0.2, 0.3), taus=(0.3, 1.0, 3.0, 10.0, 30.0))

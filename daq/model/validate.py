"""Held-out validation of the simulated limb on open-loop runs (``daq model validate``).

Leave-one-run-out: for each usable run, the model and the first-order baseline are fitted
on the other runs only and scored on it strictly (:data:`daq.model.fit.OFFSET_RULES`), beside
the do-nothing baseline that holds the rest offset. Nothing about the held-out run enters
its prediction except its commands and its rest offset (which relaxes at the rate fitted on
the other runs, :data:`OFFSET_RULE`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from daq.core.errors import ConfigError
from daq.model import fit
from daq.model.fit import Run, Score
from daq.sim.params import LimbParams

OFFSET_RULE = (
    f"{fit.OFFSET_RULES['rest']}; the offset relaxes towards 0 as exp(-t x the fold's "
    "bend.offset_relax_per_s, fitted on its training runs)"
)
"""How ``daq model validate`` places each held-out run's rest offset."""


@dataclass(frozen=True)
class OpenLoopFold:
    run: str
    model: Score
    hold: Score
    first_order: Score
    trained_on: tuple[str, ...]
    offset_relax_per_s: float = 0.0
    """The model's fitted ``bend.offset_relax_per_s`` (from the training runs)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "run": self.run,
            "trained_on": list(self.trained_on),
            "offset_relax_per_s": self.offset_relax_per_s,
            "model": self.model.to_dict(),
            "hold_first_sample": self.hold.to_dict(),
            "first_order_lag": self.first_order.to_dict(),
        }


def usable(runs: Sequence[Run]) -> tuple[list[Run], list[Run]]:
    """(used, left out): runs whose time axis looks stretched are left out (babble set 7)."""
    used: list[Run] = []
    skipped: list[Run] = []
    for run in runs:
        (used if fit.time_scale(run) == 1.0 else skipped).append(run)
    return used, skipped


def leave_one_run_out(
    runs: Sequence[Run],
    *,
    fitter: Callable[[Sequence[Run]], LimbParams] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[OpenLoopFold]:
    """Each run held out in turn: fit on the others (``fitter``: the open-loop stage, or
    ``daq model validate``'s joint fit), score strictly on it."""
    if len(runs) < 2:
        raise ConfigError("leave-one-run-out needs at least two usable open-loop runs")
    say = progress or (lambda _: None)
    fitter = fitter or (lambda train: fit.fit_model(train, fit.a_priori()).params)
    folds = []
    for held in runs:
        say(f"open loop: fitting without {held.name}")
        folds.append(open_loop_fold(held, [r for r in runs if r is not held], fitter))
        say(held_out_line(folds[-1]))
    return folds


def open_loop_fold(
    held: Run, rest: Sequence[Run], fitter: Callable[[Sequence[Run]], LimbParams]
) -> OpenLoopFold:
    """One fold: the model (``fitter``) and the baseline fitted on ``rest``, scored on
    ``held``."""
    # The rest offset's relaxation is fitted last and alone, as in daq model fit.
    params = fit.fit_offset_relax(fitter(rest), rest)
    baseline = fit.fit_baseline(rest)
    return OpenLoopFold(
        held.name,
        fit.check(params, held),
        fit.score_prediction(fit.hold_first(held), held),
        fit.check_baseline(baseline, held),
        tuple(r.name for r in rest),
        params.bend.offset_relax_per_s,
    )


def held_out_line(fold: OpenLoopFold) -> str:
    """The progress line of a finished fold."""
    m = fold.model
    return f"  held out {fold.run}: {m.rms_yaw_deg:.2f}/{m.rms_pitch_deg:.2f} deg RMS"


def pooled_folds(folds: Sequence[OpenLoopFold]) -> dict[str, Score]:
    return {
        "model": fit.pooled([f.model for f in folds]),
        "hold_first_sample": fit.pooled([f.hold for f in folds]),
        "first_order_lag": fit.pooled([f.first_order for f in folds]),
    }

"""Calibrating the simulated limb's gravity load on a lab log (``daq model gravity``).

The lab's number for a hold (``grav_dist.m``) is the mean of (y − setpoint) from
:data:`daq.rejection.SKIP_S` into it: how far the limb's weight pulls it off. For each hold
of an imported log away from the rest pose, the simulated limb (shipped plant, the paper's
svd-hanus at K_P 2, K_I 1.5, with the lab's own controller model) rests at (0, 0) for
:data:`LEAD_S`, then holds the same target as long, with the gravity load of a mounting;
the load's ``sag`` is chosen to bring the simulated lab means closest to the log's (least
squares over the holds and both axes): a coarse grid, then golden-section search around the
best grid point. Another log's holds, simulated the same way with the fitted sag, score it
on data it was not fitted to (:func:`score`).

The simulated PI loop integrates a constant load away while its coils have room, so the
lab mean only moves once the load is large enough to saturate them: the fit finds the sag
at which the limb can no longer hold the target against its weight.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from daq.analysis.rejection import disturbance_rows
from daq.core.errors import ConfigError
from daq.recording.reader import load
from daq.trial.spec import TrialSpec, run_trial

LEAD_S = 5.0
"""Simulated: at rest this long before the hold's target is set."""
SAG_GRID_DEG = tuple(float(v) for v in range(0, 161, 10))
"""The coarse grid of sags tried first (degrees of passive deflection)."""
GOLDEN_STEPS = 12
"""Golden-section steps around the best grid point (the bracket shrinks 0.618 per step)."""


@dataclass(frozen=True)
class HoldTarget:
    """One hold of a log and the lab's mean of (y − setpoint) over it, per axis."""

    target: tuple[float, float]
    length_s: float
    lab_mean: tuple[float, float]


@dataclass(frozen=True)
class Fit:
    mount: str
    sag_deg: float
    holds: tuple[HoldTarget, ...]
    simulated: tuple[tuple[float, float], ...]
    """The simulated lab means at the fitted sag, hold by hold."""

    @property
    def rms_deg(self) -> float:
        return _rms(self.holds, self.simulated)

    def describe(self) -> dict[str, Any]:
        return {
            "mount": self.mount,
            "sag_deg": round(self.sag_deg, 2),
            "rms_deg": round(self.rms_deg, 3),
            "holds": [
                {
                    "target_deg": list(hold.target),
                    "lab_mean_deg": [round(v, 3) for v in hold.lab_mean],
                    "simulated_deg": [round(v, 3) for v in sim],
                }
                for hold, sim in zip(self.holds, self.simulated, strict=True)
            ],
        }


def lab_holds(recording: Path) -> list[HoldTarget]:
    """The holds of an imported log away from (0, 0), with the lab's means."""
    rows = disturbance_rows(load(recording))
    found: dict[int, dict[str, Any]] = {}
    for row in rows:
        entry = found.setdefault(row["hold"], {"length": row["hold_to_s"] - row["hold_from_s"]})
        entry[row["axis"]] = (row["setpoint_deg"], row["lab_mean_deg"])
    holds = []
    for entry in found.values():
        (yaw, yaw_mean), (pitch, pitch_mean) = entry["yaw"], entry["pitch"]
        if (yaw, pitch) != (0.0, 0.0) and math.isfinite(yaw_mean) and math.isfinite(pitch_mean):
            holds.append(HoldTarget((yaw, pitch), entry["length"], (yaw_mean, pitch_mean)))
    if not holds:
        raise ConfigError(f"{recording}: no hold away from (0, 0) long enough for the lab's mean")
    return holds


def simulate(hold: HoldTarget, mount: str, sag_deg: float, seed: int = 0) -> tuple[float, float]:
    """The simulated limb's lab mean (yaw, pitch) for one hold under this gravity load."""
    load_spec = [f"gravity:mount={mount},sag={sag_deg:.6g}"] if sag_deg > 0 else None
    spec = TrialSpec(
        reference="setpoints",
        setpoints=((0.0, 0.0, 0.0), (LEAD_S, *hold.target)),
        duration_s=LEAD_S + hold.length_s,
        seed=seed,
        driver_options={"disturbance": load_spec} if load_spec else {},
    )
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "gravity.mcap"
        result = run_trial(spec, path)
        if not result.ok:
            raise ConfigError(f"the simulated hold at {hold.target} ended early: {result.reason}")
        rows = [row for row in disturbance_rows(load(path)) if row["hold"] == 2]
    means = {row["axis"]: row["lab_mean_deg"] for row in rows}
    return (means["yaw"], means["pitch"])


def _rms(holds: Sequence[HoldTarget], simulated: Sequence[tuple[float, float]]) -> float:
    errors = [s - h for hold, sim in zip(holds, simulated, strict=True)
              for s, h in zip(sim, hold.lab_mean, strict=True)]  # fmt: skip
    return math.sqrt(sum(e * e for e in errors) / len(errors))


def fit(recording: Path, mount: str = "vertical") -> Fit:
    """The sag that best reproduces the log's lab means (see the module's docstring)."""
    holds = lab_holds(recording)

    def cost(sag: float) -> float:
        return _rms(holds, [simulate(hold, mount, sag) for hold in holds])

    costs = [cost(sag) for sag in SAG_GRID_DEG]
    best = min(range(len(costs)), key=costs.__getitem__)
    low = SAG_GRID_DEG[max(best - 1, 0)]
    high = SAG_GRID_DEG[min(best + 1, len(SAG_GRID_DEG) - 1)]
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = high - ratio * (high - low), low + ratio * (high - low)
    cost_a, cost_b = cost(a), cost(b)
    for _ in range(GOLDEN_STEPS):
        if cost_a <= cost_b:
            high, b, cost_b = b, a, cost_a
            a = high - ratio * (high - low)
            cost_a = cost(a)
        else:
            low, a, cost_a = a, b, cost_b
            b = low + ratio * (high - low)
            cost_b = cost(b)
    candidates = [(costs[best], SAG_GRID_DEG[best]), (cost_a, a), (cost_b, b)]
    sag = min(candidates)[1]
    return Fit(mount, sag, tuple(holds), tuple(simulate(hold, mount, sag) for hold in holds))


def score(recording: Path, mount: str, sag_deg: float) -> Fit:
    """The fitted load on another log's holds (scored, not fitted: the sag is given)."""
    holds = lab_holds(recording)
    simulated = tuple(simulate(hold, mount, sag_deg) for hold in holds)
    return Fit(mount, sag_deg, tuple(holds), simulated)

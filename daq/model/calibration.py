"""The whole calibration on both kinds of data: ``daq model fit`` (:func:`calibrate_all`: the
open-loop fit, then the joint fit with the closed-loop logs) and ``daq model validate``
(:func:`validate_all`: every fold fitted without the run or log it is scored on)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from daq.core.errors import ConfigError
from daq.model.closedloop import ClosedLoopLog, LoopUnknowns, load_closed_loop, rerun
from daq.model.fit import Run, Score
from daq.model.joint import JointFit, fit_joint_from_starts
from daq.sim.params import LimbParams


@dataclass(frozen=True)
class LogScore:
    """A closed-loop log re-run in simulation: the simulated tracking error beside the log's."""

    name: str
    kp: float
    log_mae: tuple[float, float]
    sim_mae: tuple[float, float]
    samples: int

    @property
    def ratio(self) -> tuple[float, float]:
        return (self.sim_mae[0] / self.log_mae[0], self.sim_mae[1] / self.log_mae[1])

    def within(self, tolerance: float = 0.3) -> bool:
        return all(abs(r - 1.0) <= tolerance for r in self.ratio)

    def to_dict(self) -> dict[str, Any]:
        return {
            "log": self.name,
            "kp": self.kp,
            "samples": self.samples,
            "log_mae_deg": [round(v, 3) for v in self.log_mae],
            "sim_mae_deg": [round(v, 3) for v in self.sim_mae],
            "ratio": [round(v, 3) for v in self.ratio],
        }


def score_log(
    log: ClosedLoopLog, params: LimbParams, unknowns: LoopUnknowns, *, seed: int = 0
) -> LogScore:
    """Re-run ``log`` on the simulated limb as shipped (noise, jitter), on the compiled
    kernel (the timing loop's ticks to 1e-9); its mean absolute error over the log's times,
    by the paper's rule, beside the log's own."""
    y = rerun(log, params, unknowns, seed=seed)
    mae = np.abs(log.reference - y).mean(axis=0)
    return LogScore(log.name, log.kp, log.mae(), (float(mae[0]), float(mae[1])), len(log.times))


def load_data(paths: Sequence[Path], workdir: Path) -> tuple[list[Run], list[ClosedLoopLog]]:
    """Open-loop runs and closed-loop logs from files and folders.

    A folder with ``babble/``, ``trajectories/`` and ``steps/`` is the paper's raw data: its
    babble runs are read as they are and its eight closed-loop logs are imported (into
    ``workdir``) as ``daq import-paper`` does. ``.mcap`` recordings go by their controller.
    """
    from daq.core.errors import InputFileError
    from daq.model import fit
    from daq.recording.reader import load
    from daq.trial.importer import import_log, paper_requests

    open_paths: list[Path] = []
    logs: list[ClosedLoopLog] = []
    for path in paths:
        if path.is_dir() and (path / "babble").is_dir() and (path / "trajectories").is_dir():
            open_paths.append(path / "babble")
            for request in paper_requests(path):
                out = workdir / f"{request.log.stem}.mcap"
                logs.append(load_closed_loop(import_log(request, out, overwrite=True)))
            continue
        files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
        for file in files:
            if file.suffix != ".mcap":
                continue
            if not file.exists():
                raise InputFileError(file, "no such file")
            spec = load(file).attrs.get("trial", {}).get("spec", {})
            if spec.get("controller") not in (None, "open-loop"):
                logs.append(load_closed_loop(file))
            else:
                open_paths.append(file)
        if (path.is_dir() and any(p.suffix == ".csv" for p in path.iterdir())) or (
            not path.is_dir() and path.suffix != ".mcap"
        ):
            open_paths.append(path)
    runs = fit.pair_files(_csv_and_open_mcap(open_paths)) if open_paths else []
    return runs, logs


def _csv_and_open_mcap(paths: Sequence[Path]) -> list[Path]:
    """Folders stand for their CSVs only here: their recordings were sorted already."""
    out: list[Path] = []
    for path in paths:
        if path.is_dir():
            out += sorted(p for p in path.iterdir() if p.suffix == ".csv")
        else:
            out.append(path)
    return out


@dataclass
class FullCalibration:
    params: LimbParams
    open_loop: Any
    """The open-loop stage, :class:`daq.model.fit.Calibration`."""
    runs: list[Any]
    """Per open-loop run: (name, samples, used, strict model score, strict baseline score)."""
    logs: list[LogScore]
    joint: JointFit | None
    final_scores: dict[str, Score] = field(default_factory=dict)
    """Per open-loop run, the final plant's strict score (:class:`daq.model.fit.Score`)."""


def calibrate_all(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    *,
    include_misaligned: bool = False,
    leave_one_out: bool = False,
    max_nfev: int = 30,
    pi_form: str = "standard",
    rate_hz: float = 100.0,
    weighting: str = "sample",
    progress: Callable[[str], None] | None = None,
) -> FullCalibration:
    """The open-loop fit, then (with closed-loop logs) the joint fit from it."""
    from daq.model import fit

    say = progress or (lambda _: None)
    if not runs:
        raise ConfigError(
            "no open-loop runs given: the plant is fitted on open-loop runs (and closed-loop "
            "logs with them)"
        )
    stage = fit.calibrate(
        runs, include_misaligned=include_misaligned, leave_one_out=leave_one_out, progress=say
    )
    if not logs:
        return FullCalibration(
            stage.params, stage, [], [], None, {r.name: r.model for r in stage.runs}
        )
    used = [r for r, rep in zip(runs, stage.runs, strict=True) if rep.used]
    say(f"closed loop: {len(logs)} logs, jointly with {len(used)} open-loop runs")
    joint = fit_joint_from_starts(
        used,
        logs,
        stage.params,
        rate_hz=rate_hz,
        pi_form=pi_form,
        max_nfev=max_nfev,
        weighting=weighting,
        progress=say,
    )
    source = (
        "daq model fit, jointly on open-loop "
        + ", ".join(r.name for r in used)
        + " and closed-loop "
        + ", ".join(log.name for log in logs)
    )
    # The rest offset's relaxation last and alone: it changes no simulated sample.
    params = fit.fit_offset_relax(replace(joint.params, source=source), used)
    say("scoring the closed-loop logs (the limb as shipped: its noise and jitter)")
    scores = [score_log(log, params, joint.unknowns) for log in logs]
    final = {r.name: fit.check(params, r) for r in runs}
    return FullCalibration(params, stage, [], scores, joint, final)


@dataclass
class Validation:
    open_loop: list[Any]
    """:class:`daq.model.validate.OpenLoopFold` per held-out run."""
    closed_loop: list[tuple[LogScore, LoopUnknowns]]
    skipped: list[str]
    closed_loop_thermal: list[float] = field(default_factory=list)
    """Per closed-loop fold, its fitted ``actuators.thermal_time_scale``."""

    def targets(self) -> list[tuple[str, bool, str]]:
        """(target, met, figures) for each fidelity target that this run can tell."""
        from daq.model.validate import pooled_folds

        out: list[tuple[str, bool, str]] = []
        if self.open_loop:
            pooled = pooled_folds(self.open_loop)
            model, lag = pooled["model"], pooled["first_order_lag"]
            out.append(
                (
                    "open loop, held-out runs pooled: <= 10 deg RMS on each axis",
                    model.rms_yaw_deg <= 10 and model.rms_pitch_deg <= 10,
                    f"{model.rms_yaw_deg:.2f}/{model.rms_pitch_deg:.2f} deg",
                )
            )
            gains = (lag.rms_yaw_deg / model.rms_yaw_deg, lag.rms_pitch_deg / model.rms_pitch_deg)
            out.append(
                (
                    "open loop: >= 1.5x better than the first-order lag on each axis",
                    min(gains) >= 1.5,
                    f"{gains[0]:.2f}x/{gains[1]:.2f}x",
                )
            )
        if self.closed_loop:
            worst = max(
                (abs(r - 1.0) for score, _ in self.closed_loop for r in score.ratio), default=0.0
            )
            ok = all(score.within(0.3) for score, _ in self.closed_loop)
            out.append(
                (
                    "closed loop, each trial held out: sim MAE within +-30 % of the log's",
                    ok,
                    f"worst ratio off by {100 * worst:.0f} %; "
                    f"{sum(s.within(0.3) for s, _ in self.closed_loop)} of "
                    f"{len(self.closed_loop)} trials within",
                )
            )
        return out


def validate_all(
    runs: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    *,
    max_nfev: int = 30,
    pi_form: str = "standard",
    rate_hz: float = 100.0,
    parts: tuple[str, ...] = ("open-loop", "closed-loop"),
    weighting: str = "sample",
    jobs: int = 1,
    progress: Callable[[str], None] | None = None,
) -> Validation:
    """Leave-one-run-out over the open-loop runs and leave-one-trial-out over the
    closed-loop logs (``parts`` picks either); every fold is fitted without the data it is
    scored on, in ``jobs`` processes (:mod:`daq.model.folds`). Each fold's score is reported
    to ``progress`` as soon as it is known."""
    from daq.model.folds import FoldSettings, run_folds
    from daq.model.validate import usable

    used, skipped = usable(runs)
    opened, closed = run_folds(
        used,
        logs,
        FoldSettings(max_nfev, pi_form, rate_hz, weighting),
        # Each open-loop fold as daq model fit: the open-loop stage, then the joint fit.
        open_loop=len(used) >= 2 and "open-loop" in parts,
        closed_loop=bool(logs) and bool(used) and "closed-loop" in parts,
        jobs=jobs,
        say=progress or (lambda _: None),
    )
    return Validation(
        opened,
        [(fold.score, fold.unknowns) for fold in closed],
        [r.name for r in skipped],
        [fold.thermal_time_scale for fold in closed],
    )

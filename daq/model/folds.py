"""``daq model validate``'s folds as independent jobs, run here or on worker processes.

Every fold is fitted from its own training data only, so the folds can run in any order and
in parallel: each open-loop fold (a run held out: the open-loop stage, then the joint fit
with every closed-loop log), the open-loop stage that every closed-loop fold starts from,
and each closed-loop fold (a log held out: the joint fit on the others). A fold computes
the same numbers wherever it runs; only the progress lines come in another order.
"""

from __future__ import annotations

import concurrent.futures
import math
import os
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from daq.model.closedloop import ClosedLoopLog, LoopUnknowns
from daq.model.fit import Run
from daq.model.joint import JointFit, fit_joint_from_starts
from daq.sim.params import LimbParams


@dataclass(frozen=True)
class FoldSettings:
    """How every fold's joint fit runs (``daq model validate``'s options)."""

    max_nfev: int = 30
    pi_form: str = "standard"
    rate_hz: float = 100.0
    weighting: str = "sample"


@dataclass(frozen=True)
class ClosedFold:
    """A closed-loop fold: the held-out log's score and what its joint fit found."""

    score: Any
    """:class:`daq.model.calibration.LogScore`."""
    unknowns: LoopUnknowns
    thermal_time_scale: float


def joint_on(
    runs: Sequence[Run], logs: Sequence[ClosedLoopLog], stage: LimbParams, settings: FoldSettings
) -> JointFit:
    """The joint fit from ``stage`` on these runs and logs (none: the stage as it is)."""
    if not logs:
        return JointFit(stage, LoopUnknowns(rate_hz=settings.rate_hz, pi_form=settings.pi_form),
                        math.nan, 0)  # fmt: skip
    return fit_joint_from_starts(
        runs, logs, stage, rate_hz=settings.rate_hz, pi_form=settings.pi_form,
        max_nfev=settings.max_nfev, weighting=settings.weighting,
    )  # fmt: skip


def open_loop_fold(
    used: Sequence[Run], logs: Sequence[ClosedLoopLog], held: int, settings: FoldSettings
) -> Any:
    """Run ``held`` held out, as ``daq model fit`` fits: the open-loop stage on the others,
    then the joint fit with every log (:class:`daq.model.validate.OpenLoopFold`)."""
    from daq.model import fit, validate

    def fitter(rest: Sequence[Run]) -> LimbParams:
        return joint_on(rest, logs, fit.fit_model(rest, fit.a_priori()).params, settings).params

    rest = [r for i, r in enumerate(used) if i != held]
    return validate.open_loop_fold(used[held], rest, fitter)


def closed_loop_stage(used: Sequence[Run]) -> LimbParams:
    """The open-loop stage the closed-loop folds start from: it sees no closed-loop log."""
    from daq.model import fit

    return fit.fit_model(used, fit.a_priori()).params


def closed_loop_fold(
    used: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    held: int,
    stage: LimbParams,
    settings: FoldSettings,
) -> ClosedFold:
    """Log ``held`` held out: the joint fit on the others, then the log re-run with the
    fitted limb as shipped (noise, jitter) and scored."""
    from daq.model.calibration import score_log

    others = [log for i, log in enumerate(logs) if i != held]
    joint = joint_on(used, others, stage, settings)
    score = score_log(logs[held], joint.params, joint.unknowns)
    return ClosedFold(score, joint.unknowns, joint.params.actuators.thermal_time_scale)


def closed_line(log: ClosedLoopLog, fold: ClosedFold) -> str:
    s = fold.score
    return (
        f"  held out {log.name}: sim {s.sim_mae[0]:.2f}/{s.sim_mae[1]:.2f}, log "
        f"{s.log_mae[0]:.2f}/{s.log_mae[1]:.2f} deg MAE, scale "
        f"{fold.unknowns.model_scale:.4g}, thermal time scale {fold.thermal_time_scale:.3g}"
    )


# -- running them -------------------------------------------------------------------------
def run_folds(
    used: Sequence[Run],
    logs: Sequence[ClosedLoopLog],
    settings: FoldSettings,
    *,
    open_loop: bool,
    closed_loop: bool,
    jobs: int = 1,
    say: Callable[[str], None],
) -> tuple[list[Any], list[ClosedFold]]:
    """Every open-loop fold (``open_loop``) and closed-loop fold (``closed_loop``), in
    ``jobs`` processes (1: here, one after another)."""
    jobs = min(jobs, (len(used) if open_loop else 0) + (len(logs) if closed_loop else 0))
    if jobs <= 1:
        return _inline(used, logs, settings, open_loop, closed_loop, say)
    return _pooled(used, logs, settings, open_loop, closed_loop, jobs, say)


def _inline(
    used: Sequence[Run], logs: Sequence[ClosedLoopLog], settings: FoldSettings,
    open_loop: bool, closed_loop: bool, say: Callable[[str], None],
) -> tuple[list[Any], list[ClosedFold]]:  # fmt: skip
    from daq.model.validate import held_out_line

    opened = []
    for held, run in enumerate(used if open_loop else []):
        say(f"open loop: fitting without {run.name}")
        opened.append(open_loop_fold(used, logs, held, settings))
        say(held_out_line(opened[-1]))
    closed = []
    if closed_loop:
        stage = closed_loop_stage(used)
        for held, log in enumerate(logs):
            say(f"closed loop: fitting without {log.name}")
            closed.append(closed_loop_fold(used, logs, held, stage, settings))
            say(closed_line(log, closed[-1]))
    return opened, closed


_WORKER_DATA: tuple[Sequence[Run], Sequence[ClosedLoopLog], FoldSettings] | None = None


def _worker_start(
    used: Sequence[Run], logs: Sequence[ClosedLoopLog], settings: FoldSettings
) -> None:
    """A worker holds the data once (not sent with every fold) and leaves Ctrl-C and the
    stop signals to the command's process, which ends the workers."""
    global _WORKER_DATA
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGHUP})
    _WORKER_DATA = (used, logs, settings)


def _job(kind: str, held: int, stage: LimbParams | None = None) -> Any:
    assert _WORKER_DATA is not None
    used, logs, settings = _WORKER_DATA
    if kind == "open":
        return open_loop_fold(used, logs, held, settings)
    if kind == "stage":
        return closed_loop_stage(used)
    assert stage is not None
    return closed_loop_fold(used, logs, held, stage, settings)


def _pooled(
    used: Sequence[Run], logs: Sequence[ClosedLoopLog], settings: FoldSettings,
    open_loop: bool, closed_loop: bool, jobs: int, say: Callable[[str], None],
) -> tuple[list[Any], list[ClosedFold]]:  # fmt: skip
    """The folds on ``jobs`` worker processes: the closed-loop stage first (its folds wait
    for it), then the open-loop folds, then the closed-loop ones as the stage is known."""
    import multiprocessing

    from daq.model.validate import held_out_line

    # Forked workers start with what this process imported; with threads running (a fork
    # copies only the calling thread), a fresh interpreter.
    fork = "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1
    pool = concurrent.futures.ProcessPoolExecutor(
        jobs, mp_context=multiprocessing.get_context("fork" if fork else "spawn"),
        initializer=_worker_start, initargs=(list(used), list(logs), settings),
    )  # fmt: skip
    pending: dict[concurrent.futures.Future[Any], tuple[str, int]] = {}
    opened: dict[int, Any] = {}
    closed: dict[int, ClosedFold] = {}
    try:
        if closed_loop:
            pending[pool.submit(_job, "stage", -1)] = ("stage", -1)
        for held in range(len(used)) if open_loop else ():
            pending[pool.submit(_job, "open", held)] = ("open", held)
        n_closed = len(logs) if closed_loop else 0
        say(f"{len(used) if open_loop else 0} open-loop and {n_closed} closed-loop folds "
            f"on {jobs} worker processes")  # fmt: skip
        while pending:
            done, _ = concurrent.futures.wait(pending, return_when="FIRST_COMPLETED")
            for future in done:
                kind, held = pending.pop(future)
                result = future.result()
                if kind == "stage":
                    for i in range(len(logs)):
                        pending[pool.submit(_job, "closed", i, result)] = ("closed", i)
                elif kind == "open":
                    opened[held] = result
                    say(f"open loop:{held_out_line(result)[1:]}")
                else:
                    closed[held] = result
                    say(f"closed loop:{closed_line(logs[held], result)[1:]}")
    except BaseException:
        _end(pool)
        raise
    pool.shutdown(wait=True)
    return [opened[i] for i in sorted(opened)], [closed[i] for i in sorted(closed)]


def _end(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """Stop the workers now: they hold the stop signals back, so they are killed."""
    workers = list((pool._processes or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for worker in workers:
        if worker.is_alive() and worker.pid is not None:
            os.kill(worker.pid, signal.SIGKILL)

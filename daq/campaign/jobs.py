"""What a worker runs: one trial, as a schedule records it or as a sweep scores it.

Everything here is small and picklable and goes through the public trial API
(:func:`daq.trial.runner.run_only`, :func:`daq.trial.spec.run_trial`), so every executor
(this process, a process pool, Dask) runs a trial exactly as ``daq run`` does.

* :func:`record_trial`: a campaign's trial into its recording; the report on it is made
  by the campaign's own process (:mod:`daq.campaign.store`).
* :func:`run_point`: a sweep's trial, scored from memory
  (:class:`~daq.recording.memory.MemoryRecording`) into its table row.
* :func:`run_stability`: β for one controller, once per distinct controller of a sweep.
"""

from __future__ import annotations

import json
import math
import os
import socket
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daq.campaign.gridplan import StabilitySettings
from daq.campaign.manifest import INTERRUPTED
from daq.campaign.trials import Point
from daq.core.errors import DaqError
from daq.recording.memory import MemoryRecording

if TYPE_CHECKING:
    import pandas as pd

    from daq.core.samples import Subscriber
    from daq.sim.params import LimbParams
    from daq.trial.spec import TrialResult, TrialSpec

ERROR = "error"
"""The outcome of a point whose trial could not be run at all (an exception, a lost worker).
``resume`` runs such points again; every other outcome is a result and is kept (but an
``interrupted`` trial, which is run again too)."""

Collector = MemoryRecording
"""The subscriber a sweep's trial is scored from (its old name)."""

Finished = tuple["TrialResult", tuple[str, ...]]
"""What a campaign's trial sends back: its result and the warnings it logged before it."""


@dataclass(frozen=True)
class Recording:
    """What a worker needs for one trial of a campaign: the spec and where to record it."""

    spec: TrialSpec
    path: Path


def record_trial(job: Recording, subscribers: Sequence[Subscriber] = ()) -> Finished:
    """One trial of a campaign into its recording; a stop signal during it ends it as
    ``daq run`` does (it comes back interrupted)."""
    from daq.trial.runner import run_only

    return run_only(job.spec, job.path, subscribers=subscribers)


# --- a sweep's point --------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """What a worker needs for one point (small, picklable): the point and the trial spec
    the client built and checked for it (:func:`check_plan`), run as it is."""

    point: Point
    spec: TrialSpec
    plant: LimbParams | None
    """The simulated limb with the point's ``plant.*`` values, written to a file for the
    trial; None if the point sweeps none."""
    recordings: str | None
    """The folder to keep the recording in, or None for a scratch file deleted after."""


SUMMARY_RENAMES = {"duration_s": "ran_s", "exit_status": "outcome"}
SUMMARY_DROPPED = ("recording", "source")

_scratch: tempfile.TemporaryDirectory[str] | None = None
_scratch_lock = threading.Lock()


def scratch_folder() -> Path:
    """This process's folder for recordings that are not kept (and plant files): made on
    first use and removed when the process exits, so a task only creates and deletes its
    own files in it."""
    global _scratch
    with _scratch_lock:  # a worker may run several tasks at once, one per thread
        if _scratch is None:
            _scratch = tempfile.TemporaryDirectory(prefix="daq-sweep-")
        return Path(_scratch.name)


def run_point(task: Task) -> dict[str, Any]:
    """Run one point and return its row. A trial that fails is a row with its outcome and
    reason; so is one that could not be run at all (outcome ``error``)."""
    started = time.perf_counter()
    point = task.point
    row: dict[str, Any] = {
        "point": point.index,
        "point_id": point.point_id,
        "draw": point.draw,
        **point.values,
        "controller_key": controller_key(point.settings),
    }
    trial_s = math.nan
    # Unique among the tasks running at once in this process (one per thread).
    stem = f"point-{point.index:06d}-{point.point_id}-{threading.get_ident()}"
    scratch: list[Path] = []
    try:
        spec = task.spec
        if task.plant is not None:
            plant_path = scratch_folder() / f"{stem}.plant.json"
            scratch.append(plant_path)
            task.plant.save(plant_path)
            spec = spec.with_changes(
                driver_options=dict(spec.driver_options) | {"plant": str(plant_path)}
            )
        if task.recordings:
            path = Path(task.recordings) / f"point-{point.index:06d}.mcap"
        else:
            path = scratch_folder() / f"{stem}.mcap"
            scratch.append(path)
        collector = MemoryRecording()
        trial_started = time.perf_counter()
        status, reason = run_spec(spec, path, collector)
        trial_s = time.perf_counter() - trial_started
        row |= _metrics(collector.frame())
        row["outcome"], row["reason"] = status, reason
        if task.recordings:
            row["recording"] = str(path)
    except Exception as exc:  # the row says what went wrong; the sweep goes on
        row["outcome"] = ERROR
        row["reason"] = (
            f"{type(exc).__name__}: {exc}" if not isinstance(exc, DaqError) else str(exc)
        )
    finally:
        for path in scratch:
            path.unlink(missing_ok=True)
    row["trial_wall_s"] = trial_s
    row["task_wall_s"] = time.perf_counter() - started
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def warm_up(task: Task) -> None:
    """Run a short version of ``task`` (0.1 s) and score it, so this process imports the
    trial stack and fills its caches once, before its first real task: start-up, outside
    every task's timing. Best effort: a real task reports its own errors."""
    try:
        short = task.spec.with_changes(duration_s=min(task.spec.duration_s, 0.1))
        run_point(replace(task, spec=short, recordings=None))
    except Exception:
        pass  # the real task says what is wrong


def _metrics(frame: pd.DataFrame) -> dict[str, Any]:
    from daq.analysis.metrics import summary

    metrics = summary(frame)
    for key in SUMMARY_DROPPED:
        metrics.pop(key, None)
    return {SUMMARY_RENAMES.get(key, key): value for key, value in metrics.items()}


def run_spec(spec: TrialSpec, path: Path, collector: MemoryRecording) -> tuple[str, str]:
    """Run the trial to ``path`` with ``collector`` listening; its (exit status, reason), the
    status ``interrupted`` for a trial a stop signal ended (the point is run again)."""
    from daq.trial.spec import run_trial

    result = run_trial(spec, path, subscribers=[collector])
    if result.interrupted is not None:
        return INTERRUPTED, f"interrupted by {result.interrupted}"
    return result.outcome.exit_status, result.outcome.reason


# --- β, once per distinct controller ----------------------------------------------------


def controller_key(settings: Mapping[str, Any]) -> str:
    """What β depends on (continuous analysis: K_P, K_I and the PI form), as text; empty for
    controllers the test does not apply to (it is for svd-hanus)."""
    if settings.get("controller", "svd-hanus") != "svd-hanus":
        return ""
    key = {
        "kp": float(settings.get("kp", 2.0)),
        "ki": float(settings.get("ki", 1.5)),
        "pi_form": settings.get("pi_form", "standard"),
    }
    return json.dumps(key, sort_keys=True)


@dataclass(frozen=True)
class StabilityTask:
    key: str
    settings: StabilitySettings


def run_stability(task: StabilityTask) -> dict[str, Any]:
    """β of ``daq stability`` (continuous) for one controller key."""
    from controllers import ControllerSettings
    from controllers.stability import UncertaintyWeight, analyse

    values = json.loads(task.key)
    row: dict[str, Any] = {"controller_key": task.key, "beta_kind": task.settings.beta}
    try:
        settings = ControllerSettings(kp=values["kp"], ki=values["ki"], pi_form=values["pi_form"])
        weight = UncertaintyWeight(*task.settings.dyn) if task.settings.beta == "dynamics" else None
        analysis = analyse(settings, weight)
        row["beta"] = math.inf if analysis.beta is None else float(analysis.beta)
        row["beta_stable"] = bool(analysis.stable)
        row["beta_reason"] = "" if analysis.m_stable else "M is not stable"
    except Exception as exc:
        row["beta"] = math.nan
        row["beta_stable"] = False
        row["beta_reason"] = f"{type(exc).__name__}: {exc}"
    return row

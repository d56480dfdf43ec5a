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

import importlib
import json
import math
import os
import socket
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from daq.campaign.gridplan import StabilitySettings
from daq.campaign.manifest import INTERRUPTED
from daq.campaign.trials import Point
from daq.core.errors import DaqError
from daq.recording.memory import FRAME_COLUMNS, MemoryRecording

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


@dataclass(frozen=True)
class PointBatch:
    """Points a worker runs as one task (consecutive points of a sweep): one submission,
    one base spec sent for all of them and each point's differences from it, and what the
    trials share built once (:func:`daq.trial.engine.shared_pieces`)."""

    tasks: tuple[Task, ...]

    def __getstate__(self) -> dict[str, Any]:
        # A spec unpickled is checked again (a millisecond); a point's differences are not.
        base = self.tasks[0].spec
        names = [f.name for f in msgspec_fields(base)]
        changes = [
            {
                name: getattr(t.spec, name)
                for name in names
                if getattr(t.spec, name) != getattr(base, name)
            }
            for t in self.tasks
        ]
        rest = [(t.point, t.plant, t.recordings) for t in self.tasks]
        return {"base": base, "changes": changes, "rest": rest}

    def __setstate__(self, state: dict[str, Any]) -> None:
        base = state["base"]
        tasks = tuple(
            Task(point, _trusted(base, **changes), plant, recordings)
            for changes, (point, plant, recordings) in zip(
                state["changes"], state["rest"], strict=True
            )
        )
        object.__setattr__(self, "tasks", tasks)


def run_batch(batch: PointBatch) -> list[dict[str, Any]]:
    """Each point's row, in order; a point a stop signal interrupted is the last (the rest
    are left to ``--resume``, as a stopped sweep leaves the points it did not start)."""
    from daq.trial.engine import shared_pieces

    rows = []
    with shared_pieces():
        for task in batch.tasks:
            rows.append(run_point(task))
            if rows[-1]["outcome"] == INTERRUPTED:
                break
    return rows


def msgspec_fields(spec: TrialSpec) -> tuple[Any, ...]:
    import msgspec

    return msgspec.structs.fields(spec)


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
    reason; so is one that could not be run at all (outcome ``error``). A point that keeps
    no recording and runs on the compiled kernel writes none: its row is scored from the
    kernel's arrays (the same row as from the recording, tested)."""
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
            # Checked on the client; only the limb's file is new (a check would rebuild it all).
            spec = _trusted(
                spec, driver_options=dict(spec.driver_options) | {"plant": str(plant_path)}
            )
        path: Path | None = None
        if task.recordings:
            path = Path(task.recordings) / f"point-{point.index:06d}.mcap"
        elif not unrecorded(spec):
            path = scratch_folder() / f"{stem}.mcap"
            scratch.append(path)
        collector = ArrayCollector()
        trial_started = time.perf_counter()
        status, reason = run_spec(spec, path, collector)
        trial_s = time.perf_counter() - trial_started
        row |= _metrics(collector)
        row["outcome"], row["reason"] = status, reason
        if task.recordings:
            row["recording"] = str(path)
    except Exception as exc:  # the row says what went wrong; the sweep goes on
        row["outcome"] = ERROR
        row["reason"] = (
            f"{type(exc).__name__}: {exc}" if not isinstance(exc, DaqError) else str(exc)
        )
    finally:
        for scratched in scratch:
            scratched.unlink(missing_ok=True)
    row["trial_wall_s"] = trial_s
    row["task_wall_s"] = time.perf_counter() - started
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def unrecorded(spec: TrialSpec) -> bool:
    """The trial runs on the compiled kernel, so a point that keeps no recording needs none."""
    from daq.trial.engine import choose_engine

    return choose_engine(spec) == "kernel"


def _trusted(spec: TrialSpec, **changes: Any) -> TrialSpec:
    """``spec`` with ``changes``, not checked again: for values the client checked."""
    import copy as copying

    import msgspec

    copy = copying.copy(spec)  # a Struct's copy is not checked again
    if "driver_options" not in changes:  # each spec its own table, as a checked one has
        changes["driver_options"] = dict(spec.driver_options)
    for name, value in changes.items():
        msgspec.structs.force_setattr(copy, name, value)
    return copy


def warm_up(task: Task) -> None:
    """Run a short version of ``task`` (0.1 s) and score it, so this process imports the
    trial stack and fills its caches once, before its first real task: start-up, outside
    every task's timing. Best effort: a real task reports its own errors."""
    try:
        short = task.spec.with_changes(duration_s=min(task.spec.duration_s, 0.1))
        run_point(replace(task, spec=short, recordings=None))
        for module in RECORDED_STACK:
            importlib.import_module(module)
    except Exception:
        pass  # the real task says what is wrong


RECORDED_STACK = ("daq.recording.writer", "mcap", "pandas")
"""What a point recorded (kept, or run on the timing loop) and scored from its frame needs
beyond a kernel point scored from arrays: the warm-up imports it too."""


def _metrics(collector: MemoryRecording) -> dict[str, Any]:
    from daq.analysis.metrics import summary

    frame = collector.scored() if isinstance(collector, ArrayCollector) else collector.frame()
    metrics = summary(frame)
    for key in SUMMARY_DROPPED:
        metrics.pop(key, None)
    return {SUMMARY_RENAMES.get(key, key): value for key, value in metrics.items()}


def run_spec(spec: TrialSpec, path: Path | None, collector: MemoryRecording) -> tuple[str, str]:
    """Run the trial to ``path`` (None: no recording, on the kernel) with ``collector``
    listening; its (exit status, reason), the status ``interrupted`` for a trial a stop
    signal ended (the point is run again)."""
    if path is None:
        from daq.trial.engine import run_unrecorded

        outcome, interrupted = run_unrecorded(spec, [collector])
    else:
        from daq.trial.spec import run_trial

        result = run_trial(spec, path, subscribers=[collector])
        outcome, interrupted = result.outcome, result.interrupted
    if interrupted is not None:
        return INTERRUPTED, f"interrupted by {interrupted}"
    return outcome.exit_status, outcome.reason


@dataclass
class ArrayCollector(MemoryRecording):
    """A sweep's scorer: a :class:`MemoryRecording` that also takes a compiled trial's
    samples as whole arrays (:meth:`sample_block`) and is scored from them."""

    blocks: list[dict[str, Any]] = field(default_factory=list)

    def sample_block(self, columns: dict[str, Any]) -> None:
        self.blocks.append(columns)

    def scored(self) -> pd.DataFrame:
        """What :func:`daq.analysis.metrics.summary` reads: from the arrays, or the frame."""
        if not self.blocks:
            return self.frame()
        import numpy as np

        columns = {
            name: np.concatenate([block[name] for block in self.blocks]).astype(dtype, copy=False)
            for name, dtype in FRAME_COLUMNS
        }
        # The trial's description as the recording holds it (tuples as lists), but for the
        # limb's, which is most of it and which no metric reads.
        info = {key: value for key, value in (self.info or {}).items() if key != "driver"}
        trial = json.loads(json.dumps(info))
        outcome = asdict(self.outcomes[-1]) if self.outcomes else None
        return cast("pd.DataFrame", _Columns(columns, {"trial": trial, "outcome": outcome}))

    def frame(self) -> pd.DataFrame:
        if not self.blocks:
            return super().frame()
        import pandas as pd

        scored = cast("_Columns", self.scored())
        frame = pd.DataFrame(scored.columns)
        frame.attrs.update(scored.attrs)
        return frame


class _Columns:
    """The little of a DataFrame that :mod:`daq.analysis.metrics` reads (its length, its
    columns by name as arrays, ``attrs``), over the arrays themselves: scoring a point costs
    microseconds, not the milliseconds of building a frame."""

    def __init__(self, columns: dict[str, Any], attrs: dict[str, Any]) -> None:
        self.columns, self.attrs = columns, attrs

    def __len__(self) -> int:
        return len(self.columns["tick"])

    @property
    def empty(self) -> bool:
        return len(self) == 0

    def __contains__(self, name: object) -> bool:
        return name in self.columns

    def __getitem__(self, name: str) -> _Column:
        return _Column(self.columns[name])


class _Column:
    def __init__(self, values: Any) -> None:
        self.values = values

    def to_numpy(self) -> Any:
        return self.values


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

"""``daq schedule``'s engine side: a list of trials run into a campaign folder.

A schedule is a list plan (:mod:`daq.campaign.listplan`; ``daq schedule --keys`` lists its
keys, :mod:`daq.campaign.keys`), or any grid plan, whose points become its runs
(:mod:`daq.campaign.plan`). :func:`run_schedule` runs it through the campaign engine
(:mod:`daq.campaign.engine`) into a :class:`~daq.campaign.store.RecordingStore`: a recording
per run and the manifest (:mod:`daq.campaign.manifest`) kept as each trial starts and ends,
so an interrupted campaign can be resumed and finished trials are never run again. A trial
that ends early stops it unless asked to keep going, and on a real limb it rests between
trials so the coils cool. ``jobs`` runs simulated trials side by side in worker processes.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from daq.campaign import engine
from daq.campaign.executors import Executor, InlineExecutor, ProcessExecutor
from daq.campaign.keys import DriverKeys as DriverKeys  # re-exported: the old home
from daq.campaign.keys import RunKeys as RunKeys
from daq.campaign.keys import keys_markdown as keys_markdown
from daq.campaign.keys import schedule_keys as schedule_keys
from daq.campaign.listplan import PlannedRun as PlannedRun
from daq.campaign.listplan import Schedule as Schedule
from daq.campaign.listplan import parse_schedule as parse_schedule
from daq.campaign.listplan import with_driver
from daq.campaign.manifest import folder_lock, read_manifest
from daq.campaign.plan import SCHEDULES, read_schedule
from daq.campaign.plans import shipped_plans
from daq.campaign.rest import HARDWARE_REST_S as HARDWARE_REST_S
from daq.campaign.rest import REAL_LIMB_DRIVERS as REAL_LIMB_DRIVERS
from daq.campaign.rest import REST_POLL_S as REST_POLL_S
from daq.campaign.rest import RestPose as RestPose
from daq.campaign.rest import open_limb as _open_limb
from daq.campaign.rest import rest_seconds
from daq.campaign.rest import wait_for_rest_pose as wait_for_rest_pose
from daq.campaign.stopping import STOP_SIGNALS as STOP_SIGNALS
from daq.campaign.store import SET_ASIDE as SET_ASIDE
from daq.campaign.store import RecordingStore, Resting, Run, _check_against_plan
from daq.campaign.store import ScheduleRun as ScheduleRun
from daq.campaign.store import newest_campaign as newest_campaign
from daq.campaign.trials import PlannedTrial
from daq.core.errors import ConfigError
from daq.trial.spec import TrialSpec, output_target

if TYPE_CHECKING:
    from daq.core.clock import Clock
    from daq.core.driver import Driver
    from daq.core.samples import Subscriber
    from daq.trial.runner import RunReport

log = logging.getLogger(__name__)


def builtin_schedules() -> dict[str, str]:
    """Shipped schedules by name, with their first comment line as a summary."""
    return shipped_plans(SCHEDULES)


def load_schedule(
    name_or_path: str, *, driver: str | None = None, driver_options: dict[str, Any] | None = None
) -> Schedule:
    """The schedule, every trial checked; ``driver`` and ``driver_options`` override its own.
    A grid plan's file is a schedule of its points."""
    return with_driver(read_schedule(name_or_path), driver, driver_options)


def effective_settings(run: PlannedTrial, rest_s: float | None = None) -> dict[str, Any]:
    """Every setting of a run as it will apply: defaults resolved (the reference's own
    values, ``plant_units`` as resolved, the rest between trials); None where a setting
    does not apply to this trial (a period for a step)."""
    spec = run.spec
    settings = spec.to_dict() | spec.reference_settings()
    options = dict(settings["driver_options"])
    if spec.driver == "sim":
        options = {
            "plant": "built-in (calibrated)",
            "plant_sample": 0,
            "faults": [],
            "disturbance": [],
        } | options
    elif spec.driver == "serial":
        options = {"baudrate": 115_200} | options
    settings["driver_options"] = options
    settings |= msgspec.to_builtins(run.keys)
    settings["rest_before_s"] = rest_seconds(rest_s, spec)
    return settings


def auto_jobs(to_run: Sequence[Run], rest_s: float | None = None) -> int:
    """Worker processes for a schedule left to choose: one per CPU this process may use,
    at most one per trial, if every trial runs on simulated time and no rest between trials
    was asked for; else one (a real limb's trials run one after another, with rests)."""
    if len(to_run) < 2 or rest_s or any(planned.spec.uses_wall_clock for _, planned in to_run):
        return 1
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(cpus or 1, len(to_run)))


def _check_parallel(to_run: Sequence[Run]) -> None:
    for number, planned in to_run:
        if planned.spec.uses_wall_clock:
            raise ConfigError(
                f"--jobs runs simulated trials side by side; run {number} ({planned.name}) "
                f"runs on the wall clock (driver {planned.spec.driver!r}"
                f"{', realtime' if planned.spec.realtime else ''}): run it with --jobs 1"
            )


def run_schedule(
    plan: Schedule,
    folder: Path,
    *,
    rest_s: float | None = None,
    keep_going: bool = False,
    resume: bool = False,
    retry_aborted: bool = False,
    subscribers: Callable[[], Sequence[Subscriber]] = tuple,
    on_trial: Callable[[int, RunReport], None] | None = None,
    on_progress: Callable[[engine.Progress], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
    open_limb: Callable[[TrialSpec], tuple[Driver, Clock]] = _open_limb,
    jobs: int | None = 1,
) -> ScheduleRun:
    """Run every trial of ``plan`` into ``folder``, in order, keeping its manifest.

    ``resume`` continues the campaign already in ``folder``: runs its manifest shows
    finished are not run again (a safety stop counts as finished unless ``retry_aborted``);
    the others are, their recordings moved to ``set-aside/``. A plan that differs from the
    one the manifest ran is an error. Without ``resume``, a folder holding a manifest is
    an error.

    Between trials it rests ``rest_s`` (default: :data:`HARDWARE_REST_S` on a real limb, none
    on the simulated one), then, for a run with ``rest_until_within_deg``, waits for the
    limb's rest pose (``open_limb`` makes the driver to read it through). A trial that ends
    early raises :class:`ScheduleStoppedError` at once, unless ``keep_going``; then it is
    listed in the result's ``failures``. A Ctrl-C, SIGTERM or SIGHUP stops the schedule with
    :class:`~daq.core.errors.InterruptedByUserError`, no row left ``running``. ``subscribers``
    makes each trial's extra subscribers (a progress display); with ``jobs`` > 1,
    ``on_progress`` is told how many trials are done as each ends instead. The folder is
    locked for the run (:func:`~daq.campaign.manifest.folder_lock`): a second process is
    refused.

    ``jobs`` > 1 runs the trials in that many worker processes (simulated trials only; no
    rests, since no limb warms up, and no ``subscribers``); the manifest keeps run order.
    ``jobs=None`` picks (:func:`auto_jobs`): one process per CPU, at most one per trial, when
    every trial to run is simulated and no ``rest_s`` is asked for; else one.
    """
    if rest_s is not None and not (math.isfinite(rest_s) and rest_s >= 0):
        raise ConfigError(f"--rest must be a number of seconds >= 0, got {rest_s:g}")
    if jobs is not None and not (isinstance(jobs, int) and jobs >= 1):
        raise ConfigError(f"--jobs must be a whole number >= 1, got {jobs!r}")
    if output_target(folder)[1]:
        raise ConfigError(f"--out {folder}: a schedule records to a folder, not one .mcap file")
    resting = Resting(rest_s, sleep, open_limb, subscribers)
    with folder_lock(folder):  # one process at a time runs trials into a campaign folder
        store = RecordingStore(
            plan,
            folder,
            read_manifest(folder),
            on_trial=on_trial,
            keep_going=keep_going,
            resting=resting,
        )
        to_run = _to_run(plan, store, folder, resume, retry_aborted)
        executor = _executor(to_run, jobs, rest_s)
        progress = engine.Progress(len(plan.runs), skipped=len(plan.runs) - len(to_run))
        # In this process each trial shows its own progress (``subscribers``); in workers,
        # the campaign's count of trials done is what there is to show.
        shown = None if executor.in_process else on_progress
        engine.run(to_run, store, executor, progress, on_progress=shown)
        return store.result()


def _to_run(
    plan: Schedule, store: RecordingStore, folder: Path, resume: bool, retry_aborted: bool
) -> list[Run]:
    """The runs left to do; a resumed campaign's manifest rewritten with its set-asides."""
    if store.rows and not resume:
        raise ConfigError(
            f"{folder} already holds a campaign (manifest.jsonl): continue it with "
            "--resume, or choose another --out"
        )
    if resume and not store.rows:
        raise ConfigError(f"{folder} holds no campaign to resume (no manifest.jsonl)")
    _check_against_plan(plan, store.rows, folder)
    to_run = store.to_run(retry_aborted)
    if resume:
        store.write()
        log.info("resuming %s: %d of %d runs to do", folder, len(to_run), len(plan.runs))
    return to_run


def _executor(to_run: Sequence[Run], jobs: int | None, rest_s: float | None) -> Executor:
    if jobs is None:
        jobs = auto_jobs(to_run, rest_s)
    elif jobs > 1:
        _check_parallel(to_run)
    return ProcessExecutor(jobs) if jobs > 1 else InlineExecutor()

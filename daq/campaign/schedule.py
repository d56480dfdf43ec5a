"""Schedules: lists of trials in a TOML file, checked whole before anything runs.

```toml
[defaults]            # applies to every trial below
controller = "svd-hanus"
ki = 1.5

[[trial]]
label = "kp2-60s"
kp = 2.0
reference = "paper"
period_s = 60
duration_s = 61
repeat = 3            # runs kp2-60s-r1, -r2, -r3 with seeds 0, 1, 2
```

Keys (:func:`schedule_keys`, ``daq schedule --keys``) are the :class:`~daq.trial.spec.TrialSpec`
fields, ``safety`` (a table of safety limits), the driver options of :class:`DriverKeys`
(``faults``, ``plant``, ``port``, …) and how to run the entry, :class:`RunKeys` (``repeat``,
``rest_until_within_deg``, ``rest_timeout_s``). A name without ``.toml`` picks a schedule
shipped with daq (``daq schedule --list``).

:func:`run_schedule` runs one into a campaign folder, keeping its manifest
(:mod:`daq.campaign.manifest`) as each trial starts and ends, so an interrupted campaign can be
resumed: finished trials are never run again. A trial that ends early stops it unless asked
to keep going, and on a real limb it rests between trials so the coils cool.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
import re
import signal
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from daq.campaign.keys import LINK_ADDRESS_OPTIONS, _check_known_keys, _KeyLines
from daq.campaign.keys import DriverKeys as DriverKeys  # re-exported: the old home
from daq.campaign.keys import RunKeys as RunKeys
from daq.campaign.keys import keys_markdown as keys_markdown
from daq.campaign.keys import schedule_keys as schedule_keys
from daq.campaign.manifest import (
    CRASHED,
    INTERRUPTED,
    RUNNING,
    ManifestRow,
    folder_lock,
    read_manifest,
    sha256_of,
    utc_now,
    write_manifest,
)
from daq.campaign.plans import read_plan, shipped_plans
from daq.core.errors import (
    ConfigError,
    DaqError,
    InputFileError,
    InterruptedByUserError,
    OutputError,
    ScheduleStoppedError,
    SettingError,
    TrialEndedError,
)
from daq.core.samples import Subscriber
from daq.core.signals import STOPPING, handlers_for
from daq.trial.spec import TrialResult, TrialSpec, output_target

if TYPE_CHECKING:
    from daq.core.clock import Clock
    from daq.core.driver import Driver
    from daq.trial.runner import RunReport

log = logging.getLogger(__name__)

HARDWARE_REST_S = 30.0
"""Between trials on a real limb: several of the coils' cooling time constants (1-5 s)."""

REAL_LIMB_DRIVERS = frozenset({"serial", "ble"})
"""Drivers with coils that warm up: only their trials rest (a simulated limb, even on the
wall clock, starts every trial cold and at rest; a replay has no coils)."""

STOP_SIGNALS: dict[int, str] = {signal.SIGINT: "Ctrl-C", **STOPPING}
"""The signals that stop a schedule: each ends the trial running as Ctrl-C does."""

SIGNAL_POLL_S = 0.2
"""How often a parallel schedule looks for a stop signal while its workers run trials."""

SET_ASIDE = "set-aside"
"""The campaign's subfolder for recordings of trials that were run again."""


@dataclass(frozen=True)
class PlannedRun:
    """One run of a schedule: a trial spec (labelled and seeded for its repetition) and
    how to run it."""

    spec: TrialSpec
    keys: RunKeys
    entry: int
    """The [[trial]] it comes from, from 1."""
    repetition: int | None = None
    """Which repetition it is (from 1), or None for a trial not repeated."""

    @property
    def name(self) -> str:
        return self.spec.label or self.spec.reference


@dataclass(frozen=True)
class Schedule:
    name: str
    source: str
    runs: tuple[PlannedRun, ...]
    given: str = ""
    """How the user named it (a file path or a shipped name), for the hints printed."""

    @property
    def trials(self) -> tuple[TrialSpec, ...]:
        return tuple(run.spec for run in self.runs)


def builtin_schedules() -> dict[str, str]:
    """Shipped schedules by name, with their first comment line as a summary."""
    return shipped_plans("daq.campaign.schedules")


def load_schedule(
    name_or_path: str, *, driver: str | None = None, driver_options: dict[str, Any] | None = None
) -> Schedule:
    """The schedule, every trial checked; ``driver`` and ``driver_options`` override its own."""
    schedule = _read_schedule(name_or_path)
    if driver is None and not driver_options:
        return schedule
    runs = []
    for run in schedule.runs:
        spec = run.spec
        options = dict(spec.driver_options) | (driver_options or {})
        try:
            changed = spec.with_changes(driver=driver or spec.driver, driver_options=options)
            changed.check()
        except (ConfigError, InputFileError) as exc:
            raise ConfigError(f"{schedule.source}: trial {run.entry}: {exc}") from None
        runs.append(PlannedRun(changed, run.keys, run.entry, run.repetition))
    return Schedule(schedule.name, schedule.source, tuple(runs), schedule.given)


def _read_schedule(name_or_path: str) -> Schedule:
    text, name, source = read_plan(
        name_or_path, "daq.campaign.schedules", kind="schedule", missing="no such schedule file"
    )
    return parse_schedule(text, name, source, given=name_or_path)


def parse_schedule(text: str, name: str, source: str, *, given: str = "") -> Schedule:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(source, f"is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"defaults", "trial"})
    if unknown:
        raise InputFileError(
            source, f"unknown section {unknown[0]!r}; expected [defaults] and [[trial]]"
        )
    defaults: dict[str, Any] = data.get("defaults", {})
    entries = data.get("trial", [])
    if not isinstance(defaults, dict) or not isinstance(entries, list):
        raise InputFileError(source, "[defaults] must be a table and [[trial]] an array of tables")
    if not entries:
        raise InputFileError(source, "has no [[trial]] entries")
    if "safety" in defaults and not isinstance(defaults["safety"], dict):
        raise InputFileError(source, "[defaults] safety must be a table of limits")
    lines = _KeyLines(text)
    _check_known_keys(defaults, "[defaults]", functools.partial(lines.find, "defaults"), source)
    runs: list[PlannedRun] = []
    for number, entry in enumerate(entries, start=1):
        where = f"{source}: trial {number}"
        if isinstance(entry, dict):
            label = entry.get("label", "")
            _check_known_keys(
                entry,
                f"trial {number}" + (f" ({label})" if label else ""),
                functools.partial(lines.find, number),
                source,
            )
        runs += _check_entry(defaults, entry, where, number)
    _check_unique_labels(runs, lines, source)
    return Schedule(name, source, tuple(runs), given or name)


def _check_unique_labels(runs: Sequence[PlannedRun], lines: _KeyLines, source: str) -> None:
    """Two runs with one label would share a name in the manifest and the report (a
    schedule is refused rather than have the second renamed)."""
    first: dict[str, PlannedRun] = {}
    for run in runs:
        label = run.spec.label
        if not label:
            continue
        if label not in first:
            first[label] = run
            continue
        places = " and ".join(_label_place(planned, lines) for planned in (first[label], run))
        raise ConfigError(
            f"{source}: label {label!r} is given twice, by {places}; "
            "each trial's label must be its own"
        )


def _label_place(run: PlannedRun, lines: _KeyLines) -> str:
    line = lines.find(run.entry, "label") or lines.find("defaults", "label")
    place = f"trial {run.entry}" + (f" (line {line})" if line is not None else "")
    return place + (f", repetition {run.repetition}" if run.repetition is not None else "")


def _check_entry(defaults: dict[str, Any], entry: Any, where: str, number: int) -> list[PlannedRun]:
    """An entry's runs: its spec checked, then repeated as its ``repeat`` asks."""
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: each [[trial]] must be a table of settings")
    merged = defaults | entry
    run_names = {info.name for info in msgspec.structs.fields(RunKeys)}
    run_values = {key: merged.pop(key) for key in run_names & set(merged)}
    label = entry.get("label", "")
    if label:
        where = f"{where} ({label})"
    try:
        keys = msgspec.convert(run_values, RunKeys, strict=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{where}: {_plain(exc)}") from None
    _check_run_keys(keys, where)
    spec = _check_trial(
        {k: v for k, v in defaults.items() if k not in run_names},
        {k: v for k, v in entry.items() if k not in run_names},
        where,
    )
    if keys.repeat == 1:
        return [PlannedRun(spec, keys, number)]
    runs = []
    for repetition in range(1, keys.repeat + 1):
        suffix = f"r{repetition}"
        try:
            repeated = spec.with_changes(
                label=f"{spec.label}-{suffix}" if spec.label else suffix,
                seed=spec.seed + repetition - 1,
            )
        except ConfigError as exc:
            raise ConfigError(f"{where}: repetition {repetition}: {exc}") from None
        runs.append(PlannedRun(repeated, keys, number, repetition))
    return runs


def _check_run_keys(keys: RunKeys, where: str) -> None:
    try:
        keys.check()
    except SettingError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _plain(error: msgspec.ValidationError) -> str:
    """msgspec's "Expected `int`, got `float` - at `$.repeat`" as "repeat: expected int…"."""
    text = str(error)
    at = re.search(r" - at `\$\.?(.*)`", text)
    return f"{at.group(1)}: {text[: at.start()].lower()}" if at else text


def _check_trial(defaults: dict[str, Any], entry: Any, where: str) -> TrialSpec:
    """One trial's spec from its entry over the defaults: driver keys go into
    ``driver_options``; anything else must be a :class:`TrialSpec` field."""
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: each [[trial]] must be a table of settings")
    if "safety" in entry and not isinstance(entry["safety"], dict):
        raise ConfigError(f"{where}: safety must be a table of limits")
    label = entry.get("label", "")
    if label and not where.endswith(f"({label})"):
        where = f"{where} ({label})"
    merged = defaults | entry
    if "safety" in defaults and "safety" in entry:
        merged["safety"] = defaults["safety"] | entry["safety"]
    try:
        merged = _with_driver_keys(merged)
        spec = TrialSpec.from_mapping(merged, where=where)
        spec.check()
    except ConfigError as exc:
        message = str(exc)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from None
    except InputFileError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return spec


def _with_driver_keys(settings: dict[str, Any]) -> dict[str, Any]:
    """Driver keys given on their own, moved into ``driver_options``."""
    names = {info.name for info in msgspec.structs.fields(DriverKeys)}
    given = {key: settings[key] for key in names & set(settings)}
    if not given:
        return settings
    try:
        msgspec.convert(given, DriverKeys, strict=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(_plain(exc)) from None
    options = settings.get("driver_options", {})
    if not isinstance(options, dict):
        raise ConfigError("driver_options must be a table")
    twice = sorted(set(given) & set(options))
    if twice:
        raise ConfigError(f"{twice[0]} is given both on its own and in driver_options")
    rest = {key: value for key, value in settings.items() if key not in given}
    return rest | {"driver_options": options | given}


# -- what a dry run shows -----------------------------------------------------------------


def effective_settings(run: PlannedRun, rest_s: float | None = None) -> dict[str, Any]:
    """Every setting of a run as it will apply: defaults resolved (the reference's own
    values, ``plant_units`` as resolved, the rest between trials); None where a setting
    does not apply to this trial (a period for a step)."""
    spec = run.spec
    settings = spec.to_dict()
    reference = spec.make_reference()
    window = getattr(reference, "window", None)
    settings |= {
        "amplitude_deg": getattr(reference, "amplitude_deg", None),
        "period_s": getattr(reference, "period_s", None),
        "step_on_s": getattr(reference, "on_s", None),
        "step_off_s": getattr(reference, "off_s", None),
        "step_window_start_s": window[0] if window is not None else None,
        "hold_deg": list(spec.hold_deg) if spec.hold_deg else None,
        "setpoints": [list(row) for row in spec.setpoints] if spec.setpoints else None,
    }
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
    settings["rest_before_s"] = _rest_seconds(rest_s, spec)
    return settings


# -- running -------------------------------------------------------------------------------


@dataclass
class ScheduleRun:
    """What running a schedule gave: a report per trial run, and the trials that ended early."""

    folder: Path
    reports: list[RunReport] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    recordings: list[Path] = field(default_factory=list)
    """The campaign's recordings in run order (one per run; earlier sessions' included)."""

    def raise_for_failures(self) -> None:
        if self.failures:
            raise ScheduleStoppedError(
                f"{len(self.failures)} trial(s) ended early: {'; '.join(self.failures)}"
            )


def newest_campaign(plan: Schedule, root: Path = Path("runs")) -> Path:
    """The newest campaign folder of ``plan`` under ``root`` (by the start time in its
    name) that has a manifest: what ``--resume`` continues when no ``--out`` is given."""
    found = sorted(
        path
        for path in root.glob(f"{plan.name}-*")
        if path.is_dir() and (path / "manifest.jsonl").exists()
    )
    if not found:
        raise ConfigError(
            f"no campaign of {plan.name} to resume under {root}/ (none has a manifest); "
            "give its folder with --out"
        )
    return found[-1]


def _comparable(settings: Mapping[str, Any]) -> dict[str, Any]:
    options = settings.get("driver_options") or {}
    kept = {k: v for k, v in options.items() if k not in LINK_ADDRESS_OPTIONS}
    plain: dict[str, Any] = json.loads(json.dumps(dict(settings) | {"driver_options": kept}))
    return plain


def _check_against_plan(plan: Schedule, rows: Sequence[ManifestRow], folder: Path) -> None:
    """Every row of the manifest is a run of this plan, with the settings it has now."""
    for row in rows:
        if not 1 <= row.run <= len(plan.runs):
            raise ConfigError(
                f"{folder} does not hold a campaign of this plan: its manifest has run "
                f"{row.run} ({row.label}) and the plan {len(plan.runs)} runs; "
                "run the plan into a new --out folder"
            )
        planned = plan.runs[row.run - 1]
        was, now = _comparable(row.settings), _comparable(planned.spec.to_dict())
        if was != now:
            changed = sorted(key for key in was.keys() | now.keys() if was.get(key) != now.get(key))
            key = changed[0]
            raise ConfigError(
                f"the plan changed since {folder} was run: run {row.run} ({row.label}) "
                f"{key} was {was.get(key)!r}, now {now.get(key)!r}; resume with the plan "
                "as it was, or run it into a new --out folder"
            )


def _to_redo(row: ManifestRow, retry_aborted: bool) -> bool:
    if row.outcome == "success":
        return False
    if row.outcome == "abort":  # a safety stop: rerun only when asked
        return retry_aborted
    return True  # interrupted, crashed (still "running"), link lost or failed


def _set_aside(folder: Path, row: ManifestRow) -> ManifestRow:
    """Move the recording of a run about to be run again into ``set-aside/``, renamed so
    that ``daq report`` on the campaign leaves it out; the row says where it went."""
    outcome = CRASHED if row.outcome == RUNNING else row.outcome
    reason = "the process ended mid-trial" if row.outcome == RUNNING else row.reason
    source = folder / row.file
    if not source.exists():
        return dataclasses.replace(row, outcome=outcome, reason=reason)
    kind = "partial" if row.outcome in (RUNNING, INTERRUPTED) else row.outcome
    target = folder / SET_ASIDE / f"{Path(row.file).name}.{kind}"
    counter = 1
    while target.exists():
        target = target.with_name(f"{Path(row.file).name}.{kind}~{counter}")
        counter += 1
    target.parent.mkdir(exist_ok=True)
    source.rename(target)
    moved = str(target.relative_to(folder))
    log.info("run %d (%s): its %s recording is kept as %s", row.run, row.label, kind, moved)
    return dataclasses.replace(row, outcome=outcome, reason=reason, set_aside=moved)


def _open_limb(spec: TrialSpec) -> tuple[Driver, Clock]:
    from daq.core.clock import WallClock
    from daq.drivers import make_driver

    clock = WallClock()
    return make_driver(spec.driver, clock, spec.driver_options, spec.seed), clock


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
    makes each trial's extra subscribers (a progress display). The folder is locked for the
    run (:func:`~daq.campaign.manifest.folder_lock`): a second process is refused.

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
    with folder_lock(folder):  # one process at a time runs trials into a campaign folder
        campaign = _Campaign(plan, folder, read_manifest(folder), on_trial, keep_going)
        if campaign.rows and not resume:
            raise ConfigError(
                f"{folder} already holds a campaign (manifest.jsonl): continue it with "
                "--resume, or choose another --out"
            )
        if resume and not campaign.rows:
            raise ConfigError(f"{folder} holds no campaign to resume (no manifest.jsonl)")
        _check_against_plan(plan, campaign.rows, folder)
        to_run = campaign.to_run(retry_aborted)
        if jobs is None:
            jobs = auto_jobs(to_run, rest_s)
        elif jobs > 1:
            _check_parallel(to_run)
        if resume:
            write_manifest(folder, campaign.rows)
            log.info("resuming %s: %d of %d runs to do", folder, len(to_run), len(plan.runs))
        if jobs > 1:
            _run_parallel(campaign, to_run, jobs)
        else:
            with _stop_signals_raised():
                _run_in_turn(campaign, to_run, rest_s, subscribers, sleep, open_limb)
        return campaign.result()


def _run_in_turn(
    campaign: _Campaign,
    to_run: Sequence[tuple[int, PlannedRun]],
    rest_s: float | None,
    subscribers: Callable[[], Sequence[Subscriber]],
    sleep: Callable[[float], None],
    open_limb: Callable[[TrialSpec], tuple[Driver, Clock]],
) -> None:
    """The runs one after another in this process, resting between them as asked. A stop
    signal ends the trial running (it comes back interrupted); between trials, it stops the
    schedule as it is."""
    plan, folder = campaign.plan, campaign.folder
    try:
        for number, planned in to_run:
            if campaign.rows:  # not the campaign's very first trial: the limb may be warm
                _rest(_rest_seconds(rest_s, planned.spec), sleep)
                _wait_for_rest_pose(planned, open_limb)
            campaign.run_one(number, planned, subscribers())
    except (KeyboardInterrupt, _Terminated) as exc:
        by = _stopped_by(exc)
        raise InterruptedByUserError(
            by,
            f"interrupted by {by} between trials; the coils were off; {_resume_hint(plan, folder)}",
        ) from None


class _Campaign:
    """The manifest's rows as the schedule runs: which run each latest row belongs to,
    rows started and finished (each written at once), the reports gathered."""

    def __init__(
        self,
        plan: Schedule,
        folder: Path,
        rows: list[ManifestRow],
        on_trial: Callable[[int, RunReport], None] | None,
        keep_going: bool,
    ) -> None:
        self.plan, self.folder, self.rows = plan, folder, rows
        self.on_trial, self.keep_going = on_trial, keep_going
        self.latest: dict[int, int] = {row.run: index for index, row in enumerate(rows)}
        """Each run's latest row, by its index in ``rows``."""
        self.outcome = ScheduleRun(folder)
        self.reserved: set[Path] = set()
        """Recording paths handed out but perhaps not created yet (parallel runs)."""

    def to_run(self, retry_aborted: bool) -> list[tuple[int, PlannedRun]]:
        """The runs left to do, in order; recordings of runs to do again are set aside."""
        to_run = []
        for number, planned in enumerate(self.plan.runs, start=1):
            index = self.latest.get(number)
            if index is not None and not _to_redo(self.rows[index], retry_aborted):
                row = self.rows[index]
                if row.outcome == "abort":
                    log.warning(
                        "run %d (%s) was stopped by a safety check (%s); not run again "
                        "(--retry-aborted would)",
                        number,
                        row.label,
                        row.reason,
                    )
                else:
                    log.info("run %d (%s): done, not run again", number, row.label)
                continue
            if index is not None:
                self.rows[index] = _set_aside(self.folder, self.rows[index])
            to_run.append((number, planned))
        return to_run

    def spec_of(self, index: int) -> TrialSpec:
        """The trial spec of the run that row ``index`` is for."""
        return self.plan.runs[self.rows[index].run - 1].spec

    def start(self, number: int, planned: PlannedRun) -> tuple[int, Path]:
        """A ``running`` row for the run, written; (its index, the recording's path). If the
        manifest cannot be written, the row is not kept either."""
        from daq.trial.runner import prepare

        log.info("[%d/%d] %s", number, len(self.plan.runs), planned.name)
        path = prepare(planned.spec, self.folder)
        counter = 1
        while path in self.reserved:  # a parallel run took the name a moment ago
            path = path.with_name(f"{path.stem.rsplit('~', 1)[0]}~{counter}.mcap")
            counter += 1
        row = ManifestRow(
            run=number,
            label=planned.spec.label,
            settings=planned.spec.to_dict(),
            file=str(path.relative_to(self.folder)),
            outcome=RUNNING,
            reason="",
            sha256=None,
            started_utc=utc_now(),
            ended_utc=None,
        )
        write_manifest(self.folder, [*self.rows, row])
        self.reserved.add(path)
        self.rows.append(row)
        self.latest[number] = len(self.rows) - 1
        return len(self.rows) - 1, path

    def run_one(self, number: int, planned: PlannedRun, subscribers: Sequence[Subscriber]) -> None:
        """Run one trial in this process, its row written as it starts and ends. A stop
        signal that comes while the manifest is written waits for it; one that comes in the
        instant between the trial's end and its row's update (or as its row was written,
        before it began) marks the row interrupted on its way out."""
        from daq.trial.runner import run_only, summarise

        index: int | None = None
        try:
            with _signals_held():
                index, path = self.start(number, planned)
            result, before = run_only(planned.spec, path, subscribers=subscribers)
            with _signals_held():
                self.finish(index, summarise(planned.spec, result, before))
        except DaqError as exc:  # the limb could not be reached, or the recording not read
            if index is not None and self.rows[index].outcome == RUNNING:
                with _signals_held():
                    self.failed(index, exc)
            raise
        except (KeyboardInterrupt, _Terminated) as exc:
            if index is not None and self.rows[index].outcome == RUNNING:
                with _signals_held():
                    self.abandoned(index, _stopped_by(exc))
            raise

    def failed(self, index: int, error: BaseException) -> None:
        row = self.rows[index]
        self.rows[index] = row.finished("fail", str(error), _digest(self.folder / row.file))
        write_manifest(self.folder, self.rows)

    def abandoned(self, index: int, by: str) -> None:
        """The row of a trial a stop signal left without its outcome: interrupted."""
        row = self.rows[index]
        self.rows[index] = row.finished(
            INTERRUPTED, f"interrupted ({by})", _digest(self.folder / row.file)
        )
        write_manifest(self.folder, self.rows)

    def finish(self, index: int, report: RunReport) -> None:
        """Record how the run ended; raise as the schedule should stop, if it should."""
        row, result = self.rows[index], report.result
        outcome = INTERRUPTED if result.interrupted is not None else result.exit_status
        self.rows[index] = row.finished(outcome, result.reason, _digest(result.path))
        write_manifest(self.folder, self.rows)
        self.outcome.reports.append(report)
        if self.on_trial is not None:
            self.on_trial(row.run, report)
        total, hint = len(self.plan.runs), _resume_hint(self.plan, self.folder)
        try:
            report.raise_for_outcome()
        except InterruptedByUserError as exc:
            raise InterruptedByUserError(
                exc.by, f"run {row.run} of {total} interrupted: {exc}; {hint}"
            ) from None
        except TrialEndedError as exc:
            self.outcome.failures.append(f"trial {row.run}: {exc}")
            if not self.keep_going:
                raise ScheduleStoppedError(
                    f"stopped after trial {row.run} of {total}: {exc}; {hint}"
                ) from None

    def result(self) -> ScheduleRun:
        recordings = [self.folder / self.rows[self.latest[n]].file for n in sorted(self.latest)]
        self.outcome.recordings = [path for path in recordings if path.exists()]
        return self.outcome


def auto_jobs(to_run: Sequence[tuple[int, PlannedRun]], rest_s: float | None = None) -> int:
    """Worker processes for a schedule left to choose: one per CPU this process may use,
    at most one per trial, if every trial runs on simulated time and no rest between trials
    was asked for; else one (a real limb's trials run one after another, with rests)."""
    if len(to_run) < 2 or rest_s or any(planned.spec.uses_wall_clock for _, planned in to_run):
        return 1
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(cpus or 1, len(to_run)))


def _check_parallel(to_run: Sequence[tuple[int, PlannedRun]]) -> None:
    for number, planned in to_run:
        if planned.spec.uses_wall_clock:
            raise ConfigError(
                f"--jobs runs simulated trials side by side; run {number} ({planned.name}) "
                f"runs on the wall clock (driver {planned.spec.driver!r}"
                f"{', realtime' if planned.spec.realtime else ''}): run it with --jobs 1"
            )


def _run_parallel(campaign: _Campaign, to_run: Sequence[tuple[int, PlannedRun]], jobs: int) -> None:
    """Run simulated trials in ``jobs`` worker processes, at most ``jobs`` at a time, so
    the manifest's ``running`` rows are the trials running. A stop signal (Ctrl-C, SIGTERM,
    SIGHUP) reaches the workers' trials too (they end as interrupted, recordings closed);
    the schedule waits for them, records them, and stops.

    Here a stop signal only sets a flag, which the schedule looks at between waits: raised
    as an exception it could land inside the pool's own locking and leave it stuck."""
    import multiprocessing

    waiting = list(to_run)
    running: dict[concurrent.futures.Future[Finished], int] = {}
    stop: BaseException | None = None
    signalled: list[int] = []
    passed_on = False
    warmed = False
    # Forked workers start with what this process has imported (numpy, the controllers, the
    # simulated limb): seconds saved per worker. Elsewhere, or with threads running (a fork
    # copies only the calling thread), a fresh interpreter per worker.
    methods = multiprocessing.get_all_start_methods()
    single = threading.active_count() == 1
    context = multiprocessing.get_context("fork" if "fork" in methods and single else "spawn")
    with (
        _stop_signals_flagged(signalled),
        concurrent.futures.ProcessPoolExecutor(
            jobs, mp_context=context, initializer=_worker_start
        ) as pool,
    ):
        while waiting or running:
            while waiting and len(running) < jobs and stop is None and not signalled:
                number, planned = waiting.pop(0)
                try:
                    index, path = campaign.start(number, planned)
                except DaqError as exc:  # the manifest cannot be written: start no more
                    stop = exc
                    break
                running[pool.submit(_worker_trial, planned.spec, path)] = index
            if not running:
                break
            if not warmed:
                # What reading a recording back for its report needs (pandas): imported
                # while the first trials run, not after the first one ends (its worker
                # would wait for it) nor before the fork (the workers do not need it).
                import pandas  # noqa: F401

                import daq.analysis.report  # noqa: F401

                warmed = True
            done, _ = concurrent.futures.wait(
                running, timeout=SIGNAL_POLL_S, return_when=concurrent.futures.FIRST_COMPLETED
            )
            if signalled and not passed_on:
                passed_on = True
                by = STOP_SIGNALS[signalled[0]]
                if signalled[0] != signal.SIGINT:  # a terminal's Ctrl-C reached them already
                    for worker in multiprocessing.active_children():
                        if worker.pid is not None:
                            os.kill(worker.pid, signalled[0])
                stop = InterruptedByUserError(
                    by, f"interrupted by {by}; {_resume_hint(campaign.plan, campaign.folder)}"
                )
            for future in done:  # every finished trial recorded, after a stop too
                error = _collect(campaign, running.pop(future), future)
                stop = stop or error
    if stop is not None:
        raise stop


class _Terminated(BaseException):
    """SIGTERM or SIGHUP (its name the argument) outside a trial: handled as Ctrl-C is."""


def _stopped_by(stop: KeyboardInterrupt | _Terminated) -> str:
    return stop.args[0] if isinstance(stop, _Terminated) else "Ctrl-C"


@contextlib.contextmanager
def _stop_signals_raised() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`_Terminated` in the block, as Ctrl-C raises
    KeyboardInterrupt (a trial takes them over while it runs, and gives them back)."""

    def terminated(signum: int, frame: object) -> None:
        raise _Terminated(STOP_SIGNALS[signum])

    with handlers_for(dict.fromkeys((signal.SIGTERM, signal.SIGHUP), terminated)):
        yield


@contextlib.contextmanager
def _stop_signals_flagged(signalled: list[int]) -> Iterator[None]:
    """Every stop signal appended to ``signalled`` in the block, and nothing raised."""
    with handlers_for(dict.fromkeys(STOP_SIGNALS, lambda signum, frame: signalled.append(signum))):
        yield


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Stop signals wait while the block writes the manifest; the first that came is
    delivered after it, unless the block raised (the schedule stops then anyway)."""
    arrived: list[int] = []
    with _stop_signals_flagged(arrived):
        yield
    if arrived:
        signal.raise_signal(arrived[0])


Finished = tuple[TrialResult, tuple[str, ...]]
"""What a worker sends back: the trial's result and the warnings it logged before it."""


def _collect(
    campaign: _Campaign, index: int, future: concurrent.futures.Future[Finished]
) -> DaqError | None:
    """A finished worker's trial, reported on, into the manifest; the error that should
    stop the schedule, if any."""
    from daq.trial.runner import summarise

    hint = _resume_hint(campaign.plan, campaign.folder)
    try:
        result, before = future.result()
        report = summarise(campaign.spec_of(index), result, before)  # pandas: here only
    except Exception as exc:  # the worker could not run it (an error, a lost worker)
        run = campaign.rows[index].run
        try:
            campaign.failed(index, exc)
        except OutputError as unwritten:
            return ScheduleStoppedError(f"run {run} failed in its worker: {exc}; {unwritten}")
        return ScheduleStoppedError(f"run {run} failed in its worker: {exc}; {hint}")
    try:
        campaign.finish(index, report)
    except DaqError as exc:
        return exc
    return None


def _worker_start() -> None:
    """A worker holds back stop signals between trials (no traceback from an idle
    process; the schedule's process decides); its trials let them through (see
    :func:`daq.trial.spec.run_trial`), so one sent while a trial starts ends it at once."""
    signal.pthread_sigmask(signal.SIG_BLOCK, set(STOP_SIGNALS))
    # Not the schedule's own handlers, which a forked worker would otherwise start with.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)


def _worker_trial(spec: TrialSpec, path: Path) -> Finished:
    """One trial in a worker; a stop signal during it ends it as ``daq run`` does."""
    from daq.trial.runner import run_only

    return run_only(spec, path)


def _rest_seconds(rest_s: float | None, spec: TrialSpec) -> float:
    """The rest before a trial: ``--rest`` if given, else cooling time on a real limb only."""
    if rest_s is not None:
        return rest_s
    return HARDWARE_REST_S if spec.driver in REAL_LIMB_DRIVERS else 0.0


def _digest(path: Path) -> str | None:
    return sha256_of(path) if path.exists() else None


def _resume_hint(plan: Schedule, folder: Path) -> str:
    return f"`daq schedule {plan.given or plan.name} --resume --out {folder}` continues it"


def _rest(seconds: float, sleep: Callable[[float], None]) -> None:
    if seconds > 0:
        log.info("resting %g s so the coils cool", seconds)
        sleep(seconds)


def _wait_for_rest_pose(
    planned: PlannedRun, open_limb: Callable[[TrialSpec], tuple[Driver, Clock]]
) -> None:
    within = planned.keys.rest_until_within_deg
    if within is None:
        return
    if planned.spec.driver not in REAL_LIMB_DRIVERS:
        log.info("the simulated limb starts every trial at rest: no wait for the rest pose")
        return
    driver, clock = open_limb(planned.spec)
    log.info("waiting (coils off) until the limb is within %g deg of rest", within)
    rest = asyncio.run(wait_for_rest_pose(driver, clock, within, planned.keys.rest_timeout_s))
    if rest.reached:
        log.info("at rest after %.1f s (%s)", rest.waited_s, rest.pose)
    else:
        log.warning(
            "the limb is still at %s after %g s (rest_timeout_s), more than %g deg from "
            "rest; starting %s anyway",
            rest.pose,
            rest.waited_s,
            within,
            planned.name,
        )


@dataclass(frozen=True)
class RestPose:
    """How waiting for the rest pose ended."""

    reached: bool
    waited_s: float
    yaw_deg: float
    pitch_deg: float

    @property
    def pose(self) -> str:
        return f"yaw {self.yaw_deg:.1f} deg, pitch {self.pitch_deg:.1f} deg"


REST_POLL_S = 0.1
"""How often the rest-pose wait reads the sensor (and re-commands the coils off)."""


async def wait_for_rest_pose(
    driver: Driver,
    clock: Clock,
    within_deg: float,
    timeout_s: float,
    *,
    poll_s: float = REST_POLL_S,
) -> RestPose:
    """Connect ``driver`` and read its sensor every ``poll_s`` until both axes are within
    ``within_deg`` of 0, or ``timeout_s`` has passed; every poll commands the coils off, and
    the driver is closed (coils off) however the wait ends."""
    import numpy as np

    off = np.zeros(2)
    await driver.connect()
    try:
        start = clock.now()
        polls = 0
        while True:
            await driver.send(off)
            sample = await driver.read()
            waited = clock.now() - start
            reached = max(abs(sample.yaw_deg), abs(sample.pitch_deg)) <= within_deg
            if reached or waited >= timeout_s:
                return RestPose(reached, waited, sample.yaw_deg, sample.pitch_deg)
            polls += 1
            await clock.sleep_until(start + polls * poll_s)  # absolute: no drift
    finally:
        await driver.close()

"""A campaign's folder: one recording per run, a manifest row per run, resume and set-aside.

The folder holds the recordings and ``manifest.jsonl`` (:mod:`daq.campaign.manifest`): a
row is written as each trial starts and as it ends, so an interrupted campaign can be
resumed, finished trials never run again. A run done again has its old recording moved to
``set-aside/`` (:data:`SET_ASIDE`), named so that ``daq report`` leaves it out. Resuming
checks the plan against the manifest: a campaign is never mixed from two plans.

:class:`RecordingStore` is what the engine (:mod:`daq.campaign.engine`) writes a schedule
through; a sweep's table is the other store (:mod:`daq.campaign.table`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daq.campaign import rest
from daq.campaign.engine import Recorded
from daq.campaign.jobs import Finished, Recording, record_trial
from daq.campaign.keys import LINK_ADDRESS_OPTIONS
from daq.campaign.listplan import Schedule
from daq.campaign.manifest import (
    CRASHED,
    INTERRUPTED,
    RUNNING,
    ManifestRow,
    sha256_of,
    utc_now,
    write_manifest,
)
from daq.campaign.stopping import Terminated, signals_held, stopped_by
from daq.campaign.trials import PlannedTrial
from daq.core.errors import (
    ConfigError,
    DaqError,
    InterruptedByUserError,
    OutputError,
    ScheduleStoppedError,
    TrialEndedError,
)

if TYPE_CHECKING:
    from daq.core.clock import Clock
    from daq.core.driver import Driver
    from daq.core.samples import Subscriber
    from daq.trial.runner import RunReport
    from daq.trial.spec import TrialSpec

log = logging.getLogger(__name__)

SET_ASIDE = "set-aside"
"""The campaign's subfolder for recordings of trials that were run again."""

Run = tuple[int, PlannedTrial]
"""A run of the campaign: its number (from 1) and its planned trial."""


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


@dataclass
class Resting:
    """How a campaign's trials run in this process: the rest before each (after the
    campaign's first), the wait for the rest pose, and each trial's extra subscribers."""

    rest_s: float | None = None
    sleep: Callable[[float], None] = time.sleep
    open_limb: Callable[[TrialSpec], tuple[Driver, Clock]] = rest.open_limb
    subscribers: Callable[[], Sequence[Subscriber]] = tuple


class RecordingStore:
    """The manifest's rows as the campaign runs: which run each latest row belongs to, rows
    started and finished (each written at once), the reports gathered."""

    def __init__(
        self,
        plan: Schedule,
        folder: Path,
        rows: list[ManifestRow],
        *,
        on_trial: Callable[[int, RunReport], None] | None = None,
        keep_going: bool = False,
        resting: Resting | None = None,
    ) -> None:
        self.plan, self.folder, self.rows = plan, folder, rows
        self.on_trial, self.keep_going = on_trial, keep_going
        self.resting = resting or Resting()
        self.latest: dict[int, int] = {row.run: index for index, row in enumerate(rows)}
        """Each run's latest row, by its index in ``rows``."""
        self.index: dict[int, int] = {}
        """The row of each run started in this session, by run number."""
        self.outcome = ScheduleRun(folder)
        self.reserved: set[Path] = set()
        """Recording paths handed out but perhaps not created yet (parallel runs)."""
        self.in_process = True
        self.warmed = False

    @property
    def hint(self) -> str:
        return resume_hint(self.plan, self.folder)

    def to_run(self, retry_aborted: bool) -> list[Run]:
        """The runs left to do, in order; recordings of runs to do again are set aside."""
        to_run = []
        for number, planned in enumerate(self.plan.runs, start=1):
            index = self.latest.get(number)
            if index is not None and not _to_redo(self.rows[index], retry_aborted):
                _log_done(number, self.rows[index])
                continue
            if index is not None:
                self.rows[index] = _set_aside(self.folder, self.rows[index])
            to_run.append((number, planned))
        return to_run

    def write(self) -> None:
        """The manifest as the rows are now (a resumed campaign's, with its set-asides)."""
        write_manifest(self.folder, self.rows)

    # -- the engine's side ----------------------------------------------------------------

    def start(self, work: Run, in_process: bool) -> tuple[Callable[[Any], Any], Any]:
        """Rest (in this process, after the campaign's first trial), then a ``running`` row
        for the run, written while stop signals wait; the trial to run."""
        number, planned = work
        self.in_process = in_process
        if in_process and self.rows:  # not the campaign's very first trial: may be warm
            rest.rest(rest.rest_seconds(self.resting.rest_s, planned.spec), self.resting.sleep)
            rest.wait_for_rest_pose_of(planned, self.resting.open_limb)
        try:
            with signals_held():
                path = self._start_row(number, planned)
        except (KeyboardInterrupt, Terminated) as stop:  # came as the row was written
            self.abandon(work, stopped_by(stop))
            raise
        job = Recording(planned.spec, path)
        if in_process:
            return functools.partial(record_trial, subscribers=self.resting.subscribers()), job
        return record_trial, job

    def _start_row(self, number: int, planned: PlannedTrial) -> Path:
        """A ``running`` row for the run, written; the recording's path. If the manifest
        cannot be written, the row is not kept either."""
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
        self.latest[number] = self.index[number] = len(self.rows) - 1
        return path

    def finish(self, work: Run, result: Finished) -> Recorded:
        """The trial's report (its recording read back), its row written while stop
        signals wait; whether the campaign stops."""
        from daq.trial.runner import summarise

        number, planned = work
        trial, before = result
        error: Exception | None = None
        with signals_held():
            try:
                report = summarise(planned.spec, trial, before)  # pandas: here only
            except Exception as exc:
                error = exc
            else:
                stop = self._finished_row(self.index[number], report)
        if error is not None:
            return self.failed(work, error)
        return Recorded(ok=trial.outcome.ok and trial.interrupted is None, stop=stop)

    def failed(self, work: Run, error: BaseException) -> Recorded:
        """The trial could not be run (the limb not reached, the recording not read, a lost
        worker): its row says so, and the campaign stops."""
        number = work[0]
        index = self.index[number]
        try:
            with signals_held():
                if self.rows[index].outcome == RUNNING:
                    row = self.rows[index]
                    digest = _digest(self.folder / row.file)
                    self.rows[index] = row.finished("fail", str(error), digest)
                    write_manifest(self.folder, self.rows)
        except OutputError as unwritten:
            if self.in_process:
                raise
            stop = ScheduleStoppedError(f"run {number} failed in its worker: {error}; {unwritten}")
            return Recorded(ok=False, stop=stop)
        if self.in_process:
            return Recorded(ok=False, stop=error)
        stop = ScheduleStoppedError(f"run {number} failed in its worker: {error}; {self.hint}")
        return Recorded(ok=False, stop=stop)

    def abandon(self, work: Run, by: str) -> None:
        """The row of a trial a stop signal left without its outcome: interrupted."""
        index = self.index.get(work[0])
        if index is None or self.rows[index].outcome != RUNNING:
            return
        row = self.rows[index]
        with signals_held():
            self.rows[index] = row.finished(
                INTERRUPTED, f"interrupted ({by})", _digest(self.folder / row.file)
            )
            write_manifest(self.folder, self.rows)

    def idle(self) -> None:
        if not self.in_process and not self.warmed:
            # What reading a recording back for its report needs (pandas): imported while
            # the first trials run, not after the first one ends (its worker would wait for
            # it) nor before a fork (the workers do not need it).
            import pandas  # noqa: F401

            import daq.analysis.report  # noqa: F401

            self.warmed = True

    def stopped(self, by: str) -> InterruptedByUserError:
        where = " between trials; the coils were off" if self.in_process else ""
        return InterruptedByUserError(by, f"interrupted by {by}{where}; {self.hint}")

    def close(self, status: str) -> None:
        pass  # every row was written as it came

    # -- rows ---------------------------------------------------------------------------

    def _finished_row(self, index: int, report: RunReport) -> DaqError | None:
        """Record how the run ended; the error that stops the campaign, if it should."""
        row, result = self.rows[index], report.result
        outcome = INTERRUPTED if result.interrupted is not None else result.exit_status
        self.rows[index] = row.finished(outcome, result.reason, _digest(result.path))
        write_manifest(self.folder, self.rows)
        self.outcome.reports.append(report)
        if self.on_trial is not None:
            self.on_trial(row.run, report)
        total = len(self.plan.runs)
        try:
            report.raise_for_outcome()
        except InterruptedByUserError as exc:
            return InterruptedByUserError(
                exc.by, f"run {row.run} of {total} interrupted: {exc}; {self.hint}"
            )
        except TrialEndedError as exc:
            self.outcome.failures.append(f"trial {row.run}: {exc}")
            if not self.keep_going:
                return ScheduleStoppedError(
                    f"stopped after trial {row.run} of {total}: {exc}; {self.hint}"
                )
        return None

    def result(self) -> ScheduleRun:
        recordings = [self.folder / self.rows[self.latest[n]].file for n in sorted(self.latest)]
        self.outcome.recordings = [path for path in recordings if path.exists()]
        return self.outcome


def _log_done(number: int, row: ManifestRow) -> None:
    if row.outcome == "abort":
        log.warning(
            "run %d (%s) was stopped by a safety check (%s); not run again (--retry-aborted would)",
            number,
            row.label,
            row.reason,
        )
    else:
        log.info("run %d (%s): done, not run again", number, row.label)


def _digest(path: Path) -> str | None:
    return sha256_of(path) if path.exists() else None


def resume_hint(plan: Schedule, folder: Path) -> str:
    return f"`daq schedule {plan.given or plan.name} --resume --out {folder}` continues it"

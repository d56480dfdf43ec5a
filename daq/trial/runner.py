"""Running a trial spec as ``daq run`` and ``daq schedule`` do, without the printing.

:func:`prepare` checks a spec and picks its recording's path, touching no hardware;
:func:`execute` runs it and gathers what a person wants to know after: the report row
(errors, link statistics, how it ended), the replay comparison for a replay, and warnings.
The CLI prints what comes back and turns an outcome that is not a success into an error
with :meth:`RunReport.raise_for_outcome` (the way httpx's ``raise_for_status`` does).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daq.core.clock import Clock
from daq.core.driver import Driver
from daq.core.errors import InterruptedByUserError, TrialEndedError
from daq.core.samples import Subscriber
from daq.trial.spec import TrialResult, TrialSpec, default_recording_name, resolve_output, run_trial

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunReport:
    result: TrialResult
    row: dict[str, Any] = field(default_factory=dict)
    """The recording's report row (see :func:`daq.analysis.report.report_row`), with
    ``replay`` for a replay: how far its commands moved from the recorded ones."""
    warnings: tuple[str, ...] = ()

    def raise_for_outcome(self) -> None:
        """Raise :class:`InterruptedByUserError` or :class:`TrialEndedError` unless the
        trial completed."""
        result = self.result
        kept = f"; recording kept: {result.path}" if result.recorded else ""
        if result.interrupted is not None:
            raise InterruptedByUserError(result.interrupted, f"{result.reason}{kept}")
        if not result.outcome.ok:
            raise TrialEndedError(
                f"trial ended early ({result.exit_status}): {result.reason}{kept}"
            )


def prepare(spec: TrialSpec, out: Path | None, *, overwrite: bool = False) -> Path:
    """Check everything the trial will use (no hardware touched) and pick its recording's
    path; a bad reference, plant file, driver option or ``--out`` fails here."""
    spec.check()
    return resolve_output(out, default_recording_name(spec), overwrite=overwrite)


def execute(
    spec: TrialSpec,
    path: Path,
    *,
    overwrite: bool = False,
    subscribers: Sequence[Subscriber] = (),
    driver: Driver | None = None,
    clock: Clock | None = None,
    engine: str = "auto",
) -> RunReport:
    """Run ``spec`` to ``path`` and report on it (``driver`` and ``clock``, if given, as
    :func:`~daq.trial.spec.run_trial` takes them). Warnings are logged before the trial starts
    (what it cannot measure) and after (what the result says)."""
    result, before = run_only(
        spec, path, overwrite=overwrite, subscribers=subscribers, driver=driver, clock=clock,
        engine=engine,
    )  # fmt: skip
    return summarise(spec, result, before)


def run_only(
    spec: TrialSpec,
    path: Path,
    *,
    overwrite: bool = False,
    subscribers: Sequence[Subscriber] = (),
    driver: Driver | None = None,
    clock: Clock | None = None,
    engine: str = "auto",
) -> tuple[TrialResult, tuple[str, ...]]:
    """The trial half of :func:`execute`: its warnings logged, the trial run; the report is
    left to :func:`summarise` (which a schedule's worker processes leave to the schedule)."""
    before = spec_warnings(spec)
    for message in before:
        log.warning(message)
    result = run_trial(
        spec, path, driver=driver, clock=clock, subscribers=subscribers, overwrite=overwrite,
        engine=engine,
    )  # fmt: skip
    return result, tuple(before)


def summarise(spec: TrialSpec, result: TrialResult, before: Sequence[str] = ()) -> RunReport:
    """The report half of :func:`execute`: the recording read back into its report row (and
    a replay's comparison), and what that row warns of, logged."""
    from daq.analysis.report import report_row, row_warnings
    from daq.recording.reader import load

    if not result.recorded:
        return RunReport(result, {}, tuple(before))
    frame = load(result.path)
    row = report_row(frame)
    if spec.driver == "replay":
        from daq.trial.replay import compare_commands

        diff = compare_commands(load(spec.driver_options["recording"]), frame)
        row["replay"] = diff.to_dict()
    after = row_warnings(row)
    for message in after:
        log.warning(message)
    return RunReport(result, row, (*before, *after))


def spec_warnings(spec: TrialSpec) -> list[str]:
    """A spec's warnings: what the trial will run but cannot measure, and for a replay
    whether the recording covers what is asked of it."""
    from daq.trial.spec import trial_warnings

    found = trial_warnings(spec)
    if spec.driver == "replay":
        from daq.trial.replay import replay_warnings

        found += replay_warnings(Path(spec.driver_options["recording"]), spec.duration_s)
    return found

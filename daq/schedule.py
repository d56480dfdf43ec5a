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
```

Keys are :class:`~daq.trial.TrialSpec` fields; ``safety`` is a table of safety limits.
A name without ``.toml`` picks a schedule shipped with daq (``daq schedule --list``).
:func:`run_schedule` runs one: a trial that ends early stops it unless asked to keep going,
and on a real limb it rests between trials so the coils cool.
"""

from __future__ import annotations

import logging
import math
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from daq.errors import ConfigError, InputFileError, ScheduleStoppedError, TrialEndedError
from daq.samples import Subscriber
from daq.trial import TrialSpec, output_target

if TYPE_CHECKING:
    from daq.runner import RunReport

log = logging.getLogger(__name__)

HARDWARE_REST_S = 30.0
"""Between trials on a real limb: several of the coils' cooling time constants (1-5 s)."""


@dataclass(frozen=True)
class Schedule:
    name: str
    source: str
    trials: tuple[TrialSpec, ...]


def builtin_schedules() -> dict[str, str]:
    """Shipped schedules by name, with their first comment line as a summary."""
    found = {}
    for entry in resources.files("daq.schedules").iterdir():
        if entry.name.endswith(".toml"):
            first = entry.read_text(encoding="utf-8").splitlines()[0].lstrip("# ").strip()
            found[entry.name.removesuffix(".toml")] = first
    return dict(sorted(found.items()))


def load_schedule(
    name_or_path: str, *, driver: str | None = None, driver_options: dict[str, Any] | None = None
) -> Schedule:
    """The schedule, every trial checked; ``driver`` and ``driver_options`` override its own."""
    schedule = _read_schedule(name_or_path)
    if driver is None and not driver_options:
        return schedule
    trials = []
    for number, spec in enumerate(schedule.trials, start=1):
        options = dict(spec.driver_options) | (driver_options or {})
        try:
            changed = spec.with_changes(driver=driver or spec.driver, driver_options=options)
            changed.check()
        except (ConfigError, InputFileError) as exc:
            raise ConfigError(f"{schedule.source}: trial {number}: {exc}") from None
        trials.append(changed)
    return Schedule(schedule.name, schedule.source, tuple(trials))


def _read_schedule(name_or_path: str) -> Schedule:
    if name_or_path.endswith(".toml") or Path(name_or_path).exists():
        path = Path(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise InputFileError(path, "no such schedule file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise InputFileError(path, f"cannot be read: {exc}") from None
        return parse_schedule(text, path.stem, str(path))
    builtins = builtin_schedules()
    if name_or_path not in builtins:
        raise ConfigError(
            f"unknown schedule {name_or_path!r}; give a .toml file or one of: {', '.join(builtins)}"
        )
    text = (
        resources.files("daq.schedules")
        .joinpath(f"{name_or_path}.toml")
        .read_text(encoding="utf-8")
    )
    return parse_schedule(text, name_or_path, f"built-in schedule {name_or_path}")


def parse_schedule(text: str, name: str, source: str) -> Schedule:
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
    trials = tuple(
        _check_trial(defaults, entry, f"{source}: trial {number}")
        for number, entry in enumerate(entries, start=1)
    )
    return Schedule(name, source, trials)


def _check_trial(defaults: dict[str, Any], entry: Any, where: str) -> TrialSpec:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: each [[trial]] must be a table of settings")
    if "safety" in entry and not isinstance(entry["safety"], dict):
        raise ConfigError(f"{where}: safety must be a table of limits")
    label = entry.get("label", "")
    if label:
        where = f"{where} ({label})"
    merged = defaults | entry
    if "safety" in defaults and "safety" in entry:
        merged["safety"] = defaults["safety"] | entry["safety"]
    try:
        spec = TrialSpec.from_mapping(merged, where=where)
        spec.check()
    except ConfigError as exc:
        message = str(exc)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from None
    except InputFileError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return spec


@dataclass
class ScheduleRun:
    """What running a schedule gave: a report per trial run, and the trials that ended early."""

    folder: Path
    reports: list[RunReport] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    def raise_for_failures(self) -> None:
        if self.failures:
            raise ScheduleStoppedError(
                f"{len(self.failures)} trial(s) ended early: {'; '.join(self.failures)}"
            )


def run_schedule(
    plan: Schedule,
    folder: Path,
    *,
    rest_s: float | None = None,
    keep_going: bool = False,
    subscribers: Callable[[], Sequence[Subscriber]] = tuple,
    on_trial: Callable[[int, RunReport], None] | None = None,
    sleep: Callable[[float], None] = time.sleep,
) -> ScheduleRun:
    """Run every trial of ``plan`` into ``folder``, in order.

    Between trials it rests ``rest_s`` (default: :data:`HARDWARE_REST_S` on a real limb, none
    on the simulated one). A trial that ends early raises :class:`ScheduleStoppedError` at
    once, unless ``keep_going``; then it is listed in the result's ``failures``. A Ctrl-C or
    SIGTERM stops the schedule with :class:`~daq.errors.InterruptedByUserError`.
    ``subscribers`` makes each trial's extra subscribers (a progress display).
    """
    from daq.runner import execute, prepare

    if rest_s is not None and not (math.isfinite(rest_s) and rest_s >= 0):
        raise ConfigError(f"--rest must be a number of seconds >= 0, got {rest_s:g}")
    if output_target(folder)[1]:
        raise ConfigError(f"--out {folder}: a schedule records to a folder, not one .mcap file")
    run = ScheduleRun(folder)
    total = len(plan.trials)
    for number, spec in enumerate(plan.trials, start=1):
        if number > 1:
            _rest(
                rest_s if rest_s is not None else HARDWARE_REST_S if spec.uses_wall_clock else 0.0,
                sleep,
            )
        log.info("[%d/%d] %s", number, total, spec.label or spec.reference)
        report = execute(spec, prepare(spec, folder), subscribers=subscribers())
        run.reports.append(report)
        if on_trial is not None:
            on_trial(number, report)
        try:
            report.raise_for_outcome()
        except TrialEndedError as exc:
            run.failures.append(f"trial {number}: {exc}")
            if not keep_going:
                raise ScheduleStoppedError(
                    f"stopped after trial {number} of {total}: {exc}"
                ) from None
    return run


def _rest(seconds: float, sleep: Callable[[float], None]) -> None:
    if seconds <= 0:
        return
    log.info("resting %g s so the coils cool", seconds)
    try:
        sleep(seconds)
    except KeyboardInterrupt:
        raise ScheduleStoppedError("interrupted between trials; the coils were off") from None

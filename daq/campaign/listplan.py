"""List plans: the trials of a schedule, written one by one in a TOML file.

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

Keys (:func:`~daq.campaign.keys.schedule_keys`, ``daq schedule --keys``) are the
:class:`~daq.trial.spec.TrialSpec` fields, ``safety``, the driver options of
:class:`~daq.campaign.keys.DriverKeys` and how to run the entry,
:class:`~daq.campaign.keys.RunKeys`. Each entry expands to its repetitions
(:func:`~daq.campaign.trials.repetitions`), every one checked before anything runs.
"""

from __future__ import annotations

import functools
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec

from daq.campaign.keys import RunKeys, _check_known_keys, _KeyLines
from daq.campaign.trials import (
    PlannedTrial,
    check_trial,
    listed_point,
    plain,
    repetitions,
)
from daq.core.errors import ConfigError, InputFileError, SettingError
from daq.trial.spec import TrialSpec

PlannedRun = PlannedTrial
"""A schedule's run: a planned trial (its old name)."""


@dataclass(frozen=True)
class Schedule:
    """A list plan, every run checked, in run order."""

    name: str
    source: str
    runs: tuple[PlannedTrial, ...]
    given: str = ""
    """How the user named it (a file path or a shipped name), for the hints printed."""

    @property
    def trials(self) -> tuple[TrialSpec, ...]:
        return tuple(run.spec for run in self.runs)


def is_list_plan(data: dict[str, Any]) -> bool:
    """A parsed TOML plan is a list plan if it lists its trials (``[[trial]]``) or sets
    ``[defaults]`` for them; a grid plan has one ``[trial]`` table."""
    return "defaults" in data or isinstance(data.get("trial"), list)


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
    runs: list[PlannedTrial] = []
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
        keys, expanded = _check_entry(defaults, entry, where)
        for spec, repetition in expanded:
            point = listed_point(len(runs) + 1, spec, repetition)
            runs.append(PlannedTrial(spec, point, keys, number, repetition))
    _check_unique_labels(runs, lines, source)
    return Schedule(name, source, tuple(runs), given or name)


def with_driver(
    schedule: Schedule, driver: str | None, driver_options: dict[str, Any] | None
) -> Schedule:
    """The schedule with every run on ``driver`` and ``driver_options`` over its own, checked."""
    if driver is None and not driver_options:
        return schedule
    runs = []
    for number, run in enumerate(schedule.runs, start=1):
        spec = run.spec
        options = dict(spec.driver_options) | (driver_options or {})
        try:
            changed = spec.with_changes(driver=driver or spec.driver, driver_options=options)
            changed.check()
        except (ConfigError, InputFileError) as exc:
            raise ConfigError(f"{schedule.source}: trial {run.entry}: {exc}") from None
        point = listed_point(number, changed, run.repetition)
        runs.append(PlannedTrial(changed, point, run.keys, run.entry, run.repetition))
    return Schedule(schedule.name, schedule.source, tuple(runs), schedule.given)


def _check_unique_labels(runs: Sequence[PlannedTrial], lines: _KeyLines, source: str) -> None:
    """Two runs with one label would share a name in the manifest and the report (a
    schedule is refused rather than have the second renamed)."""
    first: dict[str, PlannedTrial] = {}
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


def _label_place(run: PlannedTrial, lines: _KeyLines) -> str:
    line = lines.find(run.entry, "label") or lines.find("defaults", "label")
    place = f"trial {run.entry}" + (f" (line {line})" if line is not None else "")
    return place + (f", repetition {run.repetition}" if run.repetition is not None else "")


def _check_entry(
    defaults: dict[str, Any], entry: Any, where: str
) -> tuple[RunKeys, list[tuple[TrialSpec, int | None]]]:
    """An entry's run keys and its runs: its spec checked, then repeated as ``repeat`` asks."""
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
        raise ConfigError(f"{where}: {plain(exc)}") from None
    _check_run_keys(keys, where)
    spec = check_trial(
        {k: v for k, v in defaults.items() if k not in run_names},
        {k: v for k, v in entry.items() if k not in run_names},
        where,
    )
    return keys, repetitions(spec, keys.repeat, where)


def _check_run_keys(keys: RunKeys, where: str) -> None:
    try:
        keys.check()
    except SettingError as exc:
        raise ConfigError(f"{where}: {exc}") from None

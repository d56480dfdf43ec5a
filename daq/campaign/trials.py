"""What every plan expands to: checked trials, each a :class:`PlannedTrial`.

A plan (a schedule's list, a sweep's grid and random draws) is only a way of writing down
trial settings; once parsed, every plan is the same thing, a tuple of planned trials, each
with its :class:`~daq.trial.spec.TrialSpec` built and checked here (:func:`check_trial`),
its :class:`Point` (its place and its values on the plan's axes) and how to run it
(:class:`~daq.campaign.keys.RunKeys`). Repeats and plausible limbs are axes like any other:
:func:`repetitions` expands one trial into its repetitions.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import msgspec

from daq.campaign.keys import DriverKeys, RunKeys
from daq.core.errors import ConfigError, InputFileError
from daq.trial.spec import TrialSpec

if TYPE_CHECKING:
    from daq.sim.params import LimbParams

Value = int | float | str | bool

PLANT_SAMPLE = "plant_sample"
"""The axis of plausible limbs: the simulated limb's ``plant_sample`` option (``daq run
--plant-sample N``), a limb drawn from the fitted model's uncertainty (0: the fit itself)."""


@dataclass(frozen=True)
class Point:
    """One trial's place in its plan: its index, its draw, its swept values and the full
    trial settings it was built from."""

    index: int
    draw: int
    values: Mapping[str, Value]
    settings: Mapping[str, Any]
    """The trial's settings with the swept values in (``safety`` merged, ``plant.*`` apart)."""
    plant: Mapping[str, Value]
    """Swept simulated-limb parameters, ``GROUP.NAME`` -> value."""

    @property
    def point_id(self) -> str:
        """What the trial depends on, as a short digest: a resumed sweep finds its rows by it."""
        key = {"draw": self.draw, "settings": self.settings, "plant": self.plant}
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of a plan, checked: what runs it and where it comes from."""

    spec: TrialSpec
    point: Point
    keys: RunKeys = field(default_factory=RunKeys)
    entry: int = 1
    """The [[trial]] of a schedule it comes from, from 1 (a grid point: its index + 1)."""
    repetition: int | None = None
    """Which repetition it is (from 1), or None for a trial not repeated."""
    plant: LimbParams | None = None
    """The simulated limb with the point's ``plant.*`` values, or None if it sweeps none."""

    @property
    def name(self) -> str:
        return self.spec.label or self.spec.reference


def listed_point(number: int, spec: TrialSpec, repetition: int | None) -> Point:
    """The point of a schedule's run ``number`` (from 1): its axes are the run and, for a
    repeated trial, the repetition."""
    values: dict[str, Value] = {"run": number}
    if repetition is not None:
        values["repetition"] = repetition
    return Point(number - 1, 0, values, spec.to_dict(), {})


def repetitions(spec: TrialSpec, repeat: int, where: str) -> list[tuple[TrialSpec, int | None]]:
    """The repeat axis: repetition k of ``repeat`` is labelled ``-rk`` and runs with seed
    ``seed + k - 1``; a trial run once is itself (repetition None)."""
    if repeat == 1:
        return [(spec, None)]
    runs: list[tuple[TrialSpec, int | None]] = []
    for repetition in range(1, repeat + 1):
        suffix = f"r{repetition}"
        try:
            repeated = spec.with_changes(
                label=f"{spec.label}-{suffix}" if spec.label else suffix,
                seed=spec.seed + repetition - 1,
            )
        except ConfigError as exc:
            raise ConfigError(f"{where}: repetition {repetition}: {exc}") from None
        runs.append((repeated, repetition))
    return runs


def plain(error: msgspec.ValidationError) -> str:
    """msgspec's "Expected `int`, got `float` - at `$.repeat`" as "repeat: expected int…"."""
    text = str(error)
    at = re.search(r" - at `\$\.?(.*)`", text)
    return f"{at.group(1)}: {text[: at.start()].lower()}" if at else text


def check_trial(defaults: dict[str, Any], entry: Any, where: str) -> TrialSpec:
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
        merged = with_driver_keys(merged)
        spec = TrialSpec.from_mapping(merged, where=where)
        spec.check()
    except ConfigError as exc:
        message = str(exc)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from None
    except InputFileError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return spec


def with_driver_keys(settings: dict[str, Any]) -> dict[str, Any]:
    """Driver keys given on their own, moved into ``driver_options``."""
    names = {info.name for info in msgspec.structs.fields(DriverKeys)}
    given = {key: settings[key] for key in names & set(settings)}
    if not given:
        return settings
    try:
        msgspec.convert(given, DriverKeys, strict=True)
    except msgspec.ValidationError as exc:
        raise ConfigError(plain(exc)) from None
    options = settings.get("driver_options", {})
    if not isinstance(options, dict):
        raise ConfigError("driver_options must be a table")
    twice = sorted(set(given) & set(options))
    if twice:
        raise ConfigError(f"{twice[0]} is given both on its own and in driver_options")
    rest = {key: value for key, value in settings.items() if key not in given}
    return rest | {"driver_options": options | given}


def trial_fields() -> tuple[str, ...]:
    """The names of :class:`~daq.trial.spec.TrialSpec`'s fields: every one is a sweep axis."""
    return tuple(f.name for f in msgspec.structs.fields(TrialSpec))

"""Any plan, for either front end: a list plan (a schedule) or a grid plan (a sweep).

Both kinds expand to the same checked trials (:class:`~daq.campaign.trials.PlannedTrial`),
so either command runs either kind: ``daq schedule`` a grid plan's points as the runs of a
campaign, ``daq sweep`` a schedule's runs as the points of a table. A TOML file with
``[[trial]]`` entries (or ``[defaults]``) is a list plan; one with a single ``[trial]`` table
(and ``[grid]``, ``[random]``) is a grid plan. A name without ``.toml`` is a plan shipped
with daq: a schedule for ``daq schedule``, a sweep plan for ``daq sweep``.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace

from daq.campaign.gridplan import (
    MAX_TRIALS,
    SweepPlan,
    check_plan,
    check_simulated,
    check_size,
    parse_plan,
)
from daq.campaign.listplan import Schedule, is_list_plan, parse_schedule
from daq.campaign.plans import read_plan
from daq.core.errors import ConfigError

SCHEDULES = "daq.campaign.schedules"
SWEEPS = "daq.campaign.sweeps"


def _kind(text: str) -> str:
    """``list``, ``grid``, or ``unknown`` for text that is not TOML or is neither (each
    front end's own parser then names the problem in its own terms)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return "unknown"
    if is_list_plan(data):
        return "list"
    grid = isinstance(data.get("trial"), dict) or "grid" in data or "random" in data
    return "grid" if grid else "unknown"


def read_schedule(name_or_path: str) -> Schedule:
    """A schedule by name, or any plan file as a schedule: a grid plan's points as runs."""
    text, name, source = read_plan(
        name_or_path, SCHEDULES, kind="schedule", missing="no such schedule file"
    )
    if _kind(text) == "grid":
        return schedule_of_grid(parse_plan(text, name, source, check=False), given=name_or_path)
    return parse_schedule(text, name, source, given=name_or_path)


def read_sweep(name_or_path: str, *, check: bool = True, max_trials: int = MAX_TRIALS) -> SweepPlan:
    """A sweep plan by name, or any plan file as a sweep: a schedule's runs as points."""
    text, name, source = read_plan(name_or_path, SWEEPS, kind="sweep", missing="no such sweep plan")
    if _kind(text) == "list":
        return sweep_of_schedule(parse_schedule(text, name, source, given=name_or_path), text)
    return parse_plan(text, name, source, check=check, max_trials=max_trials)


def schedule_of_grid(plan: SweepPlan, *, given: str = "") -> Schedule:
    """A grid plan's points as a schedule's runs, in point order (on any limb: a campaign may
    run a grid on a real one)."""
    check_size(plan)
    runs = tuple(check_plan(plan, simulated_only=False))
    for run in runs:
        if run.plant is not None:
            raise ConfigError(
                f"{plan.source}: plant.* axes are for daq sweep (its trials' limbs are "
                "written for them); a campaign records with plant files of its own"
            )
    return Schedule(plan.name, plan.source, runs, given or plan.name)


def sweep_of_schedule(schedule: Schedule, text: str) -> SweepPlan:
    """A schedule's runs as a sweep's points (simulated trials only, as every sweep)."""
    for run in schedule.runs:
        check_simulated(run.spec, schedule.source)
    plan = SweepPlan(
        name=schedule.name,
        source=schedule.source,
        text=text,
        base={},
        grid={},
        random={},
        samples=0,
        draw_seed=0,
        listed=tuple(run.spec.to_dict() for run in schedule.runs),
    )
    return replace(plan, trials=schedule.runs)

"""Grid plans: one base trial run over a grid (and random draws) of settings.

A plan is a TOML file::

    [trial]              # the base trial: exactly the keys of a schedule trial
    controller = "svd-hanus"
    reference = "paper"
    period_s = 60
    duration_s = 61
    [grid]               # every combination of these lists
    kp = [0.25, 0.5, 1.0, 2.0, 4.0]
    ki = [0.5, 1.5, 3.0]
    [random]             # optional: `samples` draws, each over every grid point
    samples = 10
    seed = { integers = [0, 1000000] }

An axis overrides the base trial's value. It is any :class:`~daq.trial.spec.TrialSpec` field
(checked against the spec's fields, so a new field is an axis as soon as it exists), a
safety limit as ``"safety.NAME"``, a simulated-limb parameter as ``"plant.GROUP.NAME"``
(``daq model show`` lists them), or ``plant_sample``: a whole plausible limb drawn from the
fitted model's uncertainty, as ``daq run --plant-sample N`` draws it. A random axis is
``{ integers = [LO, HI] }`` (LO ≤ n < HI), ``{ uniform = [LO, HI] }``,
``{ log_uniform = [LO, HI] }`` or ``{ choice = [A, B, …] }``; the draws come from
``draw_seed`` in ``[random]`` (0 by default), so a plan always expands to the same points.
``[stability]`` sets the β column: ``beta = "dynamics"`` (the default, with the input
uncertainty ``dyn = [R0, RINF, TAU]``, the paper's by default), ``"saturation"`` or ``"off"``.

Every point is built and checked as a schedule trial (:func:`check_plan`) when the plan is
parsed: a :class:`~daq.campaign.trials.PlannedTrial` each, as a list plan's runs are.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from daq.campaign.plans import read_plan, shipped_plans
from daq.campaign.trials import (
    PLANT_SAMPLE,
    PlannedTrial,
    Point,
    Value,
    check_trial,
)
from daq.core.errors import ConfigError, InputFileError
from daq.core.settings import find as find_setting
from daq.core.settings import settings_in

if TYPE_CHECKING:
    from daq.trial.spec import TrialSpec

SECTIONS = ("trial", "grid", "random", "stability")
DISTRIBUTIONS = ("integers", "uniform", "log_uniform", "choice")
BETA_KINDS = ("dynamics", "saturation", "off")
PAPER_DYN = (0.1, 1.5, 0.1)
"""The paper's input uncertainty w(s): r0, r∞, τ."""


MAX_TRIALS = 100_000
"""The most trials a sweep runs unless given a higher limit (``--max-trials``). Every point
is built and checked on the client before anything runs, about a millisecond and 1.3 kB
each (some 100 s and 130 MB here), and at a few minute-long trials a second on two cores
this many is a day's run: a plan past it is likelier an axis typed wrong than a sweep meant."""


# --- the plan ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Distribution:
    kind: str
    args: tuple[Value, ...]

    def draw(self, rng: Any) -> Value:
        if self.kind == "integers":
            return int(rng.integers(int(self.args[0]), int(self.args[1])))
        if self.kind == "uniform":
            return float(rng.uniform(float(self.args[0]), float(self.args[1])))
        if self.kind == "log_uniform":
            low, high = math.log(float(self.args[0])), math.log(float(self.args[1]))
            return float(math.exp(rng.uniform(low, high)))
        choice = self.args[int(rng.integers(0, len(self.args)))]
        return choice

    def describe(self) -> dict[str, list[Value]]:
        return {self.kind: list(self.args)}


@dataclass(frozen=True)
class StabilitySettings:
    beta: str = "dynamics"
    dyn: tuple[float, float, float] = PAPER_DYN

    def describe(self) -> dict[str, Any]:
        return {"beta": self.beta, "dyn": list(self.dyn) if self.beta == "dynamics" else None}


@dataclass(frozen=True)
class SweepPlan:
    name: str
    source: str
    text: str
    base: Mapping[str, Any]
    grid: Mapping[str, tuple[Value | dict[str, Value], ...]]
    random: Mapping[str, Distribution]
    samples: int
    draw_seed: int
    stability: StabilitySettings = field(default_factory=StabilitySettings)
    trials: tuple[PlannedTrial, ...] | None = field(default=None, compare=False, repr=False)
    """Every point with its trial spec, built and checked (:func:`check_plan`) when the plan
    was parsed; None for a plan parsed with ``check=False``."""
    listed: tuple[Mapping[str, Any], ...] = ()
    """A list plan run as a sweep (:func:`daq.campaign.plan.sweep_of_schedule`): each run's
    settings, in run order; its ``trials`` are the schedule's runs."""

    @property
    def checked(self) -> bool:
        return self.trials is not None

    @property
    def axes(self) -> tuple[str, ...]:
        """The table's swept columns (a linked grid axis gives one per setting it sets)."""
        return (*grid_columns(self), *self.random)

    @property
    def size(self) -> int:
        if self.listed:
            return len(self.listed)
        return math.prod(len(values) for values in self.grid.values()) * max(self.samples, 1)

    @property
    def digest(self) -> str:
        """What the points depend on: resuming needs the same."""
        return hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode()).hexdigest()

    def describe(self) -> dict[str, Any]:
        if self.listed:
            return {"trials": list(self.listed), "stability": self.stability.describe()}
        return {
            "trial": dict(self.base),
            "grid": {name: list(values) for name, values in self.grid.items()},
            "random": {name: d.describe() for name, d in self.random.items()},
            "samples": self.samples,
            "draw_seed": self.draw_seed,
            "stability": self.stability.describe(),
        }


def builtin_sweeps() -> dict[str, str]:
    """Shipped sweep plans by name, with their first comment line as a summary."""
    return shipped_plans("daq.campaign.sweeps")


def load_plan(name_or_path: str, *, check: bool = True, max_trials: int = MAX_TRIALS) -> SweepPlan:
    """A plan from a ``.toml`` file or a shipped one by name, every point checked (unless
    not ``check``: see :func:`parse_plan`)."""
    text, name, source = read_plan(
        name_or_path, "daq.campaign.sweeps", kind="sweep", missing="no such sweep plan"
    )
    return parse_plan(text, name, source, check=check, max_trials=max_trials)


def parse_plan(
    text: str, name: str, source: str, *, check: bool = True, max_trials: int = MAX_TRIALS
) -> SweepPlan:
    """The plan in ``text``; with ``check``, every point is built and checked too
    (:func:`checked_points`), so a bad value or a plan of more than ``max_trials`` fails here,
    before anything runs."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(source, f"is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise InputFileError(
            source,
            f"unknown section [{unknown[0]}]; expected [trial], [grid], [random], [stability]",
        )
    for section in SECTIONS:
        if section in data and not isinstance(data[section], dict):
            raise InputFileError(source, f"[{section}] must be a table")
    base: dict[str, Any] = data.get("trial", {})
    grid_in: dict[str, Any] = data.get("grid", {})
    random_in: dict[str, Any] = dict(data.get("random", {}))
    samples = random_in.pop("samples", 0 if not random_in else None)
    draw_seed = random_in.pop("draw_seed", 0)
    if random_in and samples is None:
        raise InputFileError(source, "[random] needs samples = N, the number of draws")
    if not _whole(samples) or samples < 0 or (random_in and samples < 1):
        raise InputFileError(
            source, f"[random] samples must be a whole number >= 1, got {samples!r}"
        )
    if not _whole(draw_seed) or draw_seed < 0:
        raise InputFileError(
            source, f"[random] draw_seed must be a whole number >= 0, got {draw_seed!r}"
        )
    if "grid" in data and not grid_in:
        raise InputFileError(source, "[grid] is empty; give it an axis: NAME = [VALUE, ...]")
    grid: dict[str, tuple[Value | dict[str, Value], ...]] = {}
    for axis, values in grid_in.items():
        if not isinstance(values, list) or not values:
            raise InputFileError(source, f"[grid] {axis} must be a non-empty list of values")
        if all(isinstance(v, dict) for v in values):
            _check_linked(axis, values, source)
        else:
            _check_axis(axis, source, "grid")
            if any(isinstance(v, dict | list) for v in values):
                raise InputFileError(
                    source, f"[grid] {axis} must list plain values (numbers, text) or tables"
                )
        if len(set(map(repr, values))) != len(values):
            raise InputFileError(source, f"[grid] {axis} lists a value twice")
        grid[axis] = tuple(values)
    random: dict[str, Distribution] = {}
    for axis, spec in random_in.items():
        _check_axis(axis, source, "random")
        if axis in grid or any(
            isinstance(v, dict) and axis in v for values in grid.values() for v in values
        ):
            raise InputFileError(source, f"{axis} is both a [grid] and a [random] axis")
        random[axis] = _distribution(axis, spec, source)
    plan = SweepPlan(
        name=name,
        source=source,
        text=text,
        base=base,
        grid=grid,
        random=random,
        samples=int(samples),
        draw_seed=int(draw_seed),
        stability=_stability(data.get("stability", {}), source),
    )
    return replace(plan, trials=checked_points(plan, max_trials)) if check else plan


def check_size(plan: SweepPlan, max_trials: int = MAX_TRIALS) -> None:
    """Refuse a plan of more than ``max_trials`` points, counted from its axes' sizes
    (nothing expanded)."""
    if plan.size > max_trials:
        raise ConfigError(
            f"{plan.source}: {plan.size:,} trials is more than the limit of {max_trials:,}; "
            f"to run them all, raise it with --max-trials {plan.size}"
        )


def checked_points(plan: SweepPlan, max_trials: int = MAX_TRIALS) -> tuple[PlannedTrial, ...]:
    """Every point of the plan built and checked (:func:`check_plan`), once its size is
    within ``max_trials``; those of a plan parsed with ``check``, as they are."""
    if plan.trials is not None:
        return plan.trials
    check_size(plan, max_trials)
    return tuple(check_plan(plan))


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_axis(axis: str, source: str, section: str) -> None:
    """An axis is a trial setting of the settings table (a TrialSpec field or
    ``safety.LIMIT``), ``plant_sample`` or ``plant.GROUP.NAME``."""
    from daq.sim.params import GROUPS, LimbParams

    spec_fields = {row.key for row in settings_in("spec")}
    if axis == PLANT_SAMPLE:
        return
    if axis in ("safety", "driver_options"):
        raise InputFileError(
            source, f"[{section}] {axis} is a table; sweep one entry of it ({axis}.NAME)"
        )
    row = find_setting(axis)
    if row is not None and row.place in ("spec", "safety"):
        return
    parts = axis.split(".")
    if parts[0] == "safety" and len(parts) == 2:
        raise InputFileError(source, f"[{section}] {axis}: unknown safety limit {parts[1]!r}")
    if parts[0] == "plant" and len(parts) == 3:
        if parts[1] in GROUPS:
            group = getattr(LimbParams(), parts[1])
            value = getattr(group, parts[2], None)
            if isinstance(value, float):
                return
            if value is not None:
                raise InputFileError(
                    source, f"[{section}] {axis} is a list; only single-number parameters sweep"
                )
        raise InputFileError(
            source, f"[{section}] {axis}: unknown plant parameter (see daq model show)"
        )
    raise InputFileError(
        source,
        f"[{section}] unknown axis {axis!r}; an axis is a trial setting "
        f"({', '.join(sorted(spec_fields - {'safety', 'driver_options'}))}), "
        f"{PLANT_SAMPLE}, safety.LIMIT or plant.GROUP.NAME",
    )


def _check_linked(name: str, tables: list[dict[str, Any]], source: str) -> None:
    """A grid axis whose values are tables sets several settings together, e.g.
    ``speed = [{ period_s = 60, duration_s = 61 }, { period_s = 30, duration_s = 31 }]``."""
    keys = set(tables[0])
    for table in tables:
        if set(table) != keys or not keys:
            raise InputFileError(
                source, f"[grid] {name}: every table must set the same settings, and some"
            )
        for key, value in table.items():
            _check_axis(key, source, "grid")
            if isinstance(value, dict | list):
                raise InputFileError(source, f"[grid] {name}: {key} must be a plain value")


def grid_columns(plan: SweepPlan) -> list[str]:
    """The table's columns for the grid axes: a linked axis gives one per setting."""
    if plan.listed:
        repeated = plan.trials is not None and any(t.repetition for t in plan.trials)
        return ["run", "repetition"] if repeated else ["run"]
    columns: list[str] = []
    for axis, values in plan.grid.items():
        columns.extend(values[0].keys() if isinstance(values[0], dict) else [axis])
    return columns


def _distribution(axis: str, spec: Any, source: str) -> Distribution:
    where = f"[random] {axis}"
    usage = (
        f"{where} must be one of {{ integers = [LO, HI] }}, {{ uniform = [LO, HI] }}, "
        "{ log_uniform = [LO, HI] } or { choice = [A, B, ...] }"
    )
    if not isinstance(spec, dict) or len(spec) != 1:
        raise InputFileError(source, usage)
    ((kind, args),) = spec.items()
    if kind not in DISTRIBUTIONS or not isinstance(args, list) or not args:
        raise InputFileError(source, usage)
    if kind == "choice":
        if any(isinstance(v, dict | list) for v in args):
            raise InputFileError(source, f"{where}: choice lists plain values")
        return Distribution(kind, tuple(args))
    if len(args) != 2 or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in args
    ):
        raise InputFileError(source, f"{where}: {kind} takes two numbers [LO, HI]")
    low, high = args
    if kind == "integers" and not (_whole(low) and _whole(high)):
        raise InputFileError(source, f"{where}: integers takes two whole numbers [LO, HI]")
    if not low < high:
        raise InputFileError(source, f"{where}: {kind} needs LO < HI, got [{low}, {high}]")
    if kind == "log_uniform" and low <= 0:
        raise InputFileError(source, f"{where}: log_uniform needs LO > 0, got {low}")
    return Distribution(kind, (low, high))


def _stability(data: Any, source: str) -> StabilitySettings:
    unknown = sorted(set(data) - {"beta", "dyn"})
    if unknown:
        raise InputFileError(source, f"[stability] unknown key {unknown[0]!r}; expected beta, dyn")
    beta = data.get("beta", "dynamics")
    if beta not in BETA_KINDS:
        raise InputFileError(
            source, f"[stability] beta must be one of: {', '.join(BETA_KINDS)}; got {beta!r}"
        )
    dyn = data.get("dyn", list(PAPER_DYN))
    if (
        not isinstance(dyn, list)
        or len(dyn) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in dyn)
    ):
        raise InputFileError(
            source, f"[stability] dyn takes three positive numbers [R0, RINF, TAU], got {dyn!r}"
        )
    return StabilitySettings(beta, (float(dyn[0]), float(dyn[1]), float(dyn[2])))


def expand(plan: SweepPlan) -> list[Point]:
    """Every point of the plan, in a fixed order: draw by draw, the grid in each."""
    import numpy as np

    rng = np.random.default_rng(plan.draw_seed)
    draws: list[dict[str, Value]] = [
        {axis: dist.draw(rng) for axis, dist in plan.random.items()}
        for _ in range(max(plan.samples, 1))
    ]
    combos = list(itertools.product(*plan.grid.values()))
    points: list[Point] = []
    for draw, drawn in enumerate(draws):
        for combo in combos:
            values: dict[str, Value] = {}
            for axis, value in zip(plan.grid, combo, strict=True):
                values |= value if isinstance(value, dict) else {axis: value}
            values |= drawn
            points.append(_point(plan, len(points), draw, values))
    return points


def _point(plan: SweepPlan, index: int, draw: int, values: dict[str, Value]) -> Point:
    settings = dict(plan.base)
    safety = dict(settings.get("safety", {}))
    plant: dict[str, Value] = {}
    for axis, value in values.items():
        if axis.startswith("safety."):
            safety[axis.removeprefix("safety.")] = value
        elif axis.startswith("plant."):
            plant[axis.removeprefix("plant.")] = value
        elif axis == PLANT_SAMPLE:
            settings["driver_options"] = dict(settings.get("driver_options", {})) | {axis: value}
        else:
            settings[axis] = value
    if safety:
        settings["safety"] = safety
    return Point(index, draw, values, settings, plant)


CheckedPoint = PlannedTrial
"""A point with the trial that runs it, built and checked on the client (its old name):
workers run ``spec`` as it is and do not build or check it again."""


def check_plan(plan: SweepPlan, *, simulated_only: bool = True) -> list[PlannedTrial]:
    """Every point built and checked as a trial; a sweep never runs on a real limb (unless
    not ``simulated_only``: a schedule may run a grid plan on one)."""
    checked = []
    for point in expand(plan):
        where = f"{plan.source}: point {point.index}"
        spec = build_spec(point, where)
        if simulated_only:
            check_simulated(spec, plan.source)
        plant = _plant_params(spec, point.plant, where) if point.plant else None
        checked.append(PlannedTrial(spec, point, entry=point.index + 1, plant=plant))
    return checked


def check_simulated(spec: TrialSpec, source: str) -> None:
    if _driver_kind(spec.driver).realtime:
        raise ConfigError(
            f"{source}: a sweep never runs on a real limb; driver {spec.driver!r} "
            "talks to one (use sim, or replay)"
        )
    if spec.realtime:
        raise ConfigError(
            f"{source}: a sweep runs on the virtual clock; realtime = true is not allowed"
        )


def build_spec(point: Point, where: str) -> TrialSpec:
    """The point as a checked trial spec (a schedule trial with these settings)."""
    return check_trial({}, dict(point.settings), where)


def _driver_kind(name: str) -> Any:
    from daq.drivers import driver_kind

    return driver_kind(name)


def _plant_params(spec: TrialSpec, plant: Mapping[str, Value], where: str) -> Any:
    from daq.sim.params import LimbParams, with_overrides

    if spec.driver != "sim":
        raise ConfigError(f"{where}: plant.* axes need the simulated limb (driver = 'sim')")
    given = spec.driver_options.get("plant")
    base = LimbParams.load(given) if given else LimbParams()
    groups: dict[str, dict[str, Any]] = {}
    for name, value in plant.items():
        group, parameter = name.split(".")
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: plant.{name} must be a number, got {value!r}")
        groups.setdefault(group, {})[parameter] = float(value)
    try:
        return with_overrides(base, **groups)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None

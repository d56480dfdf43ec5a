"""Sweeps: one base trial run over a grid (and random draws) of settings, on any executor.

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

Running: :func:`run_sweep` submits one task per point to an :class:`Executor` (Dask, or
:class:`InlineExecutor` in this process), writes each batch of finished rows as a Parquet
part file in ``DIR/parts/`` and keeps ``DIR/manifest.json`` up to date, so an interrupted
sweep loses nothing it finished and ``resume=True`` runs only the rest.
:func:`load_sweep` reads a folder back as one DataFrame, with β joined on.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import importlib
import itertools
import json
import math
import os
import socket
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from daq.campaign.manifest import LOCK_NAME, folder_lock
from daq.campaign.plans import read_plan, shipped_plans
from daq.core.errors import ConfigError, DaqError, InputFileError, InterruptedByUserError
from daq.core.files import written_whole

if TYPE_CHECKING:
    import pandas as pd

    from daq.sim.params import LimbParams
    from daq.trial.spec import TrialSpec

SECTIONS = ("trial", "grid", "random", "stability")
RANDOM_KEYS = ("samples", "draw_seed")
DISTRIBUTIONS = ("integers", "uniform", "log_uniform", "choice")
BETA_KINDS = ("dynamics", "saturation", "off")
PAPER_DYN = (0.1, 1.5, 0.1)
"""The paper's input uncertainty w(s): r0, r∞, τ."""

MANIFEST = "manifest.json"
PARTS = "parts"
RECORDINGS = "recordings"
FORMAT_VERSION = 1

MAX_TRIALS = 100_000
"""The most trials a sweep runs unless given a higher limit (``--max-trials``). Every point
is built and checked on the client before anything runs, about a millisecond and 1.3 kB
each (some 100 s and 130 MB here), and at a few minute-long trials a second on two cores
this many is a day's run: a plan past it is likelier an axis typed wrong than a sweep meant."""

ERROR = "error"
"""The outcome of a point whose trial could not be run at all (an exception, a lost worker).
``resume`` runs such points again; every other outcome is a result and is kept."""

Value = int | float | str | bool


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
    trials: tuple[CheckedPoint, ...] | None = field(default=None, compare=False, repr=False)
    """Every point with its trial spec, built and checked (:func:`check_plan`) when the plan
    was parsed; None for a plan parsed with ``check=False``."""

    @property
    def checked(self) -> bool:
        return self.trials is not None

    @property
    def axes(self) -> tuple[str, ...]:
        """The table's swept columns (a linked grid axis gives one per setting it sets)."""
        return (*grid_columns(self), *self.random)

    @property
    def size(self) -> int:
        return math.prod(len(values) for values in self.grid.values()) * max(self.samples, 1)

    @property
    def digest(self) -> str:
        """What the points depend on: resuming needs the same."""
        return hashlib.sha256(json.dumps(self.describe(), sort_keys=True).encode()).hexdigest()

    def describe(self) -> dict[str, Any]:
        return {
            "trial": dict(self.base),
            "grid": {name: list(values) for name, values in self.grid.items()},
            "random": {name: d.describe() for name, d in self.random.items()},
            "samples": self.samples,
            "draw_seed": self.draw_seed,
            "stability": self.stability.describe(),
        }


@dataclass(frozen=True)
class Point:
    """One trial of a sweep: its place, its swept values and the full trial settings."""

    index: int
    draw: int
    values: Mapping[str, Value]
    settings: Mapping[str, Any]
    """The base trial with the swept values in it (``safety`` merged, ``plant.*`` apart)."""
    plant: Mapping[str, Value]
    """Swept simulated-limb parameters, ``GROUP.NAME`` -> value."""

    @property
    def point_id(self) -> str:
        key = {"draw": self.draw, "settings": self.settings, "plant": self.plant}
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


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


def checked_points(plan: SweepPlan, max_trials: int = MAX_TRIALS) -> tuple[CheckedPoint, ...]:
    """Every point of the plan built and checked (:func:`check_plan`), once its size is
    within ``max_trials``; those of a plan parsed with ``check``, as they are."""
    if plan.trials is not None:
        return plan.trials
    check_size(plan, max_trials)
    return tuple(check_plan(plan))


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


PLANT_SAMPLE = "plant_sample"
"""The axis of plausible limbs: the simulated limb's ``plant_sample`` option (``daq run
--plant-sample N``), a limb drawn from the fitted model's uncertainty (0: the fit itself)."""


def _check_axis(axis: str, source: str, section: str) -> None:
    """An axis names a TrialSpec field, ``plant_sample``, ``safety.LIMIT`` or
    ``plant.GROUP.NAME``."""
    from daq.core.safety import SafetyLimits
    from daq.sim.params import GROUPS, LimbParams

    spec_fields = set(trial_fields())
    if axis == PLANT_SAMPLE:
        return
    if axis in ("safety", "driver_options"):
        raise InputFileError(
            source, f"[{section}] {axis} is a table; sweep one entry of it ({axis}.NAME)"
        )
    if axis in spec_fields:
        return
    parts = axis.split(".")
    if parts[0] == "safety" and len(parts) == 2:
        if parts[1] in {f.name for f in fields(SafetyLimits)}:
            return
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


@dataclass(frozen=True)
class CheckedPoint:
    """A point with the trial that runs it, built and checked on the client: workers run
    ``spec`` as it is and do not build or check it again."""

    point: Point
    spec: TrialSpec
    plant: LimbParams | None
    """The simulated limb with the point's ``plant.*`` values, or None if it sweeps none."""


def check_plan(plan: SweepPlan) -> list[CheckedPoint]:
    """Every point built and checked as a trial; a sweep never runs on a real limb."""
    checked = []
    for point in expand(plan):
        spec = build_spec(point, f"{plan.source}: point {point.index}")
        kind = _driver_kind(spec.driver)
        if kind.realtime:
            raise ConfigError(
                f"{plan.source}: a sweep never runs on a real limb; driver {spec.driver!r} "
                "talks to one (use sim, or replay)"
            )
        if spec.realtime:
            raise ConfigError(
                f"{plan.source}: a sweep runs on the virtual clock; realtime = true is not allowed"
            )
        plant = None
        if point.plant:
            plant = _plant_params(spec, point.plant, f"{plan.source}: point {point.index}")
        checked.append(CheckedPoint(point, spec, plant))
    return checked


# --- the adapter: every call into the trial machinery is here ---------------------------
#
# A sweep's [trial] takes exactly the keys of a schedule trial, so points are built by the
# schedule's own trial check; trials are run by run_trial, outcomes read from its result.


def build_spec(point: Point, where: str) -> TrialSpec:
    """The point as a checked trial spec (a schedule trial with these settings)."""
    from daq.campaign.schedule import _check_trial

    return _check_trial({}, dict(point.settings), where)


def run_spec(spec: TrialSpec, path: Path, collector: Collector) -> tuple[str, str]:
    """Run the trial to ``path`` with ``collector`` listening; its (exit status, reason)."""
    from daq.trial.spec import run_trial

    outcome = run_trial(spec, path, subscribers=[collector]).outcome
    return outcome.exit_status, outcome.reason


class Collector:
    """A subscriber keeping what :func:`daq.analysis.metrics.summary` reads, so a worker scores its
    trial from memory instead of reading the recording back: the same frame, columns and
    ``attrs`` as :func:`daq.load` gives (a test holds them equal)."""

    COLUMNS = (
        "tick",
        "time_s",
        "reference_yaw_deg",
        "reference_pitch_deg",
        "yaw_deg",
        "pitch_deg",
        "u1",
        "u2",
        "saturated",
    )

    def __init__(self) -> None:
        self.info: dict[str, Any] = {}
        self.rows: list[tuple[Any, ...]] = []
        self.outcome: dict[str, Any] | None = None

    def start(self, info: dict[str, Any]) -> None:
        self.info = json.loads(json.dumps(info))  # as the recording holds it

    def sample(self, sample: Any) -> None:
        self.rows.append(
            (
                sample.tick,
                sample.time_s,
                sample.reference_yaw_deg,
                sample.reference_pitch_deg,
                sample.yaw_deg,
                sample.pitch_deg,
                sample.u1,
                sample.u2,
                sample.saturated,
            )
        )

    def event(self, time_s: float, kind: str, message: str) -> None:
        pass

    def stop(self, outcome: Any) -> None:
        from dataclasses import asdict

        self.outcome = asdict(outcome)

    def frame(self) -> pd.DataFrame:
        import numpy as np
        import pandas as pd

        # One float array of every value, then a column each in its own type: exact, as
        # ticks (< 2**32) and flags are whole numbers a float holds, and 3x faster than
        # building each column from Python values.
        table = np.array(self.rows, dtype=np.float64).reshape(len(self.rows), len(self.COLUMNS))
        dtypes = ("u4", "f8", "f8", "f8", "f8", "f8", "f8", "f8", "?")
        frame = pd.DataFrame(
            {
                name: table[:, column].astype(dtype)
                for column, (name, dtype) in enumerate(zip(self.COLUMNS, dtypes, strict=True))
            }
        )
        frame.attrs.update(trial=self.info, outcome=self.outcome)
        return frame


def trial_fields() -> tuple[str, ...]:
    """The names of :class:`~daq.trial.spec.TrialSpec`'s fields: every one is a sweep axis."""
    import msgspec

    from daq.trial.spec import TrialSpec

    return tuple(f.name for f in msgspec.structs.fields(TrialSpec))


def _driver_kind(name: str) -> Any:
    from daq.drivers import driver_kind

    return driver_kind(name)


# --- running one point ------------------------------------------------------------------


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
    reason; so is one that could not be run at all (outcome ``error``)."""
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
            spec = spec.with_changes(
                driver_options=dict(spec.driver_options) | {"plant": str(plant_path)}
            )
        if task.recordings:
            path = Path(task.recordings) / f"point-{point.index:06d}.mcap"
        else:
            path = scratch_folder() / f"{stem}.mcap"
            scratch.append(path)
        collector = Collector()
        trial_started = time.perf_counter()
        status, reason = run_spec(spec, path, collector)
        trial_s = time.perf_counter() - trial_started
        row |= _metrics(collector.frame())
        row["outcome"], row["reason"] = status, reason
        if task.recordings:
            row["recording"] = str(path)
    except Exception as exc:  # the row says what went wrong; the sweep goes on
        row["outcome"] = ERROR
        row["reason"] = (
            f"{type(exc).__name__}: {exc}" if not isinstance(exc, DaqError) else str(exc)
        )
    finally:
        for path in scratch:
            path.unlink(missing_ok=True)
    row["trial_wall_s"] = trial_s
    row["task_wall_s"] = time.perf_counter() - started
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


def warm_up(task: Task) -> None:
    """Run a short version of ``task`` (0.1 s) and score it, so this process imports the
    trial stack and fills its caches once, before its first real task: start-up, outside
    every task's timing. Best effort: a real task reports its own errors."""
    try:
        short = task.spec.with_changes(duration_s=min(task.spec.duration_s, 0.1))
        run_point(replace(task, spec=short, recordings=None))
    except Exception:
        pass  # the real task says what is wrong


def _metrics(frame: pd.DataFrame) -> dict[str, Any]:
    from daq.analysis.metrics import summary

    metrics = summary(frame)
    for key in SUMMARY_DROPPED:
        metrics.pop(key, None)
    return {SUMMARY_RENAMES.get(key, key): value for key, value in metrics.items()}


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


# --- executors --------------------------------------------------------------------------


class Executor(Protocol):
    """Where tasks run: :class:`InlineExecutor` here, :class:`DaskExecutor` on a cluster."""

    def submit(self, fn: Callable[[Any], dict[str, Any]], item: Any) -> Any: ...

    def completed(
        self, handles: Sequence[Any]
    ) -> Iterator[tuple[Any, dict[str, Any] | BaseException]]:
        """Each handle once, as it finishes, with its result or the exception it raised."""
        ...

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any]]]:
        """Results already finished but not yet handed out (after an interruption)."""
        ...

    def cancel(self, handles: Sequence[Any]) -> None: ...

    def describe(self) -> dict[str, Any]: ...

    def warm(self, task: Task) -> None:
        """Have every worker import and run what ``task`` needs once, before any task is
        submitted (and any worker that joins later, before its first): start-up, paid once
        per worker process."""
        ...


class InlineExecutor:
    """Runs each task in this process when its result is asked for: for tests, for tiny
    sweeps and for debugging a plan, with the same interface as Dask."""

    def __init__(self) -> None:
        self.ran: list[Any] = []

    def submit(self, fn: Callable[[Any], dict[str, Any]], item: Any) -> Any:
        return (fn, item)

    def completed(
        self, handles: Sequence[Any]
    ) -> Iterator[tuple[Any, dict[str, Any] | BaseException]]:
        for handle in handles:
            fn, item = handle
            self.ran.append(item)
            try:
                yield handle, fn(item)
            except Exception as exc:
                yield handle, exc

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any]]]:
        return []

    def cancel(self, handles: Sequence[Any]) -> None:
        pass

    def describe(self) -> dict[str, Any]:
        return {"kind": "inline", "workers": 1}

    def warm(self, task: Task) -> None:
        pass  # this process: what the first task imports stays in it


class DaskExecutor:
    """Tasks on a Dask cluster through a ``distributed.Client``."""

    def __init__(self, client: Any) -> None:
        self.client = client

    def submit(self, fn: Callable[[Any], dict[str, Any]], item: Any) -> Any:
        return self.client.submit(fn, item, pure=False)

    def completed(
        self, handles: Sequence[Any]
    ) -> Iterator[tuple[Any, dict[str, Any] | BaseException]]:
        from distributed import as_completed

        for future in as_completed(list(handles)):
            try:
                yield future, future.result()
            except Exception as exc:
                yield future, exc

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, dict[str, Any]]]:
        done = []
        for future in handles:
            if future.status == "finished":
                try:
                    done.append((future, future.result(timeout=5)))
                except Exception:
                    continue
        return done

    def cancel(self, handles: Sequence[Any]) -> None:
        if handles:
            self.client.cancel(list(handles))

    def warm(self, task: Task) -> None:
        # A worker plugin, not a warm-up task: it runs on every worker now (this call waits
        # for them) and on any worker that joins or is restarted later, before its tasks.
        self.client.register_plugin(_preload_plugin(task))

    def describe(self) -> dict[str, Any]:
        info = self.client.scheduler_info()
        workers = info.get("workers", {})
        return {
            "kind": "dask",
            "scheduler": str(info.get("address", "")),
            "workers": len(workers),
            "threads": sum(int(w.get("nthreads", 1)) for w in workers.values()),
        }


DASK_CONFIG: dict[str, Any] = {
    # A sweep's tasks are long and alike and nobody watches its cluster live, so Dask's
    # health checks and monitors poll less often and workers do not profile the trials
    # they run. At Dask's defaults an idle local cluster costs 40 ms of CPU a second in
    # this process and as much in each worker (7 and 3 ms with these), taken from trials
    # on a machine with as many workers as cores. benchmarks/bench_sweep.py measures it.
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.profile.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.deploy.cluster-repr-interval": "10s",
    "distributed.client.scheduler-info-interval": "10s",
}
"""Dask settings for a local cluster of sweep workers (``dask.config.set(DASK_CONFIG)``
around its creation: the nannies hand them to the worker processes)."""

PRELOAD_PLUGIN = "daq-sweep-preload"

SECURITY_KEYS = ("tls_ca_file", "tls_client_cert", "tls_client_key")
"""A security file's keys: :class:`distributed.Security`'s own names for a client's side."""


def read_security(path: Path) -> dict[str, str]:
    """The TLS files a client presents to a running scheduler, as keywords of
    :class:`distributed.Security`, from a TOML file that names them (relative to the file)::

        tls_ca_file = "ca.pem"          # the CA that signed the cluster's certificates
        tls_client_cert = "client.pem"  # this user's certificate
        tls_client_key = "client.key"   # its key, unless it is in the certificate file
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(path, "no such security file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(path, f"is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(SECURITY_KEYS))
    if unknown:
        raise InputFileError(
            path, f"unknown key {unknown[0]!r}; expected {', '.join(SECURITY_KEYS)}"
        )
    for key in SECURITY_KEYS[:2]:
        if key not in data:
            raise InputFileError(path, f'needs {key} = "FILE.pem"')
    files: dict[str, str] = {}
    for key, name in data.items():
        if not isinstance(name, str) or not name:
            raise InputFileError(path, f"{key} must name a file, got {name!r}")
        file = path.parent / Path(name).expanduser()
        if not file.is_file():
            raise InputFileError(path, f"{key}: no such file {file}")
        files[key] = str(file)
    return files


def _preload_plugin(task: Task) -> Any:
    """A Dask worker plugin that runs :func:`warm_up` on each worker, in a thread so the
    worker keeps answering the scheduler meanwhile. Defined here, when Dask is in use, so
    importing this module never imports distributed."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class Preload(WorkerPlugin):
        name = PRELOAD_PLUGIN

        def __init__(self, task: Task) -> None:
            self.task = task

        async def setup(self, worker: Any) -> None:
            import asyncio

            await asyncio.get_running_loop().run_in_executor(None, warm_up, self.task)

    return Preload(task)


# --- the folder: parts, manifest, resume ------------------------------------------------


class SweepStore:
    """A sweep's folder: ``manifest.json`` and ``parts/*.parquet``, each written to a
    temporary file and renamed into place, so every file present is whole."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.parts = folder / PARTS
        self.manifest_path = folder / MANIFEST

    def manifest(self) -> dict[str, Any]:
        try:
            data: dict[str, Any] = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise InputFileError(self.folder, f"is not a sweep folder (no {MANIFEST})") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise InputFileError(self.manifest_path, f"cannot be read: {exc}") from None
        return data

    def open(self, plan: SweepPlan, *, resume: bool) -> dict[str, Any]:
        if self.folder.exists() and not self.folder.is_dir():
            raise ConfigError(f"--out {self.folder} is a file, not a folder")
        if resume:
            if not self.manifest_path.exists():
                raise ConfigError(f"--resume: {self.folder} holds no sweep to resume")
            manifest = self.manifest()
            if manifest.get("plan_sha256") != plan.digest:
                raise ConfigError(
                    f"--resume: {self.folder} holds a sweep of another plan "
                    f"({manifest.get('plan', {}).get('source', '?')}); choose another --out"
                )
            return manifest
        if self.manifest_path.exists():
            raise ConfigError(
                f"--out {self.folder} already holds a sweep; pass --resume to finish it "
                "or choose another --out"
            )
        if self.folder.is_dir() and any(p.name != LOCK_NAME for p in self.folder.iterdir()):
            raise ConfigError(f"--out {self.folder} is not empty; choose a new or empty folder")
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"--out {self.folder}: cannot write there ({exc.strerror})") from None
        manifest = {
            "format": FORMAT_VERSION,
            "kind": "daq sweep",
            "plan": {"name": plan.name, "source": plan.source, **plan.describe()},
            "plan_text": plan.text,
            "plan_sha256": plan.digest,
            "axes": list(plan.axes),
            "grid_axes": grid_columns(plan),
            "points": plan.size,
            "created_utc": _now(),
            "runs": [],
            "parts": [],
        }
        self.write_manifest(manifest)
        return manifest

    def write_manifest(self, manifest: Mapping[str, Any]) -> None:
        _atomic_write(self.manifest_path, (json.dumps(manifest, indent=2) + "\n").encode())

    def part_files(self, kind: str) -> list[Path]:
        return sorted(self.parts.glob(f"{kind}-*.parquet")) if self.parts.is_dir() else []

    def read(self, kind: str) -> pd.DataFrame:
        import pandas as pd

        frames = [pd.read_parquet(path) for path in self.part_files(kind)]
        frames = [frame for frame in frames if len(frame)]
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

    def finished_points(self) -> set[str]:
        """Points with a result: every row but those whose trial could not be run."""
        done: set[str] = set()
        for path in self.part_files("trials"):
            frame = _read_columns(path, ["point_id", "outcome"])
            done.update(frame.loc[frame["outcome"] != ERROR, "point_id"].astype(str))
        return done

    def finished_keys(self) -> set[str]:
        done: set[str] = set()
        for path in self.part_files("stability"):
            done.update(_read_columns(path, ["controller_key"])["controller_key"].astype(str))
        return done

    def write_part(self, kind: str, rows: Sequence[Mapping[str, Any]]) -> Path:
        import pandas as pd

        existing = self.part_files("trials") + self.part_files("stability")
        number = 1 + max((int(p.stem.rsplit("-", 1)[1]) for p in existing), default=0)
        path = self.parts / f"{kind}-{number:06d}.parquet"
        frame = pd.DataFrame(list(rows))
        with written_whole(path) as temporary:
            frame.to_parquet(temporary, engine="pyarrow", index=False)
        return path


def _read_columns(path: Path, columns: list[str]) -> pd.DataFrame:
    import pandas as pd

    return pd.read_parquet(path, columns=columns)


def _atomic_write(path: Path, data: bytes) -> None:
    with written_whole(path) as temporary:
        temporary.write_bytes(data)


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


# --- running a sweep --------------------------------------------------------------------


@dataclass
class Progress:
    """Where a sweep is, for a progress display."""

    total: int
    done: int = 0
    failed: int = 0
    skipped: int = 0
    started: float = field(default_factory=time.monotonic)

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def rate(self) -> float:
        """Trials finished per second in this run."""
        return self.done / self.elapsed_s if self.done and self.elapsed_s > 0 else 0.0


@dataclass(frozen=True)
class SweepSummary:
    folder: Path
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    trial_s: float
    """Summed wall time of the trials themselves, on the workers."""
    task_s: float
    """Summed wall time of the tasks on the workers (a trial, reading it, scoring it)."""
    startup_s: float = 0.0
    """Before the first submission, outside ``wall_s``: the workers' preload
    (:meth:`Executor.warm`) and this process importing the Parquet writer."""


def run_sweep(
    plan: SweepPlan,
    out: Path,
    executor: Executor,
    *,
    resume: bool = False,
    keep_recordings: bool = False,
    batch_rows: int = 256,
    flush_s: float = 10.0,
    on_progress: Callable[[Progress], None] | None = None,
) -> SweepSummary:
    """Run every point of ``plan`` not yet in ``out`` and write the rows as they come.

    Rows are written in batches (every ``batch_rows`` rows or ``flush_s`` seconds, and on
    any exit). A Ctrl-C (:class:`KeyboardInterrupt`) writes every finished row, cancels
    the rest and raises :class:`~daq.core.errors.InterruptedByUserError` (exit 130, or 143 for
    SIGTERM and 129 for SIGHUP: :func:`interrupted_by`). The folder is locked for the run:
    a second sweep, or a second ``--resume``, on it is a
    :class:`~daq.core.errors.FolderInUseError` and touches nothing.
    """
    trials = checked_points(plan)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a folder")
    with folder_lock(out, "a sweep"):
        return _run_locked(
            plan, trials, out, executor, resume, keep_recordings, batch_rows, flush_s, on_progress
        )


def _run_locked(
    plan: SweepPlan,
    trials: Sequence[CheckedPoint],
    out: Path,
    executor: Executor,
    resume: bool,
    keep_recordings: bool,
    batch_rows: int,
    flush_s: float,
    on_progress: Callable[[Progress], None] | None,
) -> SweepSummary:
    points = [trial.point for trial in trials]
    store = SweepStore(out)
    manifest = store.open(plan, resume=resume)
    done = store.finished_points() if resume else set()
    todo = [trial for trial in trials if trial.point.point_id not in done]
    keys = sorted({controller_key(p.settings) for p in points} - {""})
    if plan.stability.beta == "off":
        keys = []
    keys_todo = [key for key in keys if key not in (store.finished_keys() if resume else set())]
    recordings = None
    if keep_recordings:
        (out / RECORDINGS).mkdir(exist_ok=True)
        recordings = str(out / RECORDINGS)
    progress = Progress(total=len(points), skipped=len(points) - len(todo))
    run_info: dict[str, Any] = {
        "started_utc": _now(),
        "executor": executor.describe(),
        "resumed": resume,
        "skipped": progress.skipped,
        "status": "running",
    }
    manifest["runs"].append(run_info)
    store.write_manifest(manifest)

    buffers: dict[str, list[dict[str, Any]]] = {"trials": [], "stability": []}
    last_flush = time.monotonic()
    trial_s = task_s = 0.0

    def flush() -> None:
        nonlocal last_flush
        for kind, rows in buffers.items():
            if rows:
                manifest["parts"].append(store.write_part(kind, rows).name)
                rows.clear()
        run_info["done"], run_info["failed"] = progress.done, progress.failed
        store.write_manifest(manifest)
        last_flush = time.monotonic()

    def take(handle: Any, result: dict[str, Any] | BaseException) -> None:
        nonlocal trial_s, task_s
        kind, item = kinds[id(handle)]
        if isinstance(result, BaseException):
            result = _lost(kind, item, result)
        buffers[kind].append(result)
        if kind == "trials":
            progress.done += 1
            if result.get("outcome") != "success":
                progress.failed += 1
            if math.isfinite(result.get("trial_wall_s", math.nan)):
                trial_s += result["trial_wall_s"]
            task_s += result.get("task_wall_s", 0.0)
        pending.discard(id(handle))

    handles: list[Any] = []
    kinds: dict[int, tuple[str, Any]] = {}
    pending: set[int] = set()
    tasks = [Task(t.point, t.spec, t.plant, recordings) for t in todo]
    startup_s = 0.0
    try:
        if tasks:
            # Start-up, paid once and kept out of the sweep's clock: each worker imports
            # the trial stack and runs a short trial, and this process imports what writes
            # the parts, before any task is submitted.
            warming = time.monotonic()
            executor.warm(tasks[0])
            for module in ("pandas", "pyarrow.parquet"):  # what SweepStore.write_part uses
                importlib.import_module(module)
            startup_s = time.monotonic() - warming
            progress.started = last_flush = time.monotonic()
        for key in keys_todo:
            stability_task = StabilityTask(key, plan.stability)
            handle = executor.submit(run_stability, stability_task)
            handles.append(handle)
            kinds[id(handle)] = ("stability", stability_task)
        for task in tasks:
            handle = executor.submit(run_point, task)
            handles.append(handle)
            kinds[id(handle)] = ("trials", task)
        pending = {id(h) for h in handles}
        if on_progress is not None:
            on_progress(progress)
        for handle, result in executor.completed(handles):
            take(handle, result)
            if on_progress is not None:
                on_progress(progress)
            rows = len(buffers["trials"]) + len(buffers["stability"])
            if rows >= batch_rows or (rows and time.monotonic() - last_flush >= flush_s):
                flush()
    except KeyboardInterrupt as interrupt:
        waiting = [h for h in handles if id(h) in pending]
        for handle, result in executor.finished(waiting):
            take(handle, result)
        executor.cancel([h for h in handles if id(h) in pending])
        run_info["status"] = "interrupted"
        run_info["ended_utc"] = _now()
        flush()
        finished = progress.skipped + progress.done
        raise InterruptedByUserError(
            interrupted_by(interrupt),
            f"interrupted: {finished} of {len(points)} points done and kept in {out}; "
            f"finish with --resume",
        ) from None
    except BaseException:
        run_info["status"] = "failed"
        run_info["ended_utc"] = _now()
        flush()
        raise
    run_info["status"] = "finished"
    run_info["ended_utc"] = _now()
    flush()
    return SweepSummary(
        out,
        len(points),
        progress.skipped,
        progress.done,
        progress.failed,
        progress.elapsed_s,
        trial_s,
        task_s,
        startup_s,
    )


INTERRUPTING_SIGNALS = ("SIGTERM", "SIGHUP")
"""Signals that stop a sweep as Ctrl-C does; the CLI raises ``KeyboardInterrupt(NAME)``."""


def interrupted_by(interrupt: KeyboardInterrupt) -> str:
    """``"SIGTERM"`` or ``"SIGHUP"`` for an interrupt raised for that signal, else
    ``"Ctrl-C"``."""
    if len(interrupt.args) == 1 and interrupt.args[0] in INTERRUPTING_SIGNALS:
        return str(interrupt.args[0])
    return "Ctrl-C"


def _lost(kind: str, item: Any, exc: BaseException) -> dict[str, Any]:
    """The row of a task whose worker raised or was lost."""
    reason = f"{type(exc).__name__}: {exc}"
    if kind == "stability":
        return {
            "controller_key": item.key,
            "beta_kind": item.settings.beta,
            "beta": math.nan,
            "beta_stable": False,
            "beta_reason": reason,
        }
    point: Point = item.point
    return {
        "point": point.index,
        "point_id": point.point_id,
        "draw": point.draw,
        **point.values,
        "controller_key": controller_key(point.settings),
        "outcome": ERROR,
        "reason": reason,
    }


# --- reading a sweep back ---------------------------------------------------------------


def is_sweep(folder: Path) -> bool:
    return (folder / MANIFEST).is_file()


def load_sweep(folder: Path | str) -> pd.DataFrame:
    """A sweep folder as one DataFrame: a row per point (the latest, if one ran again),
    sorted by point, with ``beta`` and ``beta_stable`` joined on; the manifest in
    ``attrs["sweep"]``."""
    import pandas as pd

    store = SweepStore(Path(folder))
    manifest = store.manifest()
    trials = store.read("trials")
    if trials.empty:
        trials = pd.DataFrame(columns=["point", "point_id", "outcome", "controller_key"])
    trials = trials.drop_duplicates("point_id", keep="last")
    stability = store.read("stability")
    if not stability.empty:
        stability = stability.drop_duplicates("controller_key", keep="last")
        trials = trials.merge(
            stability[["controller_key", "beta", "beta_stable"]], on="controller_key", how="left"
        )
    trials = trials.sort_values("point", kind="stable").reset_index(drop=True)
    trials.attrs["sweep"] = manifest
    return trials

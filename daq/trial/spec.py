"""Trials are data: a :class:`TrialSpec` says everything about a run, and :func:`run_trial`
builds the driver, controller, reference, clock and subscribers from it (or takes a driver
already built) and runs the loop, returning a :class:`TrialResult` rather than raising.

Specs come from the CLI's options, a schedule file or a recording (strictly converted by
msgspec), and go into the recording whole, so a recording always says how to run it again.
"""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as dt
import math
import re
import signal
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from controllers import (
    DISCRETISATIONS,
    PI_FORMS,
    Controller,
    ControllerSettings,
    PlantModel,
    shadowed_plugins,
)
from controllers.plant import AXES, UNITS
from daq.core import settings
from daq.core.clock import Clock, VirtualClock, WallClock
from daq.core.environment import git_revision, versions
from daq.core.errors import ConfigError, SettingError
from daq.core.files import check_folders_above
from daq.core.loop import EXIT_STATUSES, OVERRUN_POLICY, LoopSettings, TimingLoop
from daq.core.references import PaperTrajectory, Reference, Step, make_reference
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.core.samples import Outcome, Subscriber
from daq.core.settings import check_all
from daq.core.signals import STOPPING
from daq.core.views import with_views
from daq.drivers import Driver, driver_kind, make_driver
from daq.recording.writer import McapRecorder
from daq.trial.plugins import build_controller, controller_entry, controller_package

PLANT_UNITS: tuple[str, ...] = ("default", *UNITS, "calibrated")
"""What ``plant_units`` may say: ``default`` resolves to ``calibrated`` on the simulated limb
and ``si`` elsewhere; ``calibrated`` is the lab's controller model as fitted."""

LABEL = re.compile(r"[A-Za-z0-9._-]*")

PAIRINGS = {"u1,u2": (0, 1), "u2,u1": (1, 0)}
"""diag-pi: the inputs that drive (yaw, pitch)."""


TICK_LIMIT = 2**32 - 1
"""Ticks are counted in a uint32 (the recording's ``tick`` field): a trial has at most this many."""

LABEL_LIMIT = 100
"""A label becomes part of a file name: keep it well inside a file system's 255 bytes."""

UNSET_LEFT_OUT = ("hold_deg", "setpoints")
"""Settings a recorded spec leaves out while unset: recordings of trials without them stay
byte for byte what they were."""


class TrialSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Everything about one trial. Built by the CLI from its options, or from a schedule
    entry or a recording with :meth:`from_mapping` (strict: unknown keys and wrong types are
    errors); either way the settings are checked here, before anything runs."""

    controller: str = "svd-hanus"
    kp: float = 2.0
    ki: float = 1.5
    pi_form: str = "standard"
    discretisation: str = "tustin"
    plant_units: str = "default"
    """si, lab-mm, identified (with ``plant_matrix_deg``), or calibrated: the lab's controller
    model as fitted to its closed-loop logs (``daq model show``). ``default`` becomes
    calibrated on the simulated limb and si on any other."""
    plant_axes: str = "lab"
    plant_matrix_deg: tuple[tuple[float, float], tuple[float, float]] | None = None
    """The gain matrix the controller inverts when ``plant_units`` is ``identified``."""
    pairing: str = "u1,u2"
    reference: str = "figure8"
    amplitude_deg: float | None = None
    period_s: float | None = None
    step_on_s: float | None = None
    step_off_s: float | None = None
    step_window_start_s: float | None = None
    hold_deg: tuple[float, float] | None = None
    """reference hold: the (yaw, pitch) target held from the start, degrees."""
    setpoints: tuple[tuple[float, float, float], ...] | None = None
    """reference setpoints: rows (time_s, yaw_deg, pitch_deg), each held until the next."""
    duration_s: float = 60.0
    rate_hz: float = 100.0
    driver: str = "sim"
    driver_options: dict[str, Any] = msgspec.field(default_factory=dict)
    seed: int = 0
    realtime: bool = False
    rt_priority: bool = False
    """Run the loop under SCHED_FIFO on one CPU (see ``daq.core.clock.enter_realtime``)."""
    safety: SafetyLimits = msgspec.field(default_factory=SafetyLimits)
    label: str = ""

    def __post_init__(self) -> None:
        self._check_ranges()
        self._resolve_plant_units()
        controller_entry(self.controller)  # a built-in, or a plug-in that loads
        for name, choices in (
            ("pi_form", PI_FORMS),
            ("discretisation", DISCRETISATIONS),
            ("plant_units", PLANT_UNITS),
            ("plant_axes", AXES),
            ("pairing", tuple(PAIRINGS)),
        ):
            value = getattr(self, name)
            if value not in choices:
                raise ConfigError(
                    f"unknown {name.replace('_', ' ')} {value!r}; "
                    f"choose one of: {', '.join(choices)}"
                )
        if (self.plant_units in ("identified", "calibrated")) != (
            self.plant_matrix_deg is not None
        ):
            raise ConfigError(
                "a plant matrix is given exactly when plant units are 'identified' or 'calibrated'"
            )
        if self.controller == "svd-hanus" and self.kp == 0:
            raise ConfigError("svd-hanus needs kp > 0: Hanus conditioning inverts K_P")
        ticks = self.duration_s * self.rate_hz  # not rounded yet: 1e308 s would overflow
        if ticks > TICK_LIMIT:
            raise SettingError(
                "duration_s",
                f"{self.duration_s:g} s at {self.rate_hz:g} Hz is more than the "
                f"{TICK_LIMIT} ticks the tick counter holds "
                f"({TICK_LIMIT / self.rate_hz:.6g} s at this rate)",
            )
        LoopSettings(self.rate_hz, self.duration_s)  # its own checks
        driver_kind(self.driver)
        try:
            self.make_controller()
        except (ValueError, ArithmeticError) as exc:
            raise ConfigError(f"controller settings: {exc}") from None

    def _resolve_plant_units(self) -> None:
        """``default`` and ``calibrated`` become what they stand for, recorded as such."""
        if self.plant_units == "default":
            units = "calibrated" if self.driver == "sim" else "si"
            msgspec.structs.force_setattr(self, "plant_units", units)
        if self.plant_units == "calibrated" and self.plant_matrix_deg is None:
            from daq.sim.model import calibrated_matrix

            plant = self.driver_options.get("plant") if self.driver == "sim" else None
            matrix = calibrated_matrix(plant)
            if plant is not None:
                check_plant_bends(plant, matrix)
            msgspec.structs.force_setattr(self, "plant_matrix_deg", matrix)

    def _check_ranges(self) -> None:
        """What types cannot say: finite numbers, gains and seeds in range, a usable label.
        (Types themselves are checked by :meth:`from_mapping`.)"""
        for info in msgspec.structs.fields(self):
            value = getattr(self, info.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise SettingError(info.name, f"must be finite, got {value!r}")
            check_all({info.name: value})
        if not LABEL.fullmatch(self.label) or len(self.label) > LABEL_LIMIT:
            raise SettingError(
                "label",
                f"{self.label!r} may hold only letters, digits, '.', '_' and '-', at most "
                f"{LABEL_LIMIT} of them (it becomes part of a file name)",
            )
        matrix = self.plant_matrix_deg
        if matrix is not None and not all(math.isfinite(v) for row in matrix for v in row):
            raise SettingError("plant_matrix_deg", f"must be 2x2 finite numbers, got {matrix!r}")

    # -- building the pieces --------------------------------------------------------------
    def loop_settings(self) -> LoopSettings:
        return LoopSettings(self.rate_hz, self.duration_s, rt_priority=self.rt_priority)

    def controller_settings(self) -> ControllerSettings:
        return ControllerSettings(
            kp=self.kp,
            ki=self.ki,
            pi_form=self.pi_form,  # type: ignore[arg-type]
            rate_hz=self.rate_hz,
            discretisation=self.discretisation,  # type: ignore[arg-type]
            plant=PlantModel(
                units="identified" if self.plant_units == "calibrated" else self.plant_units,  # type: ignore[arg-type]
                axes=self.plant_axes,  # type: ignore[arg-type]
                matrix_deg=self.plant_matrix_deg,
            ),
            input_limit=self.safety.input_limit,
            pairing=PAIRINGS[self.pairing],
        )

    @classmethod
    def default_of(cls, key: str) -> Any:
        """The default of a spec key as a schedule names it (``safety.NAME`` for a limit)."""
        if key.startswith("safety."):
            return getattr(SafetyLimits(), key.removeprefix("safety."))
        field = next(f for f in msgspec.structs.fields(cls) if f.name == key)
        return field.default

    def make_controller(self) -> Controller:
        return build_controller(self.controller, self.controller_settings())

    def make_reference(self) -> Reference:
        if self.driver == "replay":
            from daq.drivers.replay import RecordedReference

            if "recording" not in self.driver_options:
                raise ConfigError(
                    "driver 'replay' needs the recording to replay: --from REC.mcap "
                    '(in a schedule, driver_options = { recording = "REC.mcap" })'
                )

            # A replay follows the reference the recording was made with, whatever it was.
            return RecordedReference(self.driver_options["recording"])
        return make_reference(
            self.reference,
            amplitude_deg=self.amplitude_deg,
            period_s=self.period_s,
            step_on_s=self.step_on_s,
            step_off_s=self.step_off_s,
            window_start_s=self.step_window_start_s,
            hold_deg=self.hold_deg,
            setpoints=self.setpoints,
        )

    def reference_settings(self) -> dict[str, Any]:
        """The reference's settings as it runs: those left unset show the values it takes
        for them (a figure eight's 45 deg and 20 s); None where one does not apply."""
        reference = self.make_reference()
        window = getattr(reference, "window", None)
        return {
            "amplitude_deg": getattr(reference, "amplitude_deg", None),
            "period_s": getattr(reference, "period_s", None),
            "step_on_s": getattr(reference, "on_s", None),
            "step_off_s": getattr(reference, "off_s", None),
            "step_window_start_s": window[0] if window is not None else None,
            "hold_deg": list(self.hold_deg) if self.hold_deg else None,
            "setpoints": [list(row) for row in self.setpoints] if self.setpoints else None,
        }

    def check(self) -> None:
        """Build everything the trial will use, once, touching no hardware: a bad reference
        file, plant file or driver option fails here, before any recording exists."""
        self.make_reference()  # the controller was built when the spec was
        make_driver(self.driver, VirtualClock(), self.driver_options, self.seed)

    @property
    def uses_wall_clock(self) -> bool:
        return self.realtime or driver_kind(self.driver).realtime

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able values (tables as dicts, tuples as lists), as recordings keep it."""
        out: dict[str, Any] = msgspec.to_builtins(self, enc_hook=str)
        for key in UNSET_LEFT_OUT:
            if out[key] is None:
                del out[key]  # unset, the spec is as recorded before these settings existed
        if out["driver_options"].get("disturbance", ()) is None:
            del out["driver_options"]["disturbance"]  # daq run's, unset: likewise
        return out

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, where: str = "trial") -> TrialSpec:
        """A spec from a schedule entry or a recording: msgspec's strict conversion, so an
        unknown key or a value of the wrong type is an error, named as the file names it."""
        values = dict(data)
        safety = values.get("safety")
        if safety is not None:
            if not isinstance(safety, Mapping):
                raise ConfigError(f"{where}: safety must be a table of limits")
            known = {f.name for f in dataclasses.fields(SafetyLimits)}
            unknown = sorted(set(safety) - known)
            if unknown:
                raise ConfigError(f"{where}: unknown safety limit {unknown[0]!r}")
        try:
            _check_types(values)
            return msgspec.convert(values, cls, strict=True)
        except msgspec.ValidationError as exc:  # the table's types are the spec's: a bug
            raise ConfigError(f"{where}: {exc}") from None
        except ConfigError as exc:
            message = str(exc)
            raise ConfigError(
                message if message.startswith(where) else f"{where}: {message}"
            ) from None

    def with_changes(self, **changes: Any) -> TrialSpec:
        """A copy with ``changes``, checked again."""
        return msgspec.structs.replace(self, **changes)


def _check_types(values: Mapping[str, Any]) -> None:
    """Each value of the wrong type named by its key, in the file's terms ("seed must be a
    whole number, got 1.5"): the settings table says each key's type."""
    for key, value in values.items():
        row = settings.find(key)
        if row is None or row.place != "spec":
            raise ConfigError(f"unknown setting {key!r}")
        if key == "safety":
            for name, limit in value.items():
                settings.setting(f"safety.{name}").check_type(limit)
        else:
            row.check_type(value)


Matrix = tuple[tuple[float, float], tuple[float, float]]


def parse_plant_matrix(text: str) -> Matrix:
    """``'a,b;c,d'`` (rows yaw, pitch; degrees per unit duty) as a 2x2 matrix."""
    problem = f"--plant-matrix {text!r} must be four numbers: 'a,b;c,d' (rows yaw, pitch)"
    try:
        values = [[float(cell) for cell in row.split(",")] for row in text.split(";")]
    except ValueError:
        raise ConfigError(problem) from None
    if [len(row) for row in values] != [2, 2]:
        raise ConfigError(problem)
    return ((values[0][0], values[0][1]), (values[1][0], values[1][1]))


def check_plant_bends(plant: Path | str, matrix: Matrix, *, name: str = "plant") -> None:
    """A plant file whose limb barely bends (its gain matrix singular) is the file's fault,
    said as such: not as the controller's, which then cannot invert the matrix."""
    a, b = matrix
    scale = max(abs(v) for v in (*a, *b))
    determinant = a[0] * b[1] - a[1] * b[0]
    if not (math.isfinite(determinant) and abs(determinant) > 1e-12 * scale * scale > 0):
        raise ConfigError(
            f"{name} {plant}: the limb it describes barely bends (gain matrix {matrix} deg "
            "per unit duty, singular), so no controller can be set up for it: check its "
            "parameters for values no limb has"
        )


def identified_plant_matrix(plant: Path | str | None = None) -> Matrix:
    """The simulated limb's own gain matrix (degrees per unit duty), from its parameters
    (``plant``, a parameter file, or the calibrated default), rounded as ``daq model show``
    prints it."""
    from daq.sim.model import identified_gain_matrix
    from daq.sim.params import LimbParams

    g = identified_gain_matrix(LimbParams.load(plant) if plant else LimbParams())
    return ((round(g[0][0], 3), round(g[0][1], 3)), (round(g[1][0], 3), round(g[1][1], 3)))


def trial_warnings(spec: TrialSpec) -> list[str]:
    """What will run but cannot give the number one would expect from it."""
    found = [
        f"controller {spec.controller!r} is the built-in one: the plug-in of that name from "
        f"{package} is refused (built-ins win; the plug-in must be renamed)"
        for package in shadowed_plugins(spec.controller)
    ]
    reference = spec.make_reference()
    if isinstance(reference, Step) and spec.duration_s <= reference.on_s:
        found.append(
            f"the trial ends at {spec.duration_s:g} s, before the step comes on at "
            f"{reference.on_s:g} s: it has no step error"
        )
    elif isinstance(reference, Step) and spec.duration_s < reference.window[1]:
        found.append(
            f"the trial ends at {spec.duration_s:g} s, before the step's hold window ends at "
            f"{reference.window[1]:g} s: its step error covers only part of the window"
        )
    if isinstance(reference, PaperTrajectory) and spec.duration_s < reference.period_s:
        found.append(
            f"the trial ends at {spec.duration_s:g} s, before the paper trajectory's "
            f"{reference.period_s:g} s: its error is not comparable to the paper's"
        )
    return found


@dataclass(frozen=True)
class TrialResult:
    """How a trial went, like bluesky's ``RunEngineResult``: returned, not raised."""

    path: Path
    outcome: Outcome
    interrupted: str | None = None
    """``"Ctrl-C"``, ``"SIGTERM"`` or ``"SIGHUP"`` if a signal stopped the trial, else None."""
    engine: str = "loop"
    """What ran it: ``loop`` (:mod:`daq.core.loop`) or ``kernel`` (:mod:`daq.trial.engine`)."""

    @property
    def exit_status(self) -> str:
        return self.outcome.exit_status

    @property
    def reason(self) -> str:
        return self.outcome.reason

    @property
    def ok(self) -> bool:
        return self.outcome.ok and self.interrupted is None

    @property
    def recorded(self) -> bool:
        """A recording exists (not so if the trial was interrupted before it started)."""
        return self.path.exists()


def default_recording_name(spec: TrialSpec, now: dt.datetime | None = None) -> str:
    now = now or dt.datetime.now()
    reference = Path(spec.reference).stem if spec.reference.endswith(".csv") else spec.reference
    label = f"_{spec.label}" if spec.label else ""
    return f"{now:%Y%m%d-%H%M%S}_{spec.controller}_{reference}{label}.mcap"


def output_target(out: Path | None, *, option: str = "--out") -> tuple[Path, bool]:
    """(path, is a file) for an output option: a ``.mcap`` file, or a folder (``runs/`` if
    unset). An existing folder is a folder whatever its name; a name with any other suffix
    is refused, so ``-o out.txt`` never silently becomes a folder called ``out.txt``."""
    target = out if out is not None else Path("runs")
    if target.is_dir():
        return target, False
    check_folders_above(target, option=option)  # under a file: nothing can be made there
    if target.exists():
        if target.suffix == ".mcap":
            return target, True
        raise ConfigError(f"{option} {target} is neither a folder nor a .mcap file")
    if target.suffix == ".mcap":
        return target, True
    if target.suffix:
        raise ConfigError(
            f"{option} {target}: a recording is a .mcap file; give a .mcap name, "
            "or a folder (an existing one, or a name without a suffix)"
        )
    return target, False


def resolve_output(out: Path | None, name: str, *, overwrite: bool = False) -> Path:
    """The file to record to: ``out`` itself if it names a ``.mcap`` file, else ``name`` in
    the folder ``out`` (``runs/`` by default), numbered ``~1``, ``~2``… if taken. Never
    clobbers a recording unless asked."""
    target, is_file = output_target(out)
    if is_file:
        if target.exists() and not overwrite:
            raise ConfigError(f"{target} exists; choose another --out or pass --overwrite")
        return target
    path = target / name
    counter = 1
    while path.exists():
        path = path.with_name(f"{path.stem.rsplit('~', 1)[0]}~{counter}.mcap")
        counter += 1
    return path


def trial_info(
    spec: TrialSpec,
    controller: Controller,
    reference: Reference,
    driver_info: dict[str, Any],
    clock: str,
    engine: str = "loop",
) -> dict[str, Any]:
    """Everything a recording carries about how it was made, and which engine ran it
    (``loop`` or ``kernel``, :mod:`daq.trial.engine`)."""
    return {
        "spec": spec.to_dict(),
        "engine": engine,
        "controller": controller.describe(),
        "controller_package": controller_package(spec.controller),
        "reference": reference.describe(),
        "driver": driver_info,
        "safety": spec.safety.describe(),
        "loop": {
            "rate_hz": spec.rate_hz,
            "duration_s": spec.duration_s,
            "ticks": spec.loop_settings().ticks,
            "clock": clock,
            "overrun_policy": OVERRUN_POLICY,
            "exit_statuses": list(EXIT_STATUSES),
        },
        "versions": versions(),
        "git_revision": git_revision(),
        "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "source": "daq run",
    }


def run_trial(
    spec: TrialSpec,
    path: Path,
    *,
    driver: Driver | None = None,
    clock: Clock | None = None,
    subscribers: Sequence[Subscriber] = (),
    overwrite: bool = False,
    engine: str = "auto",
) -> TrialResult:
    """Run one trial to ``path`` and say how it went. Bad settings fail before any file is
    created.

    ``engine`` (:func:`daq.trial.engine.choose_engine`): ``auto`` runs a simulated trial that
    needs no clock on the compiled kernel and anything else on the timing loop; ``loop``
    always the loop; ``kernel`` the kernel or an error saying why not.

    Every piece is built from ``spec`` unless given: pass a ``driver`` already built (a test
    double, a link with an injected transport) together with the ``clock`` it runs on (else
    its ``clock`` attribute is used). Ctrl-C, SIGTERM and SIGHUP end the trial safely
    (actuators off, recording closed) and come back as ``interrupted``; a limb that cannot
    be reached raises its :class:`~daq.core.errors.DriverError` and leaves no recording.
    """
    from daq.trial.engine import choose_engine

    caller_built = driver is not None or clock is not None
    if choose_engine(spec, engine, subscribers=subscribers, caller_built=caller_built) == "kernel":
        from daq.trial.engine import run_on_kernel

        return run_on_kernel(spec, path, subscribers=subscribers, overwrite=overwrite)
    controller = spec.make_controller()
    reference = spec.make_reference()
    if clock is None and driver is not None:
        clock = getattr(driver, "clock", None)
    clock = clock or (WallClock() if spec.uses_wall_clock else VirtualClock())
    if driver is None:
        driver = make_driver(spec.driver, clock, spec.driver_options, spec.seed)
    safety = SafetyMonitor(spec.safety, spec.loop_settings().period_s)
    # Chunks are written off the tick only where ticks have real deadlines.
    recorder = McapRecorder(
        path, overwrite=overwrite, background=not isinstance(clock, VirtualClock)
    )
    moment = getattr(driver, "disturbance_deg", None)  # a disturbed simulated limb's
    if moment is not None:
        recorder.record_disturbance(moment)
    loop = TimingLoop(
        driver,
        controller,
        reference,
        clock,
        spec.loop_settings(),
        safety,
        with_views(recorder, subscribers, clock.idle),  # a view's failure is not the trial's
    )
    info = trial_info(spec, controller, reference, driver.describe(), type(clock).__name__)
    interrupted: str | None = None
    stopped_by: list[str] = []
    try:
        asyncio.run(_run_with_signals(loop, info, stopped_by))
    except asyncio.CancelledError:
        interrupted = stopped_by[0] if stopped_by else "SIGTERM"
    except KeyboardInterrupt:
        interrupted = "Ctrl-C"
    outcome = loop.outcome
    if outcome is None:  # interrupted while connecting: nothing ran, nothing was recorded
        outcome = Outcome(
            "abort", f"interrupted by {interrupted} before the first tick", 0, 0, 0.0, 0.0
        )
    return TrialResult(path, outcome, interrupted)


async def _run_with_signals(
    loop: TimingLoop, info: dict[str, Any], stopped_by: list[str]
) -> Outcome:
    """Run the loop with SIGTERM and SIGHUP treated like Ctrl-C: a cancellation, then a safe
    stop; the first of them is appended to ``stopped_by`` (a second one changes nothing, so
    the shutdown always ends). Ctrl-C and these signals, if the caller blocked them (a
    schedule's worker between trials), are let through for the trial, so one that came
    while it was starting ends it at once; the caller's handlers and mask come back after."""
    task = asyncio.current_task()
    event_loop = asyncio.get_running_loop()

    def stop(name: str) -> None:
        if task is not None and not stopped_by:
            stopped_by.append(name)
            task.cancel(name)

    installed: dict[int, Any] = {}
    mask: set[int] | None = None
    try:
        if task is not None and threading.current_thread() is threading.main_thread():
            for signum, name in STOPPING.items():
                installed[signum] = signal.getsignal(signum)
                event_loop.add_signal_handler(signum, stop, name)
            mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, *STOPPING})
        return await loop.run(info)
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for signum, previous in installed.items():
            event_loop.remove_signal_handler(signum)  # leaves SIG_DFL: the caller's, back
            signal.signal(signum, previous)

"""Trials are data: a :class:`TrialSpec` says everything about a run, and :func:`run_trial`
builds the driver, controller, reference, clock and subscribers from it and runs the loop.

Specs come from the CLI's options or from a schedule file, and go into the recording
whole, so a recording always says how to run it again.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import math
import re
import signal
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from controllers import (
    CONTROLLERS,
    DISCRETISATIONS,
    PI_FORMS,
    Controller,
    ControllerSettings,
    PlantModel,
    UnknownControllerError,
    make_controller,
)
from controllers.plant import AXES, UNITS
from daq.clock import Clock, VirtualClock, WallClock
from daq.drivers import driver_kind, make_driver
from daq.environment import git_revision, versions
from daq.errors import ConfigError
from daq.loop import EXIT_STATUSES, OVERRUN_POLICY, LoopSettings, TimingLoop
from daq.recording.writer import McapRecorder
from daq.references import Reference, make_reference
from daq.safety import SafetyLimits, SafetyMonitor
from daq.samples import Outcome, Subscriber

LABEL = re.compile(r"[A-Za-z0-9._-]*")

PAIRINGS = {"u1,u2": (0, 1), "u2,u1": (1, 0)}
"""diag-pi: the inputs that drive (yaw, pitch)."""


@dataclass(frozen=True)
class TrialSpec:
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
    duration_s: float = 60.0
    rate_hz: float = 100.0
    driver: str = "sim"
    driver_options: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    realtime: bool = False
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    label: str = ""

    def __post_init__(self) -> None:
        self._check_types()
        self._resolve_plant_units()
        if self.controller not in CONTROLLERS:
            raise ConfigError(str(UnknownControllerError(self.controller)))
        for name, choices in (
            ("pi_form", PI_FORMS),
            ("discretisation", DISCRETISATIONS),
            ("plant_units", (*UNITS, "calibrated")),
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
            raise ConfigError("a plant matrix is given exactly when plant units are 'identified'")
        for name in ("kp", "ki"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a finite number >= 0, got {value:g}")
        if self.controller == "svd-hanus" and self.kp == 0:
            raise ConfigError("svd-hanus needs kp > 0: Hanus conditioning inverts K_P")
        LoopSettings(self.rate_hz, self.duration_s)
        driver_kind(self.driver)
        try:
            self.make_controller()
        except (ValueError, ArithmeticError) as exc:
            raise ConfigError(f"controller settings: {exc}") from None

    def _resolve_plant_units(self) -> None:
        """``default`` and ``calibrated`` become what they stand for, recorded as such."""
        if self.plant_units == "default":
            object.__setattr__(self, "plant_units", "calibrated" if self.driver == "sim" else "si")
        if self.plant_units == "calibrated" and self.plant_matrix_deg is None:
            from daq.closedloop import calibrated_matrix

            plant = self.driver_options.get("plant") if self.driver == "sim" else None
            object.__setattr__(self, "plant_matrix_deg", calibrated_matrix(plant))

    def _check_types(self) -> None:
        """Schedules and recordings hand in whatever TOML or JSON held: check it by name."""
        hints = {f.name: f.type for f in fields(self)}
        for name, hint in hints.items():
            value = getattr(self, name)
            if hint == "str" and not isinstance(value, str):
                raise ConfigError(f"{name} must be text, got {value!r}")
            if hint in ("float", "float | None") and value is not None:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ConfigError(f"{name} must be a number, got {value!r}")
                if not math.isfinite(value):
                    raise ConfigError(f"{name} must be finite, got {value!r}")
        if not isinstance(self.realtime, bool):
            raise ConfigError(f"realtime must be true or false, got {self.realtime!r}")
        if (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, int)
            or not 0 <= self.seed < 2**63
        ):
            raise ConfigError(f"seed must be a whole number >= 0, got {self.seed!r}")
        if not isinstance(self.driver_options, Mapping):
            raise ConfigError(f"driver_options must be a table, got {self.driver_options!r}")
        if not isinstance(self.safety, SafetyLimits):
            raise ConfigError("safety must be a table of safety limits")
        if not LABEL.fullmatch(self.label):
            raise ConfigError(
                f"label {self.label!r} may hold only letters, digits, '.', '_' and '-' "
                "(it becomes part of a file name)"
            )
        matrix = self.plant_matrix_deg
        if matrix is not None and (
            len(matrix) != 2
            or any(len(row) != 2 for row in matrix)
            or not all(
                isinstance(v, int | float) and math.isfinite(v) for row in matrix for v in row
            )
        ):
            raise ConfigError(f"plant_matrix_deg must be 2x2 finite numbers, got {matrix!r}")

    # -- building the pieces --------------------------------------------------------------
    def loop_settings(self) -> LoopSettings:
        return LoopSettings(self.rate_hz, self.duration_s)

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

    def make_controller(self) -> Controller:
        return make_controller(self.controller, self.controller_settings())

    def make_reference(self) -> Reference:
        if self.driver == "replay":
            from daq.drivers.replay import RecordedReference

            # A replay follows the reference the recording was made with, whatever it was.
            return RecordedReference(self.driver_options["recording"])
        return make_reference(
            self.reference,
            amplitude_deg=self.amplitude_deg,
            period_s=self.period_s,
            step_on_s=self.step_on_s,
            step_off_s=self.step_off_s,
            window_start_s=self.step_window_start_s,
        )

    def check(self) -> None:
        """Build everything the trial will use, once, touching no hardware: a bad reference
        file, plant file or driver option fails here, before any recording exists."""
        self.make_reference()  # the controller was built when the spec was
        make_driver(self.driver, VirtualClock(), self.driver_options, self.seed)

    @property
    def uses_wall_clock(self) -> bool:
        return self.realtime or driver_kind(self.driver).realtime

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["driver_options"] = dict(self.driver_options)
        return out

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, where: str = "trial") -> TrialSpec:
        """A spec from a schedule entry or a recording; unknown keys are errors."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown setting {unknown[0]!r}")
        values = dict(data)
        if isinstance(values.get("plant_matrix_deg"), list):  # JSON and TOML give lists
            values["plant_matrix_deg"] = tuple(tuple(row) for row in values["plant_matrix_deg"])
        if "safety" in values:
            if not isinstance(values["safety"], Mapping):
                raise ConfigError(f"{where}: safety must be a table of limits")
            try:
                values["safety"] = SafetyLimits(**values["safety"])
            except TypeError as exc:
                raise ConfigError(f"{where}: bad safety limits ({exc})") from None
        try:
            return cls(**values)
        except TypeError as exc:
            raise ConfigError(f"{where}: {exc}") from None

    def with_changes(self, **changes: Any) -> TrialSpec:
        return replace(self, **changes)


@dataclass(frozen=True)
class TrialResult:
    path: Path
    outcome: Outcome


def default_recording_name(spec: TrialSpec, now: dt.datetime | None = None) -> str:
    now = now or dt.datetime.now()
    reference = Path(spec.reference).stem if spec.reference.endswith(".csv") else spec.reference
    label = f"_{spec.label}" if spec.label else ""
    return f"{now:%Y%m%d-%H%M%S}_{spec.controller}_{reference}{label}.mcap"


def resolve_output(out: Path | None, name: str, *, overwrite: bool = False) -> Path:
    """The file to record to: ``out`` itself if it names a ``.mcap`` file, else ``name`` in
    the folder ``out`` (``runs/`` by default), numbered ``~1``, ``~2``… if taken. Never
    clobbers a recording unless asked."""
    folder_or_file = out if out is not None else Path("runs")
    if folder_or_file.suffix == ".mcap":
        path = folder_or_file
        if path.exists() and not overwrite:
            raise ConfigError(f"{path} exists; choose another --out or pass --overwrite")
        return path
    if folder_or_file.exists() and not folder_or_file.is_dir():
        raise ConfigError(f"--out {folder_or_file} is neither a folder nor a .mcap file")
    path = folder_or_file / name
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
) -> dict[str, Any]:
    """Everything a recording carries about how it was made."""
    return {
        "spec": spec.to_dict(),
        "controller": controller.describe(),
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
    subscribers: Sequence[Subscriber] = (),
    clock: Clock | None = None,
    on_built: Callable[[TimingLoop], None] | None = None,
    overwrite: bool = False,
) -> TrialResult:
    """Run one trial to ``path``. Bad settings fail before any file is created.

    A Ctrl-C or SIGTERM ends the trial safely (actuators off, recording closed) and then
    surfaces as :class:`KeyboardInterrupt`; the loop's outcome is on the loop object.
    """
    controller = spec.make_controller()
    reference = spec.make_reference()
    clock = clock or (WallClock() if spec.uses_wall_clock else VirtualClock())
    driver = make_driver(spec.driver, clock, spec.driver_options, spec.seed)
    safety = SafetyMonitor(spec.safety, spec.loop_settings().period_s)
    recorder = McapRecorder(path, overwrite=overwrite)
    loop = TimingLoop(
        driver,
        controller,
        reference,
        clock,
        spec.loop_settings(),
        safety,
        [recorder, *subscribers],
    )
    if on_built is not None:
        on_built(loop)
    info = trial_info(spec, controller, reference, driver.describe(), type(clock).__name__)
    try:
        outcome = asyncio.run(_run_with_signals(loop, info))
    except asyncio.CancelledError:
        # SIGTERM cancels the trial like Ctrl-C does; surface both the same way.
        raise KeyboardInterrupt("SIGTERM") from None
    return TrialResult(path, outcome)


async def _run_with_signals(loop: TimingLoop, info: dict[str, Any]) -> Outcome:
    """Run the loop with SIGTERM treated like Ctrl-C: a cancellation, then a safe stop."""
    task = asyncio.current_task()
    event_loop = asyncio.get_running_loop()
    installed = False
    if task is not None:
        try:
            event_loop.add_signal_handler(signal.SIGTERM, task.cancel, "SIGTERM")
            installed = True
        except (NotImplementedError, RuntimeError, ValueError):
            pass  # not the main thread, or a platform without loop signal handlers
    try:
        return await loop.run(info)
    finally:
        if installed:
            event_loop.remove_signal_handler(signal.SIGTERM)

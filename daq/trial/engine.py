"""Which engine runs a trial, and the compiled one's run: a whole simulated trial in the
numba kernel (:mod:`daq.sim.batch`), recorded as the timing loop records it.

A trial needs the timing loop (:mod:`daq.core.loop`) when something in it has no compiled
form or needs a clock: a plug-in controller, another driver than the simulated limb, the
wall clock (``--realtime``), a view that must see each tick as it happens (a live server),
a driver option the kernel does not simulate, a driver or clock built by the caller, or a
rate so low that the simulated limb's watchdog would trip between ticks. Everything else
runs on the kernel, whose recording has the same channels, schemas, metadata, samples (to
1e-9) and events (at the same ticks) as the loop's, and says ``engine: kernel``
(docs/engines.md).
"""

from __future__ import annotations

import contextlib
import contextvars
import json
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from daq.core.errors import ConfigError, SafetyError
from daq.core.samples import Measurement, Outcome, Subscriber, TickSample
from daq.core.signals import STOPPING

if TYPE_CHECKING:
    from daq.sim.batch import Checks, KernelTrial, Law, ReferenceTable
    from daq.trial.spec import TrialResult, TrialSpec

ENGINES = ("auto", "kernel", "loop")
"""``auto``: the kernel wherever the trial allows it, else the loop."""

KERNEL_DRIVER_OPTIONS = frozenset({"plant", "plant_sample", "faults"})
"""The simulated limb's options the kernel simulates (any other keeps a trial on the loop)."""


def kernel_blockers(
    spec: TrialSpec,
    *,
    subscribers: Sequence[Subscriber] = (),
    caller_built: bool = False,
    live: bool = False,
) -> list[str]:
    """Why ``spec`` cannot run on the kernel (empty: it can)."""
    from controllers import CONTROLLERS
    from daq.drivers.sim import WATCHDOG_S

    found: list[str] = []
    if caller_built:
        found.append("its driver or clock was built by the caller")
    if spec.driver != "sim":
        found.append(f"driver {spec.driver!r} is not the simulated limb")
    if spec.uses_wall_clock:
        found.append("it runs in real time (--realtime)")
    if spec.controller not in CONTROLLERS:
        found.append(f"controller {spec.controller!r} is a plug-in")
    if 1.0 / spec.rate_hz >= WATCHDOG_S:
        found.append(
            f"at {spec.rate_hz:g} Hz the simulated limb's {1e3 * WATCHDOG_S:.0f} ms watchdog "
            "trips between ticks"
        )
    options = {key for key, value in spec.driver_options.items() if value is not None}
    found += [f"driver option {key!r}" for key in sorted(options - KERNEL_DRIVER_OPTIONS)]
    found += [
        f"the {getattr(s, 'name', type(s).__name__)} must see each tick live"
        for s in subscribers
        if getattr(s, "live", False)
    ]
    if live:
        found.append("a live view must see each tick as it comes")
    return found


def choose_engine(
    spec: TrialSpec,
    requested: str = "auto",
    *,
    subscribers: Sequence[Subscriber] = (),
    caller_built: bool = False,
    live: bool = False,
) -> str:
    """``kernel`` or ``loop``: the loop if asked for or if the kernel cannot run the trial;
    asking for the kernel when it cannot is an error that says why."""
    if requested not in ENGINES:
        raise ConfigError(f"unknown engine {requested!r}; choose one of: {', '.join(ENGINES)}")
    if requested == "loop":
        return "loop"
    blockers = kernel_blockers(spec, subscribers=subscribers, caller_built=caller_built, live=live)
    if blockers and requested == "kernel":
        raise ConfigError(f"--engine kernel cannot run this trial: {blockers[0]}")
    return "loop" if blockers else "kernel"


# -- the trial's pieces as the kernel takes them --------------------------------------------
def compiled_law(controller: Any) -> Law:
    from controllers.linear import DiscretePI
    from controllers.open_loop import OpenLoop
    from daq.sim.batch import SATURATIONS, Law, numpy_matvec_fused

    zeros = np.zeros((2, 2))
    limit, fused = float(controller.settings.input_limit), numpy_matvec_fused()
    if isinstance(controller, OpenLoop):
        inverse = np.ascontiguousarray(controller.inverse, dtype=float)
        return Law(1, zeros, zeros, zeros, inverse, zeros, False, True, 1, limit, fused)
    if not isinstance(controller, DiscretePI):
        raise ConfigError(f"the kernel has no compiled form of controller {controller.name!r}")
    h = zeros if controller.h is None else controller.h
    a, b, c, d, h = (
        np.ascontiguousarray(m, dtype=float)
        for m in (controller.a, controller.b, controller.c, controller.d, h)
    )
    return Law(
        0, a, b, c, d, h, controller.h is not None, controller._identity,
        SATURATIONS[controller._saturation.__name__], limit, fused,
    )  # fmt: skip


def compiled_reference(reference: Any) -> ReferenceTable:
    from daq.core import references as r
    from daq.sim.batch import reference_table

    if isinstance(reference, r.Step):
        return reference_table("step", amplitude_deg=reference.amplitude_deg,
                               on_s=reference.on_s, off_s=reference.off_s)  # fmt: skip
    if isinstance(reference, r.Figure8 | r.Circle):
        return reference_table(reference.kind, amplitude_deg=reference.amplitude_deg,
                               period_s=reference.period_s)  # fmt: skip
    if isinstance(reference, r.PaperTrajectory):
        pitch = np.array(r.PAPER_PITCH_DEG, dtype=float)[:, None].repeat(2, axis=1)
        return reference_table(
            "paper", amplitude_deg=reference.amplitude_deg, period_s=reference.period_s,
            hold_s=reference.hold_s, times=np.array(r.PAPER_YAW_DEG, dtype=float), values=pitch,
        )  # fmt: skip
    if isinstance(reference, r.HeldCommands):
        return reference_table("csv", times=reference.times_s, values=reference.values_deg)
    if isinstance(reference, r.Setpoints):  # hold, setpoints: held targets, as a command file
        rows = np.array(reference.rows, dtype=float)
        return reference_table("csv", times=rows[:, 0], values=rows[:, 1:])
    raise ConfigError(f"the kernel has no compiled form of reference {reference.kind!r}")


def compiled_checks(limits: Any, monitor: Any) -> Checks:
    from daq.sim.batch import Checks

    terms = monitor.budget_terms
    window, capacity, hold, reserve = terms if terms is not None else (1.0, 1.0, 1.0, 1.0)
    return Checks(
        limits.sensor_range_deg, limits.angle_limit_deg, limits.stall_s, limits.silence_s,
        limits.input_limit, terms is not None, window, capacity, hold, reserve,
    )  # fmt: skip


# -- a trial on the kernel ----------------------------------------------------------------
PUBLISH_BLOCK = 10_000
"""Samples handed to the recording at a time: a stop signal is answered between blocks."""


def run_on_kernel(
    spec: TrialSpec,
    path: Path,
    *,
    subscribers: Sequence[Subscriber] = (),
    overwrite: bool = False,
) -> TrialResult:
    """:func:`daq.trial.run_trial` on the kernel: the same pieces built from ``spec``, the
    ticks run compiled, then the recording and every subscriber given what the timing loop
    would have given them, in its order. A signal while the ticks run ends the trial before
    anything is recorded; one while the recording is written is answered after it closes."""
    from daq.recording.writer import McapRecorder
    from daq.trial.spec import TrialResult

    def recorder() -> Subscriber:
        return McapRecorder(path, overwrite=overwrite, background=False)

    outcome, interrupted = _run(spec, subscribers, recorder)
    return TrialResult(path, outcome, interrupted, engine="kernel")


def run_unrecorded(
    spec: TrialSpec, subscribers: Sequence[Subscriber]
) -> tuple[Outcome, str | None]:
    """:func:`run_on_kernel` without a recording: only ``subscribers`` are given the trial
    (a sweep's point that keeps none is scored from its arrays). Its outcome, and the stop
    signal that ended it, if one did."""
    from daq.core.views import View

    if any(isinstance(s, View) for s in subscribers):
        raise ConfigError("a view needs the trial's recording")
    return _run(spec, subscribers, None)


def _run(
    spec: TrialSpec, subscribers: Sequence[Subscriber], recorder: Callable[[], Subscriber] | None
) -> tuple[Outcome, str | None]:
    from daq.core.views import with_views
    from daq.sim.batch import run_kernel

    pieces = _pieces(spec)
    arrived: list[str] = []
    with _signals_noted(arrived):
        trial = run_kernel(
            pieces.params, pieces.faults, spec.seed, pieces.law, pieces.table,
            pieces.checks, rate_hz=spec.rate_hz, ticks=pieces.ticks,
        )  # fmt: skip
        if arrived:
            reason = f"interrupted by {arrived[0]} before the first tick"
            return Outcome("abort", reason, 0, 0, 0.0, 0.0), arrived[0]
        info = pieces.info(spec)
        publish = list(subscribers)
        if recorder is not None:
            publish = with_views(recorder(), subscribers)
        outcome = _outcome(trial, pieces.monitor, 1.0 / spec.rate_hz)
        outcome, pending = _publish(
            publish, info, trial, outcome, pieces.driver_name, spec, pieces.monitor, arrived
        )
    if isinstance(pending, KeyboardInterrupt):
        arrived.insert(0, "Ctrl-C")
    elif pending is not None:
        raise pending
    return outcome, arrived[0] if arrived else None


# -- what trials share: built once per task ----------------------------------------------
_SHARED: contextvars.ContextVar[dict[Any, Any] | None] = contextvars.ContextVar(
    "daq_kernel_shared", default=None
)


@contextlib.contextmanager
def shared_pieces() -> Iterator[None]:
    """Kernel trials run in the block reuse what they share with one run before them in
    it: the controller of the same settings and the simulated limb (and its description)
    of the same driver options and seed. A sweep's worker runs a batch of points in one,
    paying for each once (outside it, every trial builds its own, as ``daq run`` does)."""
    token = _SHARED.set({})
    try:
        yield
    finally:
        _SHARED.reset(token)


def _shared(key: Any, build: Callable[[], Any]) -> Any:
    memo = _SHARED.get()
    if memo is None:
        return build()
    if key not in memo:
        memo[key] = build()
    return memo[key]


@dataclass(frozen=True)
class _Pieces:
    """A trial's pieces as the kernel takes them, and what its recording says of them."""

    controller: Any
    reference: Any
    driver_name: str
    driver_info: dict[str, Any]
    applied: str
    params: Any
    faults: Any
    law: Law
    table: ReferenceTable
    checks: Checks
    monitor: Any
    ticks: int

    def info(self, spec: TrialSpec) -> dict[str, Any]:
        from daq.trial.spec import trial_info

        info = trial_info(spec, self.controller, self.reference, self.driver_info, "VirtualClock")
        info["engine"] = "kernel"
        info["loop"] = info["loop"] | {"applied_duties": self.applied}
        return info


def _pieces(spec: TrialSpec) -> _Pieces:
    from daq.core.clock import VirtualClock
    from daq.core.loop import applied_source
    from daq.core.safety import SafetyMonitor
    from daq.drivers import make_driver

    def controller() -> tuple[Any, Law]:
        built = spec.make_controller()
        return built, compiled_law(built)

    def limb() -> tuple[Any, dict[str, Any]]:
        built = make_driver(spec.driver, VirtualClock(), spec.driver_options, spec.seed)
        return built, built.describe()

    options = json.dumps(spec.driver_options, sort_keys=True, default=str)
    built, law = _shared(
        ("controller", spec.controller, repr(spec.controller_settings())), controller
    )
    driver, described = _shared(("limb", spec.driver, options, spec.seed), limb)
    reference = spec.make_reference()
    settings = spec.loop_settings()
    monitor = SafetyMonitor(spec.safety, settings.period_s)
    monitor.hold_commands_at_most(driver.command_hold_s)
    return _Pieces(
        built, reference, driver.name, described, applied_source(driver), driver.limb.params,
        driver.limb.faults, law, compiled_reference(reference),
        compiled_checks(spec.safety, monitor), monitor, settings.ticks,
    )  # fmt: skip


def _outcome(trial: KernelTrial, monitor: Any, period: float) -> Outcome:
    from daq.sim import kernel as k

    end_s = (trial.ticks if trial.why else trial.ticks - 1) * period
    if not trial.why:
        return Outcome("success", "completed", trial.ticks, 0, 0.0, max(end_s, 0.0))
    d = trial.detail
    try:
        if trial.why == k.WHY_COMMAND:
            monitor.limit(np.array([d[k.D_PROPOSED_1], d[k.D_PROPOSED_2]]), end_s)
        else:
            monitor.resume(
                None if trial.why == k.WHY_STALLED else int(d[k.D_LAST_SEQUENCE]),
                float(d[k.D_LAST_NEW_T]),
                (float(d[k.D_VALUE_YAW]), float(d[k.D_VALUE_PITCH]))
                if d[k.D_HAVE_VALUES] else None,
                float(d[k.D_SAME_SINCE]) if d[k.D_HAVE_SAME] else None,
            )  # fmt: skip
            seen = Measurement(0.0, float(d[k.D_FAIL_YAW]), float(d[k.D_FAIL_PITCH]),
                               int(d[k.D_FAIL_SEQUENCE]))  # fmt: skip
            monitor.check(seen, end_s)
    except SafetyError as exc:
        return Outcome("abort", str(exc), trial.ticks, 0, 0.0, end_s)
    raise RuntimeError(f"the kernel stopped ({trial.aborted}) where the safety checks do not")


def _publish(
    subscribers: list[Subscriber], info: dict[str, Any], trial: KernelTrial, outcome: Outcome,
    driver_name: str, spec: TrialSpec, monitor: Any, arrived: list[str],
) -> tuple[Outcome, BaseException | None]:  # fmt: skip
    """Start, events and samples, the summary and the stop, as the timing loop sends them;
    a subscriber that fails in a sample (or a Ctrl-C there) ends the trial at that tick, as
    in the loop, and a stop signal noted in ``arrived`` ends it at the next block of
    samples (the loop ends at the next tick): the recording keeps the ticks before. Returns
    the outcome and what to raise after (a Ctrl-C, an internal error)."""
    from daq.core.errors import DaqError
    from daq.core.loop import thermal_summary
    from daq.sim import kernel as k

    for subscriber in subscribers:
        subscriber.start(info)

    def event(time_s: float, kind: str, message: str) -> None:
        for subscriber in subscribers:
            subscriber.event(time_s, kind, message)

    event(0.0, "start", f"driver {driver_name} connected")
    period = 1.0 / spec.rate_hz
    columns = _columns(trial, period)
    # Subscribers that take whole blocks (the recorder, a sweep's scorer) are given them;
    # a failure in a block ends the trial at the block's start.
    blocks = all(hasattr(subscriber, "sample_block") for subscriber in subscribers)
    done = 0
    pending: BaseException | None = None
    try:
        for start in range(0, trial.ticks, PUBLISH_BLOCK):
            if arrived:
                reason = f"interrupted ({arrived[0]})"
                outcome = Outcome("abort", reason, done, 0, 0.0, max(done - 1, 0) * period)
                break
            block = {
                name: column[start : start + PUBLISH_BLOCK] for name, column in columns.items()
            }
            if blocks:
                for subscriber in subscribers:
                    subscriber.sample_block(block)  # type: ignore[attr-defined]
                done += len(block["tick"])
            else:
                for sample in _tick_samples(block):
                    for subscriber in subscribers:
                        subscriber.sample(sample)
                    done += 1
    except KeyboardInterrupt as exc:
        outcome, pending = (
            Outcome("abort", "interrupted (Ctrl-C)", done, 0, 0.0, done * period),
            exc,
        )
    except DaqError as exc:
        outcome = Outcome("fail", str(exc), done, 0, 0.0, done * period)
    except Exception as exc:
        reason = f"internal error: {type(exc).__name__}: {exc}"
        outcome, pending = Outcome("fail", reason, done, 0, 0.0, done * period), exc
    except BaseException as exc:  # SystemExit: the recording is still closed, then it goes on
        reason = f"stopped by {type(exc).__name__}"
        outcome, pending = Outcome("fail", reason, done, 0, 0.0, done * period), exc
    whole = done == trial.ticks and pending is None and outcome.exit_status != "fail"
    time_s = outcome.end_time_s
    if whole and trial.why:
        event(time_s, "safety", outcome.reason)
    # The budget's summary is the whole trial's: not said of one a subscriber cut short.
    terms = monitor.budget_terms
    if whole and trial.ticks and terms is not None:
        event(time_s, "thermal", thermal_summary(spec.safety, trial.detail[k.D_WORST] / terms[0]))
    event(time_s, "actuators", "commanded off")
    for subscriber in subscribers:
        subscriber.stop(outcome)
    return outcome, pending


def _columns(trial: KernelTrial, period: float) -> dict[str, Any]:
    from daq.sim import kernel as k

    v, c = trial.values, trial.counts
    ticks = np.arange(trial.ticks, dtype=np.int64)
    return {
        "tick": ticks,
        "time_s": ticks * period,
        "lateness_s": np.zeros(trial.ticks),
        "reference_yaw_deg": v[:, k.O_REF_YAW],
        "reference_pitch_deg": v[:, k.O_REF_PITCH],
        "yaw_deg": v[:, k.O_YAW],
        "pitch_deg": v[:, k.O_PITCH],
        "sensor_time_s": v[:, k.O_SENSOR_T],
        "sensor_sequence": c[:, k.OI_SEQUENCE],
        "u1_unsaturated": v[:, k.O_U1C],
        "u2_unsaturated": v[:, k.O_U2C],
        "u1": v[:, k.O_U1],
        "u2": v[:, k.O_U2],
        "saturated": c[:, k.OI_SATURATED].astype(bool),
        "limit_flags": c[:, k.OI_FLAGS],
        "u1_applied": v[:, k.O_U1],
        "u2_applied": v[:, k.O_U2],
    }


def _tick_samples(columns: dict[str, Any]) -> Iterator[TickSample]:
    names = ("tick", "time_s", "lateness_s", "reference_yaw_deg", "reference_pitch_deg",
             "yaw_deg", "pitch_deg", "sensor_time_s", "sensor_sequence", "u1_unsaturated",
             "u2_unsaturated", "u1", "u2", "saturated", "limit_flags", "u1_applied",
             "u2_applied")  # fmt: skip
    for row in zip(*(columns[name].tolist() for name in names), strict=True):
        yield TickSample(*row)


@contextlib.contextmanager
def _signals_noted(arrived: list[str]) -> Iterator[None]:
    """Ctrl-C, SIGTERM and SIGHUP noted in ``arrived`` for the block, not raised (let
    through if the caller blocked them, as the timing loop lets them through)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    names = {signal.SIGINT: "Ctrl-C", **STOPPING}

    def note(signum: int, frame: object) -> None:
        arrived.append(names[signum])

    previous = {signum: signal.signal(signum, note) for signum in names}
    mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, set(names))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        for signum, handler in previous.items():
            signal.signal(signum, handler)

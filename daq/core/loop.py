"""The one fixed-rate timing loop every controller and every driver runs in.

Each tick k is due at ``t0 + k / rate`` on the injected clock (absolute deadlines: the work
in a tick never stretches the period). A tick:

1. waits for its deadline and measures how late it started;
2. reads the latest sample from the driver and runs the safety checks on it;
3. evaluates the reference at the tick's trial time ``k / rate``;
4. steps the controller, applies the safety limits, sends the command and tells the
   controller what was applied (for anti-windup);
5. publishes a :class:`TickSample` to every subscriber (recorder, progress, metrics).

Overrun policy: a tick that starts a whole period or more after its deadline means the
loop has fallen behind. It does not run the missed ticks in a burst to catch up; it skips
to the latest tick that is due, counts every skipped tick as an overrun and keeps the
original schedule's phase. The controller still steps once per executed tick (it was
discretised for the nominal period), and the recording shows the gap in ``tick``.

However the loop ends — completed, safety stop, link loss, Ctrl-C, an exception — it
commands the actuators off, closes the driver and sends every subscriber an
:class:`Outcome`. A second interrupt during that shutdown cuts it short (a limb's own
watchdog covers whatever was not sent) but the outcome is still published.

Real time: on a wall clock the loop collects garbage once before the first tick and then
freezes the heap (``gc.freeze()``), so the collections that still happen during the trial
look only at what the trial itself allocates, never at the whole program (tens of
milliseconds); the heap is unfrozen after the last tick. ``LoopSettings.rt_priority`` runs
the trial under SCHED_FIFO pinned to one CPU (see :func:`daq.core.clock.enter_realtime`), and
is refused with a clear error where the OS does not allow it, before anything starts.

A driver may also have things to say for the recording (bad frames, link statistics, the
device it found): if it has a ``drain_events() -> list[(kind, message)]`` method, the loop
publishes what it returns after connecting, after every read and after closing.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers import Controller
from daq.core.clock import Clock, RealtimeState, VirtualClock, enter_realtime, leave_realtime
from daq.core.driver import Driver
from daq.core.errors import (
    DaqError,
    DriverError,
    LinkLostError,
    SafetyError,
    SettingError,
)
from daq.core.references import Reference
from daq.core.safety import SafetyLimits, SafetyMonitor
from daq.core.samples import LimitFlag, Outcome, Subscriber, TickSample
from daq.core.settings import check

OVERRUN_POLICY = "skip-to-latest: missed ticks are skipped and counted, never run in a burst"

EXIT_STATUSES = ("success", "abort", "link-lost", "fail")


@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 100.0
    duration_s: float = 60.0
    rt_priority: bool = False
    """On a wall clock, run the ticks under SCHED_FIFO pinned to one CPU (an error where
    the OS does not allow it); simulated time has no use for it and ignores it."""

    def __post_init__(self) -> None:
        check("rate_hz", self.rate_hz)
        check("duration_s", self.duration_s)
        if self.ticks < 1:
            raise SettingError("duration_s", "is shorter than one tick at this rate")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def ticks(self) -> int:
        return round(self.duration_s * self.rate_hz)


class TimingLoop:
    def __init__(
        self,
        driver: Driver,
        controller: Controller,
        reference: Reference,
        clock: Clock,
        settings: LoopSettings,
        safety: SafetyMonitor,
        subscribers: Sequence[Subscriber] = (),
    ) -> None:
        self.driver = driver
        self.controller = controller
        self.reference = reference
        self.clock = clock
        self.settings = settings
        self.safety = safety
        self.subscribers = list(subscribers)
        self.outcome: Outcome | None = None
        self._drain: Callable[[], list[tuple[str, str]]] | None = getattr(
            driver, "drain_events", None
        )

    def _event(self, time_s: float, kind: str, message: str) -> None:
        for subscriber in self.subscribers:
            subscriber.event(time_s, kind, message)

    def _driver_events(self, time_s: float) -> None:
        if self._drain is not None:
            for kind, message in self._drain():
                self._event(time_s, kind, message)

    async def run(self, info: dict[str, Any]) -> Outcome:
        """Run the trial; the outcome is also kept in ``self.outcome``.

        Safety stops, link loss and harness errors end the trial with an outcome. A
        cancellation (Ctrl-C) or an unexpected exception is re-raised after the shutdown,
        so callers see it too. A driver that cannot connect raises before any subscriber
        starts: a failed connect leaves no recording behind.
        """
        realtime: RealtimeState | None = None
        if self.settings.rt_priority and not isinstance(self.clock, VirtualClock):
            realtime = enter_realtime()  # refused: an error before anything has started
        try:
            return await self._run(info, realtime)
        finally:
            if realtime is not None:
                with contextlib.suppress(OSError):
                    leave_realtime(realtime)

    async def _run(self, info: dict[str, Any], realtime: RealtimeState | None) -> Outcome:
        await self._connect()
        # How long the limb may hold a command (its watchdog) bounds what a stall can cost.
        self.safety.hold_commands_at_most(getattr(self.driver, "command_hold_s", None))
        await self._start_subscribers(info)
        tally = _Tally()
        status, reason = "success", "completed"
        pending: BaseException | None = None
        frozen = False
        try:
            self._event(0.0, "start", f"driver {self.driver.name} connected")
            self._driver_events(0.0)
            if realtime is not None:
                self._event(0.0, "realtime", realtime.description)
            if not isinstance(self.clock, VirtualClock):
                # The setup's garbage goes now; what is left stays out of every collection.
                gc.collect()
            gc.freeze()
            frozen = True
            await self._ticks(tally)
        except (
            SafetyError,
            DriverError,
            asyncio.CancelledError,
            KeyboardInterrupt,
            Exception,
        ) as exc:
            status, reason, pending = self._ended_by(exc, tally)
        finally:
            if frozen:
                gc.unfreeze()
            if tally.ticks:
                try:
                    self._trial_summary(
                        tally.time_s, self.clock.now() - tally.t0, tally.stalls, tally.longest_stall
                    )
                except BaseException as exc:  # never in the way of the shutdown
                    pending = pending or exc
            try:
                await self._shutdown(tally.time_s)
            except BaseException as exc:
                # A second Ctrl-C (or cancellation) stops the shutdown at once; the limb's
                # watchdog covers what was not sent. The recording is still closed.
                reason += "; shutdown cut short by a second interrupt"
                pending = exc
            finally:
                self.outcome = Outcome(
                    status,
                    reason,
                    tally.ticks,
                    tally.overruns,
                    tally.max_lateness,
                    tally.time_s,
                    tally.stalls,
                    tally.longest_stall,
                )
                self._stop_subscribers(self.outcome)
        if pending is not None:
            raise pending
        return self.outcome

    async def _start_subscribers(self, info: dict[str, Any]) -> None:
        """Start every subscriber with the trial's info; if one fails, the limb is commanded
        off and those started are stopped before the error goes on."""
        started: list[Subscriber] = []
        try:
            # What the driver found (a firmware version, an address) is known only now.
            loop = info.get("loop", {}) | {"applied_duties": self._applied_source()}
            info = info | {"driver": self.driver.describe(), "loop": loop}
            for subscriber in self.subscribers:
                subscriber.start(info)
                started.append(subscriber)
        except BaseException as exc:
            await self._shutdown(0.0)
            failed = Outcome("fail", f"could not start: {exc}", 0, 0, 0.0, 0.0)
            self._stop_subscribers(failed, started)
            raise

    def _ended_by(self, exc: BaseException, tally: _Tally) -> tuple[str, str, BaseException | None]:
        """(status, reason, the error to raise after the shutdown) for what ended the ticks."""
        time_s = tally.time_s
        if isinstance(exc, SafetyError):
            self._event(time_s, "safety", str(exc))
            return "abort", str(exc), None
        if isinstance(exc, LinkLostError):
            self._event(time_s, "link", str(exc))
            return "link-lost", str(exc), None
        if isinstance(exc, DriverError):
            self._event(time_s, "link", str(exc))
            return ("fail" if tally.ticks == 0 else "link-lost"), str(exc), None
        if isinstance(exc, asyncio.CancelledError):
            return "abort", f"interrupted ({exc.args[0] if exc.args else 'Ctrl-C'})", exc
        if isinstance(exc, KeyboardInterrupt):  # raised in the tick itself, e.g. by a subscriber
            return "abort", "interrupted (Ctrl-C)", exc
        if isinstance(exc, DaqError):
            return "fail", str(exc), None
        return "fail", f"internal error: {type(exc).__name__}: {exc}", exc

    async def _ticks(self, tally: _Tally) -> None:
        """The ticks, on absolute deadlines, until the trial's length or an error; what they
        came to is left in ``tally`` however they end. Hot: everything is bound locally."""
        clock, driver, safety = self.clock, self.driver, self.safety
        period, n_ticks = self.settings.period_s, self.settings.ticks
        ticks = overruns = stalls = 0
        max_lateness = longest_stall = last_start = time_s = 0.0
        publishers = [subscriber.sample for subscriber in self.subscribers]
        reports_applied = bool(getattr(driver, "reports_applied", False))
        # On simulated time the wait is a jump (no coroutine per tick): the same deadlines,
        # lateness and event-loop turns as sleep_until, without the real-time machinery.
        virtual = clock if type(clock) is VirtualClock else None
        now = clock.now
        read, send, drain = driver.read, driver.send, self._drain
        check, limit = safety.check, safety.limit
        compute, update = self.controller.compute, self.controller.update
        reference = self.reference
        t0 = tally.t0 = now()
        k = 0
        try:
            while k < n_ticks:
                deadline = t0 + k * period
                if virtual is None:
                    await clock.sleep_until(deadline)
                elif virtual.reach(deadline):
                    await asyncio.sleep(0)
                lateness = now() - deadline
                if lateness >= period:
                    # A stall: the last command was held from its tick until now.
                    stalls += 1
                    longest_stall = max(longest_stall, now() - t0 - last_start)
                    max_lateness = max(max_lateness, lateness)
                    due = min(int((now() - t0) / period), n_ticks)
                    skipped = f"{1e3 * lateness:.1f} ms late: skipped {due - k} tick(s)"
                    self._event(k * period, "overrun", skipped)
                    overruns += due - k
                    k = due
                    if k >= n_ticks:
                        break
                    lateness = now() - (t0 + k * period)
                time_s = k * period
                last_start = time_s + lateness
                measurement = await read()
                if drain is not None:
                    self._driver_events(time_s)
                check(measurement, time_s)
                target = reference(time_s)
                command = compute(target, measurement.vector())
                applied, flags = limit(command.proposed, last_start)
                await send(applied)
                update(applied)
                sample = _tick_sample(
                    k, time_s, lateness, target, measurement, command, applied, flags,
                    reports_applied,
                )  # fmt: skip
                for publish in publishers:
                    publish(sample)
                ticks += 1
                if lateness > max_lateness:
                    max_lateness = lateness
                k += 1
        finally:
            tally.ticks, tally.overruns, tally.stalls = ticks, overruns, stalls
            tally.max_lateness, tally.longest_stall, tally.time_s = (
                max_lateness,
                longest_stall,
                time_s,
            )

    def _applied_source(self) -> str:
        return applied_source(self.driver)

    def _trial_summary(self, time_s: float, end_s: float, stalls: int, longest: float) -> None:
        """The events that say what the host's stalls and the thermal budget came to."""
        hold = getattr(self.driver, "command_hold_s", None)
        if stalls:
            held = (
                f"the limb held a command at most {1e3 * hold:.0f} ms (its watchdog)"
                if hold is not None
                else "the limb held the last command all that time"
            )
            self._event(
                time_s,
                "stall",
                f"the host stalled {stalls} time(s), longest {1e3 * longest:.0f} ms without "
                f"a new command: {held}",
            )
        worst = self.safety.finish(end_s)
        if worst is not None:
            self._event(time_s, "thermal", thermal_summary(self.safety.limits, worst))

    async def _connect(self) -> None:
        try:
            await self.driver.connect()
        except BaseException:
            # A half-open link is still closed, which commands its actuators off.
            with contextlib.suppress(Exception):
                await self.driver.close()
            raise

    async def _shutdown(self, time_s: float) -> None:
        """Actuators off, then close the link: both attempted whatever happened before."""
        off = True
        try:
            await self.driver.send(np.zeros(2))
        except Exception as exc:
            off = False
            self._event(time_s, "link", f"could not send the final zero command: {exc}")
        try:
            await self.driver.close()
        except Exception as exc:
            self._event(time_s, "link", f"closing the driver failed: {exc}")
        if off:
            self._event(time_s, "actuators", "commanded off")
        try:
            self._driver_events(time_s)
        except Exception as exc:
            self._event(time_s, "link", f"the driver's closing report failed: {exc}")

    def _stop_subscribers(
        self, outcome: Outcome, subscribers: Sequence[Subscriber] | None = None
    ) -> None:
        """Every subscriber gets its stop, even if one fails; a Ctrl-C that arrives while the
        recording's footer is being written waits until it is done."""
        first_error: BaseException | None = None
        with _interrupts_deferred():
            for subscriber in self.subscribers if subscribers is None else subscribers:
                try:
                    subscriber.stop(outcome)
                except Exception as exc:
                    first_error = first_error or exc
        if first_error is not None:
            raise first_error


@dataclass
class _Tally:
    """What the ticks came to so far: the outcome's figures, kept however they end."""

    ticks: int = 0
    overruns: int = 0
    stalls: int = 0
    max_lateness: float = 0.0
    longest_stall: float = 0.0
    time_s: float = 0.0
    t0: float = 0.0


def _tick_sample(
    k: int,
    time_s: float,
    lateness: float,
    target: Any,
    measurement: Any,
    command: Any,
    applied: Any,
    flags: LimitFlag,
    reports_applied: bool,
) -> TickSample:
    """One tick as its subscribers see it."""
    r_yaw, r_pitch = target.tolist()
    c1, c2 = command.unsaturated.tolist()
    p1, p2 = command.proposed.tolist()
    u1, u2 = applied.tolist()
    if reports_applied:
        a1, a2 = measurement.u1_applied, measurement.u2_applied
        if measurement.duty_limited:
            flags |= LimitFlag.LIMB
    else:
        a1, a2 = u1, u2
    # Positional, in TickSample's field order: tick, time, lateness, reference, measurement,
    # sensor time and sequence, unsaturated and applied command, saturated (as
    # np.array_equal: NaN differs from everything, itself included), the limit flags and
    # the duties the limb applied.
    return TickSample(
        k,
        time_s,
        lateness,
        r_yaw,
        r_pitch,
        measurement.yaw_deg,
        measurement.pitch_deg,
        measurement.time_s,
        measurement.sequence,
        c1,
        c2,
        u1,
        u2,
        not (p1 == c1 and p2 == c2),
        int(flags),
        a1,
        a2,
    )


def applied_source(driver: Driver) -> str:
    """What a recording's applied duties are, for its ``loop`` metadata."""
    if getattr(driver, "reports_applied", False):
        return "reported by the limb with each sample"
    return "the commanded ones: this driver's limb does not report its duties"


def thermal_summary(limits: SafetyLimits, worst: float) -> str:
    """The ``thermal`` event's message at the end of a trial with a thermal budget."""
    return (
        f"worst {limits.thermal_window_s:g} s mean duty of any coil {worst:.3f} "
        f"(budget {limits.thermal_max_mean_duty:g})"
    )


@contextlib.contextmanager
def _interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT for the duration of the block, then deliver it as KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    arrived: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: arrived.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if arrived:
        raise KeyboardInterrupt

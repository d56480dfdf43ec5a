"""Host-side safety: checks on every measurement and limits on every command.

SMA coils overheat and can burn the silicone, so the limits here sit between the
controller and the driver on every tick, whatever the controller or the link. Drivers add
their own duties (the firmware's command watchdog, a zero command on close); the loop
commands the actuators off on every exit path.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from daq.core.errors import ConfigError, SafetyError
from daq.core.samples import LimitFlag, Measurement, Vector
from daq.core.settings import check


@dataclass(frozen=True)
class SafetyLimits:
    input_limit: float = 1.0
    """Largest PWM duty magnitude sent to either pair."""
    thermal_window_s: float = 20.0
    """Length of the sliding window each coil's duty is averaged over."""
    thermal_max_mean_duty: float = 0.8
    """Largest mean duty a coil may see over the window; 1 disables the budget."""
    angle_limit_deg: float = 150.0
    """A bend beyond this on either axis aborts the trial."""
    sensor_range_deg: float = 180.0
    """Readings beyond this are not angles the sensor can report: a sensor fault."""
    stall_s: float = 2.0
    """New samples with both axes bit-identical for this long: the sensor has frozen."""
    silence_s: float = 1.0
    """No new sample for this long: the sensor or the link has gone quiet."""

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            check(f"safety.{name}", value)

    def describe(self) -> dict[str, Any]:
        return asdict(self)


class ThermalBudget:
    """Each coil's duty integrated over a sliding window must stay within a budget.

    A command that would exceed it is scaled down as a whole (keeping its direction) so
    that the hottest coil just meets the budget. Every command is charged for as long as it
    was really held — until the next one, but never longer than ``hold_s``, the longest the
    limb holds a command (its command watchdog) — so ticks the loop skipped still count in
    full. The room for a new command is what it may cost if held for ``reserve_s``: the
    limb's watchdog horizon, so that a host that stalls right after sending cannot overheat
    a coil before it can act again. A stretch of history leaves the window only once all of
    it is older than the window (errs warm). Plain floats and running sums: this runs on
    every tick.
    """

    def __init__(self, window_s: float, max_mean_duty: float, hold_s: float | None = None) -> None:
        self.window_s = window_s
        self.max_mean_duty = max_mean_duty
        self.capacity = window_s * max_mean_duty
        self.hold_s = math.inf if hold_s is None else hold_s
        self._history: deque[tuple[float, float, float, float, float]] = deque()
        """(end time, duty-seconds per coil) of each command, oldest first."""
        self._t1 = self._t2 = self._t3 = self._t4 = 0.0
        """The running sums: duty-seconds per coil in the window."""
        self._held: tuple[float, float, float, float, float] | None = None
        """(since, duty per coil) of the command in force."""
        self._worst = 0.0
        """The largest running sum of any coil so far (duty-seconds)."""

    def _charge(self, t: float) -> None:
        if self._held is not None:
            since, d1, d2, d3, d4 = self._held
            held = min(max(t - since, 0.0), self.hold_s)
            ended = since + held
            self._history.append((ended, d1 * held, d2 * held, d3 * held, d4 * held))
            self._t1 += d1 * held
            self._t2 += d2 * held
            self._t3 += d3 * held
            self._t4 += d4 * held
            self._held = None
            # The window that ends with this hold is the hottest since the last one ended.
            self._drop(ended - self.window_s)
            worst = max(self._t1, self._t2, self._t3, self._t4)
            if worst > self._worst:
                self._worst = worst
        self._drop(t - self.window_s)

    def _drop(self, horizon: float) -> None:
        history = self._history
        if not history or history[0][0] > horizon:
            return
        t1, t2, t3, t4 = self._t1, self._t2, self._t3, self._t4
        while history and history[0][0] <= horizon:
            _, o1, o2, o3, o4 = history.popleft()
            t1, t2 = max(t1 - o1, 0.0), max(t2 - o2, 0.0)
            t3, t4 = max(t3 - o3, 0.0), max(t4 - o4, 0.0)
        self._t1, self._t2, self._t3, self._t4 = t1, t2, t3, t4

    def limit(self, u: Vector, t: float, reserve_s: float) -> tuple[Vector, bool]:
        """The command allowed from ``t`` on (room kept for holding it ``reserve_s`` s), and
        whether it was cut."""
        self._charge(t)
        u1, u2 = u.tolist()
        d1, d2, d3, d4 = max(u1, 0.0), max(-u1, 0.0), max(u2, 0.0), max(-u2, 0.0)
        scale = 1.0
        capacity = self.capacity
        for duty, used in ((d1, self._t1), (d2, self._t2), (d3, self._t3), (d4, self._t4)):
            if duty > 0.0:
                allowed = max(capacity - used, 0.0) / reserve_s
                if duty > allowed:
                    scale = min(scale, allowed / duty)
        if scale < 1.0:
            u = u * scale
            d1, d2, d3, d4 = d1 * scale, d2 * scale, d3 * scale, d4 * scale
        self._held = (t, d1, d2, d3, d4)
        return u, scale < 1.0

    def finish(self, t: float) -> None:
        """Charge the command in force up to ``t`` (the trial's end)."""
        self._charge(t)

    def mean_duties(self) -> Vector:
        """Mean duty per coil over the window, as charged so far."""
        means: Vector = np.array([self._t1, self._t2, self._t3, self._t4]) / self.window_s
        return means

    def worst_mean_duty(self) -> float:
        """The largest mean duty any coil had over a window so far, as charged."""
        return self._worst / self.window_s


_INPUT_LIMIT, _THERMAL = int(LimitFlag.INPUT_LIMIT), int(LimitFlag.THERMAL)


class SafetyMonitor:
    """Applies :class:`SafetyLimits` tick by tick for one trial."""

    def __init__(self, limits: SafetyLimits, period_s: float) -> None:
        self.limits = limits
        self.period_s = period_s
        self._thermal = (
            ThermalBudget(limits.thermal_window_s, limits.thermal_max_mean_duty)
            if limits.thermal_max_mean_duty < 1.0
            else None
        )
        self._reserve_s = period_s
        """How long a new command may be held: the nominal period until a driver says more."""
        self._bound = min(limits.sensor_range_deg, limits.angle_limit_deg)
        self._last_sequence: int | None = None
        self._last_new_t = 0.0
        self._last_values: tuple[float, float] | None = None
        self._same_since: float | None = None

    def hold_commands_at_most(self, hold_s: float | None) -> None:
        """The driver's word on how long the limb holds a command with no newer one (its
        command watchdog), None if nothing bounds it: the thermal budget charges no hold
        longer and keeps room for that long. Unbounded, it keeps room for one period only,
        and a host that stalls can overrun the budget until it charges the stall."""
        if hold_s is not None and not (math.isfinite(hold_s) and hold_s > 0):
            raise ConfigError(f"a command hold must be a positive number of seconds, got {hold_s}")
        self._reserve_s = self.period_s if hold_s is None else max(hold_s, self.period_s)
        if self._thermal is not None:
            self._thermal.hold_s = math.inf if hold_s is None else self._reserve_s

    @property
    def budget_terms(self) -> tuple[float, float, float, float] | None:
        """The thermal budget as it runs on this trial: (window, capacity in duty-seconds,
        longest hold charged, room kept for), all in seconds; None without a budget."""
        if self._thermal is None:
            return None
        t = self._thermal
        return t.window_s, t.capacity, t.hold_s, self._reserve_s

    def resume(
        self,
        last_sequence: int | None,
        last_new_t: float,
        last_values: tuple[float, float] | None,
        same_since: float | None,
    ) -> None:
        """Take up the checks where another run of them left off (a compiled trial's), so
        :meth:`check` says in its own words why that run stopped."""
        self._last_sequence, self._last_new_t = last_sequence, last_new_t
        self._last_values, self._same_since = last_values, same_since

    def finish(self, t: float) -> float | None:
        """The end of the trial at ``t``: the worst windowed mean duty of any coil, as the
        budget charged it (None without a budget)."""
        if self._thermal is None:
            return None
        self._thermal.finish(t)
        return self._thermal.worst_mean_duty()

    def check(self, m: Measurement, t: float) -> None:
        """Raise :class:`SafetyError` if this measurement means the trial must stop."""
        lim = self.limits
        yaw, pitch, bound = m.yaw_deg, m.pitch_deg, self._bound
        # The common case in one test (NaN fails it): both readings well within every limit.
        in_bounds = -bound <= yaw <= bound and -bound <= pitch <= bound
        for axis, value in () if in_bounds else (("yaw", yaw), ("pitch", pitch)):
            if not math.isfinite(value):
                raise SafetyError(f"sensor fault: {axis} reading is {value}")
            if abs(value) > lim.sensor_range_deg:
                raise SafetyError(f"sensor fault: {axis} reading {value:.1f} deg is out of range")
            if abs(value) > lim.angle_limit_deg:
                raise SafetyError(
                    f"angle limit: {axis} at {value:.1f} deg is beyond {lim.angle_limit_deg:g} deg"
                )
        if m.sequence != self._last_sequence:
            self._last_sequence = m.sequence
            self._last_new_t = t
            values = (m.yaw_deg, m.pitch_deg)
            if values != self._last_values:
                self._last_values = values
                self._same_since = t
            elif self._same_since is not None and t - self._same_since >= lim.stall_s:
                raise SafetyError(
                    f"sensor stalled: both axes frozen at ({values[0]:.2f}, {values[1]:.2f}) deg "
                    f"for {t - self._same_since:.1f} s"
                )
        elif t - self._last_new_t >= lim.silence_s:
            raise SafetyError(f"sensor silent: no new sample for {t - self._last_new_t:.2f} s")

    def limit(self, u: Vector, t: float) -> tuple[Vector, LimitFlag]:
        """The command to send instead of ``u`` from ``t`` on (trial time, as the clock says
        the tick started), and why it differs."""
        u1, u2 = u.tolist()
        if not (math.isfinite(u1) and math.isfinite(u2)):
            # NaN passes every comparison below; it must never reach a coil driver.
            raise SafetyError(f"controller produced a non-finite command {u.tolist()}")
        flags = 0
        peak = max(abs(u1), abs(u2))
        if peak > self.limits.input_limit:
            u = u * (self.limits.input_limit / peak)
            flags = _INPUT_LIMIT
        if self._thermal is not None:
            u, cut = self._thermal.limit(u, t, self._reserve_s)
            if cut:
                flags |= _THERMAL
        return u, (LimitFlag(flags) if flags else LimitFlag.NONE)

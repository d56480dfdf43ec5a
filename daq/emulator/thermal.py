"""The firmware's thermal budget, by the C core's rules to the last integer.

:class:`ThermalBins` keeps duty-milliseconds per coil in one-second bins, as
``firmware/src/core.c`` does, so the emulated limb cuts a command exactly where the board
would. It survives HELLO; :class:`~daq.emulator.firmware.LimbFirmware` asks it at every
command and charges it at every poll.
"""

from __future__ import annotations

import math

THERMAL_WINDOW_S = 20
"""The thermal budget's window, in whole seconds: one bin a second (``FW_THERMAL_WINDOW_S``)."""
THERMAL_MAX_MEAN_DUTY = 8000
"""The largest mean duty per coil over the window, 1/10000 (``FW_THERMAL_MAX_MEAN_DUTY``)."""
THERMAL_HOLD_MS = 10
"""How long a new command is assumed to be held (``FW_THERMAL_HOLD_MS``): the board polls
every millisecond, so the budget acts again long before."""
THERMAL_BIN_MS = 1000
THERMAL_CAPACITY = THERMAL_WINDOW_S * 1000 * THERMAL_MAX_MEAN_DUTY
"""Duty-milliseconds per coil (duty in 1/10000)."""


def _coil_duties(u: tuple[int, int]) -> tuple[int, int, int, int]:
    u1, u2 = u
    return max(u1, 0), max(-u1, 0), max(u2, 0), max(-u2, 0)


class ThermalBins:
    """The firmware's thermal budget (``firmware/src/core.c``), in its integers: duty-ms per
    coil in one-second bins, the window plus the bin in progress (it errs warm)."""

    def __init__(self, now_ms: int) -> None:
        self.energy = [[0, 0, 0, 0] for _ in range(THERMAL_WINDOW_S + 1)]
        self.bin_start_ms = now_ms
        self.charged_ms = now_ms
        self.current = 0

    def charge(self, held: tuple[int, int], now_ms: int) -> None:
        """Charge the duties held since the last charge, bin by bin."""
        duty = _coil_duties(held)
        bins = THERMAL_WINDOW_S + 1
        if now_ms - self.charged_ms >= bins * THERMAL_BIN_MS:
            # A long gap: the whole window was spent at these duties.
            self.energy = [[d * THERMAL_BIN_MS for d in duty] for _ in range(bins)]
            self.bin_start_ms = self.charged_ms = now_ms
            return
        while now_ms > self.charged_ms:
            into = now_ms - self.bin_start_ms
            upto = self.bin_start_ms + THERMAL_BIN_MS if into >= THERMAL_BIN_MS else now_ms
            dt = upto - self.charged_ms
            energy = self.energy[self.current]
            for i in range(4):
                energy[i] += duty[i] * dt
            self.charged_ms = upto
            if into >= THERMAL_BIN_MS:
                self.current = (self.current + 1) % bins
                self.energy[self.current] = [0, 0, 0, 0]
                self.bin_start_ms = upto

    def limit(self, u: tuple[int, int]) -> tuple[tuple[int, int], bool]:
        """The command allowed from now on, scaled as a whole (keeping its direction) so the
        hottest coil just fits if held ``THERMAL_HOLD_MS``; and whether it was cut."""
        duty = _coil_duties(u)
        best_allowed, best_duty, cut = 1, 1, False
        for i in range(4):
            if duty[i] == 0:
                continue
            used = sum(energy[i] for energy in self.energy)
            allowed = max(THERMAL_CAPACITY - used, 0) // THERMAL_HOLD_MS
            if duty[i] > allowed and (not cut or allowed * best_duty < best_allowed * duty[i]):
                best_allowed, best_duty, cut = allowed, duty[i], True
        if not cut:
            return u, False
        # C's integer division truncates towards zero.
        return tuple(  # type: ignore[return-value]
            int(math.copysign(abs(v) * best_allowed // best_duty, v)) for v in u
        ), True

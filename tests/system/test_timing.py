"""The real wall clock, on real time (its logic on simulated time is in
``tests/unit/test_timing.py``)."""

from __future__ import annotations

import asyncio

from daq.core.clock import SleepMargin, WallClock


def test_the_real_wall_clock_serves_callbacks_while_it_spins() -> None:
    # A 40 ms margin: the clock sleeps 10 ms, then spins for 40 ms. A callback due 20 ms in
    # (a link's data arriving, a signal) runs during the spin, before the deadline returns.
    clock = WallClock(SleepMargin(40e-3, floor_s=40e-3, ceiling_s=40e-3, guard_s=0.0))

    async def main() -> tuple[float, float, int]:
        ran: list[float] = []
        start = clock.now()
        asyncio.get_running_loop().call_later(0.020, lambda: ran.append(clock.now()))
        await clock.sleep_until(start + 0.050)
        returned = clock.now()
        return ran[0] - start if ran else -1.0, returned - start, clock.spins

    served_at, returned_at, spins = asyncio.run(main())
    assert 0.020 <= served_at <= returned_at
    assert returned_at >= 0.050
    assert spins > 0
